"""lyapgrid analyse: metrics from a bag equal the in-process metrics; every metadata field is what the
launch was given; bags cut short (a killed recorder, MCAP and sqlite3) are repaired and scored; bad
bags get one line."""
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
from lyapgrid.launch import LaunchOptions
from lyapgrid.launch.run import Launch

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
SCALARS = ("CE", "SD", "total_cost", "VR_avg", "VR_max", "W_tk", "max_angle_from_coi_deg", "final_slip_pu")
SEED, TVE = 7, 0.2                      # not the defaults: a field dropped from the metadata cannot pass


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A lock-step run of fault54 (LYPF1, true states, 2.5 s, seed 7, 0.2 % TVE) recorded by the real graph."""
    import os
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import controller_assignment
    tmp = tmp_path_factory.mktemp("analyse")
    os.environ["LYAPGRID_STATE_DIR"] = str(tmp / "state")
    o = LaunchOptions(scenario=load_scenario("fault54"), duration=2.5, controllers=controller_assignment("LYPF1"),
                      record=str(tmp / "run"), states="true", layout="grouped", quiet=True, seed=SEED, tve_pct=TVE)
    from lyapgrid import code_version
    version = code_version()                 # what the launcher records (a commit during the tests moves it)
    out = Launch(o).run()
    assert out["status"] == "ok", out["status"]
    out["code_version_at_launch"] = version
    return tmp / "run", o, out


def _inprocess_metrics(K):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.bag_analysis import scenario_metrics
    from lyapgrid.closed_loop import build_run
    sc = load_scenario("fault54")
    sim, loop = build_run(sc, "LYPF1", states="true", seed=SEED, tve_pct=TVE)
    a = sim.run(2.5, loop).arrays()
    a = {k: (v[:K] if isinstance(v, np.ndarray) and v.ndim >= 1 and len(v) == len(a["t"]) else v) for k, v in a.items()}
    return scenario_metrics(a, sc.to_dict()), a


def test_bag_metrics_equal_inprocess_metrics(recorded, tmp_path):
    from lyapgrid import metrics as M
    from lyapgrid.bag_analysis import analyse, load, run_from_bag
    run_dir = recorded[0]
    res = analyse(run_dir, plots_dir=tmp_path / "plots")
    assert res["complete"] and res["steps"] == 250 and res["repaired"] is None
    ref, a = _inprocess_metrics(res["steps"])
    m = res["metrics"]
    for k in SCALARS:
        assert k in m, f"{k} missing from the bag metrics"
        assert m[k] == pytest.approx(ref[k], rel=1e-9, abs=1e-12), k
    assert m["in_synchronism"] == ref["in_synchronism"]
    assert m["CE"] > 0 and m["SD"] > 0 and m["W_tk"] > 0
    # the rebuilt trajectories are the in-process ones (same seed: the same PMU noise), by state name
    run = run_from_bag(load(run_dir))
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


def test_every_metadata_field(recorded):
    """The bag's run metadata holds exactly these fields, each with the value the launch was given (or
    the one the launcher measured); analyse reports the run fields from it."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.node import build_simulation
    from lyapgrid.bag_analysis import analyse
    from lyapgrid.bag_reader import read_bag
    from lyapgrid.bag_repair import read_metadata
    from lyapgrid.closed_loop import local_contexts
    import hashlib
    run_dir, o, out = recorded
    b = read_bag(run_dir)
    meta = b.metadata
    grid = load_grid()
    sim = build_simulation({"scenario": o.scenario.to_dict(), "exchange_dt": 0.01, "tve_pct": TVE, "seed": SEED,
                            "plant": o.plant, "stop_on_loss_of_sync": True})
    expected = {
        "kind": "run_metadata", "v": ms.JSON_VERSION, "step": 0, "t": 0.0,
        "scenario": o.scenario.to_dict(), "controllers": ["LYPF1"] * 16, "seed": SEED, "tve_pct": TVE,
        "exchange_dt": 0.01, "duration": 2.5, "plant": {"dt": 0.005, "exciter": "st1a", "governors": True},
        "mode": "lockstep", "states": "true", "dse_model": "true-state relay", "layout": "grouped", "separate": [],
        "dse_batch": True, "transport": "udp", "command_timeout_s": 1.0, "code_version": out["code_version_at_launch"],
        "layout_versions": ms.LAYOUT_VERSIONS, "json_version": ms.JSON_VERSION,
        "schema_labels": {k: s.label for k, s in ms.SCHEMAS.items()},
        "bus_numbers": [int(x) for x in grid.bus_numbers], "gen_bus": [int(x) for x in grid.gen_bus],
        "H_system_base": [float(h) for h in sim.plant.p.H], "n_steps": 250,
        "plant_state_rows": list(ms.PLANT_STATE_ROWS), "law_codes": list(ms.law_codes()), "modes": list(ms.MODES),
        "domain_id": out["domain_id"], "run_id": out["run_id"], "storage": "mcap", "dse_models": ["true"] * 16,
        "processes": {"sim": ["/grid/sim"], "dse_group": [f"/g{g:02d}/dse" for g in range(1, 17)],
                      "ctrl_group": [f"/g{g:02d}/controller" for g in range(1, 17)]},
        "launch_file": "", "network": {"discovery": "localhost", "transport": "udp"}, "stream_qos": "reliable",
        "case": "ieee68", "case_files": {"case": "ieee68", "dyr": None}, "n_gen": 16, "n_bus": 68,
        "generators": list(range(1, 17)), "uncontrolled_machines": [],
        "contexts_sha256": hashlib.sha256(json.dumps([ms.context_record(c) for c in local_contexts(sim)],
                                                     sort_keys=True).encode()).hexdigest()}
    measured = {"started_unix"}
    assert set(meta) == set(expected) | measured, f"missing {set(expected) - set(meta)}, extra {set(meta) - set(expected) - measured}"
    for k, v in expected.items():
        assert meta[k] == v, k
    end = (run_dir / "launch_summary.json").stat().st_mtime
    assert end - out["total_wall_s"] - 1 <= meta["started_unix"] <= end
    # the bag's own custom data carries the same metadata, the status and the run id
    custom = read_metadata(run_dir / "bag")["custom_data"]
    assert json.loads(custom["lyapgrid.metadata"]) == meta
    assert custom["lyapgrid.status"] == "ok" and custom["lyapgrid.run_id"] == out["run_id"]
    res = analyse(run_dir, plots=False)
    for k, v in {"scenario": "fault54", "controllers": ["LYPF1"] * 16, "states": "true", "mode": "lockstep",
                 "layout": "grouped", "seed": SEED, "code_version": out["code_version_at_launch"], "steps_expected": 250,
                 "run_id": out["run_id"]}.items():
        assert res[k] == v, k


