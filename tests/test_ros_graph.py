"""Integration tests of the ROS 2 node graph: real nodes, real Fast DDS, real bags.

Every launch takes a ROS_DOMAIN_ID of its own (the launcher's DomainLock; the tests check that
two launches got different ids), keeps discovery on localhost and uses UDP only; after each test
no process of the run is alive and no stale Fast DDS shared-memory file created during the test is
left in /dev/shm (files another live process maps belong to someone else's graph on this shared
machine).  Runs are a few simulated seconds each; the whole file takes about 2-3 minutes on 2 cores.
"""
from __future__ import annotations

import ast
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import msgs_schema as ms
from lyapgrid.launch import LaunchOptions
from lyapgrid.launch import domain as D
from lyapgrid.launch.procs import alive, group_members
from lyapgrid.launch.run import Launch, LaunchError
from lyapgrid.launch.shm import shm_entries, shm_in_use

from .rosutil import ShmWatch, assert_clean

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable


# ---------------------------------------------------------------------------- helpers
@pytest.fixture(autouse=True)
def _isolated_state(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LYAPGRID_STATE_DIR", str(tmp_path_factory.mktemp("state")))


def options(tmp_path, name, **kw):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import controller_assignment
    ctrl = kw.pop("controller", "PSS")
    # a 10 s AVR-fallback timeout (1 s by default) and 40 s for step 0 (10 s): on this shared 2-core
    # machine, under load (load average 15-20), a step stalled for more than 3 s and the links between
    # 17 processes took more than 10 s to match; only the killed-controller test is about fallbacks
    base = dict(scenario=load_scenario(kw.pop("scenario", "fault54")), duration=kw.pop("duration", 2.0),
                controllers=controller_assignment(ctrl), record=str(tmp_path / name), states="true",
                layout="grouped", quiet=True, connect_timeout_s=60.0, command_timeout_s=10.0,
                first_step_timeout_s=40.0)
    base.update(kw)
    return LaunchOptions(**base)


def launch(opts, hooks=()):
    watch = ShmWatch(opts.record, extra_pids=[os.getpid()])
    ln = Launch(opts, hooks=hooks)
    out = ln.run()
    assert_clean(Path(out["run_dir"]), watch)
    return ln, out


def inprocess(controller, duration, scenario="fault54", states="true", seed=0):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario(scenario), controller, states=states, seed=seed)
    return sim.run(duration, loop).arrays()


def assert_applied_is_each_steps_command(b):
    """What the simulator applied at step k is each generator's own command for step k, never an older one."""
    ap = b.applied()
    for g in range(1, 17):
        e = b.excitation(g)
        common, ia, ie = np.intersect1d(ap["step"], e["step"], return_indices=True)
        assert len(common) == len(ap["step"]), f"G{g}: steps applied without a command of that step"
        mode, val = e["mode"][ie], e["value"][ie]
        vss, efd, direct = ap["vss"][ia, g - 1], ap["efd_cmd"][ia, g - 1], ap["efd_direct"][ia, g - 1]
        assert np.array_equal(np.where(mode == 0, vss, np.where(mode == 1, efd, 0.0)), np.where(mode == 2, 0.0, val)), \
            f"G{g}: an applied command differs from the command of its step"
        assert np.array_equal(direct > 0.5, mode == 1)


