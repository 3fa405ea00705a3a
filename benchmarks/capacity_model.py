"""Capacity model of the ROS 2 graph (issue 13): how many cores the per-node layout needs at 100 Hz.

    .venv/bin/python benchmarks/capacity_model.py                 # measure, model, print the prediction
    .venv/bin/python benchmarks/capacity_model.py --check         # ... and check it against pinned runs
    .venv/bin/python benchmarks/capacity_model.py --check --cores 1,2 --rates 25,50 --duration 10

Three measurements feed the model, all on this machine, in one sitting:

1. **Transport** (two rclpy processes, the graph's own settings: EventsExecutor, raw subscriptions, the
   per-generator stream QoS, UDPv4 on localhost, a PMU frame's bytes): the process CPU (all its threads) per
   message received alone, so that every message wakes the process, as a DSE or controller node receives
   its one message of a step, and in bursts of 16; per message published in a burst (from an awake thread,
   as a node publishes from its callback); per message recorded into a bag part (the writer thread of
   ``ros_runtime.recording``).  The wake-ups (voluntary context switches of any of the process's threads:
   the DDS receive thread, the executor, the writer thread, ``/proc/PID/task/*/status``) are counted too and
   a least-squares fit of CPU per message against wake-ups per message gives the cost of one wake-up.
2. **Computation** of each node's core, in process (no ROS): the plant's exchange interval with its frame and
   trajectory sample (the simulator node's work), one sixth-order UKF update (a DSE node), one law step (a
   controller node), and the message codecs (``msgs_schema``) each node runs per step.
3. **Counts** per step from the protocol (docs/ros_graph.md): per node, the messages it receives (each
   alone: the 16 commands reach the simulator one by one), publishes and records.

The model then gives each process's CPU per step, ``C_p = compute_p + rx_alone * n_rx + tx * n_tx + rec *
n_rec``, and two bounds for a step on M cores (the nodes of one step are a chain: the simulator
publishes, 16 estimators, 16 controllers, the simulator applies):

* throughput: all of the graph's CPU of a step must fit, ``T_step >= sum_p C_p / M``;
* latency: the chain cannot be shorter than its critical path, ``T_step >= C_sim + C_dse + C_ctrl``
  (one estimator and one controller when there are enough cores for all of them to run at once).

Lock-step runs at ``T_step(M) = max(...)``; real time at rate f on M cores keeps its deadline (the commands
of step k within 0.9 / f) when ``T_step(M) <= 0.9 / f``: ``M >= sum C * f / 0.9``, provided the critical path alone fits in 0.9 / f.  ``--check`` runs the graph pinned with ``taskset`` to 1 and 2 cores (per-node, estimated states, the
bus-54 fault): lock-step wall per step against T_step(M), each kind of process's measured CPU per step
against C_p, and real-time runs at the ``--rates`` against the feasibility the model predicts.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))
N_GEN = 16

# --------------------------------------------------------------------------- 1. transport
_PEER = r"""
import json, os, sys, time
mode, role, n, burst, gap_s, record_dir = json.loads(sys.argv[1])
import rclpy
from rclpy.experimental import EventsExecutor
from std_msgs.msg import Float64MultiArray
import msgs_schema as ms

def cpu():
    return time.process_time()                 # every thread of the process, ns resolution

def switches():
    tot = 0
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/status") as f:
                for line in f:
                    if line.startswith("voluntary_ctxt_switches"):
                        tot += int(line.split()[1])
        except OSError:
            pass
    return tot

rclpy.init()
node = rclpy.create_node(f"cap_{role}")
ex = EventsExecutor(); ex.add_node(node)
qos = ms.qos_generator_stream("reliable")
raw = ms.encode_values_raw(ms.PMU, ms.pmu_values(0, 0.0, 1 + 0.1j, 0.5 - 0.2j, 1.8, 1.8))
if role == "rx":
    got = [0]; marks = {}
    def cb(m):
        got[0] += 1
        if got[0] == 1:
            marks["c0"], marks["s0"] = cpu(), switches()
        if got[0] == n:
            marks["c1"], marks["s1"] = cpu(), switches()
    sub = node.create_subscription(Float64MultiArray, "/cap/x", cb, qos, raw=True)
    t_end = time.monotonic() + 120
    while got[0] < n and time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.1)
    print(json.dumps({"n": got[0] - 1, "cpu": marks.get("c1", 0) - marks.get("c0", 0),
                      "wakeups": marks.get("s1", 0) - marks.get("s0", 0)}), flush=True)
