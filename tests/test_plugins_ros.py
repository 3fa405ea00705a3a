"""Plugin laws in the ROS 2 graph: the DEMO example (pip-installed into a temporary target, on PYTHONPATH
for the launched processes) in a lock-step run equals the in-process run; a live generator is swapped to
DEMO and back with ``lyapgrid set-controller``; a plugin that raises on every step leaves its generator on
its AVR, the run and the bag go on, and the bag records the error with the plugin's package."""
from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

import msgs_schema as ms

from .plugin_util import BAD_PACKAGE, PY, REPO, on_path
from .test_ros_graph import inprocess, launch, options

pytestmark = pytest.mark.ros

DEMO_GENS = (1, 5, 9, 14)


@pytest.fixture(autouse=True)
def _isolated_state(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LYAPGRID_STATE_DIR", str(tmp_path_factory.mktemp("state")))


def _spec(**per):
    return {"default": "PSS", "per_generator": per}


def _bag_equal_to(summary, X_ref, steps, what="in-process"):
    """The run ended "ok" and its bag's plant states equal ``X_ref`` within 1e-9 over ``steps`` steps."""
    from lyapgrid.bag_reader import read_bag
    assert summary["status"] == "ok", summary["status"]
    b = read_bag(summary["run_dir"])
    st = b.plant_state()
    K = len(st["step"])
    assert K == steps
    diff = np.max(np.abs(st["X"].reshape(K, -1) - X_ref[:K]))
    assert diff < 1e-9, f"max |ROS - {what}| = {diff:.3e}"
    return b, K


def test_lockstep_with_demo_on_some_generators_equals_inprocess(demo_site, tmp_path):
    spec = _spec(**{str(g): "DEMO" for g in DEMO_GENS})
    with on_path(demo_site):
        ln, summary = launch(options(tmp_path, "demo", controller=spec, duration=1.5))
        a = inprocess(spec, 1.5)
        demo_code, pss_code = ms.law_code("DEMO"), ms.law_code("PSS")
    b, K = _bag_equal_to(summary, a["X"], 150)
    assert "DEMO" in b.metadata["law_codes"] and b.metadata["law_codes"].index("DEMO") == demo_code
    for g in range(1, 17):
        e = b.excitation(g)
        assert len(e["step"]) == K and b.law_names[int(e["law"][0])] == ("DEMO" if g in DEMO_GENS else "PSS")
        assert np.all(e["law"] == (demo_code if g in DEMO_GENS else pss_code)), g
        assert not np.any(e["fallback"])
    v = b.excitation(5)["value"]
    assert np.ptp(v[100:]) > 1e-4 and np.max(np.abs(v)) <= 0.1 + 1e-12      # DEMO acts, within its limit
    assert not b.events_of("plugin_error")


def test_set_controller_swaps_to_demo_and_back_and_a_raising_plugin_is_contained(demo_site, bad_site, tmp_path):
    from lyapgrid.bag_reader import read_bag
    probe = {}

    def swap(law, key):
        def h(ln):
            ln.pause()
            probe[key] = subprocess.run([PY, "-m", "lyapgrid", "set-controller", "--json", "--domain-id",
                                         str(ln.domain.id), "--gen", "7", "--type", law], env=dict(os.environ),
                                        cwd=REPO, capture_output=True, text=True, timeout=60)
            ln.resume()
        return h

    with on_path(demo_site, bad_site):
        ln, summary = launch(options(tmp_path, "swap", controller=_spec(**{"3": "RAISER"}), duration=1.5),
                             hooks=[(40, swap("DEMO", "to_demo")), (100, swap("PSS", "back"))])
        demo_code, pss_code, raiser_code = ms.law_code("DEMO"), ms.law_code("PSS"), ms.law_code("RAISER")
    for key in ("to_demo", "back"):
        r = probe[key]
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout)["results"][0]["successful"]
    assert summary["status"] == "ok", summary["status"]
    b = read_bag(summary["run_dir"])
    sw = [d for d in b.controller_types if d.get("reason") == "parameter"]
    assert [(d["gen"], d["previous"], d["controller"]) for d in sw] == [(7, "PSS", "DEMO"), (7, "DEMO", "PSS")]
    k1, k2 = sw[0]["effective_step"], sw[1]["effective_step"]
    assert 40 <= k1 < k2 <= 110
    e = b.excitation(7)
    law = e["law"]
    assert np.all(law[e["step"] < k1] == pss_code)
    assert np.all(law[(e["step"] >= k1) & (e["step"] < k2)] == demo_code) and np.sum((e["step"] >= k1) & (e["step"] < k2)) > 30
    assert np.all(law[e["step"] >= k2] == pss_code)
    assert not np.any(e["fallback"])
    # G3's plugin raised on every step: its AVR every step, the run to its end, the error in the bag
    e3 = b.excitation(3)
    assert len(e3["step"]) == 150 and np.all(e3["fallback"] == 1) and np.all(e3["value"] == 0) and np.all(e3["mode"] == 0)
    assert np.all(e3["law"] == raiser_code)
    pe = b.events_of("plugin_error")
    assert len(pe) == 1 and pe[0]["gen"] == 3 and pe[0]["controller"] == "RAISER" and pe[0]["package"] == BAD_PACKAGE
    assert "the plugin's own bug" in pe[0]["reason"]


def test_plugin_estimator_in_the_graph_marks_every_estimate_invalid_and_the_run_goes_on(bad_site, tmp_path):
    """The DSE nodes run a plugin estimator named by their ``model`` parameter; one that raises on every frame
    leaves every estimate invalid, so every law is on its AVR from the first step: the lock-step plant equals
    the in-process AVR run, and the run ends "ok" with every message in the bag."""
    with on_path(bad_site):
        ln, summary = launch(options(tmp_path, "badest", controller="LYPF2", states="estimated", model="BADEST",
                                     duration=1.0))
    b, K = _bag_equal_to(summary, inprocess("AVR", 1.0)["X"], 100, "in-process AVR")
    for g in range(1, 17):
        est, e = b.estimate(g), b.excitation(g)
        assert len(est["step"]) > 0 and not np.any(est["valid"]), g
        assert len(e["step"]) == K and np.all(e["fallback"] == 1), g


def test_plugin_estimator_in_the_graph_equals_the_same_plugin_in_process(bad_site, tmp_path):
    """A working plugin estimator (the sixth-order UKF behind the plugin interface) in every DSE node: the
    lock-step graph with LYPF2 on its estimates equals the in-process run with the same plugin within 1e-9."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    with on_path(bad_site):
        ln, summary = launch(options(tmp_path, "plainukf", controller="LYPF2", states="estimated", model="PLAINUKF",
                                     duration=1.0))
        sim, loop = build_run(load_scenario("fault54"), "LYPF2", states="estimated", estimator="PLAINUKF", seed=0)
        a = sim.run(1.0, loop).arrays()
    b, K = _bag_equal_to(summary, a["X"], 100)
    e = b.excitation(8)
    assert not np.any(e["fallback"][20:]) and np.ptp(e["value"]) > 1e-3     # LYPF2 acts on the plugin's estimates