def _set_params(ln, fqn, **params):
    """Set parameters of node ``fqn`` through its service from the launcher's node (in its thread)."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    cli = ln.node.create_client(SetParameters, f"{fqn}/set_parameters")
    end = time.monotonic() + 10
    while not cli.service_is_ready() and time.monotonic() < end:
        ln.spin(0.05)
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                           for k, v in params.items()]))
    while not fut.done() and time.monotonic() < end:
        ln.spin(0.05)
    ln.node.destroy_client(cli)
    return [(r.successful, r.reason) for r in fut.result().results]


def _describe(ln, fqn, names):
    from rcl_interfaces.srv import DescribeParameters
    cli = ln.node.create_client(DescribeParameters, f"{fqn}/describe_parameters")
    end = time.monotonic() + 10
    while not cli.service_is_ready() and time.monotonic() < end:
        ln.spin(0.05)
    fut = cli.call_async(DescribeParameters.Request(names=list(names)))
    while not fut.done() and time.monotonic() < end:
        ln.spin(0.05)
    ln.node.destroy_client(cli)
    return {d.name: d for d in fut.result().descriptors}


# ---------------------------------------------------------------------------- lock-step == in-process
LOCKSTEP_LAWS = ("LYPF1", "LYPF2")      # commands that change every step: a stale one cannot pass


@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lockstep")
    out = {}
    os.environ["LYAPGRID_STATE_DIR"] = str(tmp / "state")
    for law in LOCKSTEP_LAWS:
        watch = ShmWatch(tmp / law, extra_pids=[os.getpid()])
        ln = Launch(options(tmp, law, controller=law, duration=2.0))
        summary = ln.run()
        assert_clean(Path(summary["run_dir"]), watch)
        out[law] = (ln, summary)
    return out


@pytest.mark.parametrize("law", LOCKSTEP_LAWS)
def test_lockstep_equals_inprocess(lockstep_runs, law):
    from lyapgrid.bag_reader import read_bag
    ln, summary = lockstep_runs[law]
    assert summary["status"] == "ok", summary["status"]
    assert summary["sim"]["n_fallback_events"] == 0, f"a generator fell back to its AVR (a stall > 10 s?): {summary['sim']}"
    assert summary["storage"] == "mcap" and (Path(summary["bag"]) / "bag.mcap").exists()
    b = read_bag(summary["run_dir"])
    assert b.finished and b.closed and b.metadata["states"] == "true" and b.metadata["seed"] == 0
    st = b.plant_state()
    K = len(st["step"])
    assert K == 200 and np.array_equal(st["step"], np.arange(200))
    a = inprocess(law, 2.0)
    X_bag = st["X"].reshape(K, -1)
    assert list(a["state_names"]) == [f"{r}_G{g:02d}" for r in ms.PLANT_STATE_ROWS for g in range(1, 17)]
    diff = np.max(np.abs(X_bag - a["X"][:K]), axis=0)
    assert diff.max() < 1e-9, f"max |ROS - in-process| = {diff.max():.3e} on {a['state_names'][diff.argmax()]}"
    # the disturbance really happened and the law really acted (not a trivially flat run)
    assert np.ptp(a["X"][:K, list(a["state_names"]).index("omega_G01")]) > 1e-4
    law_codes = np.array([b.excitation(g)["law"] for g in range(1, 17)])
    assert np.all(law_codes == ms.law_code(law))
    # the command changes every step, and the one applied at step k is step k's
    v = b.excitation(16)["value"]
    assert np.all(np.diff(v[100:]) != 0)
    assert_applied_is_each_steps_command(b)
    # the simulator's own dump agrees with what the bag recorded
    z = np.load(Path(summary["run_dir"]) / "sim_trajectory.npz")
    assert np.array_equal(z["X"][:K], X_bag)


@pytest.mark.parametrize("layout", ["grouped", "per-generator"])
def test_lockstep_with_estimators_equals_inprocess(tmp_path, layout):
    """Estimated states: 16 DSE nodes (fed efd and efd_start from the PMU frame) give the same trajectories
    as the in-process run with the estimator bank, for a Vss law whose command steps Efd at every frame
    (LYPF2): grouped, the 16 nodes of the DSE process share one batched bank (one update per complete
    step); per generator, each node has its own LocalUKF."""
    from lyapgrid.bag_reader import read_bag
    ln, summary = launch(options(tmp_path, "est", controller="LYPF2", duration=1.5, states="estimated", layout=layout))
    assert summary["status"] == "ok", summary["status"]
    assert summary["sim"]["n_fallback_events"] == 0, f"a generator fell back to its AVR (a stall > 10 s?): {summary['sim']}"
    b = read_bag(summary["run_dir"])
    started = [e for e in b.events_of("node_started") if e.get("role") == "dse"]
    assert len(started) == 16 and all(e["batched"] == (layout == "grouped") for e in started)
    if layout == "grouped":
        log = (Path(summary["run_dir"]) / "logs" / "dse_group.log").read_text()
        assert "DSE batch of 16: 150 steps as one bank update, 0 member updates alone" in log, log[-500:]
    st = b.plant_state()
    K = len(st["step"])
    assert K == 150
    a = inprocess("LYPF2", 1.5, states="estimated")
    diff = np.max(np.abs(st["X"].reshape(K, -1) - a["X"][:K]), axis=0)
    assert diff.max() < 1e-9, f"max |ROS - in-process| = {diff.max():.3e} on {a['state_names'][diff.argmax()]}"
    assert np.ptp(a["X"][:K, list(a["state_names"]).index("omega_G01")]) > 1e-4
    assert_applied_is_each_steps_command(b)


def test_two_launches_get_their_own_domain_and_run_id(lockstep_runs):
    ids = {s["domain_id"] for _, s in lockstep_runs.values()}
    assert len(ids) == 2 and all(1 <= i <= 232 for i in ids)
    runs = {s["run_id"] for _, s in lockstep_runs.values()}
    assert len(runs) == 2
    for _, s in lockstep_runs.values():
        g = json.loads((Path(s["run_dir"]) / "graph.json").read_text())
        assert g["run_id"] == s["run_id"]
        man = json.loads((Path(s["run_dir"]) / "config" / "processes" / "ctrl_group.json").read_text())
        assert all(n["parameters"]["run_id"] == s["run_id"] for n in man["nodes"])


def test_mcap_bag_reads_with_the_official_mcap_reader(lockstep_runs):
    """An independent client: the mcap package and its ROS 2 decoder (mcap-ros2-support) read the bag
    the launcher wrote, and find the same messages as our reader."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from lyapgrid.bag_reader import read_bag
    _, s = lockstep_runs["LYPF1"]
    b = read_bag(s["run_dir"])
    counts, pmu7, state = {}, {}, {}
    with open(Path(s["bag"]) / "bag.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == sum(b.counts.values())
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == ms.pmu_topic(7):
                assert decoded.layout.dim[0].label == ms.PMU.label
                pmu7.setdefault(int(decoded.data[0]), list(decoded.data))
            elif channel.topic == ms.PLANT_STATE_TOPIC:
                state.setdefault(int(decoded.data[0]), list(decoded.data))
    assert counts == b.counts
    p = b.pmu(7)
    assert sorted(pmu7) == list(p["step"])
    assert np.array_equal([pmu7[k][ms.PMU.slices["V_re"]][0] for k in p["step"]], p["V_re"])
    X = b.plant_state()["X"].reshape(len(state), -1)
    assert np.array_equal(np.array([state[k][2:] for k in sorted(state)]), X)


def test_set_controller_on_a_finished_run_says_so_at_once(lockstep_runs):
    """A finished run is reported finished without any ROS wait (the run's own timeout would be 600 s)."""
    _, s = lockstep_runs["LYPF1"]
    r = subprocess.run([PY, "-m", "lyapgrid", "set-controller", "--run", s["run_dir"], "--gen", "7", "--type", "PSS",
                        "--timeout", "600"], cwd=REPO, capture_output=True, text=True, timeout=60)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "has finished (status: ok)" in err[0], r.stderr
    assert s["run_id"] in err[0]


# ---------------------------------------------------------------------------- one live run, several probes
@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """Grouped graph, 3 s of fault54 (PSS), with probes from the test while it runs:
    graph inspection, live subscriptions (what was published), malformed messages on live topics,
    a controller swap and an invalid swap from another process (lyapgrid set-controller), a swap
    aimed at another run, and the nodes' parameter descriptors and refusals."""
    from std_msgs.msg import Float64MultiArray
    tmp = tmp_path_factory.mktemp("live")
    os.environ["LYAPGRID_STATE_DIR"] = str(tmp / "state")
    probe = {"published": {}, "subs": {}}

    def on_raw(topic, raw):
        d = ms.decode(ms.schema_for_topic(topic), raw)
        probe["published"].setdefault(topic, {}).setdefault(d["step"], np.array(ms.unpack_raw(ms.schema_for_topic(topic), raw)))

    def h_listen(ln):
        for topic in (ms.pmu_topic(7), ms.excitation_topic(7), ms.PLANT_STATE_TOPIC):
            probe["subs"][topic] = ln.node.create_subscription(Float64MultiArray, topic, lambda r, t=topic: on_raw(t, r),
                                                              ms.qos_stream(1000), raw=True)

    def h_graph(ln):
        nd = ln.node
        seen = {}
        for g in range(1, 17):
            for role, (ns, name) in (("dse", ms.dse_node_name(g)), ("ctrl", ms.controller_node_name(g))):
                seen[(role, g)] = sorted(t for t, _ in nd.get_subscriber_names_and_types_by_node(name, ns))
        probe["graph"] = seen
        probe["endpoints"] = {t: sorted(f"{i.node_namespace}/{i.node_name}"
                                        for i in nd.get_subscriptions_info_by_topic(t))
                              for t in (ms.pmu_topic(3), ms.true_state_topic(3), ms.estimate_topic(3))}

    def h_malformed(ln):
        nd = ln.node
        bad_len = ms.encode(ms.PMU, ms.pmu_values(10 ** 6, 0.0, 1 + 0j, 1 + 0j, 1.0))
        bad_len.data = list(bad_len.data) + [0.0]
        bad_len.layout.dim[0].size = 8
        ph = {"V_re": 1.0, "V_im": 0.0, "I_re": 1.0, "I_im": 0.0}
        bad_ver = ms.encode(ms.ESTIMATE, {"step": 10 ** 6, "t": 0.0, "x": [0.0] * 6, "valid": 1.0, "has_Tm": 0.0,
                                          "Tm": 0.0, **ph})
        bad_ver.layout.dim[0].label = bad_ver.layout.dim[0].label.replace(f"/v{ms.ESTIMATE.version}:", "/v7:")
        bad_nan = ms.encode(ms.EXCITATION, {"step": 1, "t": 0.0, "mode": 0, "value": 0.0, "law": 1, "fallback": 0})
        d = list(bad_nan.data)
        d[ms.EXCITATION.slices["value"].start] = float("nan")
        bad_nan.data = d
        bad_true = ms.encode(ms.TRUE_STATE, {"step": 10 ** 6, "t": 0.0, "x": [0.0] * 6, "valid": 1.0, "has_Tm": 0.0,
                                             "Tm": 0.0, **ph})
        bad_true.data = list(bad_true.data)[:-2]
        bad_true.layout.dim[0].size = ms.TRUE_STATE.size - 2
        pubs = {t: nd.create_publisher(Float64MultiArray, t, ms.qos_stream())
                for t in (ms.pmu_topic(5), ms.estimate_topic(5), ms.excitation_topic(5), ms.true_state_topic(5))}
        t0 = time.monotonic()
        # /g05/pmu: no subscriber in a true-state run (the controller takes V, I from its estimate; no
        # central recorder: the processes record what they publish and what they reject)
        while time.monotonic() - t0 < 2.0 and not all(p.get_subscription_count() >= (0 if t == ms.pmu_topic(5) else 1)
                                                      for t, p in pubs.items()):
            ln.spin(0.02)
        pubs[ms.pmu_topic(5)].publish(bad_len)
        pubs[ms.estimate_topic(5)].publish(bad_ver)
        pubs[ms.excitation_topic(5)].publish(bad_nan)
        pubs[ms.true_state_topic(5)].publish(bad_true)
        probe["malformed_sent_at_step"] = ln.recorder.last_step

    def h_params(ln):
        probe["dse_params"] = {
            "tve": _set_params(ln, "/g05/dse", tve_pct=0.5), "model": _set_params(ln, "/g05/dse", model="third"),
            "range": _set_params(ln, "/g05/dse", tve_pct=-1.0), "gen": _set_params(ln, "/g05/controller", generator=6)}
        probe["descr"] = {**{f"dse.{k}": v for k, v in _describe(ln, "/g05/dse", ["generator", "model", "tve_pct",
                                                                               "context_file", "run_id"]).items()},
                          **{f"ctrl.{k}": v for k, v in _describe(ln, "/g05/controller",
                                                                   ["generator", "controller_type"]).items()},
                          **{f"sim.{k}": v for k, v in _describe(ln, "/grid/sim", ["run_config"]).items()}}

    def h_swap(ln):
        ln.pause()
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            ln.spin(0.05)
        env = dict(os.environ)
        base = [PY, "-m", "lyapgrid", "set-controller", "--json"]
        probe["swap_ok"] = subprocess.run(base + ["--domain-id", str(ln.domain.id), "--gen", "7", "--type", "LYPF1"],
                                          env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
        probe["swap_bad"] = subprocess.run(base + ["--run", str(ln.run_dir), "--gen", "7", "--type", "NOSUCHLAW"],
                                           env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
        # another run's folder whose launcher looks alive and whose domain this run now uses
        other = tmp / "other_run"
        other.mkdir()
        g = json.loads((ln.run_dir / "graph.json").read_text())
        from lyapgrid.launch.runs import proc_start_time
        g.update(run_id="0000deadbeef", run_dir=str(other), launcher_pid=os.getpid(),
                 launcher_start_time=proc_start_time())
        (other / "graph.json").write_text(json.dumps(g))
        probe["swap_other"] = subprocess.run(base + ["--run", str(other), "--gen", "8", "--type", "LYPF1"],
                                             env=env, cwd=REPO, capture_output=True, text=True, timeout=60)
        probe["paused_at"] = ln.recorder.last_step
        ln.resume()

    watch = ShmWatch(tmp / "live", extra_pids=[os.getpid()])
    ln = Launch(options(tmp, "live", duration=3.0),
                hooks=[(0, h_listen), (5, h_graph), (20, h_params), (40, h_malformed), (80, h_swap)])
    summary = ln.run()
    assert_clean(Path(summary["run_dir"]), watch)
    return ln, summary, probe


def test_decentralized_subscriptions(live_run):
    _, summary, probe = live_run
    assert summary["status"] == "ok"
    for (role, g), topics in probe["graph"].items():
        own = set(ms.generator_topics(g).values())
        foreign = [t for t in topics if t.startswith("/g") and t not in own]
        assert not foreign, f"{role} G{g} subscribes to other generators' topics {foreign}"
        if role == "dse":      # true-state run: the DSE node relays its own /gNN/true_state
            assert ms.true_state_topic(g) in topics and ms.pmu_topic(g) not in topics
        else:                  # one input: the estimate message carries its frame's V, I
            assert ms.estimate_topic(g) in topics and ms.pmu_topic(g) not in topics
        assert not [t for t in topics if t.startswith("/grid")], f"{role} G{g} listens to grid-wide topics"
    ep = probe["endpoints"]
    # no recorder subscribes: each process records what it publishes (ros_runtime/recording.py)
    assert ep[ms.pmu_topic(3)] == []
    assert ep[ms.true_state_topic(3)] == ["/g03/dse"]
    assert ep[ms.estimate_topic(3)] == ["/g03/controller"]


def _imports(f: Path) -> list:
    out = []
    for n in ast.walk(ast.parse(f.read_text())):
        out += ([a.name for a in n.names] if isinstance(n, ast.Import)
                else [n.module or ""] if isinstance(n, ast.ImportFrom) and n.level == 0 else [])
    return out


def test_import_structure(live_run):
    """Estimator and controller packages never import the simulator; no node package imports the
    launcher (lyapgrid): they run on ros_runtime, which imports none of them; the launcher does not
    import the command layer."""
    from lyapgrid.bag_reader import read_bag
    for pkg in ("dse_node", "lyap_controller_node", "msgs_schema"):
        for f in (REPO / pkg).rglob("*.py"):
            mods = _imports(f)
            assert not any(m.split(".")[0] == "grid_sim_node" for m in mods), f"{f} imports {mods}"
    for pkg in ("dse_node", "lyap_controller_node", "grid_sim_node", "ros_runtime", "msgs_schema"):
        for f in (REPO / pkg).rglob("*.py"):
            mods = _imports(f)
            assert not any(m.split(".")[0] == "lyapgrid" for m in mods), f"{f} imports the launcher side: {mods}"
    for f in (REPO / "ros_runtime").rglob("*.py"):
        assert not any(m.split(".")[0] in ("grid_sim_node", "dse_node", "lyap_controller_node") for m in _imports(f)), f
    for f in [REPO / "lyapgrid" / "launcher.py", *(REPO / "lyapgrid" / "launch").rglob("*.py")]:
        assert not any(m.startswith("lyapgrid.commands") or m == "lyapgrid.cli" for m in _imports(f)), f
        assert "from ..commands" not in f.read_text() and "from ..cli" not in f.read_text(), f
    code = ("import sys, dse_node.node, lyap_controller_node.node, msgs_schema; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('grid_sim_node', 'lyapgrid')))")
    r = subprocess.run([PY, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr
    # and the running node processes said so themselves
    b = read_bag(live_run[1]["run_dir"])
    started = [e for e in b.events_of("node_started") if e.get("role") in ("dse", "controller")]
    assert len(started) == 32 and not any(e["imports_simulator"] for e in started)


def test_bag_reads_back_what_was_published(live_run):
    from lyapgrid.bag_reader import read_bag
    _, summary, probe = live_run
    b = read_bag(summary["run_dir"])
    n_cmp = 0
    for topic, got in probe["published"].items():
        rows = b._rows[topic]
        for step, arr in got.items():
            if step < 10 ** 5:
                assert np.array_equal(rows[step], arr), f"{topic} step {step} differs in the bag"
                n_cmp += 1
    assert n_cmp > 500
    p = b.pmu(7)
    assert np.array_equal(p["step"], np.arange(len(p["step"])))
    assert np.array_equal(p["V_re"][5], probe["published"][ms.pmu_topic(7)][5][ms.PMU.slices["V_re"]][0])


def test_controller_swap_by_parameter_reaches_only_its_run(live_run):
    from lyapgrid.bag_reader import read_bag
    ln, summary, probe = live_run
    ok, bad, other = probe["swap_ok"], probe["swap_bad"], probe["swap_other"]
    assert ok.returncode == 0, ok.stderr
    res = json.loads(ok.stdout)
    assert res["ok"] and res["results"][0]["successful"] and res["run_id"] == summary["run_id"]
    assert bad.returncode == 2 and "rejected" in bad.stderr and "unknown controller" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    # a swap aimed at another run that uses the same domain: every node refuses, nothing changes
    err = other.stderr.strip().splitlines()
    assert other.returncode == 2 and len(err) == 1, other.stderr
    assert f"belongs to run {summary['run_id']}, not to run 0000deadbeef" in err[0]
    b = read_bag(summary["run_dir"])
    sw = [d for d in b.controller_types if d.get("reason") == "parameter"]
    assert len(sw) == 1 and sw[0]["gen"] == 7 and sw[0]["controller"] == "LYPF1" and sw[0]["previous"] == "PSS"
    k = sw[0]["effective_step"]
    assert 80 <= k <= probe["paused_at"] + 5
    e = b.excitation(7)
    before, after = e["law"][e["step"] < k], e["law"][e["step"] >= k]
    assert np.all(before == ms.law_code("PSS")) and len(after) > 50 and np.all(after == ms.law_code("LYPF1"))
    # the invalid request left LYPF1 in place, and was recorded with its reason
    rej = b.events_of("controller_rejected")
    assert rej and rej[0]["gen"] == 7 and rej[0]["kept"] == "LYPF1" and "NOSUCHLAW" in rej[0]["reason"]
    # other generators untouched (G8 was the target of the swap aimed at the other run)
    assert np.all(b.excitation(8)["law"] == ms.law_code("PSS"))
    # the switch changed the applied commands: G7 is no longer on its analog PSS after k
    ap = b.applied()
    assert np.all(ap["pss_on"][ap["step"] < k][:, 6] == 1) and np.all(ap["pss_on"][ap["step"] > k][:, 6] == 0)
    # lyapgrid analyse names the swap, its time and the refused request; the plot titles show it
    from lyapgrid.bag_analysis import analyse, format_table
    res = analyse(summary["run_dir"], plots=False)
    assert res["switches"] == [{"gen": 7, "controller": "LYPF1", "previous": "PSS", "effective_step": k,
                                "t_s": pytest.approx(0.01 * k)}]
    assert [(s["gen"], s["controller"], s["accepted"]) for s in res["rejected_switches"]] == [(7, "NOSUCHLAW", False)]
    text = format_table(res)
    assert f"PSS -> LYPF1 at t = {0.01 * k:.2f} s (step {k})" in text and "rejected swap G07" in text
    assert [e["t"] for e in b.events_of("paused")] == [pytest.approx(0.01 * e["step"]) for e in b.events_of("paused")]


def test_parameter_descriptors_and_refusals(live_run):
    _, summary, probe = live_run
    p, d = probe["dse_params"], probe["descr"]
    # a true-state relay has no filter: its on-set callback refuses tve_pct with the reason
    assert p["tve"] == [(False, p["tve"][0][1])] and "relays true states" in p["tve"][0][1]
    assert not p["model"][0][0] and "read-only" in p["model"][0][1]
    assert not p["range"][0][0]
    assert not p["gen"][0][0] and "read-only" in p["gen"][0][1]
    for k in ("dse.generator", "dse.model", "dse.context_file", "dse.run_id", "ctrl.generator", "sim.run_config"):
        assert d[k].read_only, k
    assert not d["dse.tve_pct"].read_only and not d["ctrl.controller_type"].read_only
    r = d["dse.generator"].integer_range[0]
    assert (r.from_value, r.to_value) == (0, ms.MAX_GEN)
    f = d["dse.tve_pct"].floating_point_range[0]
    assert (f.from_value, f.to_value) == (0.0, 100.0)
    assert "LYPF2" in d["ctrl.controller_type"].additional_constraints


def test_malformed_messages_rejected_and_counted(live_run):
    from lyapgrid.bag_reader import read_bag
    _, summary, probe = live_run
    assert summary["status"] == "ok" and summary["sim"]["steps"] == 300
    b = read_bag(summary["run_dir"])
    rej = b.events_of("rejected")
    by = {(e["node"], e["topic"]): e for e in rej}
    assert "values" in by[("/g05/dse", ms.true_state_topic(5))]["reason"]
    assert "layout version 7" in by[("/g05/controller", ms.estimate_topic(5))]["reason"]
    assert "non-finite" in by[("/grid/sim", ms.excitation_topic(5))]["reason"]
    assert summary["sim"]["n_rejected"] == 1
    # every node kept running: G5 answered every step, no fallback anywhere
    assert np.array_equal(b.excitation(5)["step"], np.arange(300))
    assert summary["sim"]["n_fallback_events"] == 0
    # the bag stays readable; the bad messages a node received and rejected are in it (the node that
    # rejected one recorded it) and flagged by the reader; the one on /g05/pmu, which no node takes
    # in a true-state run, reached no process of ours and is not recorded
    assert {t for t, _ in b.rejected} == {ms.estimate_topic(5), ms.excitation_topic(5), ms.true_state_topic(5)}
    assert len(b.plant_state()["step"]) == 300


# ---------------------------------------------------------------------------- the estimator's on-set callback
def test_estimator_node_retunes_on_a_live_tve_change(tmp_path):
    """An estimating DSE node (built in this process, no graph): a tve_pct change is applied to its filter
    from the next frame and reported; a negative one, a model change and a generator change are refused."""
    import rclpy
    from rclpy.parameter import Parameter
    from dse_node.node import DSENode
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    from lyapgrid.launch.shm import clean_shm
    sim, loop = build_run(load_scenario("fault54"), "PSS")
    ctxf = tmp_path / "g05.json"
    ctxf.write_text(json.dumps(ms.context_record(loop.ctx[4])))
    shm = shm_entries()
    watch = ShmWatch(tmp_path, extra_pids=[os.getpid()])
    env = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")}
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_LOG_DIR=str(tmp_path / "log"))
    ctx = rclpy.Context()
    dom = D.DomainLock()
    try:
        rclpy.init(args=[], context=ctx, domain_id=dom.id)
        from ros_runtime.host import NodeContext
        n = DSENode(NodeContext("dse_node", "dse", parameters={"generator": 5, "context_file": str(ctxf),
                                                             "tve_pct": 0.1}, context=ctx))
        z0 = n.estimator.z_var
        ok = n.node.set_parameters([Parameter("tve_pct", value=1.0)])[0]
        assert ok.successful and n.estimator.tuning.tve_pct == 1.0 and n.estimator.z_var == pytest.approx(100 * z0)
        assert not n.node.set_parameters([Parameter("tve_pct", value=-1.0)])[0].successful
        assert n.estimator.tuning.tve_pct == 1.0
        r = n.node.set_parameters([Parameter("model", value="third")])[0]
        assert not r.successful and "read-only" in r.reason
        assert not n.node.set_parameters([Parameter("generator", value=6)])[0].successful
        watch._sample()
        n.node.destroy_node()
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)
        dom.release()
        for k, v in env.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)
        clean_shm(shm)
    names = watch.stop()
    assert names and not {n for n in names if os.path.exists(f"/dev/shm/{n}")} - shm_in_use(exclude=(os.getpid(),))


# ---------------------------------------------------------------------------- a controller dies
def test_killed_controller_falls_back_to_avr_and_the_run_is_degraded(tmp_path):
    from lyapgrid.bag_reader import read_bag
    killed = {}

    def h_kill(ln):
        name, p = ln.child_of("ctrl:7")
        os.kill(p.pid, signal.SIGKILL)
        killed["step"], killed["name"] = ln.recorder.last_step, name

    ln, out = launch(options(tmp_path, "kill", duration=2.0, separate=("ctrl:7",), command_timeout_s=0.5),
                     hooks=[(50, h_kill)])
    assert out["status"] == "degraded" and out["sim"]["steps"] == 200
    assert len(out["degraded"]) == 1 and "ctrl7" in out["degraded"][0] and "/g07/controller" in out["degraded"][0]
    assert killed["name"] == "ctrl7"
    b = read_bag(out["run_dir"])
    assert b.metadata and json.loads((Path(out["run_dir"]) / "launch_summary.json").read_text())["status"] == "degraded"
    fb = b.events_of("fallback")
    assert len(fb) == 1 and fb[0]["gen"] == 7
    k_fb = fb[0]["step"]
    assert k_fb >= killed["step"]
    ap = b.applied()
    assert np.all(ap["fallback"][ap["step"] >= k_fb][:, 6] == 1) and np.all(ap["fallback"][ap["step"] < k_fb][:, 6] == 0)
    assert np.all(ap["pss_on"][ap["step"] >= k_fb][:, 6] == 0)      # AVR only from then on
    assert np.all(ap["fallback"][:, [i for i in range(16) if i != 6]] == 0)
    ex = [e for e in b.events_of("child_exited") if e["process"] == "ctrl7"]
    assert ex and ex[0]["returncode"] == -signal.SIGKILL and ex[0]["nodes"] == ["/g07/controller"]
    # stamped with the simulated time of the step it was seen at, like every event
    assert ex[0]["step"] >= killed["step"] and ex[0]["t"] == pytest.approx(0.01 * ex[0]["step"], abs=0.011)
    assert ex[0]["t"] > 0.4
    assert all(abs(e["t"] - 0.01 * e["step"]) <= 0.011 for e in b.events if e["kind"] != "node_started")
    assert b.finished
    # lyapgrid analyse says which generator fell back, from when, and why
    from lyapgrid.bag_analysis import analyse, format_table
    res = analyse(out["run_dir"], plots=False)
    fbs = [f for f in res["fallbacks"] if f["kind"] == "simulator"]
    assert len(fbs) == 1 and fbs[0]["gen"] == 7 and fbs[0]["to_s"] is None
    assert fbs[0]["from_s"] == pytest.approx(0.01 * k_fb) and "timeout" in fbs[0]["reason"]
    text = format_table(res)
    assert "G07 on its AVR" in text and f"from {0.01 * k_fb:.2f} s to the end" in text


# ---------------------------------------------------------------------------- the launcher stops or dies
def _launch_subprocess(tmp_path, name, extra=()):
    rd = tmp_path / name
    env = dict(os.environ, LYAPGRID_STATE_DIR=str(tmp_path / "state"), LYAPGRID_PROGRESS="always")
    cmd = [PY, "-m", "lyapgrid.launcher", "--scenario", "fault54", "--duration", "60", "--controller", "LYPF1",
           "--states", "true", "--record", str(rd), *extra]
    p = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    p.watch = ShmWatch(rd, extra_pids=[p.pid])
    return rd, p


def _wait_running(rd, p, min_steps=20, timeout=90):
    from lyapgrid.bag_reader import read_bag
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert p.poll() is None, p.stderr.read()
        if (rd / "parts").is_dir() or (rd / "bag" / "metadata.yaml").exists():   # parts while it runs
            try:
                b = read_bag(rd)
                if len(b._rows.get(ms.PLANT_STATE_TOPIC, {})) >= min_steps:
                    return
            except Exception:
                pass
        time.sleep(0.5)
    raise AssertionError("run did not start")


def _kill_all(rd, p):
    """Clean-up on a failed assertion: nothing of the run may outlive the test."""
    if p.poll() is None:
        p.kill()
    try:
        g = json.loads((rd / "graph.json").read_text())
        for v in list(g["processes"].values()) + [{"pid": g.get("zygote_pid")}]:
            if v.get("pid"):
                try:
                    os.killpg(v["pid"], signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
    except (OSError, ValueError):
        pass


def test_sigint_to_launcher_shuts_everything_down(tmp_path):
    from lyapgrid.bag_reader import read_bag
    rd, p = _launch_subprocess(tmp_path, "sigint", ["--layout", "per-node"])
    try:
        _wait_running(rd, p)
        g = json.loads((rd / "graph.json").read_text())
        assert len(g["processes"]) == 33
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
        assert p.returncode == 130
    finally:
        _kill_all(rd, p)
    assert_clean(rd, p.watch)
    b = read_bag(rd)
    assert b.complete_metadata and b.closed and 20 <= len(b.plant_state()["step"]) < 6000 and not b.finished
    assert json.loads((rd / "launch_summary.json").read_text())["status"] == "interrupted"


def test_sigterm_to_launcher_shuts_everything_down(tmp_path):
    """SIGTERM (what a service manager sends) is a clean stop like Ctrl-C: status 'terminated', exit
    143, a closed bag, nothing left.  The launcher showed its progress bar on stderr while it ran."""
    from rosbags.rosbag2 import Reader
    rd, p = _launch_subprocess(tmp_path, "sigterm", ["--layout", "grouped"])
    try:
        _wait_running(rd, p, min_steps=60)
        time.sleep(0.6)                              # at least one progress refresh (every 0.5 s)
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=60)
        assert p.returncode == 143, err[-2000:]
    finally:
        _kill_all(rd, p)
    assert_clean(rd, p.watch)
    assert json.loads((rd / "launch_summary.json").read_text())["status"] == "terminated"
    assert "simulating:" in err and "step/s" in err and "/6000" in err, err[-500:]
    from lyapgrid.bag_repair import read_metadata
    assert read_metadata(rd / "bag")["custom_data"]["lyapgrid.status"] == "terminated"
    with Reader(rd / "bag") as r:
        assert sum(1 for _ in r.messages()) > 1000


def test_sigkill_to_launcher_loses_nothing(tmp_path):
    """SIGKILL: the launcher can do nothing; its children die with it, the janitor removes their
    shared-memory files and writes the summary; the processes' bag parts (never merged) each open with
    the plain rosbags reader (up to their last checkpoint), read_bag reads them as one, and `lyapgrid
    bag repair` merges them into the run's bag (MCAP summary, final metadata)."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader
    from lyapgrid.bag_reader import read_bag
    rd, p = _launch_subprocess(tmp_path, "sigkill", ["--layout", "grouped"])
    try:
        _wait_running(rd, p, min_steps=100)
        time.sleep(1.2)                              # past a checkpoint with many steps in it
        g = json.loads((rd / "graph.json").read_text())
        p.kill()
        p.wait(timeout=10)
        deadline = time.monotonic() + 30             # the janitor's summary marks the end of its work
        while time.monotonic() < deadline and not (rd / "launch_summary.json").exists():
            time.sleep(0.2)
    finally:
        _kill_all(rd, p)
    s = json.loads((rd / "launch_summary.json").read_text())
    assert s["status"] == "launcher died" and "bag repair" in s["note"]
    end = time.monotonic() + 10
    while alive(g["janitor_pid"]) and time.monotonic() < end:
        time.sleep(0.1)
    assert not alive(g["janitor_pid"])
    assert_clean(rd, p.watch)
    # the plain reader opens each part that was left
    parts = sorted(d for d in (rd / "parts").iterdir() if d.is_dir())
    assert {d.name for d in parts} >= {"launcher", "sim"} and not (rd / "bag").exists()
    # (a part whose writer thread was killed inside a chunk write is not plain-readable: the tolerant
    # scan of read_bag and bag repair read it; with one writer per process this window is hit now and then)
    from lyapgrid.bag_reader import iter_raw
    n_plain, n_opened = 0, 0
    for d in parts:
        try:
            with Reader(d) as r:
                n_plain += sum(1 for _ in r.messages())
                n_opened += 1
        except Exception:
            pass
    assert n_opened >= 1
    n_plain = max(n_plain, sum(1 for _ in iter_raw(rd / "parts")))
    assert n_plain > 5000
    b0 = read_bag(rd)
    assert not b0.closed and b0.state.needs_repair and len(b0.plant_state()["step"]) >= 100
    r = subprocess.run([PY, "-m", "lyapgrid", "bag", "repair", str(rd), "--json"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    assert rep["repaired"] and rep["messages"] >= n_plain
    b = read_bag(rd)
    assert b.closed and not b.state.needs_repair and b.metadata["run_id"] == g["run_id"]
    assert np.array_equal(b.plant_state()["step"], np.arange(len(b.plant_state()["step"])))
    with open(rd / "bag" / "bag.mcap", "rb") as f:
        assert make_reader(f).get_summary() is not None
    assert not (tmp_path / "state" / "current_run").exists()


def test_crashed_simulator_shuts_everything_down(tmp_path):
    from lyapgrid.bag_reader import read_bag
    rd, p = _launch_subprocess(tmp_path, "crash", ["--layout", "grouped"])
    try:
        _wait_running(rd, p)
        g = json.loads((rd / "graph.json").read_text())
        os.kill(g["processes"]["sim"]["pid"], signal.SIGSEGV)
        p.wait(timeout=60)
        assert p.returncode == 1
    finally:
        _kill_all(rd, p)
    assert_clean(rd, p.watch)
    s = json.loads((rd / "launch_summary.json").read_text())
    assert "simulator exited" in s["status"] and str(-signal.SIGSEGV) in s["status"]
    b = read_bag(rd)
    assert b.complete_metadata and len(b.plant_state()["step"]) >= 20


# ---------------------------------------------------------------------------- --domain-id
def test_domain_id_validation_leaves_no_folder(tmp_path):
    """Out of 0..232, negative, held by another lyapgrid run, or bound by another DDS participant: one
    line, and no run folder."""
    for bad, want in ((300, "ROS domain ids are 0..232"), (-1, "ROS domain ids are 0..232")):
        with pytest.raises(LaunchError, match=want):
            Launch(options(tmp_path, f"d{bad}", domain_id=bad)).run()
        assert not (tmp_path / f"d{bad}").exists()
    held = D.DomainLock(info={"run_dir": "/some/run"})
    try:
        with pytest.raises(LaunchError, match=f"ROS_DOMAIN_ID {held.id} is in use by another lyapgrid run"):
            Launch(options(tmp_path, "held", domain_id=held.id)).run()
    finally:
        held.release()
    assert not (tmp_path / "held").exists()
    free = next(i for i in range(200, 233) if D.holder(i) is None and not D.dds_ports_in_use(i))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # a participant that is not ours
    try:
        sock.bind(("127.0.0.1", D.PORT_BASE + D.DOMAIN_GAIN * free + 11))
        with pytest.raises(LaunchError, match="a DDS participant on this host has bound"):
            Launch(options(tmp_path, "bound", domain_id=free)).run()
    finally:
        sock.close()
    assert not (tmp_path / "bound").exists()
    r = subprocess.run([PY, "-m", "lyapgrid", "launch", "--domain-id", "233", "--record", str(tmp_path / "cli")],
                       cwd=REPO, capture_output=True, text=True, timeout=60)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and err[0] == "lyapgrid launch: error: --domain-id 233: ROS domain ids are 0..232"
    assert not (tmp_path / "cli").exists()


# ---------------------------------------------------------------------------- real-time mode
def test_realtime_mode_paces_to_the_wall_clock(tmp_path):
    """50 Hz real time, grouped: the run is paced (never faster than the wall clock), every step's
    commands are applied (on time or the latest one), late ones are counted, the bag is complete."""
    from lyapgrid.bag_reader import read_bag
    ln, out = launch(options(tmp_path, "rt", duration=2.0, mode="realtime", exchange_dt=0.02))
    assert out["status"] == "ok"
    s = out["sim"]
    assert s["steps"] == 100 and s["mode"] == "realtime"
    assert s["wall_s"] >= 0.97 * 2.0, "real-time run went faster than the wall clock"
    assert 0.0 <= s["late_fraction"] <= 1.0 and s["n_late"] == round(s["late_fraction"] * 1600)
    b = read_bag(out["run_dir"])
    st = b.step_stats()
    assert np.array_equal(st["step"], np.arange(100))
    # step k starts no earlier than k*T after the first (wall time since the start, per step)
    assert np.all(st["wall"] >= st["step"] * 0.02 - 1e-3)
    assert b.metadata["mode"] == "realtime" and b.finished
    # the frames' lag behind their ticks is kept with the trajectory
    lag = np.load(Path(out["run_dir"]) / "sim_trajectory.npz")["frame_lag_s"]
    assert lag.shape == (100,) and np.all(lag[1:] >= 0)