else:
    pub = node.create_publisher(Float64MultiArray, "/cap/x", qos)
    rec = None
    if record_dir:
        from ros_runtime.recording import PartRecorder
        rec = PartRecorder(record_dir)
    t_end = time.monotonic() + 30
    while pub.get_subscription_count() < 1 and time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
    for _ in range(20):
        ex.spin_once(timeout_sec=0.05)
    c0, s0 = cpu(), switches()
    sent = 0
    nxt = time.monotonic()
    while sent < n:
        for _ in range(burst):
            pub.publish(raw)
            if rec is not None:
                rec.put("/cap/x", "std_msgs/msg/Float64MultiArray", raw)
            sent += 1
        nxt += gap_s
        d = nxt - time.monotonic()
        if d > 0:
            time.sleep(d)
    if rec is not None:
        while not rec.q.empty():
            time.sleep(0.01)
    c1, s1 = cpu(), switches()
    print(json.dumps({"n": sent, "cpu": c1 - c0, "wakeups": s1 - s0}), flush=True)
    for _ in range(40):
        ex.spin_once(timeout_sec=0.05)
    if rec is not None:
        rec.close()
"""


def _peer_pair(env, n, burst, gap_s, record_dir="", prefix=()):
    args = lambda role: json.dumps(["pair", role, n, burst, gap_s, record_dir])   # noqa: E731
    rx = subprocess.Popen([*prefix, sys.executable, "-c", _PEER, args("rx")], env=env, stdout=subprocess.PIPE, text=True)
    time.sleep(0.5)
    tx = subprocess.Popen([*prefix, sys.executable, "-c", _PEER, args("tx")], env=env, stdout=subprocess.PIPE, text=True)
    out_tx, _ = tx.communicate(timeout=180)
    out_rx, _ = rx.communicate(timeout=180)
    if tx.returncode or rx.returncode:
        raise RuntimeError(f"transport measurement failed (tx rc {tx.returncode}, rx rc {rx.returncode})")
    return json.loads(out_rx.strip().splitlines()[-1]), json.loads(out_tx.strip().splitlines()[-1])


def _fit(rows):
    """cpu / n = wake * (wakeups / n) + base over the patterns (least squares): (wake, base) in seconds."""
    import numpy as np
    A = np.array([[r["wakeups"] / r["n"], 1.0] for r in rows], float)
    b = np.array([r["cpu"] / r["n"] for r in rows], float)
    x, *_ = np.linalg.lstsq(A, b, rcond=None)
    return float(x[0]), float(x[1])


def transport(n=3000, prefix=()) -> dict:
    """CPU (microseconds) per message received alone (it wakes the process) and in a burst of 16, per
    message published in a burst (as a node publishes from a callback or the simulator its frame), per
    message recorded into a bag part, and the cost of one wake-up (fit over the patterns)."""
    from lyapgrid.launch.domain import DomainLock
    lock = DomainLock()
    env = dict(os.environ, ROS_DOMAIN_ID=str(lock.id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4", PYTHONPATH=str(REPO), OMP_NUM_THREADS="1",
               OPENBLAS_NUM_THREADS="1")
    try:
        rx_rows, tx_rows = {}, {}
        for burst, gap in ((1, 0.002), (4, 0.004), (16, 0.008)):
            rx_rows[burst], tx_rows[burst] = _peer_pair(env, n, burst, gap, prefix=prefix)
        with tempfile.TemporaryDirectory() as d:
            _, t_rec = _peer_pair(env, n, 16, 0.008, record_dir=str(Path(d) / "part"), prefix=prefix)
    finally:
        lock.release()
    per = lambda r: 1e6 * r["cpu"] / r["n"]          # noqa: E731
    wake_rx, base_rx = _fit(list(rx_rows.values()))
    wake_tx, base_tx = _fit(list(tx_rows.values()))
    return {"rx_alone_us": per(rx_rows[1]), "rx_burst_us": per(rx_rows[16]), "tx_burst_us": per(tx_rows[16]),
            "rec_us": per(t_rec) - per(tx_rows[16]),
            "wake_us": 1e6 * 0.5 * (wake_rx + wake_tx), "wakeups_rx_alone": rx_rows[1]["wakeups"] / rx_rows[1]["n"],
            "patterns": {"rx": rx_rows, "tx": tx_rows, "tx_recorded": t_rec}}


# --------------------------------------------------------------------------- 2. computation
def computation(law="PSS", frames=200) -> dict:
    """Microseconds per step of each node's core and codecs (in process, no ROS)."""
    import numpy as np

    import msgs_schema as ms
    from dse_node.factory import make_estimator_for_context
    from dse_node.tuning import DSETuning
    from grid_sim_node.scenario import load_scenario
    from lyap_controller_node.registry import make_law
    from lyapgrid.closed_loop import build_run
    from lyapgrid.studies.computation import closed_loop_breakdown, record_inputs
    pt = time.process_time
    # the simulator's share: plant interval + frame + trajectory sample, true states and the PSS
    closed_loop_breakdown("PSS", states="true", sim_seconds=0.5)          # warm
    b = closed_loop_breakdown("PSS", states="true", sim_seconds=5.0)
    sim_us = 1e6 * 0.01 * (b["plant"] + b["frame"] + b["record"])       # per 10 ms step
    ctxs, rec = record_inputs(frames)
    # one sixth-order UKF per DSE node, on the recorded frames (PMU phasors), 16 machines
    sim, loop = build_run(load_scenario("fault54"), controllers=law, states="true")
    efd0 = [float(x) for x in np.atleast_1d(sim.plant.efd(sim.plant.X))]
    ukfs = [make_estimator_for_context(c, model="sixth", tuning=DSETuning(tve_pct=1.0)) for c in ctxs]
    for i, u in enumerate(ukfs):                                           # warm
        u.update(rec[0][i][0], efd=efd0[i], efd_start=efd0[i])
    t0 = pt()
    for row in rec[1:]:
        for i, (u, (m, _)) in enumerate(zip(ukfs, row)):
            u.update(m, efd=efd0[i], efd_start=None)
    ukf_us = 1e6 * (pt() - t0) / ((len(rec) - 1) * N_GEN)
    laws = [make_law(law, c) for c in ctxs]
    for lw, (m, e) in zip(laws, rec[0]):
        lw.step(m, e)
    t0 = pt()
    for row in rec[1:]:
        for lw, (m, e) in zip(laws, row):
            lw.step(m, e)
    law_us = 1e6 * (pt() - t0) / ((len(rec) - 1) * N_GEN)
    # codecs, as the nodes run them per step
    m, e = rec[5][0]
    pmu = ms.encode_values_raw(ms.PMU, ms.pmu_values(m.step, m.t, m.V, m.I, 1.8, 1.8))
    est = ms.encode_values_raw(ms.ESTIMATE, ms.estimate_values(e, m.V, m.I))
    cmd = laws[0].step(m, e)
    exc = ms.encode_values_raw(ms.EXCITATION, ms.command_values(cmd, m.t))

    def per(f, k=2000):
        f()
        t0 = pt()
        for _ in range(k):
            f()
        return 1e6 * (pt() - t0) / k
    dse_codec = per(lambda: ms.decode_pmu(pmu)) + per(lambda: ms.encode_values_raw(ms.ESTIMATE, ms.estimate_values(e, m.V, m.I)))
    ctrl_codec = per(lambda: ms.decode_estimate(est)) + per(lambda: ms.encode_values_raw(ms.EXCITATION, ms.command_values(cmd, m.t)))
    sim_codec = N_GEN * per(lambda: ms.decode_raw(ms.EXCITATION, exc)) + \
        per(lambda: ms.encode_rows_raw(ms.PMU, np.zeros((N_GEN, ms.PMU.size)))) + 4 * per(lambda: ms.encode_values_raw(
            ms.PLANT_STATE, {"step": 1, "t": 0.0, "X": np.zeros(len(ms.PLANT_STATE_ROWS) * N_GEN)}))
    return {"law": law, "sim_us": sim_us, "ukf_us": ukf_us, "law_us": law_us, "dse_codec_us": dse_codec,
            "ctrl_codec_us": ctrl_codec, "sim_codec_us": sim_codec}


