"""ROS 2 node: the plant simulator (``/grid/sim``).

Runs ``grid_sim_node.simulation.Simulation`` with the step API, in the same order as the
in-process loop ``Simulation.run``: at each exchange instant k it takes the PMU frame, records
the trajectory sample, publishes each generator's frame on that generator's ``/gNN/pmu`` (with
the machine's field voltage ``efd``, a local measurement the estimator needs), publishes the
grid-wide monitoring topics (``/grid/bus_phasors``, ``/grid/plant_state``, ``/clock``), gathers
the 16 ``/gNN/excitation`` commands, applies them (``/grid/applied_excitation`` records what was
applied) and advances.

Modes (parameter file key ``mode``):
* ``lockstep`` (default): step k+1 starts only when every command for step k is in.  A missing
  answer is retransmitted for (the PMU frame re-sent every ``retransmit_s``; the estimator and
  controller nodes answer repeats from their cache, so a repeat never advances their state).
  A generator that has not answered after ``command_timeout_s`` falls back to its AVR (logged,
  ``/grid/events`` kind ``fallback``), and the run goes on without waiting for it; a valid
  command for the current step from it later ends the fallback (kind ``recovered``).
* ``realtime``: step k starts at wall time t0 + k*T; commands for step k are awaited until
  ``deadline_frac``*T after the frame, after which the latest command of each generator is
  applied (counted late); a generator without any command for ``command_timeout_s`` falls back
  to its AVR.

The node waits for ``{"command": "start"}`` on the latched ``/run/control`` topic (the launcher
sends it once the graph is connected) and for its own publishers to be matched, then runs for
``duration`` simulated seconds, writes ``sim_trajectory.npz`` and ``sim_summary.json`` in the
output folder, publishes a ``finished`` event and returns.

Parameters: ``run_config`` (JSON written by ``lyapgrid.launcher``).
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import msgs_schema as ms

DEFAULTS = dict(mode="lockstep", states="estimated", command_timeout_s=1.0, first_step_timeout_s=10.0, retransmit_s=0.25, deadline_frac=0.9,
                expected_pmu_subscribers=1, start_timeout_s=120.0, stop_on_loss_of_sync=True,
                output_dir=".", tve_pct=0.1, seed=0, exchange_dt=0.01, duration=1.0,
                plant={"dt": 0.005, "exciter": "st1a", "governors": True})


def build_simulation(cfg: dict):
    """The Simulation a run config describes (same construction as ``build_run``)."""
    from .plant import PlantConfig, exciter_params
    from .scenario import parse_scenario
    from .simulation import Simulation
    from .data import load_grid
    grid = load_grid()
    sc = parse_scenario(cfg["scenario"], name=cfg["scenario"].get("name", "scenario"), grid=grid)
    p = {**DEFAULTS["plant"], **cfg.get("plant", {})}
    pc = PlantConfig(exciter=exciter_params(str(p.get("exciter", "st1a"))), dt=float(p["dt"]),
                     governors=bool(p["governors"]))
    return Simulation(sc, config=pc, exchange_dt=float(cfg["exchange_dt"]), tve_pct=float(cfg["tve_pct"]),
                      seed=int(cfg["seed"]), grid=grid, stop_on_loss_of_sync=bool(cfg["stop_on_loss_of_sync"]))


class SimNode:
    def __init__(self, run_config: str | None = None, context=None):
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64MultiArray, String
        over = [Parameter("run_config", value=run_config)] if run_config else []
        self.node = node = Node(ms.SIM_NODE[1], namespace=ms.SIM_NODE[0], context=context, parameter_overrides=over)
        node.declare_parameter("run_config", "")
        path = node.get_parameter("run_config").value
        self.cfg = {**DEFAULTS, **json.loads(Path(path).read_text())}
        self.sim = build_simulation(self.cfg)
        pl = self.sim.plant
        if tuple(pl.state_rows) != ms.PLANT_STATE_ROWS:
            raise SystemExit(f"sim node: plant state rows {pl.state_rows} differ from msgs_schema.PLANT_STATE_ROWS")
        self.n = pl.n
        self.Clock = Clock
        q = ms.qos_stream()
        self.pmu_pub = [node.create_publisher(Float64MultiArray, ms.pmu_topic(g), q) for g in range(1, self.n + 1)]
        # states="true": each generator's true states on its own /gNN/true_state (its DSE node relays them)
        self.true_states = self.cfg.get("states", "estimated") == "true"
        self.true_pub = ([node.create_publisher(Float64MultiArray, ms.true_state_topic(g), q)
                          for g in range(1, self.n + 1)] if self.true_states else [])
        self._true_rows = [pl.row[s] for s in ms.SIXTH_STATES]
        self.bus_pub = node.create_publisher(Float64MultiArray, ms.BUS_PHASORS_TOPIC, q)
        self.state_pub = node.create_publisher(Float64MultiArray, ms.PLANT_STATE_TOPIC, q)
        self.applied_pub = node.create_publisher(Float64MultiArray, ms.APPLIED_TOPIC, q)
        self.stats_pub = node.create_publisher(Float64MultiArray, ms.STEP_STATS_TOPIC, q)
        self.clock_pub = node.create_publisher(Clock, ms.CLOCK_TOPIC, ms.qos_stream(10))
        self.events = node.create_publisher(String, ms.EVENTS_TOPIC, ms.qos_events())
        # raw subscriptions: the CDR bytes are decoded by msgs_schema (fast path, same checks)
        self.subs = [node.create_subscription(Float64MultiArray, ms.excitation_topic(g),
                                              lambda m, i=g - 1: self._on_cmd(i, m), q, raw=True)
                     for g in range(1, self.n + 1)]
        self.ctl_sub = node.create_subscription(String, ms.RUN_CONTROL_TOPIC, self._on_control, ms.qos_latched())
        self.started = False
        self.stop_requested = False
        self.paused = False
        self.k_cur = -1
        self.latest = [None] * self.n          # latest valid command per generator (dict)
        self.latest_wall = [None] * self.n
        self.fallback = np.zeros(self.n, dtype=bool)
        self.n_rejected = 0
        self.n_late = 0
        self.n_missing = 0
        self.n_retransmit = 0
        self.n_fallback_events = 0
        self.roundtrip = []
        self.wall_per_step = []
        self._events_sent = 0
        self.t0_wall = None

    # ------------------------------------------------------------------ callbacks
    def _on_control(self, msg):
        try:
            d = ms.decode_json(msg, "run_control")
        except ms.SchemaError as e:
            self.node.get_logger().warning(f"ignored /run/control message: {e}")
            return
        if d.get("command") == "start":
            self.started = True
        elif d.get("command") == "stop":
            self.stop_requested = True
        elif d.get("command") == "pause":
            self.paused = True
        elif d.get("command") == "resume":
            self.paused = False

    def _on_cmd(self, i, msg):
        try:
            d = ms.decode(ms.EXCITATION, msg)
        except ms.SchemaError as e:
            self.n_rejected += 1
            topic = ms.excitation_topic(i + 1)
            self.node.get_logger().warning(f"rejected command on {topic}: {e}")
            self.event("rejected", topic=topic, reason=str(e), count=self.n_rejected)
            return
        if d["step"] > self.k_cur:          # a command from the future: not ours to use
            self.n_rejected += 1
            self.event("rejected", topic=ms.excitation_topic(i + 1),
                       reason=f"command for step {d['step']} while at step {self.k_cur}", count=self.n_rejected)
            return
        prev = self.latest[i]
        if prev is None or d["step"] > prev["step"]:
            self.latest[i] = d
            self.latest_wall[i] = time.perf_counter()

    def event(self, kind, **kw):
        self.events.publish(ms.encode_json(kind, max(self.k_cur, 0), self.sim.t, node="/grid/sim", **kw))

    # ------------------------------------------------------------------ helpers
    def _frame_rows(self, fr, efd, efd_start=None):
        """PMU (and true-state) rows of every generator for frame ``fr`` (schema field order)."""
        n, k, t = self.n, fr.step, fr.t
        P = np.empty((n, ms.PMU.size))
        P[:, 0], P[:, 1] = k, t
        P[:, 2], P[:, 3], P[:, 4], P[:, 5], P[:, 6] = fr.V.real, fr.V.imag, fr.I.real, fr.I.imag, efd
        P[:, 7] = efd if efd_start is None else efd_start
        T = None
        if self.true_states:
            X = self.sim.plant.X
            T = np.empty((n, ms.TRUE_STATE.size))
            T[:, 0], T[:, 1] = k, t
            T[:, 2:2 + len(self._true_rows)] = X[self._true_rows].T
            sl = ms.TRUE_STATE.slices
            T[:, sl["valid"]], T[:, sl["has_Tm"]], T[:, sl["Tm"]] = 1.0, 1.0, X[self.sim.plant.row["Tm"]][:, None]
            T[:, sl["V_re"]], T[:, sl["V_im"]] = P[:, 2:3], P[:, 3:4]
            T[:, sl["I_re"]], T[:, sl["I_im"]] = P[:, 4:5], P[:, 5:6]
        return P, T

    def _publish_frame(self, fr):
        sim = self.sim
        pl = sim.plant
        k, t = fr.step, fr.t
        efd = pl.efd(pl.X)
        P, T = self._frame_rows(fr, efd, sim.efd_interval_start())
        self._pmu_raw = ms.encode_rows_raw(ms.PMU, P)
        self._true_raw = ms.encode_rows_raw(ms.TRUE_STATE, T) if T is not None else []
        for pub, raw in zip(self.true_pub, self._true_raw):
            pub.publish(raw)
        for pub, raw in zip(self.pmu_pub, self._pmu_raw):
            pub.publish(raw)
        Vb = pl.bus_voltages()
        self.bus_pub.publish(ms.encode_values_raw(ms.BUS_PHASORS, {"step": k, "t": t, "V_re": Vb.real, "V_im": Vb.imag}))
        self.state_pub.publish(ms.encode_values_raw(ms.PLANT_STATE, {"step": k, "t": t, "X": pl.X.reshape(-1)}))
        c = self.Clock()
        c.clock.sec = int(math.floor(t))
        c.clock.nanosec = int(round((t - math.floor(t)) * 1e9)) % 1_000_000_000
        self.clock_pub.publish(c)
        self._frame_msgs = None
        self._efd = efd

    def _republish(self, fr, gens):
        for i in gens:
            if self.true_states:
                self.true_pub[i].publish(self._true_raw[i])
            self.pmu_pub[i].publish(self._pmu_raw[i])
        self.n_retransmit += len(gens)

    def _have(self, i, k):
        d = self.latest[i]
        return d is not None and d["step"] == k

    def _commands(self, k):
        from .simulation import ExcitationCommands
        n = self.n
        vss, direct, efd, pss = np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n), np.zeros(n, dtype=bool)
        law = np.zeros(n)
        for i in range(n):
            d = self.latest[i]
            if self.fallback[i] or d is None:
                continue                      # AVR: vss 0, no direct Efd, PSS off
            law[i] = d["law"]
            mode = ms.MODES[int(d["mode"])]
            if mode == "efd":
                direct[i], efd[i] = True, d["value"]
            elif mode == "pss":
                pss[i] = True
            else:
                vss[i] = d["value"]
        return ExcitationCommands(vss=vss, efd_direct=direct, efd_cmd=efd, pss_on=pss), law

    def _set_fallback(self, i, k, why):
        if not self.fallback[i]:
            self.fallback[i] = True
            self.n_fallback_events += 1
            msg = f"G{i + 1:02d}: no command for step {k} ({why}); falling back to its AVR"
            self.node.get_logger().error(msg)
            self.event("fallback", gen=i + 1, reason=why, text=msg)

    def _clear_fallback(self, i, k):
        if self.fallback[i]:
            self.fallback[i] = False
            self.node.get_logger().warning(f"G{i + 1:02d}: commands back at step {k}; AVR fallback ended")
            self.event("recovered", gen=i + 1)

    def _publish_sim_events(self):
        while self._events_sent < len(self.sim.event_log):
            k, t, label = self.sim.event_log[self._events_sent]
            self._events_sent += 1
            self.events.publish(ms.encode_json("plant_event", k, t, node="/grid/sim", text=label))

    # ------------------------------------------------------------------ run
    def wait_for_start(self, executor):
        deadline = time.monotonic() + float(self.cfg["start_timeout_s"])
        need = int(self.cfg["expected_pmu_subscribers"])
        while time.monotonic() < deadline and not self.stop_requested:
            executor.spin_once(timeout_sec=0.05)
            if (self.started and all(p.get_subscription_count() >= need for p in self.pmu_pub)
                    and all(p.get_subscription_count() >= 2 for p in self.true_pub)
                    and all(s.get_publisher_count() >= 1 for s in self.subs)):
                return True
        return False

    def run(self, executor):
        cfg = self.cfg
        sim = self.sim
        log = self.node.get_logger()
        if not self.wait_for_start(executor):
            log.error("no start command (or PMU subscribers not matched) before start timeout")
            self.event("start_timeout")
            return {"error": "start timeout"}
        T = sim.T
        n_steps = int(round(float(cfg["duration"]) / T))
        realtime = cfg["mode"] == "realtime"
        timeout = float(cfg["command_timeout_s"])
        retrans = float(cfg["retransmit_s"])
        self.event("started", mode=cfg["mode"], n_steps=n_steps, exchange_dt=T)
        log.info(f"running {n_steps} steps of {T} s, mode {cfg['mode']}")
        self.t0_wall = t0 = time.perf_counter()
        applied_log = []
        for _ in range(n_steps):
            if self.paused:
                self.event("paused", at_step=sim.k)
                while self.paused and not self.stop_requested:
                    executor.spin_once(timeout_sec=0.02)
                self.event("resumed", at_step=sim.k)
                if realtime:        # real time restarts from now
                    t0 = time.perf_counter() - sim.k * T
            if self.stop_requested:
                break
            k = sim.k
            fr = sim.frame()
            sim.trajectory.append(sim)
            if realtime:
                tick = t0 + k * T
                while time.perf_counter() < tick:
                    executor.spin_once(timeout_sec=max(0.0, min(0.005, tick - time.perf_counter())))
            self.k_cur = k
            ts = time.perf_counter()
            try:
                self._publish_frame(fr)
            except ms.SchemaError as e:        # the plant diverged (NaN/inf): end the run, say why
                log.error(f"step {k}: cannot publish the frame ({e}); stopping")
                self.event("plant_diverged", reason=str(e))
                break
            last_tx = ts
            waiting = [i for i in range(self.n) if not self.fallback[i]]
            if realtime:
                deadline = ts + float(cfg["deadline_frac"]) * T
                while any(not self._have(i, k) for i in range(self.n)) and time.perf_counter() < deadline:
                    executor.spin_once(timeout_sec=max(0.0, min(0.002, deadline - time.perf_counter())))
                now = time.perf_counter()
                for i in range(self.n):
                    if self._have(i, k):
                        self._clear_fallback(i, k)
                    else:
                        self.n_late += 1
                        lw = self.latest_wall[i]
                        grace = max(timeout, float(cfg["first_step_timeout_s"]))   # start-up: links still matching
                        if lw is None and now - t0 > grace or lw is not None and now - lw > timeout:
                            self._set_fallback(i, k, f"nothing for {timeout} s")
                        if lw is None:
                            self.n_missing += 1
            else:
                while True:
                    missing = [i for i in waiting if not self._have(i, k)]
                    if not missing or self.stop_requested:
                        break
                    executor.spin_once(timeout_sec=0.02)
                    now = time.perf_counter()
                    # step 0 gets a longer grace: links between other nodes (dse -> controller) may
                    # still be matching when the simulator starts
                    if now - ts > (timeout if k > 0 else max(timeout, float(cfg["first_step_timeout_s"]))):
                        still = [i for i in waiting if not self._have(i, k)]
                        for i in still:
                            self.n_missing += 1
                            self._set_fallback(i, k, f"lock-step timeout {timeout} s")
                        break
                    if now - last_tx > retrans:
                        self._republish(fr, [i for i in waiting if not self._have(i, k)])
                        last_tx = now
                for i in range(self.n):
                    if self.fallback[i] and self._have(i, k) and i not in waiting:
                        self._clear_fallback(i, k)
            rt = time.perf_counter() - ts
            self.roundtrip.append(rt)
            cmd, law = self._commands(k)
            sim.apply(cmd)
            self.applied_pub.publish(ms.encode_values_raw(ms.APPLIED, {
                "step": k, "t": fr.t, "vss": cmd.vss, "efd_direct": cmd.efd_direct, "efd_cmd": cmd.efd_cmd,
                "pss_on": cmd.pss_on, "fallback": self.fallback, "efd": self._efd, "cmd_law": law}))
            self.stats_pub.publish(ms.encode_values_raw(ms.STEP_STATS, {
                "step": k, "t": fr.t, "wall": time.perf_counter() - t0, "roundtrip": rt, "n_late": self.n_late,
                "n_missing": self.n_missing, "n_fallback": int(self.fallback.sum()), "n_rejected": self.n_rejected,
                "n_retransmit": self.n_retransmit}))
            applied_log.append(self.fallback.copy())
            sim.advance()
            self._publish_sim_events()
            if sim.lost_sync_time is not None and sim.stop_on_loss:
                break
        sim.trajectory.append(sim)
        wall = time.perf_counter() - t0
        summary = self.write_outputs(wall, np.array(applied_log))
        self.event("finished", **{k: summary[k] for k in ("steps", "wall_s", "wall_per_sim_s", "in_synchronism")})
        log.info(f"finished {summary['steps']} steps in {wall:.2f} s")
        # let the last messages go out to the recorder
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        return summary

    def write_outputs(self, wall, fallback_log):
        sim = self.sim
        out = Path(self.cfg["output_dir"])
        out.mkdir(parents=True, exist_ok=True)
        if sim.trajectory.t:                  # nothing simulated (interrupted before step 0): no dump
            a = sim.trajectory.arrays()
            a["fallback"] = fallback_log
            a["roundtrip_s"] = np.array(self.roundtrip)
            np.savez_compressed(out / "sim_trajectory.npz", **a)
        rt = np.array(self.roundtrip) if self.roundtrip else np.zeros(1)
        summary = {
            "steps": len(self.roundtrip), "simulated_s": float(sim.t), "wall_s": wall,
            "wall_per_sim_s": wall / max(sim.t, 1e-9), "mode": self.cfg["mode"],
            "roundtrip_median_ms": 1e3 * float(np.median(rt)), "roundtrip_p99_ms": 1e3 * float(np.percentile(rt, 99)),
            "n_late": self.n_late, "late_fraction": self.n_late / max(1, self.n * len(self.roundtrip)),
            "n_missing": self.n_missing, "n_rejected": self.n_rejected, "n_retransmit": self.n_retransmit,
            "n_fallback_events": self.n_fallback_events, "in_synchronism": sim.in_synchronism,
            "events": [{"step": k, "t": t, "event": e} for k, t, e in sim.event_log],
        }
        (out / "sim_summary.json").write_text(json.dumps(summary, indent=1))
        return summary


def main(argv=None):
    from lyapgrid.launcher import host_main
    return host_main(["sim"], argv)


if __name__ == "__main__":
    sys.exit(main())