def test_cli_json_and_table(recorded):
    run_dir = recorded[0]
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(run_dir), "--json", "--no-plots"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert set(SCALARS) <= set(d["metrics"]) and d["scenario"] == "fault54" and d["controllers"] == ["LYPF1"] * 16
    assert d["seed"] == SEED
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(run_dir), "--no-plots"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "control effort CE (pu^2)" in r.stdout and "W_tk (pu^2" in r.stdout
    assert f"seed {SEED}" in r.stdout
    assert "state deviation SD (rad^2 + pu^2, COI)" in r.stdout
    # the span launch reports (250 steps of 10 ms = 2.50 s), not the time of the last recorded state
    assert "250 of 250 steps (2.50 s simulated)" in r.stdout
    assert d["simulated_s"] == pytest.approx(2.5) and d["states_recorded_s"][1] == pytest.approx(2.49)
    assert d["metric_units"]["CE"] == "pu^2" and d["fallbacks"] == [] and d["switches"] == []


def test_analyse_takes_a_file_inside_the_bag(recorded):
    """bags/run1/bag/bag.mcap (what tab completion gives) is read like its folder."""
    f = next((recorded[0] / "bag").glob("*.mcap"))
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(f), "--json", "--no-plots"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["steps"] == 250


def _killed_mcap(run_dir, tmp_path, fraction):
    """A copy of the bag as a recorder killed while writing leaves it: the MCAP file cut off inside a
    record at ``fraction`` of its length (no summary, no footer), metadata.yaml provisional."""
    from lyapgrid.bag_writer import RECORDING, STATUS_KEY
    dst = tmp_path / "killed"
    shutil.copytree(run_dir / "bag", dst / "bag")
    f = dst / "bag" / "bag.mcap"
    data = f.read_bytes()
    f.write_bytes(data[:int(len(data) * fraction)])
    meta_p = dst / "bag" / "metadata.yaml"
    from ruamel.yaml import YAML
    y = YAML(typ="safe")
    meta = y.load(meta_p.read_text())
    meta["rosbag2_bagfile_information"]["custom_data"][STATUS_KEY] = RECORDING
    meta_p.write_text(json.dumps(meta))
    return dst