# --------------------------------------------------------------------------- 3. counts and the model
def counts(states="estimated") -> dict:
    """Per step and process of the per-node layout: messages received alone (each wakes the process),
    published and recorded.  The simulator publishes 16 frames and 5 monitoring messages (bus phasors,
    plant state, /clock, applied excitation, step stats) and receives the 16 commands one by one; a node
    receives one message and publishes and records one; the launcher receives the step stats."""
    sim = {"rx": N_GEN, "tx": N_GEN + 5, "rec": N_GEN + 5}
    node = {"rx": 1, "tx": 1, "rec": 1}
    return {"sim": sim, "dse": dict(node), "controller": dict(node), "launcher": {"rx": 1, "tx": 0, "rec": 0}}


def model(tr: dict, comp: dict, states="estimated") -> dict:
    """Per-process CPU per step (ms), the critical path and the bounds on a step's wall time."""
    cnt = counts(states)
    compute = {"sim": comp["sim_us"] + comp["sim_codec_us"],
               "dse": (comp["ukf_us"] if states == "estimated" else 0.0) + comp["dse_codec_us"],
               "controller": comp["law_us"] + comp["ctrl_codec_us"], "launcher": 0.0}
    per = {}
    for kind, c in cnt.items():
        comm = tr["rx_alone_us"] * c["rx"] + tr["tx_burst_us"] * c["tx"] + tr["rec_us"] * c["rec"]
        per[kind] = {"compute_ms": compute[kind] / 1e3, "comm_ms": comm / 1e3, "cpu_ms": (compute[kind] + comm) / 1e3}
    return _graph(per)


