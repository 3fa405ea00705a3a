"""Integration tests of the ROS 2 node graph: real nodes, real Fast DDS, real bags.

Every launch takes a ROS_DOMAIN_ID of its own (the launcher's DomainLock; the tests check that
two launches got different ids), keeps discovery on localhost and uses UDP only; after each test
no process of the run is alive and no Fast DDS shared-memory file created during the test is
left in /dev/shm.  The whole file runs in about 2-3 minutes on 2 cores.
"""
from __future__ import annotations

import ast
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import msgs_schema as ms
from lyapgrid import launcher as L

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable


# ---------------------------------------------------------------------------- helpers
@pytest.fixture(autouse=True)
def _isolated_state(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("LYAPGRID_STATE_DIR", str(tmp_path_factory.mktemp("state")))


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _group_members(pgid: int) -> list:
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                with open(f"/proc/{p}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[2]) == pgid and fields[0] != "Z":
                    out.append(int(p))
            except OSError:
                pass
    return out


def assert_clean(run_dir: Path, shm_before: set):
    """No process of the run left (children nor their process groups), no new Fast DDS shm file."""
    g = json.loads((run_dir / "graph.json").read_text())
    pids = [v["pid"] for v in g["processes"].values()] + ([g["zygote_pid"]] if g.get("zygote_pid") else [])
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and (any(_alive(p) for p in pids) or any(_group_members(p) for p in pids)):
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)], "orphan child processes"
    assert not [m for p in pids for m in _group_members(p)], "processes left in the children's groups"
    new = L._shm_entries() - shm_before
    assert not new, f"Fast DDS shared-memory files left: {sorted(new)[:5]}"


def options(tmp_path, name, **kw):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import controller_assignment
    ctrl = kw.pop("controller", "PSS")
    base = dict(scenario=load_scenario(kw.pop("scenario", "fault54")), duration=kw.pop("duration", 2.0),
                controllers=controller_assignment(ctrl), record=str(tmp_path / name), states="true",
                layout="grouped", quiet=True, connect_timeout_s=60.0)
    base.update(kw)
    return L.LaunchOptions(**base)


def launch(opts, hooks=()):
    shm = L._shm_entries()
    ln = L.Launch(opts, hooks=hooks)
    out = ln.run()
    assert_clean(Path(opts.record), shm)
    return ln, out


def inprocess(controller, duration, scenario="fault54", states="true", seed=0):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario(scenario), controller, states=states, seed=seed)
    return sim.run(duration, loop).arrays()


# ---------------------------------------------------------------------------- lock-step == in-process
@pytest.fixture(scope="module")
def lockstep_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lockstep")
    out = {}
    os.environ["LYAPGRID_STATE_DIR"] = str(tmp / "state")
    for law in ("PSS", "LYPF1"):
        shm = L._shm_entries()
        ln = L.Launch(options(tmp, law, controller=law, duration=2.0))
        summary = ln.run()
        assert_clean(Path(ln.o.record), shm)
        out[law] = (ln, summary)
    return out


@pytest.mark.parametrize("law", ["PSS", "LYPF1"])
def test_lockstep_equals_inprocess(lockstep_runs, law):
    from lyapgrid.bag_reader import read_bag
    ln, summary = lockstep_runs[law]
    assert summary["status"] == "ok", summary["status"]
    b = read_bag(summary["run_dir"])
    assert b.finished and b.metadata["states"] == "true" and b.metadata["seed"] == 0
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


def test_two_launches_get_their_own_domain(lockstep_runs):
    ids = {s["domain_id"] for _, s in lockstep_runs.values()}
    assert len(ids) == 2 and all(1 <= i <= 232 for i in ids)


