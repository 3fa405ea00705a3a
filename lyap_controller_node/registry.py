"""Controller names -> law classes.  The one place that knows which laws exist.

The built-in laws (``LAWS``, fixed order) and the laws other packages register under the entry-point
group ``lyapgrid.controllers`` (``msgs_schema.plugins``; docs/plugins.md).  ``controller_names()`` lists
the built-ins in their order, then the usable plugins sorted by name; the law codes of the excitation
messages follow the same order (``msgs_schema.law_codes``).  A plugin law is built wrapped in a
:class:`~lyap_controller_node.contain.ContainedLaw`: whatever it does at run time, its generator falls
back to its AVR for that step and the error names the plugin.
"""
from __future__ import annotations

from .base import AVRLaw, ExcitationLaw, LocalContext
from .lyp1 import LYP1Law
from .lyp2 import LYP2Law
from .lypf1 import LYPF1Law
from .lypf2 import LYPF2Law
from .pss import PSSLaw

LAWS = {"AVR": AVRLaw, "PSS": PSSLaw, "LYP1": LYP1Law, "LYP2": LYP2Law, "LYPF1": LYPF1Law,
        "LYPF2": LYPF2Law}


class UnknownControllerError(ValueError):
    pass


def _check_law_class(obj):
    if not (isinstance(obj, type) and issubclass(obj, ExcitationLaw)):
        return (f"entry point is a {type(obj).__name__}, not a subclass of "
                "lyap_controller_node.base.ExcitationLaw")
    if getattr(obj, "output", None) not in ("vss", "efd"):
        return f"{obj.__name__}.output is {getattr(obj, 'output', None)!r}; a plugin law outputs 'vss' or 'efd'"
    return None


def plugin_laws(include_broken=False) -> tuple:
    """The ``lyapgrid.controllers`` plugins (``msgs_schema.plugins.Plugin``), sorted by name."""
    from msgs_schema.plugins import CONTROLLER_GROUP, discover
    ps = discover(CONTROLLER_GROUP, check=_check_law_class, reserved=tuple(LAWS))
    return ps if include_broken else tuple(p for p in ps if p.ok)


def controller_names():
    return tuple(LAWS) + tuple(p.name for p in plugin_laws())


def unknown_controller(name) -> UnknownControllerError:
    """The error for a name that is no usable law (a broken plugin's name says which package and why)."""
    known = ", ".join(controller_names())
    msg = f"unknown controller {name!r}; known controllers: {known}"
    bad = [p for p in plugin_laws(include_broken=True) if not p.ok and p.name == name]
    if bad:
        msg = (f"controller {name!r} is a broken plugin of package {bad[0].package}: {bad[0].error}; "
               f"known controllers: {known}")
    return UnknownControllerError(msg)


def make_law(name: str, ctx: LocalContext, **options):
    """Build law ``name`` for one generator; ``options`` go to the law (e.g. eq_choice='P', limits=...)."""
    cls = LAWS.get(name) if isinstance(name, str) else None
    if cls is not None:
        return cls(ctx, **options)
    plugin = next((p for p in plugin_laws() if p.name == name), None) if isinstance(name, str) else None
    if plugin is None:
        raise unknown_controller(name)
    from .contain import ContainedLaw
    return ContainedLaw(plugin, ctx, **options)