def _graph(per: dict) -> dict:
    """The whole graph's CPU per step (1 simulator, 16 estimators, 16 controllers, the launcher) and the
    critical path (simulator -> one estimator -> one controller) of per-process figures."""
    total = per["sim"]["cpu_ms"] + N_GEN * (per["dse"]["cpu_ms"] + per["controller"]["cpu_ms"]) + per["launcher"]["cpu_ms"]
    path = per["sim"]["cpu_ms"] + per["dse"]["cpu_ms"] + per["controller"]["cpu_ms"]
    return {"per_process": per, "total_cpu_ms": total, "critical_path_ms": path}


def step_ms(m: dict, cores: float) -> float:
    return max(m["total_cpu_ms"] / cores, m["critical_path_ms"])


def cores_needed(m: dict, rate_hz: float, deadline_frac=0.9) -> float | None:
    """Cores for which the model's step fits the real-time deadline (None: the critical path alone does not)."""
    budget = deadline_frac * 1e3 / rate_hz
    if m["critical_path_ms"] >= budget:
        return None
    return m["total_cpu_ms"] / budget


# --------------------------------------------------------------------------- check against pinned runs
def pinned_run(cores: int, mode: str, duration: float, rate_hz: float) -> dict:
    from bench_ros import one_run
    cpus = ",".join(str(i) for i in range(cores))
    extra = ["--exchange-dt", f"{1.0 / rate_hz:g}"]
    return one_run(REPO, "per-node", duration, "estimated", mode=mode, extra=extra, prefix=("taskset", "-c", cpus))


def calibrated(m: dict, cpu: dict) -> dict:
    """The model with each kind of process's CPU per step as measured in the running graph (a lock-step
    run): the transport costs measured between two idle processes leave out what 34 processes on a few
    cores pay per wake-up (cold caches, the DDS threads of every participant, the executor's own
    timeouts), and that cost is the graph's, not the messages'."""
    per = {"sim": cpu.get("sim"), "dse": (cpu.get("dse") or 0) / N_GEN,
           "controller": (cpu.get("ctrl") or cpu.get("controller") or 0) / N_GEN, "launcher": cpu.get("launcher") or 0}
    g = _graph({k: {"cpu_ms": float(v)} for k, v in per.items()})
    return {**g, "factor": g["total_cpu_ms"] / m["total_cpu_ms"]}