# ---------------------------------------------------------------------------- one live run, several probes
@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """Grouped graph, 3 s of fault54 (PSS), with probes from the test while it runs:
    graph inspection, live subscriptions (what was published), malformed messages on live topics,
    a controller swap and an invalid swap from another process (lyapgrid set-controller)."""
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
        good = ms.encode(ms.PMU, ms.pmu_values(10 ** 6, 0.0, 1 + 0j, 1 + 0j, 1.0))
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
        # /g05/pmu: the recorder only in a true-state run (the controller takes V, I from its estimate)
        while time.monotonic() - t0 < 2.0 and not all(p.get_subscription_count() >= (1 if t == ms.pmu_topic(5) else 2)
                                                      for t, p in pubs.items()):
            ln.spin(0.02)
        pubs[ms.pmu_topic(5)].publish(bad_len)
        pubs[ms.estimate_topic(5)].publish(bad_ver)
        pubs[ms.excitation_topic(5)].publish(bad_nan)
        pubs[ms.true_state_topic(5)].publish(bad_true)
        probe["malformed_sent_at_step"] = ln.recorder.last_step
        probe["good_unused"] = good

    def h_swap(ln):
        ln.pause()
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            ln.spin(0.05)
        env = dict(os.environ)
        base = [PY, "-m", "lyapgrid", "set-controller", "--domain-id", str(ln.domain.id), "--json"]
        probe["swap_ok"] = subprocess.run(base + ["--gen", "7", "--type", "LYPF1"], env=env, cwd=REPO,
                                          capture_output=True, text=True, timeout=60)
        probe["swap_bad"] = subprocess.run(base + ["--gen", "7", "--type", "NOSUCHLAW"], env=env, cwd=REPO,
                                           capture_output=True, text=True, timeout=60)
        probe["paused_at"] = ln.recorder.last_step
        ln.resume()

    shm = L._shm_entries()
    ln = L.Launch(options(tmp, "live", duration=3.0),
                  hooks=[(0, h_listen), (5, h_graph), (40, h_malformed), (80, h_swap)])
    summary = ln.run()
    assert_clean(Path(ln.o.record), shm)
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
    assert ep[ms.pmu_topic(3)] == ["/run/recorder"]
    assert ep[ms.true_state_topic(3)] == sorted(["/g03/dse", "/run/recorder"])
    assert ep[ms.estimate_topic(3)] == sorted(["/g03/controller", "/run/recorder"])


def test_estimator_and_controller_packages_do_not_import_the_simulator(live_run):
    from lyapgrid.bag_reader import read_bag
    for pkg in ("dse_node", "lyap_controller_node", "msgs_schema"):
        for f in (REPO / pkg).rglob("*.py"):
            tree = ast.parse(f.read_text())
            for n in ast.walk(tree):
                mods = ([a.name for a in n.names] if isinstance(n, ast.Import)
                        else [n.module or ""] if isinstance(n, ast.ImportFrom) else [])
                assert not any(m.split(".")[0] == "grid_sim_node" for m in mods), f"{f} imports {mods}"
    code = ("import sys, dse_node.node, lyap_controller_node.node, msgs_schema; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'grid_sim_node'))")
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


def test_controller_swap_by_parameter(live_run):
    from lyapgrid.bag_reader import read_bag
    _, summary, probe = live_run
    ok, bad = probe["swap_ok"], probe["swap_bad"]
    assert ok.returncode == 0, ok.stderr
    res = json.loads(ok.stdout)
    assert res["ok"] and res["results"][0]["successful"]
    assert bad.returncode == 2 and "rejected" in bad.stderr and "unknown controller" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    b = read_bag(summary["run_dir"])
    sw = [d for d in b.controller_types if d["gen"] == 7 and d.get("reason") == "parameter"]
    assert len(sw) == 1 and sw[0]["controller"] == "LYPF1" and sw[0]["previous"] == "PSS"
    k = sw[0]["effective_step"]
    assert 80 <= k <= probe["paused_at"] + 5
    e = b.excitation(7)
    before, after = e["law"][e["step"] < k], e["law"][e["step"] >= k]
    assert np.all(before == ms.law_code("PSS")) and len(after) > 50 and np.all(after == ms.law_code("LYPF1"))
    # the invalid request left LYPF1 in place, and was recorded with its reason
    rej = b.events_of("controller_rejected")
    assert rej and rej[0]["gen"] == 7 and rej[0]["kept"] == "LYPF1" and "NOSUCHLAW" in rej[0]["reason"]
    # other generators untouched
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
    # the bag stays readable; the bad messages are in it and flagged by the reader
    assert {t for t, _ in b.rejected} == {ms.pmu_topic(5), ms.estimate_topic(5), ms.excitation_topic(5),
                                          ms.true_state_topic(5)}
    assert len(b.plant_state()["step"]) == 300


