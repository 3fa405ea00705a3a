"""The real-time closed loop over impaired links, in process and in virtual time (no DDS, no clock).

What the ROS 2 graph does in real time, with the network replaced by a model of its two links and
the wall clock by the exchange instants: frame k goes out at k*T; each generator's frame crosses the
PMU -> estimator link (delay + U(-jitter, jitter), lost with probability ``loss``: netem's model),
its estimator takes the frames in the order they arrive (an older one than the last it took is
stale, as in the DSE node) and its controller answers after ``compute_s``; the command crosses the
controller -> plant link the same way; at t0 + (k + deadline_frac) T the simulator's own
:class:`grid_sim_node.exchange.ExchangeScheduler` settles step k with what has arrived (the latest
command of each generator, AVR fallback after ``command_timeout_s`` of silence, recovery), exactly
the rules the simulator node follows.  So the run answers "what do these links do to this law"
without the machine's own latency and load in the answer, and is reproducible (seeded).

With no impairment and ``compute_s`` below the deadline it is the in-process loop
(:class:`lyapgrid.closed_loop.ClosedLoop`), step for step (``tests/test_link_loop.py``).
A lost frame is what a best-effort link does; reliable DDS retransmits instead (the real graph over
``lyapgrid launch --netns --link``, :mod:`lyapgrid.studies.netem`, shows that effect).
"""
from __future__ import annotations

import heapq
import random

import numpy as np


class LinkedController:
    """``Simulation.run``'s controller: the 16 generators' estimators and laws behind two links."""

    def __init__(self, loop, pmu_link, cmd_link, compute_s: float = 0.0, command_timeout_s: float = 0.2,
                 deadline_frac: float = 0.9, seed: int = 0):
        from grid_sim_node.exchange import ExchangeScheduler
        self.loop, self.pmu, self.cmd = loop, pmu_link, cmd_link
        self.sim = loop.sim
        self.T = self.sim.T
        self.n = self.sim.plant.n
        self.compute_s, self.deadline_frac = float(compute_s), float(deadline_frac)
        self.sched = ExchangeScheduler(self.n, self.T, "realtime", command_timeout_s=command_timeout_s,
                                       deadline_frac=deadline_frac, first_step_timeout_s=10.0)
        self.sched.start(0.0)
        self.rng = random.Random(seed)
        self.at_dse: list = []          # (arrival, seq, gen, payload)
        self.at_sim: list = []          # (arrival, seq, gen, command)
        self.seq = 0
        self.last = [-1] * self.n       # the last frame step each estimator took
        self.stats = {"pmu_lost": 0, "cmd_lost": 0, "stale": 0, "frames": 0}
        self.fallback_steps = 0

    def _cross(self, link, t: float):
        """Arrival time over ``link``, or None (lost)."""
        if link.loss and self.rng.random() < link.loss:
            return None
        return t + link.delay + (self.rng.uniform(-link.jitter, link.jitter) if link.jitter else 0.0)

    def _payloads(self, frame, sim):
        """What each generator's frame carries (taken now: the plant moves on before it is processed)."""
        from machine_models.signals import LocalMeasurement
        loop = self.loop
        efd_now, efd_start = loop._efd_applied(frame, sim)
        out = []
        for i in range(self.n):
            meas = LocalMeasurement(frame.step, frame.t, complex(frame.V[i]), complex(frame.I[i]))
            true = loop.true_estimate(i, frame.step, frame.t) if loop.estimators is None else None
            out.append((meas, float(efd_now[i]), None if efd_start is None else float(efd_start[i]), true))
        return out

    def _estimate_and_command(self, i, payload):
        meas, efd_now, efd_start, true = payload
        loop = self.loop
        j = loop._slot.get(i)                # the machine's estimator (None: uncontrolled, its AVR reads none)
        if loop.estimators is None:
            est = true
        elif j is None:
            from machine_models.signals import LocalEstimate
            est = LocalEstimate(meas.step, meas.t, np.full(6, np.nan), False, None)
        elif loop._pass_efd_start[j]:
            est = loop.estimators[j].update(meas, efd=efd_now, efd_start=efd_start)
        else:
            est = loop.estimators[j].update(meas, efd=efd_now)
        return loop.laws[i].step(meas, est)

    def __call__(self, frame, sim):
        from grid_sim_node.exchange import excitation_commands
        k, T, s = frame.step, self.T, self.sched
        t_pub = k * T
        deadline = t_pub + self.deadline_frac * T
        for i, p in enumerate(self._payloads(frame, sim)):
            self.stats["frames"] += 1
            a = self._cross(self.pmu, t_pub)
            if a is None:
                self.stats["pmu_lost"] += 1
                continue
            self.seq += 1
            heapq.heappush(self.at_dse, (a, self.seq, i, p))
        while self.at_dse and self.at_dse[0][0] <= deadline:       # the estimators, in order of arrival
            a, _, i, p = heapq.heappop(self.at_dse)
            if p[0].step <= self.last[i]:
                self.stats["stale"] += 1
                continue
            self.last[i] = p[0].step
            cmd = self._estimate_and_command(i, p)
            b = self._cross(self.cmd, a + self.compute_s)
            if b is None:
                self.stats["cmd_lost"] += 1
                continue
            self.seq += 1
            heapq.heappush(self.at_sim, (b, self.seq, i, cmd))
        s.next_step(k)
        act = s.poll(t_pub)
        assert act.kind == "publish", act
        s.published(t_pub)
        while self.at_sim and self.at_sim[0][0] <= deadline:       # the simulator, in order of arrival
            b, _, i, cmd = heapq.heappop(self.at_sim)
            s.offer(i, cmd, b)
        act = s.poll(deadline)
        assert act.kind == "apply", act
        self.fallback_steps += int(s.fallback.sum())
        s.drain_events()
        return excitation_commands(s.applied())

    def summary(self) -> dict:
        s = self.sched
        steps = max(1, s.k + 1)
        return {"late_fraction": s.n_late / (self.n * steps), "n_late": s.n_late, "n_missing": s.n_missing,
                "n_fallback_events": s.n_fallback_events, "fallback_fraction": self.fallback_steps / (self.n * steps),
                **self.stats}


