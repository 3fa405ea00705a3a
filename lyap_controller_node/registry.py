"""Controller names -> law classes.  The one place that knows which laws exist."""
from __future__ import annotations

from .base import AVRLaw, LocalContext
from .lyp1 import LYP1Law
from .lyp2 import LYP2Law
from .lypf1 import LYPF1Law
from .lypf2 import LYPF2Law
from .pss import PSSLaw

LAWS = {"AVR": AVRLaw, "PSS": PSSLaw, "LYP1": LYP1Law, "LYP2": LYP2Law, "LYPF1": LYPF1Law,
        "LYPF2": LYPF2Law}


class UnknownControllerError(ValueError):
    pass


def controller_names():
    return tuple(LAWS)


def make_law(name: str, ctx: LocalContext, **options):
    """Build law ``name`` for one generator; ``options`` go to the law (e.g. eq_choice='P', limits=...)."""
    try:
        cls = LAWS[name]
    except (KeyError, TypeError):
        raise UnknownControllerError(
            f"unknown controller {name!r}; known controllers: {', '.join(LAWS)}") from None
    return cls(ctx, **options)
