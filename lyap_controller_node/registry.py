"""Controller names -> law classes.  The one place that knows which laws exist."""
from __future__ import annotations

from .base import AVRLaw, LocalContext
from .pss import PSSLaw

LAWS = {"AVR": AVRLaw, "PSS": PSSLaw}


class UnknownControllerError(ValueError):
    pass


def controller_names():
    return tuple(LAWS)


def make_law(name: str, ctx: LocalContext):
    try:
        cls = LAWS[name]
    except KeyError:
        raise UnknownControllerError(f"unknown controller '{name}'; known: {', '.join(LAWS)}") from None
    return cls(ctx)
