"""The ROS graph on another case than the 68-bus system: one estimator and one controller node per
controllable machine, grid-wide messages sized by the case, bags that read back by the run's own sizes.

The acceptance run: WECC (29 machines, 179 buses, regulator lags, so its plant has a ``Va`` row the
68-bus plant does not have) as 1 + 29 + 29 nodes in the grouped layout, lock-step, with estimated
states and LYPF2, equals the in-process loop within 1e-9.  The cheaper tests check the names, the
sizes, the node set of a case with classical machines (NPCC) and the one-line errors.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import pytest

import msgs_schema as ms
from grid_sim_node.data import load_case

from .rosutil import ShmWatch, assert_clean

WECC_FAULT = {"name": "wecc-fault2", "fault": {"bus": 2, "start": 0.1, "duration": 0.05}}


@pytest.fixture(autouse=True)
def _isolated_state(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LYAPGRID_STATE_DIR", str(tmp_path_factory.mktemp("state")))


def _options(tmp_path, case, controllers, scenario, **kw):
    from lyapgrid.launch import LaunchOptions
    # the timeouts of tests/test_ros_graph.py: on a loaded 2-core machine links can take long to match
    base = dict(scenario=scenario, duration=1.0, controllers=controllers, record=str(tmp_path / "run"), case=case,
                states="estimated", layout="grouped", quiet=True, connect_timeout_s=90.0, command_timeout_s=10.0,
                first_step_timeout_s=40.0)
    base.update(kw)
    return LaunchOptions(**base)


# ---------------------------------------------------------------------------- names and sizes
def test_names_and_grid_wide_sizes_scale_with_the_case():
    assert ms.pmu_topic(7) == "/g07/pmu" and ms.excitation_topic(29) == "/g29/excitation"
    assert ms.gen_ns(100) == "/g100" and ms.generator_of_topic("/g100/state_estimate") == 100   # past 99
    assert ms.generator_of_topic("/grid/plant_state") is None
    with pytest.raises(ms.SchemaError, match="numbered 1"):
        ms.gen_ns(0)
    assert ms.is_latched("/g29/controller_type") and ms.is_latched(ms.RUN_METADATA_TOPIC)
    assert not ms.is_latched("/g29/pmu")
    assert ms.qos_recorder("/g29/controller_type").durability == ms.qos_latched().durability
    s = ms.grid_schemas(29, 179, 13)
    assert (s["plant_state"].size, s["bus_phasors"].size, s["applied_excitation"].size) == (2 + 13 * 29, 2 + 2 * 179,
                                                                                            2 + 7 * 29)
    assert s["plant_state"].label == ms.PLANT_STATE.label          # one label; the dim size says how many
    assert ms.grid_schemas() == {"bus_phasors": ms.BUS_PHASORS, "plant_state": ms.PLANT_STATE,
                                 "applied_excitation": ms.APPLIED}
    # a reader that knows the run sizes by it; one that does not, by the message
    assert ms.schema_for_topic(ms.PLANT_STATE_TOPIC, size=2 + 13 * 29, n_gen=29) == s["plant_state"]
    assert ms.schema_for_topic(ms.APPLIED_TOPIC, size=2 + 7 * 29) == s["applied_excitation"]
    assert ms.schema_for_topic(ms.BUS_PHASORS_TOPIC, size=2 + 2 * 179) == s["bus_phasors"]
    assert ms.schema_for_topic(ms.PLANT_STATE_TOPIC) is ms.PLANT_STATE
    raw = ms.encode_values_raw(s["applied_excitation"], {k: np.zeros(29) for k in s["applied_excitation"].field_names()
                                                         if k not in ("step", "t")} | {"step": 3, "t": 0.03})
    with pytest.raises(ms.SchemaError, match="wants 114"):        # a 29-machine message is not a 16-machine one
        ms.unpack_raw(ms.APPLIED, raw)


def test_description_has_nodes_for_the_controllable_machines_only():
    """NPCC: 48 machines, 24 of them controllable (21 classical, 3 without an exciter record): 24 + 24
    nodes, and a node for a classical machine is refused with the reason."""
    from lyapgrid.launch.description import CTRL, DescriptionError, Node
    from lyapgrid.launch.options import description_from_options
    g = load_case("npcc")
    o = _options(Path("/tmp"), "npcc", ["LYPF2"] * 48, "none")
    d = description_from_options(o)
    d.validate()
    dse = sorted(n.generator for n in d.by_role("dse"))
    assert dse == sorted(n.generator for n in d.by_role("controller")) == list(g.controllable)
    assert len(dse) == 24 and not set(dse) & set(g.classical)
    assert d.sim.parameters["case"] == "npcc" and d.generators() == list(g.controllable)
    assert d.states() == "estimated"
    gcl = g.classical[0]
    d.nodes.append(Node(*CTRL, name="extra", namespace=f"/g{gcl:02d}", parameters={"generator": gcl}))
    with pytest.raises(DescriptionError, match=f"G{gcl:02d} of the case npcc is a classical machine"):
        d.validate()
    with pytest.raises(DescriptionError, match="the case npcc has 48 machines"):
        description_from_options(_options(Path("/tmp"), "npcc", ["LYPF2"] * 16, "none"))
    with pytest.raises(DescriptionError, match="unknown case 'nosuch'"):
        description_from_options(_options(Path("/tmp"), "nosuch", ["LYPF2"] * 16, "none"))


def test_launch_command_line_takes_a_case():
    """``lyapgrid launch --case wecc``: one law name per machine of the case, and --case is refused
    beside --file (the launch file sets the simulator's parameters)."""
    from lyapgrid.launch.cli import LaunchError, add_launch_arguments, description_from_args, options_from_args
    p = argparse.ArgumentParser()
    add_launch_arguments(p)
    p.add_argument("launch_args", nargs="*")
    o = options_from_args(p.parse_args(["--case", "wecc", "--controller", "LYP2", "--record", "/tmp/x",
                                        "--scenario", "none"]))
    assert o.case == "wecc" and o.controllers == ["LYP2"] * 29
    with pytest.raises(LaunchError, match="--case: not used with --file"):
        description_from_args(p.parse_args(["--case", "wecc", "--file", "x.py", "--record", "/tmp/x"]))


# ---------------------------------------------------------------------------- the acceptance run
@pytest.fixture(scope="module")
def wecc_run(tmp_path_factory):
    from grid_sim_node.scenario import parse_scenario
    from lyapgrid.launch.run import Launch
    tmp = tmp_path_factory.mktemp("wecc")
    os.environ["LYAPGRID_STATE_DIR"] = str(tmp / "state")
    g = load_case("wecc")
    sc = parse_scenario(WECC_FAULT, name=WECC_FAULT["name"], grid=g)
    o = _options(tmp, "wecc", ["LYPF2"] * 29, sc)
    watch = ShmWatch(o.record, extra_pids=[os.getpid()])
    ln = Launch(o)
    out = ln.run()
    assert_clean(Path(out["run_dir"]), watch)
    return ln, out, sc, g


def test_wecc_graph_in_lockstep_equals_inprocess(wecc_run):
    from lyapgrid.bag_reader import read_bag
    from lyapgrid.closed_loop import build_run
    ln, out, sc, g = wecc_run
    assert out["status"] == "ok", out["status"]
    assert out["sim"]["n_fallback_events"] == 0, f"a generator fell back to its AVR (a stall > 10 s?): {out['sim']}"
    rd = Path(out["run_dir"])
    assert sorted(p.stem for p in (rd / "config" / "processes").glob("*.json")) == ["ctrl_group", "dse_group", "sim"]
    b = read_bag(rd)
    m = b.metadata
    assert (m["case"], m["n_gen"], m["n_bus"], m["generators"]) == ("wecc", 29, 179, list(range(1, 30)))
    assert "Va" in m["plant_state_rows"] and m["uncontrolled_machines"] == []
    started = [e for e in b.events_of("node_started") if e.get("role") == "dse"]
    assert len(started) == 29 and all(e["batched"] for e in started)
    assert "DSE batch of 29: 100 steps as one bank update" in (rd / "logs" / "dse_group.log").read_text()
    st = b.plant_state()
    K = len(st["step"])
    assert K == 100 and st["X"].shape == (100, len(m["plant_state_rows"]), 29)
    sim, loop = build_run(sc, "LYPF2", states="estimated", grid=g)
    a = sim.run(1.0, loop).arrays()
    diff = np.max(np.abs(st["X"].reshape(K, -1) - a["X"][:K]), axis=0)
    assert diff.max() < 1e-9, f"max |ROS - in-process| = {diff.max():.3e} on {a['state_names'][diff.argmax()]}"
    assert np.ptp(a["X"][:K, list(a["state_names"]).index("omega_G01")]) > 1e-3        # the fault really swung
    # what the simulator applied at step k is each generator's own command of step k
    ap = b.applied()
    assert ap["vss"].shape == (100, 29)
    for gen in (1, 17, 29):
        e = b.excitation(gen)
        assert np.array_equal(e["step"], ap["step"]) and np.array_equal(ap["vss"][:, gen - 1], e["value"])
    assert b.bus_phasors()["V_re"].shape == (100, 179)


def test_wecc_bag_analyses_by_its_own_sizes(wecc_run, tmp_path):
    import json
    import subprocess
    import sys
    _, out, _, _ = wecc_run
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "analyse", out["run_dir"], "--json", "--plots",
                        str(tmp_path / "analysis")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["steps"] == 100 and s["complete"] and s["metrics"]["in_synchronism"]
    assert s["metrics"]["CE"] > 0 and set(s["metrics"]["dse_rmse"]) == set(ms.SIXTH_STATES)
    assert (tmp_path / "analysis" / "efd.png").exists()
