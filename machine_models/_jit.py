"""numba's ``njit`` with an on-disk cache in the user's cache directory (never inside the installed
package), or a do-nothing decorator where numba is not installed: every compiled function here is
also valid numpy/Python, so the fallback computes the same numbers, only slower.

The cache lives in ``~/.cache/lyapgrid/numba/<key>`` (``$XDG_CACHE_HOME`` if set), where ``key`` is a
hash of every source file that holds compiled code (``JIT_SOURCES``).  numba invalidates a cached
function only when its own file changes, not when a function it calls (and has inlined) changes in
another file: with the device equations in ``machine_models`` and their consumers elsewhere, a stale
kernel would silently run old equations.  A new key per source state rules that out; the kernels are
then compiled once (``COLD`` is True, ``announce_compile`` says so on stderr) and loaded from the cache
afterwards.
"""
from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the files that define or call compiled functions (their hash names the cache; tests/test_single_source.py
#: checks that every module using this decorator is listed)
JIT_SOURCES = ("machine_models/_jit.py", "machine_models/sixth_order.py", "machine_models/third_order.py",
               "machine_models/exciter.py", "machine_models/governor.py", "machine_models/pss.py",
               "machine_models/params.py", "grid_sim_node/plant.py", "grid_sim_node/pmu.py", "dse_node/process_models.py",
               "dse_node/kernels.py", "lyap_controller_node/kernels.py",
               "lyap_controller_node/filters.py")


def _source_key() -> str:
    h = hashlib.sha1()
    for rel in JIT_SOURCES:
        p = ROOT / rel
        h.update(rel.encode())
        try:
            h.update(p.read_bytes())
        except OSError:
            h.update(b"-")
    try:
        import numba
        h.update(numba.__version__.encode())
    except ImportError:
        pass
    h.update(sys.version.encode())
    return h.hexdigest()[:16]


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "lyapgrid" / "numba"


def _prune(root: Path, keep: str, max_kept: int = 8):
    """Remove the oldest cache directories of other source states (keep the newest ``max_kept``)."""
    try:
        dirs = sorted((d for d in root.iterdir() if d.is_dir() and d.name != keep), key=lambda d: d.stat().st_mtime)
    except OSError:
        return
    import shutil
    for d in dirs[:-max_kept] if len(dirs) > max_kept else []:
        shutil.rmtree(d, ignore_errors=True)


KEY = _source_key()
CACHE_DIR = str(cache_root() / KEY)
#: no cache for this source state yet: the first use of each kernel compiles it (tens of seconds in all)
COLD = not (os.path.isdir(CACHE_DIR) and any(Path(CACHE_DIR).rglob("*.nbi")))

if "NUMBA_CACHE_DIR" not in os.environ:
    os.environ["NUMBA_CACHE_DIR"] = CACHE_DIR

try:  # pragma: no branch
    import numba
    from numba import njit as _njit
    numba.config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]   # if numba was imported before us
    HAVE_NUMBA = True
except ImportError:  # numba genuinely unavailable: plain Python
    _njit = None
    HAVE_NUMBA = False

if HAVE_NUMBA and COLD and os.environ["NUMBA_CACHE_DIR"] == CACHE_DIR:
    try:
        os.makedirs(CACHE_DIR, exist_ok=True)
        _prune(cache_root(), KEY)
    except OSError:
        pass

_announced = False


def announce_compile(stream=None):
    """From now on, say once on stderr (``stream``) when a kernel is compiled rather than loaded from the
    cache: the first run of a code version (after an install or a change) compiles them all, about 30-60 s.
    The command line calls this at start-up; libraries, nodes and tests stay quiet."""
    if not HAVE_NUMBA:
        return
    from numba.core import event

    class _Announce(event.Listener):
        def on_start(self, ev):
            global _announced
            if not _announced:
                _announced = True
                print("lyapgrid: compiling the numerical kernels with numba (the first run of this code "
                      f"version; about 30-60 s, cached in {os.environ['NUMBA_CACHE_DIR']})",
                      file=stream or sys.stderr, flush=True)

        def on_end(self, ev):
            pass

    event.register("numba:compile", _Announce())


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


def py(f):
    """The plain-Python body of a compiled function (the same source, run by numpy on arrays)."""
    return getattr(f, "py_func", f)
