"""ROS 2 node: the plant simulator (``/grid/sim``).

Runs ``grid_sim_node.simulation.Simulation`` with the step API, in the same order as the
in-process loop ``Simulation.run``: at each exchange instant k it takes the PMU frame, records
the trajectory sample, publishes each generator's frame on that generator's ``/gNN/pmu`` (with
the machine's field voltage ``efd``, a local measurement the estimator needs), publishes the
grid-wide monitoring topics (``/grid/bus_phasors``, ``/grid/plant_state``, ``/clock``), gathers
the 16 ``/gNN/excitation`` commands, applies them (``/grid/applied_excitation`` records what was
applied) and advances.

The exchange protocol (lock-step or real time, retransmission, AVR fallback, pause) is the pure
:class:`grid_sim_node.exchange.ExchangeScheduler` (tested without DDS); this node does what it says:
publish, wait, re-send, apply.  Estimator and controller nodes answer a repeated frame from their
cache, so a retransmission never advances their state.  Generators whose DSE node relays true
states (``true_state_gens`` in the run settings) also get their ``/gNN/true_state``.

The node waits for ``{"command": "start"}`` on the latched ``/run/control`` topic (the launcher
sends it once the graph is connected) and for its own publishers to be matched, then runs for
``duration`` simulated seconds, writes ``sim_trajectory.npz`` and ``sim_summary.json`` in the
output folder, publishes a ``finished`` event and returns.

Parameters (both read-only): ``run_config`` (the run's settings, JSON written by the launcher,
``lyapgrid.launch``), ``run_id`` (the run this node belongs to; ``/run/control`` messages of
another run are ignored).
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
from ros_runtime.executor import spin_for

from .exchange import ExchangeScheduler

DEFAULTS = dict(mode="lockstep", states="estimated", command_timeout_s=1.0, first_step_timeout_s=10.0, retransmit_s=0.25, deadline_frac=0.9,
                realtime_handshake=True,
                expected_pmu_subscribers=1, start_timeout_s=120.0, stop_on_loss_of_sync=True,
                output_dir=".", tve_pct=0.1, seed=0, exchange_dt=0.01, duration=1.0,
                plant={"dt": 0.005, "exciter": "st1a", "governors": True})


def build_simulation(cfg: dict):
    """The Simulation a run config describes (same construction as ``build_run``)."""
    from .plant import PlantConfig, exciter_params
    from .scenario import parse_scenario
    from .simulation import Simulation
    from .data import load_case
    grid = load_case(cfg.get("case") or "ieee68", cfg.get("dyr"))
    sc = parse_scenario(cfg["scenario"], name=cfg["scenario"].get("name", "scenario"), grid=grid)
    p = {**DEFAULTS["plant"], **cfg.get("plant", {})}
    pc = PlantConfig(exciter=exciter_params(str(p.get("exciter", "st1a"))), dt=float(p["dt"]),
                     governors=bool(p["governors"]))
    return Simulation(sc, config=pc, exchange_dt=float(cfg["exchange_dt"]), tve_pct=float(cfg["tve_pct"]),
                      seed=int(cfg["seed"]), grid=grid, stop_on_loss_of_sync=bool(cfg["stop_on_loss_of_sync"]))


class SimNode:
    """The simulator node: transport and plant around the pure :class:`ExchangeScheduler`."""

    def __init__(self, ctx=None, run_config: str | None = None, context=None):
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64MultiArray, String

        from ros_runtime import declare
        from ros_runtime.host import NodeContext
        ctx = ctx or NodeContext("grid_sim_node", "sim", parameters={"run_config": run_config}, context=context)
        self.node = node = Node(ctx.name or ms.SIM_NODE[1], namespace=ctx.namespace or ms.SIM_NODE[0],
                                context=ctx.context, parameter_overrides=ctx.overrides())
        path = declare(node, "run_config", "", "run settings (JSON written by the launcher: scenario, duration, "
                       "mode, timeouts, plant options)", read_only=True)
        self.run_id = declare(node, "run_id", "", "id of the run this node belongs to", read_only=True)
        if not path:
            raise SystemExit("sim node: parameter run_config (the run's JSON settings file) is required")
        self.cfg = {**DEFAULTS, **json.loads(Path(path).read_text())}
        self.sim = build_simulation(self.cfg)
        pl = self.sim.plant
        rows = self.cfg.get("plant_state_rows")
        if rows is not None and tuple(rows) != tuple(pl.state_rows):    # what the run metadata tells the readers
            raise SystemExit(f"sim node: plant state rows {pl.state_rows} differ from the run's {tuple(rows)}")
        self.n = n = pl.n
        self.gens = list(self.sim.grid.controllable)     # generator numbers with nodes, in order
        self.idx = [g - 1 for g in self.gens]
        self.schemas = ms.grid_schemas(n, self.sim.grid.n_bus, len(pl.state_rows))
        self.Clock = Clock
        # which generators' DSE node relays true states (model:=true): those get /gNN/true_state
        tg = self.cfg.get("true_state_gens")
        if tg is None:
            tg = list(range(1, n + 1)) if self.cfg.get("states", "estimated") == "true" else []
        bad = [g for g in tg if g not in self.gens]
        if bad:
            raise SystemExit(f"sim node: true_state_gens {bad}: not controllable machines of the case "
                             f"{self.sim.grid.name} ({self.gens[0]}..{self.gens[-1]})")
        self.relay = np.zeros(n, dtype=bool)
        self.relay[[g - 1 for g in tg]] = True
        q = ms.qos_stream()
        qg = ms.qos_generator_stream(str(self.cfg.get("stream_qos", "reliable")))   # the per-generator streams
        # per-generator lists are in the order of self.gens (index j); plant arrays by machine (index i)
        self.pmu_pub = [ctx.publisher(node, Float64MultiArray, ms.pmu_topic(g), qg) for g in self.gens]
        self.true_pub = {j: ctx.publisher(node, Float64MultiArray, ms.true_state_topic(g), qg)
                         for j, g in enumerate(self.gens) if self.relay[g - 1]}
        self._true_rows = [pl.row[s] for s in ms.SIXTH_STATES]
        self.bus_pub = ctx.publisher(node, Float64MultiArray, ms.BUS_PHASORS_TOPIC, q)
        self.state_pub = ctx.publisher(node, Float64MultiArray, ms.PLANT_STATE_TOPIC, q)
        self.applied_pub = ctx.publisher(node, Float64MultiArray, ms.APPLIED_TOPIC, q)
        self.stats_pub = ctx.publisher(node, Float64MultiArray, ms.STEP_STATS_TOPIC, q)
        self.clock_pub = ctx.publisher(node, Clock, ms.CLOCK_TOPIC, ms.qos_stream(10))
        self.events = ctx.publisher(node, String, ms.EVENTS_TOPIC, ms.qos_events())
        self.node_ctx, self._array_cls = ctx, Float64MultiArray
        # raw subscriptions: the CDR bytes are decoded by msgs_schema (fast path, same checks)
        self.subs = [node.create_subscription(Float64MultiArray, ms.excitation_topic(g),
                                              lambda m, j=j: self._on_cmd(j, m), qg, raw=True)
                     for j, g in enumerate(self.gens)]
        self.ctl_sub = node.create_subscription(String, ms.RUN_CONTROL_TOPIC, self._on_control, ms.qos_latched())
        cfg = self.cfg
        self.sched = ExchangeScheduler(len(self.gens), self.sim.T, cfg["mode"], float(cfg["command_timeout_s"]),
                                       float(cfg["retransmit_s"]), float(cfg["deadline_frac"]),
                                       float(cfg["first_step_timeout_s"]), bool(cfg["realtime_handshake"]),
                                       gens=self.gens)
        self.started = False
        self.n_rejected = 0
        self.roundtrip = []
        self.frame_lag = []              # real time: frame published this long after its tick, s
        self._events_sent = 0
        self.t0_wall = None
        self._applied_log = []
        self._summary_written = False

    # ------------------------------------------------------------------ callbacks
    def _on_control(self, msg):
        try:
            d = ms.decode_json(msg, "run_control")
        except ms.SchemaError as e:
            self.node.get_logger().warning(f"ignored /run/control message: {e}")
            return
        if self.run_id and d.get("run_id", self.run_id) != self.run_id:
            self.node.get_logger().warning(f"ignored /run/control {d.get('command')!r} of run {d.get('run_id')}")
            return
        cmd = d.get("command")
        if cmd == "start":
            self.started = True
        elif cmd == "stop":
            self.sched.stop()
        elif cmd == "pause":
            self.sched.pause()
        elif cmd == "resume":
            self.sched.resume()

    def _on_cmd(self, j, msg):
        topic = ms.excitation_topic(self.gens[j])
        try:
            cmd = ms.decode_command(msg)
        except ms.SchemaError as e:
            self.n_rejected += 1
            self.node_ctx.record_received(topic, self._array_cls, msg)
            self.node.get_logger().warning(f"rejected command on {topic}: {e}")
            self.event("rejected", topic=topic, reason=str(e), count=self.n_rejected)
            return
        why = self.sched.offer(j, cmd, time.perf_counter())
        if why:                                 # a command from the future: not ours to use
            self.n_rejected += 1
            self.event("rejected", topic=topic, reason=why, count=self.n_rejected)

    def event(self, kind, **kw):
        self.events.publish(ms.encode_json(kind, max(self.sched.k, 0), self.sim.t, node="/grid/sim", **kw))

    def _publish_scheduler_events(self):
        log = self.node.get_logger()
        for kind, kw in self.sched.drain_events():
            if kind == "fallback":
                log.error(kw["text"])
            elif kind == "recovered":
                log.warning(kw["text"])
            elif kind == "realtime_start":
                log.info(kw["text"])
            self.event(kind, **kw)

    # ------------------------------------------------------------------ frames and commands
    def _frame_rows(self, fr, efd, efd_start=None):
        """PMU and true-state rows of every generator with nodes (order of ``self.gens``) for frame ``fr``
        (schema field order)."""
        ix, k, t = self.idx, fr.step, fr.t
        m = len(ix)
        efd_start = efd if efd_start is None else efd_start
        V, I = fr.V[ix], fr.I[ix]
        P = np.empty((m, ms.PMU.size))
        P[:, 0], P[:, 1] = k, t
        P[:, 2], P[:, 3], P[:, 4], P[:, 5], P[:, 6] = V.real, V.imag, I.real, I.imag, efd[ix]
        P[:, 7] = efd_start[ix]
        T = None
        if self.true_pub:
            X = self.sim.plant.X[:, ix]
            T = np.empty((m, ms.TRUE_STATE.size))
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
        self._true_raw = {}
        if T is not None:
            rows = sorted(self.true_pub)
            self._true_raw = dict(zip(rows, ms.encode_rows_raw(ms.TRUE_STATE, T[rows])))
        for i, pub in self.true_pub.items():
            pub.publish(self._true_raw[i])
        for pub, raw in zip(self.pmu_pub, self._pmu_raw):
            pub.publish(raw)
        Vb = pl.bus_voltages()
        sch = self.schemas
        self.bus_pub.publish(ms.encode_values_raw(sch["bus_phasors"], {"step": k, "t": t, "V_re": Vb.real,
                                                                       "V_im": Vb.imag}))
        self.state_pub.publish(ms.encode_values_raw(sch["plant_state"], {"step": k, "t": t, "X": pl.X.reshape(-1)}))
        c = self.Clock()
        c.clock.sec = int(math.floor(t))
        c.clock.nanosec = int(round((t - math.floor(t)) * 1e9)) % 1_000_000_000
        self.clock_pub.publish(c)
        self._efd = efd

    def _republish(self, gens):
        for j in gens:
            if j in self.true_pub:
                self.true_pub[j].publish(self._true_raw[j])
            self.pmu_pub[j].publish(self._pmu_raw[j])

    def _commands(self):
        """The scheduler's settled commands as the simulation's ExcitationCommands (and law codes), one
        per machine: None (the AVR) for a machine without nodes."""
        from .exchange import excitation_commands
        applied = [None] * self.n
        for i, c in zip(self.idx, self.sched.applied()):
            applied[i] = c
        law = np.array([0.0 if c is None else ms.law_code(c.law) for c in applied])   # None: AVR
        return excitation_commands(applied), law

    def _fallback(self) -> np.ndarray:
        """Per machine: on its AVR because the exchange fell back (machines without nodes: False)."""
        fb = np.zeros(self.n)
        fb[self.idx] = self.sched.fallback
        return fb

    def _publish_sim_events(self):
        while self._events_sent < len(self.sim.event_log):
            k, t, label = self.sim.event_log[self._events_sent]
            self._events_sent += 1
            self.events.publish(ms.encode_json("plant_event", k, t, node="/grid/sim", text=label))

    # ------------------------------------------------------------------ run
    def wait_for_start(self, executor):
        """Until the launcher's start command and every own link (PMU and true-state subscribers,
        command publishers) is matched; False on the start timeout or a stop request."""
        deadline = time.monotonic() + float(self.cfg["start_timeout_s"])
        need = self.cfg.get("expected_subscribers") or {}
        need_pmu = need.get("pmu") or [1 if self.relay[i] else int(self.cfg["expected_pmu_subscribers"])
                                       for i in self.idx]
        need_true = need.get("true_state") or [1] * len(self.gens)
        while time.monotonic() < deadline and not self.sched.stop_requested:
            executor.spin_once(timeout_sec=0.05)
            if (self.started and all(p.get_subscription_count() >= need_pmu[i] for i, p in enumerate(self.pmu_pub))
                    and all(p.get_subscription_count() >= need_true[i] for i, p in self.true_pub.items())
                    and all(s.get_publisher_count() >= 1 for s in self.subs)):
                return True
        return False

    def run(self, executor):
        from rclpy.executors import ExternalShutdownException
        try:
            return self._run(executor)
        except (KeyboardInterrupt, ExternalShutdownException):
            self.node.get_logger().warning("interrupted; writing what was simulated")
            if not self._summary_written:
                self.write_outputs(time.perf_counter() - (self.t0_wall or time.perf_counter()),
                                   np.array(self._applied_log))
            raise

    def _run(self, executor):
        cfg, sim, sched = self.cfg, self.sim, self.sched
        log = self.node.get_logger()
        if not self.wait_for_start(executor):
            log.error("no start command (or PMU subscribers not matched) before start timeout")
            self.event("start_timeout")
            return {"error": "start timeout"}
        n_steps = int(round(float(cfg["duration"]) / sim.T))
        self.event("started", mode=cfg["mode"], n_steps=n_steps, exchange_dt=sim.T)
        log.info(f"running {n_steps} steps of {sim.T} s, mode {cfg['mode']}")
        self.t0_wall = t0 = time.perf_counter()
        sched.start(t0)
        applied_log = self._applied_log
        for _ in range(n_steps):
            k = sim.k
            sched.next_step(k)
            ts = None
            while True:
                a = sched.poll(time.perf_counter())
                self._publish_scheduler_events()
                if a.kind == "wait":
                    executor.spin_once(timeout_sec=a.timeout)
                elif a.kind == "publish":
                    fr = sim.frame()
                    sim.trajectory.append(sim)
                    ts = time.perf_counter()
                    try:
                        self._publish_frame(fr)
                    except ms.SchemaError as e:        # the plant diverged (NaN/inf): end the run, say why
                        log.error(f"step {k}: cannot publish the frame ({e}); stopping")
                        self.event("plant_diverged", reason=str(e))
                        a = None
                        break
                    sched.published(ts)
                elif a.kind == "retransmit":
                    self._republish(a.gens)
                else:                                  # apply or stop
                    break
            if a is None or a.kind == "stop":
                break
            rt = time.perf_counter() - ts
            self.roundtrip.append(rt)
            if sched.realtime:
                self.frame_lag.append(ts - sched.due(k))
            cmd, law = self._commands()
            sim.apply(cmd)
            self.applied_pub.publish(ms.encode_values_raw(self.schemas["applied_excitation"], {
                "step": k, "t": fr.t, "vss": cmd.vss, "efd_direct": cmd.efd_direct, "efd_cmd": cmd.efd_cmd,
                "pss_on": cmd.pss_on, "fallback": self._fallback(), "efd": self._efd, "cmd_law": law}))
            self.stats_pub.publish(ms.encode_values_raw(ms.STEP_STATS, {
                "step": k, "t": fr.t, "wall": time.perf_counter() - t0, "roundtrip": rt, "n_late": sched.n_late,
                "n_missing": sched.n_missing, "n_fallback": int(sched.fallback.sum()), "n_rejected": self.n_rejected,
                "n_retransmit": sched.n_retransmit}))
            applied_log.append(self._fallback() > 0.5)
            sim.advance()
            self._publish_sim_events()
            if sim.lost_sync_time is not None and sim.stop_on_loss:
                break
        sim.trajectory.append(sim)
        wall = time.perf_counter() - t0
        summary = self.write_outputs(wall, np.array(applied_log))
        self.event("finished", **{k: summary[k] for k in ("steps", "wall_s", "wall_per_sim_s", "in_synchronism")})
        log.info(f"finished {summary['steps']} steps in {wall:.2f} s")
        spin_for(executor, 0.3)            # let the last messages go out to the recorder
        return summary

    def write_outputs(self, wall, fallback_log):
        sim = self.sim
        out = Path(self.cfg["output_dir"])
        out.mkdir(parents=True, exist_ok=True)
        if sim.trajectory.t:                  # nothing simulated (interrupted before step 0): no dump
            a = sim.trajectory.arrays()
            a["fallback"] = fallback_log
            a["roundtrip_s"] = np.array(self.roundtrip)
            if self.frame_lag:
                a["frame_lag_s"] = np.array(self.frame_lag)
            np.savez_compressed(out / "sim_trajectory.npz", **a)
        rt = np.array(self.roundtrip) if self.roundtrip else np.zeros(1)
        sc = self.sched
        summary = {
            "steps": len(self.roundtrip), "simulated_s": float(sim.t), "wall_s": wall,
            "wall_per_sim_s": wall / max(sim.t, 1e-9), "mode": self.cfg["mode"],
            "roundtrip_median_ms": 1e3 * float(np.median(rt)), "roundtrip_p99_ms": 1e3 * float(np.percentile(rt, 99)),
            "n_late": sc.n_late, "late_fraction": sc.n_late / max(1, len(self.gens) * len(self.roundtrip)),
            "n_missing": sc.n_missing, "n_rejected": self.n_rejected, "n_retransmit": sc.n_retransmit,
            "n_fallback_events": sc.n_fallback_events, "in_synchronism": sim.in_synchronism,
            "events": [{"step": k, "t": t, "event": e} for k, t, e in sim.event_log],
        }
        (out / "sim_summary.json").write_text(json.dumps(summary, indent=1))
        self._summary_written = True
        return summary


EXECUTABLES = {"sim": SimNode}


def main(argv=None):
    from ros_runtime import run_standalone
    return run_standalone("grid_sim_node", "sim", argv)


if __name__ == "__main__":
    sys.exit(main())