def check(a, m: dict) -> list:
    """Lock-step runs pinned to each core count, then real-time runs at each rate.  The calibrated model
    takes its per-process CPU from the lock-step run on the most cores and predicts the others."""
    rows, lock = [], {}
    cores_list = [int(c) for c in a.cores.split(",")]
    for cores in cores_list:
        print(f"[capacity] lock-step per-node pinned to {cores} core(s) ...", file=sys.stderr, flush=True)
        r = pinned_run(cores, "lockstep", a.duration, 100.0)
        lock[cores] = r
    ref = max(cores_list)
    cal = calibrated(m, lock[ref].get("cpu_ms_per_step") or {})
    print(f"calibrated on the {ref}-core lock-step run: whole graph {cal['total_cpu_ms']:.2f} ms of CPU per step "
          f"({cal['factor']:.2f} x the transport model), critical path {cal['critical_path_ms']:.2f} ms; per process "
          + ", ".join(f"{k} {v['cpu_ms']:.3f}" for k, v in cal["per_process"].items()))
    for f in (25, 50, 100):
        c = cores_needed(cal, f)
        print(f"  calibrated, real time {f} Hz: " + ("not reachable on any number of cores (critical path over 0.9 T)"
                                                   if c is None else f"at least {c:.1f} cores"))
    for cores in cores_list:
        r = lock[cores]
        wall_ms = 1e3 * 0.01 * (r["wall_per_sim_s"] or float("nan"))
        pred, pc = step_ms(m, cores), step_ms(cal, cores)
        rows.append({"cores": cores, "mode": "lockstep", "wall_ms_per_step": wall_ms, "predicted_ms": pred,
                     "calibrated_ms": pc, "cpu_ms_per_step": r.get("cpu_ms_per_step"), "status": r["status"]})
        print(f"lock-step, {cores} core(s): {wall_ms:.2f} ms per step measured; transport model {pred:.2f} "
              f"(ratio {wall_ms / pred:.2f}), calibrated {pc:.2f} (ratio {wall_ms / pc:.2f})"
              + (" (the calibration run)" if cores == ref else ""), flush=True)
    for cores in cores_list:
        for f in [float(x) for x in a.rates.split(",")]:
            print(f"[capacity] real time {f:g} Hz per-node pinned to {cores} core(s) ...", file=sys.stderr, flush=True)
            r = pinned_run(cores, "realtime", a.duration, f)
            budget = 0.9 * 1e3 / f
            fe, fc = step_ms(m, cores) <= budget, step_ms(cal, cores) <= budget
            late = r.get("late_fraction")
            rows.append({"cores": cores, "mode": "realtime", "rate_hz": f, "late_fraction": late,
                         "predicted_feasible": fe, "calibrated_feasible": fc, "status": r["status"]})
            print(f"real time {f:g} Hz, {cores} core(s): {100 * (late or 0):.2f} % late commands; deadline {budget:.1f} ms: "
                  f"transport model {'keeps' if fe else 'misses'} it ({step_ms(m, cores):.2f} ms), calibrated "
                  f"{'keeps' if fc else 'misses'} it ({step_ms(cal, cores):.2f} ms)", flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--law", default="PSS")
    ap.add_argument("--messages", type=int, default=3000, help="messages per transport pattern")
    ap.add_argument("--check", action="store_true", help="check the prediction against runs pinned to --cores")
    ap.add_argument("--cores", default="1,2")
    ap.add_argument("--rates", default="25,50", help="real-time rates of the check, Hz")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds of each checked run")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    print(f"[capacity] transport: {3 * a.messages} messages in 3 patterns, one recorded pattern ...", file=sys.stderr, flush=True)
    tr = transport(a.messages)
    print("[capacity] computation of the node cores (in process) ...", file=sys.stderr, flush=True)
    comp = computation(a.law)
    m = model(tr, comp)
    out = {"transport_us": {k: v for k, v in tr.items() if k != "patterns"}, "computation_us": comp, "model": m,
           "cores_needed": {f"{f:g} Hz": cores_needed(m, f) for f in (25, 50, 100)}, "nproc": os.cpu_count()}
    print(f"transport (us per message): received alone {tr['rx_alone_us']:.1f} ({tr['wakeups_rx_alone']:.1f} "
          f"wake-ups of the process's threads each), received in a burst of 16 {tr['rx_burst_us']:.1f}, published "
          f"{tr['tx_burst_us']:.1f}, recorded {tr['rec_us']:.1f}; one wake-up {tr['wake_us']:.1f} (fit)")
    print(f"computation (us per step): simulator {comp['sim_us']:.0f} + codecs {comp['sim_codec_us']:.0f}; "
          f"UKF {comp['ukf_us']:.0f} + codecs {comp['dse_codec_us']:.0f}; {comp['law']} {comp['law_us']:.1f} + codecs "
          f"{comp['ctrl_codec_us']:.0f}")
    print("model, per-node layout, estimated states, CPU ms per step:")
    for kind, v in m["per_process"].items():
        n = N_GEN if kind in ("dse", "controller") else 1
        print(f"  {kind:10s} x{n:2d}: {v['cpu_ms']:.3f} each (compute {v['compute_ms']:.3f}, messages and wake-ups {v['comm_ms']:.3f})")
    print(f"  whole graph {m['total_cpu_ms']:.2f} ms per step; critical path {m['critical_path_ms']:.2f} ms")
    for f, c in out["cores_needed"].items():
        print(f"  real time {f}: " + ("not reachable on any number of cores (the critical path exceeds 0.9 T)" if c is None
                                      else f"at least {c:.1f} cores (step {step_ms(m, c):.2f} ms within 0.9 T)"))
    if a.check:
        out["check"] = check(a, m)
    if a.json:
        print(json.dumps(out, default=float))
    return out


if __name__ == "__main__":
    main()