# ---------------------------------------------------------------------------- a controller dies
def test_killed_controller_falls_back_to_avr(tmp_path):
    from lyapgrid.bag_reader import read_bag
    killed = {}

    def h_kill(ln):
        name, p = ln.child_of("ctrl:7")
        os.kill(p.pid, signal.SIGKILL)
        killed["step"], killed["name"] = ln.recorder.last_step, name

    ln, out = launch(options(tmp_path, "kill", duration=2.0, separate=("ctrl:7",), command_timeout_s=0.5),
                     hooks=[(50, h_kill)])
    assert out["status"] == "ok" and out["sim"]["steps"] == 200
    assert killed["name"] == "ctrl7"
    b = read_bag(out["run_dir"])
    fb = b.events_of("fallback")
    assert len(fb) == 1 and fb[0]["gen"] == 7
    k_fb = fb[0]["step"]
    assert k_fb >= killed["step"]
    ap = b.applied()
    assert np.all(ap["fallback"][ap["step"] >= k_fb][:, 6] == 1) and np.all(ap["fallback"][ap["step"] < k_fb][:, 6] == 0)
    assert np.all(ap["pss_on"][ap["step"] >= k_fb][:, 6] == 0)      # AVR only from then on
    assert np.all(ap["fallback"][:, [i for i in range(16) if i != 6]] == 0)
    ex = [e for e in b.events_of("child_exited") if e["process"] == "ctrl7"]
    assert ex and ex[0]["returncode"] == -signal.SIGKILL
    assert b.finished
    # lyapgrid analyse says which generator fell back, from when, and why
    from lyapgrid.bag_analysis import analyse, format_table
    res = analyse(out["run_dir"], plots=False)
    fbs = [f for f in res["fallbacks"] if f["kind"] == "simulator"]
    assert len(fbs) == 1 and fbs[0]["gen"] == 7 and fbs[0]["to_s"] is None
    assert fbs[0]["from_s"] == pytest.approx(0.01 * k_fb) and "timeout" in fbs[0]["reason"]
    text = format_table(res)
    assert "G07 on its AVR" in text and f"from {0.01 * k_fb:.2f} s to the end" in text


# ---------------------------------------------------------------------------- Ctrl-C and a crashed child
def _launch_subprocess(tmp_path, name, extra=()):
    rd = tmp_path / name
    env = dict(os.environ, LYAPGRID_STATE_DIR=str(tmp_path / "state"))
    cmd = [PY, "-m", "lyapgrid.launcher", "--scenario", "fault54", "--duration", "60", "--controller", "PSS",
           "--states", "true", "--record", str(rd), *extra]
    p = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return rd, p


def _wait_running(rd, p, min_steps=20, timeout=90):
    from lyapgrid.bag_reader import read_bag
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert p.poll() is None, p.stderr.read()
        if (rd / "bag").exists():
            try:
                b = read_bag(rd)
                if len(b._rows.get(ms.PLANT_STATE_TOPIC, {})) >= min_steps:
                    return
            except Exception:
                pass
        time.sleep(0.5)
    raise AssertionError("run did not start")


def test_sigint_to_launcher_shuts_everything_down(tmp_path):
    from lyapgrid.bag_reader import read_bag
    shm = L._shm_entries()
    rd, p = _launch_subprocess(tmp_path, "sigint", ["--layout", "per-node"])
    _wait_running(rd, p)
    g = json.loads((rd / "graph.json").read_text())
    assert len(g["processes"]) == 33
    p.send_signal(signal.SIGINT)
    p.wait(timeout=60)
    assert p.returncode == 130
    assert_clean(rd, shm)
    b = read_bag(rd)
    assert b.complete_metadata and 20 <= len(b.plant_state()["step"]) < 6000 and not b.finished
    assert json.loads((rd / "launch_summary.json").read_text())["status"] == "interrupted"


def test_crashed_simulator_shuts_everything_down(tmp_path):
    from lyapgrid.bag_reader import read_bag
    shm = L._shm_entries()
    rd, p = _launch_subprocess(tmp_path, "crash", ["--layout", "grouped"])
    _wait_running(rd, p)
    g = json.loads((rd / "graph.json").read_text())
    os.kill(g["processes"]["sim"]["pid"], signal.SIGSEGV)
    p.wait(timeout=60)
    assert p.returncode == 1
    assert_clean(rd, shm)
    s = json.loads((rd / "launch_summary.json").read_text())
    assert "simulator exited" in s["status"] and str(-signal.SIGSEGV) in s["status"]
    b = read_bag(rd)
    assert b.complete_metadata and len(b.plant_state()["step"]) >= 20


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
