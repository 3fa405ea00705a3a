"""numba's ``njit`` with an on-disk cache in the user's cache directory (never inside the installed
package), or a do-nothing decorator where numba is not installed: every compiled function here is
also valid numpy/Python, so the fallback computes the same numbers, only slower."""
from __future__ import annotations

import os


def _cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "lyapgrid", "numba")


os.environ.setdefault("NUMBA_CACHE_DIR", _cache_dir())

try:  # pragma: no branch
    from numba import njit as _njit
    HAVE_NUMBA = True
except ImportError:  # numba genuinely unavailable: plain Python
    _njit = None
    HAVE_NUMBA = False


def njit(*args, **kwargs):
    """``numba.njit(cache=True, ...)``, or the identity without numba."""
    if _njit is None:
        if args and callable(args[0]):
            return args[0]
        return lambda f: f
    kwargs.setdefault("cache", True)
    if args and callable(args[0]):
        return _njit(**kwargs)(args[0])
    return _njit(*args, **kwargs)
