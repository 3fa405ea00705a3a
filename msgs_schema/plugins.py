"""Plugins: laws and estimators other packages register through Python entry points (docs/plugins.md).

Groups: ``lyapgrid.controllers`` (an :class:`lyap_controller_node.base.ExcitationLaw` subclass per entry
point; the entry point's name is the law's name) and ``lyapgrid.estimators`` (a callable
``factory(ctx, tuning=None) -> estimator`` per entry point).  Discovery reads the installed
distributions' metadata once per process (``importlib.metadata.entry_points``) and imports each plugin;
a plugin that fails to import or is not of the right kind is kept as a *broken* entry with its
distribution's name and the one-line reason (listed by ``lyapgrid plugins`` and ``lyapgrid --version``),
never raised at start-up.

This module lives in ``msgs_schema`` because both the controller and the estimator packages use it and
the law codes (``msgs_schema.law_codes``) depend on it; it imports neither of them.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from importlib import metadata

CONTROLLER_GROUP = "lyapgrid.controllers"
ESTIMATOR_GROUP = "lyapgrid.estimators"
GROUPS = (CONTROLLER_GROUP, ESTIMATOR_GROUP)

# a plugin name: what a user types after --controller and what a law code stands for
NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,31}$")


@dataclass(frozen=True)
class Plugin:
    group: str
    name: str
    value: str              # "module:attribute"
    package: str            # the distribution that registered it
    version: str
    obj: object = None      # the loaded class / factory (None when broken)
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def label(self) -> str:
        return f"{self.name} ({self.package} {self.version})"

    def as_dict(self) -> dict:
        return {"group": self.group, "name": self.name, "entry_point": self.value, "package": self.package,
                "version": self.version, "ok": self.ok, "error": self.error}


_CACHE: dict = {}


def reset():
    """Forget what was discovered (tests that change sys.path call this)."""
    _CACHE.clear()
    from . import layouts
    layouts._LAW_CODES = None


def _one_line(e: BaseException) -> str:
    text = " ".join(str(e).split()) or "(no message)"
    return f"{type(e).__name__}: {text}"[:300]


def discover(group: str, check=None, reserved=()) -> tuple:
    """Every entry point of ``group``, sorted by name, each loaded (``Plugin.obj``) or broken (``Plugin.error``).

    ``check(obj) -> str | None`` says why a loaded object is not usable; ``reserved`` are names a plugin may
    not take (the built-ins).  Two distributions registering one name: both are broken (no silent winner)."""
    key = (group, tuple(reserved))
    if key in _CACHE:
        return _CACHE[key]
    eps = list(metadata.entry_points(group=group))
    seen: dict = {}
    for ep in eps:
        seen.setdefault(ep.name, []).append(ep)
    out = []
    for name in sorted(seen):
        for ep in seen[name]:
            dist = getattr(ep, "dist", None)
            pkg = dist.metadata["Name"] if dist is not None else "?"
            ver = dist.version if dist is not None else "?"
            err, obj = None, None
            if not NAME_RE.match(name):
                err = f"name {name!r} is not a valid law/estimator name (a letter, then letters, digits, _; <= 32)"
            elif name in reserved:
                err = f"name {name!r} is a built-in's name"
            elif len({(e.value, getattr(getattr(e, 'dist', None), 'name', None)) for e in seen[name]}) > 1:
                err = f"name {name!r} is registered by more than one package"
            else:
                try:
                    obj = ep.load()
                except BaseException as e:          # noqa: BLE001 - whatever an import does, it is reported
                    if isinstance(e, KeyboardInterrupt):
                        raise
                    err = f"cannot import {ep.value}: {_one_line(e)}"
                if err is None and check is not None:
                    err = check(obj)
                if err is not None:
                    obj = None
            out.append(Plugin(group, name, ep.value, pkg, ver, obj, err))
            if len(seen[name]) > 1 and len({e.value for e in seen[name]}) == 1:
                break                                # the same entry point seen twice (a path listed twice)
    res = tuple(out)
    _CACHE[key] = res
    return res


def broken(group: str | None = None) -> list:
    """The broken plugins found so far in ``group`` (or in every group discovered)."""
    return [p for k, ps in _CACHE.items() if group in (None, k[0]) for p in ps if not p.ok]
