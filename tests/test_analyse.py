"""lyapgrid analyse: metrics from a bag equal the in-process metrics; cut-short and bad bags."""
from __future__ import annotations

import json
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import msgs_schema as ms
from lyapgrid import launcher as L

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
SCALARS = ("CE", "SD", "total_cost", "VR_avg", "VR_max", "W_tk", "max_angle_from_coi_deg", "final_slip_pu")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A lock-step run of fault54 (LYPF1, true states, 2.5 s) recorded by the real graph."""
    import os
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import controller_assignment
    tmp = tmp_path_factory.mktemp("analyse")
    os.environ["LYAPGRID_STATE_DIR"] = str(tmp / "state")
    o = L.LaunchOptions(scenario=load_scenario("fault54"), duration=2.5, controllers=controller_assignment("LYPF1"),
                        record=str(tmp / "run"), states="true", layout="grouped", quiet=True)
    out = L.Launch(o).run()
    assert out["status"] == "ok", out["status"]
    return tmp / "run"


def _inprocess_metrics(K):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.bag_analysis import scenario_metrics
    from lyapgrid.closed_loop import build_run
    sc = load_scenario("fault54")
    sim, loop = build_run(sc, "LYPF1", states="true")
    a = sim.run(2.5, loop).arrays()
    a = {k: (v[:K] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == len(a["t"]) else v) for k, v in a.items()}
    return scenario_metrics(a, sc.to_dict()), a


def test_bag_metrics_equal_inprocess_metrics(recorded, tmp_path):
    from lyapgrid import metrics as M
    from lyapgrid.bag_analysis import analyse, load, run_from_bag
    res = analyse(recorded, plots_dir=tmp_path / "plots")
    assert res["complete"] and res["steps"] == 250
    ref, a = _inprocess_metrics(res["steps"])
    m = res["metrics"]
    for k in SCALARS:
        assert k in m, f"{k} missing from the bag metrics"
        assert m[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), k
    assert m["in_synchronism"] == ref["in_synchronism"]
    assert m["CE"] > 0 and m["SD"] > 0 and m["W_tk"] > 0
    # the rebuilt trajectories are the in-process ones, by state name
    run = run_from_bag(load(recorded))
    names = list(run["state_names"])
    for s in ("delta_G01", "omega_G13", "Eq_G07", "Vr_G16"):
        j, i = names.index(s), list(a["state_names"]).index(s)
        assert np.max(np.abs(run["X"][:, j] - a["X"][:, i])) < 1e-9
    assert np.max(np.abs(run["efd"] - a["efd"])) < 1e-9
    assert np.max(np.abs(run["Vt"] - a["Vt"])) < 1e-9
    assert np.array_equal(run["H"], a["H"])
    # the intertie flow rebuilt from the bus phasors matches the simulator's own
    assert np.max(np.abs(run["intertie_60_61_p"] - a["intertie_60_61_p"])) < 1e-9
    assert M.control_effort(run, 1.0, 2.0) == pytest.approx(M.control_effort(a, 1.0, 2.0), rel=1e-9)
    pngs = [Path(p) for p in res["plots"]]
    assert len(pngs) >= 4 and all(p.stat().st_size > 5000 for p in pngs)


def test_cli_json_and_table(recorded):
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(recorded), "--json", "--no-plots"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert set(SCALARS) <= set(d["metrics"]) and d["scenario"] == "fault54" and d["controllers"] == ["LYPF1"] * 16
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(recorded), "--no-plots"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "control effort CE (pu^2)" in r.stdout and "W_tk (pu^2" in r.stdout
    assert "state deviation SD (rad^2 + pu^2, COI)" in r.stdout
    # the span launch reports (250 steps of 10 ms = 2.50 s), not the time of the last recorded state
    assert "250 of 250 steps (2.50 s simulated)" in r.stdout
    assert d["simulated_s"] == pytest.approx(2.5) and d["states_recorded_s"][1] == pytest.approx(2.49)
    assert d["metric_units"]["CE"] == "pu^2" and d["fallbacks"] == [] and d["switches"] == []


def test_analyse_takes_a_file_inside_the_bag(recorded):
    """bags/run1/bag/bag.db3 (what tab completion gives) is read like its folder."""
    db = next((recorded / "bag").glob("*.db3"))
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(db), "--json", "--no-plots"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["steps"] == 250


def _cut(recorded, tmp_path, keep_steps):
    """A copy of the bag whose recorder died after step ``keep_steps``: no metadata.yaml, and the
    sqlite file holds only the messages up to that step's wall time."""
    dst = tmp_path / "cut"
    shutil.copytree(recorded / "bag", dst / "bag")
    (dst / "bag" / "metadata.yaml").unlink()
    db = next((dst / "bag").glob("*.db3"))
    con = sqlite3.connect(db)
    tid = con.execute("SELECT id FROM topics WHERE name = ?", (ms.STEP_STATS_TOPIC,)).fetchone()[0]
    stamps = [r[0] for r in con.execute("SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY timestamp", (tid,))]
    con.execute("DELETE FROM messages WHERE timestamp > ?", (stamps[keep_steps],))
    con.commit()
    con.close()
    return dst


def test_cut_short_bag(recorded, tmp_path):
    from lyapgrid.bag_analysis import analyse
    cut = _cut(recorded, tmp_path, 150)
    res = analyse(cut, plots=False)
    assert not res["complete"] and 140 <= res["steps"] <= 152 and not res["metadata_yaml"]
    ref, _ = _inprocess_metrics(res["steps"])
    for k in ("CE", "SD", "W_tk", "VR_avg"):
        assert res["metrics"][k] == pytest.approx(ref[k], rel=1e-9), k
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(cut), "--no-plots"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "CUT SHORT" in r.stdout


def _rewrite(recorded, tmp_path, name, drop_topic=None, relabel=None):
    """Copy of the bag with one topic left out or one layout label changed (rosbags writer)."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    dst = tmp_path / name / "bag"
    with Reader(recorded / "bag") as r, Writer(dst, version=9) as w:
        conns = {}
        for c in r.connections:
            if c.topic != drop_topic:
                conns[c.id] = w.add_connection(c.topic, c.msgtype, typestore=ts)
        for c, stamp, raw in r.messages():
            if c.id not in conns:
                continue
            if relabel and c.topic == relabel[0]:
                m = ts.deserialize_cdr(raw, c.msgtype)
                m.layout.dim[0].label = m.layout.dim[0].label.replace("/v1:", f"/v{relabel[1]}:")
                raw = ts.serialize_cdr(m, c.msgtype)
            w.write(conns[c.id], stamp, raw)
    return dst.parent


@pytest.mark.parametrize("case", ["missing_topic", "wrong_version", "not_a_bag", "no_such_path"])
def test_bad_bag_one_line_error(recorded, tmp_path, case):
    if case == "missing_topic":
        path, want = _rewrite(recorded, tmp_path, "nostate", drop_topic=ms.PLANT_STATE_TOPIC), "/grid/plant_state missing"
    elif case == "wrong_version":
        path, want = _rewrite(recorded, tmp_path, "v9", relabel=(ms.APPLIED_TOPIC, 9)), "layout version 9"
    elif case == "not_a_bag":
        path = tmp_path / "junk"
        path.mkdir()
        (path / "x.db3").write_bytes(b"this is not sqlite" * 100)
        want = "bag"
    else:
        path, want = tmp_path / "nothing_here", "no such"
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(path), "--no-plots"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lyapgrid analyse: error:") and want in err[0], err
    assert "Traceback" not in r.stderr
