"""Plugins for the tests, without global state: the demo package is pip-installed into a temporary target
(``pip install --no-deps --target``), a package of misbehaving plugins is written as a module plus a
``.dist-info`` (what pip would write); both are put on ``sys.path`` for the test only and on ``PYTHONPATH``
for the subprocesses it starts (entry points are found from the ``.dist-info`` folders on the path)."""
from __future__ import annotations

import contextlib
import importlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
DEMO_SRC = REPO / "examples" / "lyapgrid-demo-law"

BAD_PACKAGE = "lyapgrid-bad-plugins"
BAD_MODULE = '''
import time
import numpy as np
from lyap_controller_node.base import ExcitationLaw


class _Counting(ExcitationLaw):
    """One state that every call increments: a failed step must leave it as it was."""
    output = "vss"
    state_names = ("calls",)

    def compute(self, meas, est):
        self._z[0] += 1.0
        return self.bad(meas, est)


class Raiser(_Counting):
    def bad(self, meas, est):
        raise RuntimeError("the plugin's own bug")


class NanLaw(_Counting):
    def bad(self, meas, est):
        return float("nan")


class ShapeLaw(_Counting):
    def bad(self, meas, est):
        return np.array([0.01, 0.02])


class SlowLaw(_Counting):
    def bad(self, meas, est):
        t0 = time.thread_time()
        while time.thread_time() - t0 < 0.02:      # 20 ms of CPU: over the 10 ms budget
            pass
        return 0.01


class BadStep(ExcitationLaw):
    output = "vss"

    def step(self, meas, est):
        return (0.01, "vss")


not_a_law = 42


class _BadEstimator:
    def __init__(self, ctx):
        self.ctx = ctx

    def update(self, meas, efd=float("nan")):
        raise ValueError("estimator diverged on purpose")


def bad_estimator(ctx, tuning=None):
    return _BadEstimator(ctx)


def plain_ukf(ctx, tuning=None):
    """A well-behaved plugin estimator: the project's own sixth-order UKF, built through the public factory,
    as a third party wrapping it would."""
    from dse_node.factory import make_estimator_for_context
    return make_estimator_for_context(ctx, "sixth", tuning)
'''
BAD_ENTRY_POINTS = """[lyapgrid.controllers]
RAISER = lyapgrid_bad_plugins:Raiser
NANLAW = lyapgrid_bad_plugins:NanLaw
SHAPE = lyapgrid_bad_plugins:ShapeLaw
SLOW = lyapgrid_bad_plugins:SlowLaw
BADSTEP = lyapgrid_bad_plugins:BadStep
NOTALAW = lyapgrid_bad_plugins:not_a_law
PSS = lyapgrid_bad_plugins:Raiser

[lyapgrid.estimators]
BADEST = lyapgrid_bad_plugins:bad_estimator
PLAINUKF = lyapgrid_bad_plugins:plain_ukf
"""
BROKEN_PACKAGE = "lyapgrid-broken-import"


def _dist(site: Path, name: str, version: str, entry_points: str):
    d = site / f"{name.replace('-', '_')}-{version}.dist-info"
    d.mkdir()
    (d / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    (d / "entry_points.txt").write_text(entry_points)


def install_demo(target: Path):
    """``pip install --no-deps --target`` of a copy of the example (pip's build leaves nothing in the repository)."""
    src = target.parent / (target.name + "-src")
    shutil.copytree(DEMO_SRC, src, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    r = subprocess.run([PY, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, f"pip install of the demo failed:\n{r.stdout}\n{r.stderr}"
    assert list(target.glob("lyapgrid_demo_law-*.dist-info/entry_points.txt"))


def write_bad_plugins(site: Path):
    site.mkdir(parents=True, exist_ok=True)
    (site / "lyapgrid_bad_plugins.py").write_text(BAD_MODULE)
    _dist(site, BAD_PACKAGE, "0.0.1", BAD_ENTRY_POINTS)
    (site / "lyapgrid_broken_import").mkdir()
    (site / "lyapgrid_broken_import" / "__init__.py").write_text("import numpy_that_is_not_installed_xyz\n")
    _dist(site, BROKEN_PACKAGE, "0.2.0", "[lyapgrid.controllers]\nBROKEN = lyapgrid_broken_import:Law\n")


def env_with(*sites) -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *map(str, sites)])
    return env


@contextlib.contextmanager
def on_path(*sites):
    """``sites`` on sys.path (and PYTHONPATH, for children) while the block runs; the discovery forgotten after."""
    from msgs_schema import plugins
    old_path, old_env = list(sys.path), os.environ.get("PYTHONPATH")
    sys.path[:0] = [str(s) for s in sites]
    os.environ["PYTHONPATH"] = env_with(*sites)["PYTHONPATH"]
    importlib.invalidate_caches()
    plugins.reset()
    try:
        yield
    finally:
        sys.path[:] = old_path
        if old_env is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old_env
        for m in [m for m in sys.modules if m.startswith(("lyapgrid_demo_law", "lyapgrid_bad_plugins"))]:
            del sys.modules[m]
        importlib.invalidate_caches()
        plugins.reset()
