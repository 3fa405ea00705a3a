"""ROS 2 graph speed: lock-step wall seconds per simulated second, round trip, start-up (issue 6).

For each layout, one ``lyapgrid launch`` of the bus-54 fault (default 20 s at 100 Hz, PSS, true
states and estimated states) in lock-step, recorded as usual; prints wall s per simulated s,
per-step round-trip latency (simulator publishes frame k -> all 16 commands for k are in; median
and p99), the time from spawning the children to a connected graph, and the CPU time each
process used per step while running.  Optionally a real-time run (``--realtime``) reporting the
fraction of late commands.

    .venv/bin/python benchmarks/bench_ros.py                       # 20 s, per-node and grouped
    .venv/bin/python benchmarks/bench_ros.py --duration 5 --layouts grouped --states true
    .venv/bin/python benchmarks/bench_ros.py --repo /tmp/before    # the same runs with another code tree
    .venv/bin/python benchmarks/bench_ros.py --layouts grouped --launch-args=--no-dse-batch   # an ablation
    .venv/bin/python benchmarks/bench_ros.py --live-cost --pairs 3      # what --live costs the real-time loop

The machine is shared: compare figures measured in one sitting (``--repo`` for a before/after).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def _cpu(pid):
    try:
        with open(f"/proc/{pid}/stat") as f:
            x = f.read().rsplit(")", 1)[1].split()
        return (int(x[11]) + int(x[12])) / os.sysconf("SC_CLK_TCK")
    except OSError:
        return None


def _sim_running(log: Path) -> bool:
    try:
        return "running" in log.read_text()
    except OSError:
        return False


def _live_client(gj: Path, out: dict, stop):
    """Subscribe to every --live channel as soon as graph.json names the server; count what arrives."""
    sys.path.insert(0, str(REPO / "tests"))
    from ws_client import WebSocket
    while not stop.is_set() and not gj.exists():
        time.sleep(0.1)
    try:
        url = json.loads(gj.read_text())["live"]["url"]
        host, port = url[len("ws://"):].rsplit(":", 1)
        ws = WebSocket(host, int(port))
    except Exception as e:
        out["error"] = str(e)
        return
    n, subs = 0, []
    ws.sock.settimeout(0.5)
    try:
        while not stop.is_set():
            try:
                op, data = ws.recv()
            except (TimeoutError, OSError):
                continue
            if op == 1:
                m = json.loads(data)
                if m.get("op") == "advertise":
                    new = [{"id": len(subs) + j + 1, "channelId": c["id"]} for j, c in enumerate(m["channels"])]
                    subs += new
                    ws.send_json({"op": "subscribe", "subscriptions": new})
            else:
                n += 1
    except ConnectionError:
        pass
    finally:
        out["received"] = n
        ws.close()


def one_run(repo: Path, layout: str, duration: float, states: str, mode: str = "lockstep", controller="PSS",
            extra=(), watch_live=False, prefix=()) -> dict:
    rd = Path(tempfile.mkdtemp(prefix=f"bench_{layout}_", dir=os.environ.get("BENCH_DIR", "/tmp")))
    cmd = [*prefix, sys.executable, "-m", "lyapgrid.launcher", "--scenario", "fault54", "--duration", str(duration),
           "--controller", controller, "--record", str(rd / "run"), "--layout", layout, "--mode", mode, "--json"]
    if states:
        cmd += ["--states", states]
    cmd += list(extra)
    env = dict(os.environ, PYTHONPATH=str(repo), OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    p = subprocess.Popen(cmd, cwd=str(repo), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    threading.Thread(target=lambda: lines.extend(p.stderr), daemon=True).start()
    pids, start, last = {}, None, None
    gj, done = rd / "run" / "graph.json", rd / "run" / "sim_summary.json"
    live_out, stop_live = {}, threading.Event()
    if watch_live:
        threading.Thread(target=_live_client, args=(gj, live_out, stop_live), daemon=True).start()
    while p.poll() is None:
        time.sleep(0.05)
        if not pids and gj.exists():
            try:
                pids = {n: v["pid"] for n, v in json.loads(gj.read_text())["processes"].items()}
                pids["launcher"] = p.pid
            except (ValueError, KeyError):
                pids = {}
        if pids and start is None and _sim_running(rd / "run" / "logs" / "sim.log"):
            start = {n: _cpu(q) for n, q in pids.items()}
        if start is not None and not done.exists():
            c = {n: _cpu(q) for n, q in pids.items()}
            if all(v is not None for v in c.values()):
                last = c
    stop_live.set()
    time.sleep(0.6 if watch_live else 0)
    text = p.stdout.read()
    try:
        out = json.loads(text or "{}")
    except ValueError:
        out = {"status": "launcher printed no JSON: " + "".join(lines[-3:]).strip()[-300:]}
    sim = out.get("sim", {})
    res = {"layout": layout, "states": states, "mode": mode, "status": out.get("status"),
           "processes": out.get("processes"), "startup_s": out.get("startup_s"), "steps": sim.get("steps"),
           "wall_per_sim_s": sim.get("wall_per_sim_s"), "rt_median_ms": sim.get("roundtrip_median_ms"),
           "rt_p99_ms": sim.get("roundtrip_p99_ms"), "late_fraction": sim.get("late_fraction"),
           "n_fallback_events": sim.get("n_fallback_events"), "messages": out.get("messages_recorded"),
           "live_received": live_out.get("received"), "live_sent": (out.get("live") or {}).get("messages")}
    if start and last and sim.get("steps"):
        per = {n: 1e3 * (last[n] - start[n]) / sim["steps"] for n in pids if start[n] is not None}
        res["cpu_ms_per_step_total"] = sum(per.values())
        groups = {}
        for n, v in per.items():
            key = n.rstrip("0123456789") or n
            groups[key] = groups.get(key, 0.0) + v
        res["cpu_ms_per_step"] = groups
    if os.environ.get("BENCH_KEEP") is None:
        import shutil
        shutil.rmtree(rd, ignore_errors=True)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--layouts", default="per-node,grouped")
    ap.add_argument("--states", default="true,estimated", help="comma list of true, estimated")
    ap.add_argument("--controller", default="PSS")
    ap.add_argument("--realtime", action="store_true", help="also a real-time run (see --realtime-layout, --realtime-dt)")
    ap.add_argument("--realtime-layout", default="per-node")
    ap.add_argument("--realtime-dt", default="0.02", help="exchange interval of the real-time run, s")
    ap.add_argument("--repo", default=str(REPO), help="code tree to launch (for before/after comparisons)")
    ap.add_argument("--launch-args", default="", help="extra lyapgrid launch options, e.g. '--no-dse-batch'")
    ap.add_argument("--live-cost", action="store_true",
                    help="only the cost of --live: real-time runs without and with the Foxglove bridge, alternating")
    ap.add_argument("--pairs", type=int, default=3, help="--live-cost: alternating pairs of runs (default 3)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.live_cost:
        return live_cost(a)
    repo = Path(a.repo).resolve()
    rows = []
    for states in [s for s in a.states.split(",") if s]:
        for layout in a.layouts.split(","):
            r = one_run(repo, layout, a.duration, "" if states == "-" else states, controller=a.controller,
                        extra=a.launch_args.split())
            rows.append(r)
            if not a.json:
                cpu = r.get("cpu_ms_per_step", {})
                print(f"{layout:9s} states {states:9s} {r['processes']} proc: {r['wall_per_sim_s'] or float('nan'):.3f} s/s, "
                      f"round trip median {r['rt_median_ms'] or float('nan'):.2f} ms p99 {r['rt_p99_ms'] or float('nan'):.2f} ms, "
                      f"start-up {r['startup_s'] or float('nan'):.1f} s, {r['steps']} steps, status {r['status']}; "
                      f"CPU ms/step " + ", ".join(f"{k} {v:.2f}" for k, v in sorted(cpu.items()))
                      + f" (total {r.get('cpu_ms_per_step_total', float('nan')):.2f})", flush=True)
    if a.realtime:
        r = one_run(repo, a.realtime_layout, a.duration, "estimated", mode="realtime", controller=a.controller,
                    extra=["--exchange-dt", a.realtime_dt])
        rows.append(r)
        if not a.json:
            print(f"real time {1 / float(a.realtime_dt):.0f} Hz {a.realtime_layout} estimated: late fraction {100 * (r['late_fraction'] or 0):.2f} %, "
                  f"{r['steps']} steps, {r['wall_per_sim_s'] or float('nan'):.3f} s/s, fallbacks "
                  f"{r['n_fallback_events']}, status {r['status']}", flush=True)
    if a.json:
        print(json.dumps(rows))


def live_cost(a):
    """Real time, grouped, estimated, at ``--realtime-dt``: pairs of runs without and with ``--live``
    (a WebSocket client subscribed to every channel during the run, as the Foxglove app would be).
    The margin is what is left of the deadline (0.9 T) after the median round trip; the cost of --live is
    the change of that margin, and of the p99, the late fraction and the launcher's CPU per step."""
    import statistics
    repo = Path(a.repo).resolve()
    dt = float(a.realtime_dt)
    rows = {"off": [], "on": []}
    for i in range(a.pairs):
        for mode in ("off", "on"):
            extra = ["--exchange-dt", str(dt)] + (["--live", "--live-port", "0"] if mode == "on" else [])
            r = one_run(repo, a.realtime_layout if a.realtime_layout != "per-node" else "grouped", a.duration,
                        "estimated", mode="realtime", controller=a.controller, extra=extra, watch_live=mode == "on")
            r["margin_ms"] = 0.9 * dt * 1e3 - (r["rt_median_ms"] or float("nan"))
            rows[mode].append(r)
            print(f"pair {i + 1} live {mode:3s}: round trip median {r['rt_median_ms']:.2f} ms p99 {r['rt_p99_ms']:.2f} "
                  f"ms, margin {r['margin_ms']:.2f} ms, late {100 * (r['late_fraction'] or 0):.2f} %, launcher CPU "
                  f"{r.get('cpu_ms_per_step', {}).get('launcher', float('nan')):.3f} ms/step, total CPU "
                  f"{r.get('cpu_ms_per_step_total', float('nan')):.2f} ms/step"
                  + (f", live messages received {r.get('live_received')}" if mode == "on" else ""), flush=True)

    def mean(mode, k):
        v = [r[k] for r in rows[mode] if r.get(k) is not None]
        return statistics.mean(v) if v else float("nan")
    m_off, m_on = mean("off", "margin_ms"), mean("on", "margin_ms")
    print(f"mean margin {m_off:.2f} ms without --live, {m_on:.2f} ms with: the bridge costs "
          f"{100 * (m_off - m_on) / m_off:.1f} % of the margin (target < 10 %); late {100 * mean('off', 'late_fraction'):.2f}"
          f" -> {100 * mean('on', 'late_fraction'):.2f} %, p99 {mean('off', 'rt_p99_ms'):.2f} -> {mean('on', 'rt_p99_ms'):.2f} ms")
    if a.json:
        print(json.dumps(rows))
    return rows


if __name__ == "__main__":
    main()
