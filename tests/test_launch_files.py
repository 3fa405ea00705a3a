"""Launch descriptions (lyapgrid/launch/description.py) and the two shipped launch files (launch/*.py),
run for real: one with ``python launch/mixed_laws.py``, one with ``lyapgrid launch --file``."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import msgs_schema as ms
from lyapgrid.launch import CTRL, DSE, SIM, DescriptionError, LaunchDescription, Node, Process, Record

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable


def full(**sim):
    nodes = [Node(*SIM, name="sim", namespace="/grid", parameters={"duration": 1.0, **sim})]
    for g in range(1, 17):
        nodes.append(Node(*DSE, name="dse", namespace=f"/g{g:02d}", parameters={"generator": g}))
        nodes.append(Node(*CTRL, name="controller", namespace=f"/g{g:02d}", parameters={"generator": g,
                                                                                    "controller_type": "PSS"}))
    return nodes


def check(nodes, want, processes=None, record=Record("x")):
    with pytest.raises(DescriptionError) as e:
        LaunchDescription(nodes, processes=processes, record=record).validate()
    msg = str(e.value)
    assert want in msg and "\n" not in msg, msg


def test_description_validation_one_line_errors():
    LaunchDescription(full(), record=Record("x")).validate()
    n = full()
    check([x for x in n if x.fqn != "/g07/controller"], "G07 has no controller node (lyap_controller_node/controller)")
    check(n + [Node(*CTRL, name="c2", namespace="/g07", parameters={"generator": 7})], "G07 has two controller nodes")
    check(n + [Node("foo_pkg", "bar")], "unknown package/executable")
    check(full(durration=3.0), "unknown parameter 'durration'")
    check(full(duration=-1.0), "duration must be > 0")
    check(full(mode="fast"), "mode 'fast'")
    check(full(seed=1.5), "parameter seed = 1.5 should be int")
    bad = full()
    bad[2].parameters["controller_type"] = "NOSUCHLAW"
    check(bad, "unknown controller 'NOSUCHLAW'")
    bad = full()
    bad[1].parameters["model"] = "seventh"
    check(bad, "model 'seventh'")
    bad = full()
    bad[1].parameters["generator"] = 17
    check(bad, "generator must be 1..16")
    check(n + [Node(*SIM, name="sim2")], "2 simulator nodes")
    dup = full()
    dup[3].namespace = "/g01"                          # a second /g01/dse
    check(dup, "two nodes named /g01/dse")
    check(n, "/g16/controller is in no process", processes=[Process("all", [x.fqn for x in n[:-1]])])
    check(n, "is in two processes", processes=[Process("a", [x.fqn for x in n]), Process("b", ["/grid/sim"])])
    check(n, "no node named /g99/dse", processes=[Process("a", [x.fqn for x in n] + ["/g99/dse"])])
    check(n, "process name 'a b'", processes=[Process("a b", [x.fqn for x in n])])
    check(n, "no record path", record=None)
    check(n, "record storage 'rosbag'", record=Record("x", storage="rosbag"))


def test_launch_file_arguments_and_errors(tmp_path):
    from lyapgrid.launch.cli import LaunchError, load_launch_file
    d = load_launch_file(REPO / "launch" / "mixed_laws.py", {"duration": "1.5", "record": str(tmp_path / "r")})
    d.validate()
    assert d.sim.parameters["duration"] == 1.5 and d.record.path == str(tmp_path / "r") and d.states() == "mixed"
    with pytest.raises(LaunchError, match="unknown launch argument 'durations'; its arguments: duration:=3.0"):
        load_launch_file(REPO / "launch" / "mixed_laws.py", {"durations": "1"})
    with pytest.raises(LaunchError, match="not a number"):
        load_launch_file(REPO / "launch" / "mixed_laws.py", {"duration": "soon"})
    for args, want in ((["--file", "launch/mixed_laws.py", "duration:=1", "--scenario", "fault27"],
                        "--scenario: not used with --file"),
                       (["--file", "launch/nope.py"], "--file launch/nope.py: no such launch file"),
                       (["--file", "launch/mixed_laws.py", "seed:=x"], "launch argument seed:=x: not a number"),
                       (["--record", str(tmp_path / "q"), "duration:=2"], "launch arguments go with --file")):
        r = subprocess.run([PY, "-m", "lyapgrid", "launch", *args], cwd=REPO, capture_output=True, text=True,
                           timeout=60)
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(err) == 1 and want in err[0], r.stderr
    assert not (tmp_path / "q").exists()


@pytest.fixture(autouse=True)
def _isolated_state(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LYAPGRID_STATE_DIR", str(tmp_path_factory.mktemp("state")))


def _run(cmd, run_dir):
    from .rosutil import ShmWatch, assert_clean
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    watch = ShmWatch(run_dir, extra_pids=[p.pid])
    try:
        out, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err[-3000:]
    assert_clean(Path(run_dir), watch)
    return json.loads(out)


def test_mixed_laws_example_runs(tmp_path):
    """python launch/mixed_laws.py: LYPF2 on G1-G9 on their own UKF estimates, the PSS on G10-G16 fed
    their true states; three processes; the bag shows each of those choices."""
    from lyapgrid.bag_reader import read_bag
    rd = tmp_path / "mixed"
    out = _run([PY, "launch/mixed_laws.py", "duration:=1", f"record:={rd}", "--json"], rd)
    assert out["status"] == "ok" and out["processes"] == 3 and set(out["exit_codes"]) == {"sim", "estimators",
                                                                                           "controllers"}
    b = read_bag(rd)
    m = b.metadata
    assert m["states"] == "mixed" and m["dse_models"] == ["sixth"] * 9 + ["true"] * 7 and m["dse_model"] == "mixed"
    assert m["controllers"] == ["LYPF2"] * 9 + ["PSS"] * 7 and m["launch_file"].endswith("launch/mixed_laws.py")
    assert m["processes"]["estimators"] == [f"/g{g:02d}/dse" for g in range(1, 17)]
    st = b.plant_state()
    assert len(st["step"]) == 100
    rows = [ms.PLANT_STATE_ROWS.index(s) for s in ms.SIXTH_STATES]
    for g in range(1, 17):
        e = b.estimate(g)
        assert np.array_equal(e["step"], st["step"]) and np.all(e["valid"] == 1)
        truth = st["X"][:, rows, g - 1]
        if g <= 9:                                     # a filter: close to the truth, not equal to it
            assert not np.array_equal(e["x"], truth) and np.max(np.abs(e["x"][:, 1] - truth[:, 1])) < 2e-3
            assert b.counts.get(ms.true_state_topic(g), 0) == 0
        else:                                          # the true states, relayed
            assert np.array_equal(e["x"], truth) and b.counts[ms.true_state_topic(g)] == 100
        assert np.all(b.excitation(g)["law"] == ms.law_code("LYPF2" if g <= 9 else "PSS"))
    log = (rd / "logs" / "estimators.log").read_text()
    assert "DSE batch of 9: 100 steps as one bank update, 0 member updates alone" in log, log[-400:]


def test_areas_example_runs_from_lyapgrid_launch_file(tmp_path):
    """lyapgrid launch --file launch/areas.py: one process per area plus G13's controller alone; a
    sqlite3 bag."""
    from lyapgrid.bag_reader import read_bag
    rd = tmp_path / "areas"
    out = _run([PY, "-m", "lyapgrid", "launch", "--file", "launch/areas.py", "duration:=1", f"record:={rd}",
                "--json"], rd)
    assert out["status"] == "ok" and out["storage"] == "sqlite3" and (rd / "bag" / "bag.db3").exists()
    g = json.loads((rd / "graph.json").read_text())
    procs = {n: v["nodes"] for n, v in g["processes"].items()}
    assert set(procs) == {"sim", "new_england", "new_york", "equivalents", "g13_controller"}
    assert procs["g13_controller"] == ["/g13/controller"] and "/g13/dse" in procs["new_york"]
    assert len(procs["new_england"]) == 18 and len(procs["equivalents"]) == 6
    b = read_bag(rd)
    assert b.metadata["states"] == "estimated" and len(b.plant_state()["step"]) == 100
    for gen in range(1, 17):
        assert np.all(b.excitation(gen)["law"] == ms.law_code("PSS" if gen == 13 else "LYPF1"))