def test_killed_mcap_bag_is_repaired_and_scored(recorded, tmp_path):
    """analyse finds the bag unfinished, repairs it (a note on stderr, then a closed bag) and scores what it
    holds: the same metrics as the in-process run over the same samples."""
    from rosbags.rosbag2 import Reader
    from lyapgrid.bag_analysis import analyse
    from lyapgrid.bag_repair import inspect, scan
    for frac in (0.6, 0.7, 0.8, 0.9):                  # a cut past the fault (t = 1 s) and before the end
        cut = _killed_mcap(recorded[0], tmp_path / f"f{frac}", frac)
        sc = scan(cut)                                 # (the chunks follow the wall clock: where depends on load)
        ids = {c for c, (topic, _, _) in sc.connections.items() if topic == ms.PLANT_STATE_TOPIC}
        if 120 <= sum(1 for c, _, _ in sc.messages if c in ids) < 250:
            break
    st = inspect(cut)
    assert st.needs_repair and "footer" in st.problem and "provisional" in st.problem
    with pytest.raises(Exception):
        with Reader(cut / "bag") as r:                 # what the plain reader makes of it before the repair
            list(r.messages())
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(cut), "--no-plots", "--json"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "repaired" in r.stderr and "cut off" in r.stderr
    res = json.loads(r.stdout)
    assert res["repaired"]["repaired"] and res["repaired"]["dropped_bytes"] > 0
    assert not res["complete"] and 110 <= res["steps"] < 250
    ref, _ = _inprocess_metrics(res["steps"])
    for k in ("CE", "SD", "max_angle_from_coi_deg"):
        assert res["metrics"][k] == pytest.approx(ref[k], rel=1e-9), k
    assert not inspect(cut).needs_repair
    with Reader(cut / "bag") as rd:
        assert sum(1 for _ in rd.messages()) == res["repaired"]["messages"]
    again = analyse(cut, plots=False)                  # a second analyse has nothing to repair
    assert again["repaired"] is None and again["steps"] == res["steps"]


def _cut_sqlite(run_dir, tmp_path, keep_steps):
    """The bag converted to sqlite3 (rosbags), then as its recorder died after step ``keep_steps``: no
    metadata.yaml, and the sqlite file holds only the messages up to that step's wall time."""
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    dst = tmp_path / "cut"
    with Reader(run_dir / "bag") as r, Writer(dst / "bag", version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in r.connections}
        for c, stamp, raw in r.messages():
            w.write(conns[c.id], stamp, raw)
    (dst / "bag" / "metadata.yaml").unlink()
    db = next((dst / "bag").glob("*.db3"))
    con = sqlite3.connect(db)
    tid = con.execute("SELECT id FROM topics WHERE name = ?", (ms.STEP_STATS_TOPIC,)).fetchone()[0]
    stamps = [r[0] for r in con.execute("SELECT timestamp FROM messages WHERE topic_id = ? ORDER BY timestamp", (tid,))]
    con.execute("DELETE FROM messages WHERE timestamp > ?", (stamps[keep_steps],))
    con.commit()
    con.close()
    return dst


def test_cut_short_sqlite_bag(recorded, tmp_path):
    from lyapgrid.bag_analysis import analyse
    from lyapgrid.bag_reader import read_bag
    cut = _cut_sqlite(recorded[0], tmp_path, 150)
    b = read_bag(cut)                                  # readable as it is (tolerant scan), before any repair
    assert not b.complete_metadata and 140 <= len(b.plant_state()["step"]) <= 152
    res = analyse(cut, plots=False)
    assert res["repaired"]["repaired"] and res["repaired"]["storage"] == "sqlite3"
    assert not res["complete"] and 140 <= res["steps"] <= 152 and res["metadata_yaml"]
    ref, _ = _inprocess_metrics(res["steps"])
    for k in ("CE", "SD", "W_tk", "VR_avg"):
        assert res["metrics"][k] == pytest.approx(ref[k], rel=1e-9), k
    r = subprocess.run([PY, "-m", "lyapgrid", "analyse", str(cut), "--no-plots"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0 and "CUT SHORT" in r.stdout


def _rewrite(run_dir, tmp_path, name, drop_topic=None, relabel=None):
    """Copy of the bag with one topic left out or one layout label changed (rosbags writer)."""
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore
    ts = get_typestore(Stores.ROS2_JAZZY)
    dst = tmp_path / name / "bag"
    with Reader(run_dir / "bag") as r, Writer(dst, version=9) as w:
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
    run_dir = recorded[0]
    if case == "missing_topic":
        path, want = _rewrite(run_dir, tmp_path, "nostate", drop_topic=ms.PLANT_STATE_TOPIC), "/grid/plant_state missing"
    elif case == "wrong_version":
        path, want = _rewrite(run_dir, tmp_path, "v9", relabel=(ms.APPLIED_TOPIC, 9)), "layout version 9"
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