def run_over_links(scenario, controllers, duration: float, pmu_link, cmd_link, states: str = "estimated",
                   compute_s: float = 0.0, command_timeout_s: float = 0.2, deadline_frac: float = 0.9,
                   exchange_dt: float = 0.01, seed: int = 0, tve_pct: float = 0.1, config=None,
                   stop_on_loss_of_sync: bool = True):
    """One in-process run of ``scenario`` with the laws behind the two links; (simulation, controller).
    The estimators are one LocalUKF per generator (the batched bank is the same filter, but a lost
    frame must skip one member only)."""
    from grid_sim_node.plant import PlantConfig
    from grid_sim_node.simulation import Simulation
    from lyapgrid.closed_loop import ClosedLoop
    sim = Simulation(scenario, config=config or PlantConfig(), exchange_dt=exchange_dt, tve_pct=tve_pct, seed=seed,
                     stop_on_loss_of_sync=stop_on_loss_of_sync)
    factory = None
    if states == "estimated":
        from dse_node import DSETuning
        from dse_node.factory import make_estimator_for_context
        from dse_node.tuning import TVE_FLOOR_PCT
        tuning = DSETuning(tve_pct=max(float(tve_pct), TVE_FLOOR_PCT))
        factory = (lambda c: make_estimator_for_context(c, model="sixth", tuning=tuning))
    loop = ClosedLoop(sim, controllers=controllers, states=states, estimator_factory=factory)
    lc = LinkedController(loop, pmu_link, cmd_link, compute_s=compute_s, command_timeout_s=command_timeout_s,
                          deadline_frac=deadline_frac, seed=seed)
    sim.run(duration, lc)
    return sim, lc


def execute(spec: dict) -> dict:
    """A picklable task (``lyapgrid.execution.map_tasks``): one run over links, the arrays the metrics need."""
    from lyapgrid.execution import single_thread_blas
    single_thread_blas()
    from grid_sim_node.scenario import Scenario, load_scenario
    from lyapgrid.launch.linkemu import LinkSpec
    sc = spec["scenario"] if isinstance(spec["scenario"], Scenario) else load_scenario(spec["scenario"])
    sim, lc = run_over_links(sc, spec["law"], spec["duration"], LinkSpec(**spec["pmu"]), LinkSpec(**spec["cmd"]),
                             states=spec.get("states", "estimated"), compute_s=spec.get("compute_s", 0.0),
                             command_timeout_s=spec.get("command_timeout_s", 0.2),
                             exchange_dt=spec.get("exchange_dt", 0.01), seed=spec.get("seed", 0))
    a = sim.trajectory.arrays()
    return {"t": a["t"], "X": a["X"], "state_names": a["state_names"], "H": a["H"],
            "in_synchronism": bool(sim.in_synchronism), "lost_sync_time": sim.lost_sync_time, **lc.summary()}



