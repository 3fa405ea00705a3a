"""In-process closed loop: plant + one estimator and one controller per generator, no DDS.

Each generator's controller gets only its own PMU frame and its own estimate (true plant
states in ``states="true"`` runs, a local UKF in ``states="estimated"`` runs), and returns its
own command; the loop gathers the 16 commands and applies them to the plant.  The same cores
run inside the ROS nodes.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from grid_sim_node.plant import PlantConfig
from grid_sim_node.scenario import Scenario, ScenarioError
from grid_sim_node.simulation import ExcitationCommands, Simulation
from lyap_controller_node.base import LocalContext
from lyap_controller_node.registry import make_law
from machine_models import SIXTH_STATES
from machine_models.params import pick
from machine_models.signals import LocalEstimate, LocalMeasurement


def controller_assignment(spec, n=16) -> list:
    """Per-generator law names from a name ('PSS'), a list of 16 names, or {gen: name} over a default."""
    if isinstance(spec, str):
        return [spec] * n
    if isinstance(spec, dict):
        names = [spec.get("default", "AVR")] * n
        for g, v in spec.get("per_generator", {}).items():
            gi = int(g)
            if not 1 <= gi <= n:
                raise ScenarioError(f"controller per_generator: no generator G{g}")
            names[gi - 1] = v
        return names
    names = list(spec)
    if len(names) != n:
        raise ScenarioError(f"controller list must have {n} entries, got {len(names)}")
    return names


def local_contexts(sim: Simulation) -> list[LocalContext]:
    """Each generator's own context: its parameters and its terminal phasors at t = 0."""
    pl = sim.plant
    V0, I0 = pl.algebraic(pl.X)[:2]
    out = []
    for i in range(pl.n):
        g = i + 1
        ex = pick(pl.ex, i) if hasattr(pl.ex.KA, "__len__") else pl.ex
        out.append(LocalContext(gen=g, machine=pick(pl.p, i), exciter=ex, Ts=sim.T,
                                V0=complex(V0[i]), I0=complex(I0[i]), pss=sim.grid.pss.get(g)))
    return out


class ClosedLoop:
    """Controllers (and optionally estimators) for every generator of the case, driven by the simulation."""

    def __init__(self, sim: Simulation, controllers="AVR", states: str = "true", estimator_factory=None,
                 estimator: str | None = None):
        if states not in ("true", "estimated"):
            raise ScenarioError(f"states must be 'true' or 'estimated', got {states!r}")
        self.sim = sim
        self.names = controller_assignment(controllers, sim.plant.n)
        # a machine that is not controllable (a classical GENCLS machine, a constant voltage behind x'd, or
        # one without an exciter record) gets no law: it keeps the AVR (Vss = 0), whatever the assignment;
        # the ROS graph gives it no estimator or controller node either (docs/cases.md)
        self.uncontrolled = sim.grid.uncontrolled
        self.names = ["AVR" if i + 1 in self.uncontrolled else nm for i, nm in enumerate(self.names)]
        self.ctx = local_contexts(sim)
        self.laws = [make_law(nm, c) for nm, c in zip(self.names, self.ctx)]
        self.states = states
        self.estimators = None
        self.bank = None
        # estimators for the controlled machines only (an uncontrolled one's AVR reads no estimate; the ROS
        # graph gives it no DSE node either): slot j of the estimators is machine _ctl_idx[j]
        self._ctl_idx = np.array(sim.grid.controllable, dtype=int) - 1
        self._slot = {int(i): j for j, i in enumerate(self._ctl_idx)}
        self._every = len(self._ctl_idx) == sim.plant.n
        est_ctx = [self.ctx[i] for i in self._ctl_idx]
        if states == "estimated":
            if estimator_factory is None and estimator not in (None, "", "sixth"):
                # a named estimator: a process model of the UKF ('third') or a plugin (docs/plugins.md)
                from dse_node import DSETuning
                from dse_node.factory import make_estimator_for_context
                from dse_node.tuning import TVE_FLOOR_PCT
                tve = max(float(getattr(getattr(sim, "pmu", None), "tve_pct", 0.1)), TVE_FLOOR_PCT)
                estimator_factory = (lambda c, _n=estimator, _t=DSETuning(tve_pct=tve):
                                     make_estimator_for_context(c, model=_n, tuning=_t))
            if estimator_factory is None:
                # default: every generator's own LocalUKF, stepped together as one UKFBank (same numbers as
                # 16 LocalUKF objects, one vectorized pass; still one independent filter per generator).
                # Each filter is told its PMU's TVE class (as the DSE study does): a filter that assumes
                # 0.1 % on 1 % frames rejects ~70 % of them and its estimate is often invalid (docs/dse.md).
                from dse_node import DSETuning
                from dse_node.factory import make_bank_for_contexts
                from dse_node.tuning import TVE_FLOOR_PCT
                tve = max(float(getattr(getattr(sim, "pmu", None), "tve_pct", 0.1)), TVE_FLOOR_PCT)
                self.bank = make_bank_for_contexts(est_ctx, tuning=DSETuning(tve_pct=tve))
                self.estimators = self.bank.filters        # per-generator read-only views (counters, x, P)
            else:
                self.estimators = [estimator_factory(c) for c in est_ctx]
                import inspect
                self._pass_efd_start = [("efd_start" in inspect.signature(e.update).parameters)
                                        for e in self.estimators]
        self.estimates_log: list = []
        self.commands_log: list = []
        self._rows = [sim.plant.row[s] for s in SIXTH_STATES]

    def plugin_errors(self) -> list:
        """Per generator whose plugin law or estimator failed at least once: which, how often, the first error
        (docs/plugins.md "Containment"); empty when every plugin behaved (or none ran)."""
        out = []
        for law in self.laws:
            if getattr(law, "n_errors", 0) and hasattr(law, "error_summary"):
                out.append(law.error_summary())
        for est in self.estimators or ():
            if getattr(type(est), "__name__", "") == "ContainedEstimator" and est.n_errors:
                out.append({"gen": est.ctx.gen, "estimator": est.name, "package": est.plugin.package,
                            "n_errors": est.n_errors, "first": est.errors[0][1], "first_step": est.errors[0][0]})
        return out

    def true_estimate(self, i, step, t) -> LocalEstimate:
        X = self.sim.plant.X
        return LocalEstimate(step=step, t=t, x=X[self._rows, i].copy(), valid=True,
                             Tm=float(X[self.sim.plant.row["Tm"], i]))

    def __call__(self, frame, sim) -> ExcitationCommands:
        n = sim.plant.n
        vss = np.zeros(n)
        direct = np.zeros(n, dtype=bool)
        efd = np.zeros(n)
        pss = np.zeros(n, dtype=bool)
        est_row = []
        Vs, Is = frame.V.tolist(), frame.I.tolist()
        if self.estimators is None:
            X = sim.plant.X
            xs = X[self._rows].T.copy()
            tms = X[sim.plant.row["Tm"]].tolist()
        elif self.bank is not None:
            efd_now, efd_start = self._efd_applied(frame, sim)
            if self._every:
                bank_est = self.bank.estimates(frame.step, frame.t, frame.V, frame.I, efd_now, efd_start)
            else:
                ix = self._ctl_idx
                bank_est = self.bank.estimates(frame.step, frame.t, frame.V[ix], frame.I[ix], efd_now[ix],
                                               None if efd_start is None else efd_start[ix])
        else:
            efd_now, efd_start = self._efd_applied(frame, sim)
            efd_now = efd_now.tolist()
            efd_start = [None] * n if efd_start is None else efd_start.tolist()
        for i, law in enumerate(self.laws):
            meas = LocalMeasurement(frame.step, frame.t, Vs[i], Is[i])
            j = i if self._every else self._slot.get(i)
            if self.estimators is None:
                est = LocalEstimate(frame.step, frame.t, xs[i], True, tms[i])
            elif j is None:                      # no estimator: its AVR reads none (NaN in estimates_log)
                est = LocalEstimate(frame.step, frame.t, np.full(len(SIXTH_STATES), np.nan), False, None)
            elif self.bank is not None:
                est = bank_est[j]
            elif self._pass_efd_start[j]:
                est = self.estimators[j].update(meas, efd=efd_now[i], efd_start=efd_start[i])
            else:
                est = self.estimators[j].update(meas, efd=efd_now[i])
            est_row.append(est.x)
            cmd = law.step(meas, est)
            if cmd.mode == "efd":
                direct[i] = True
                efd[i] = cmd.value
            elif cmd.mode == "pss":
                pss[i] = True
            else:
                vss[i] = cmd.value
        if self.estimators is not None:
            self.estimates_log.append(np.array(est_row))
        return ExcitationCommands(vss=vss, efd_direct=direct, efd_cmd=efd, pss_on=pss)

    @staticmethod
    def _efd_applied(frame, sim):
        """Each generator's field voltage at both ends of the interval that ends at this frame: now
        (before the new commands) and at its start, just after the previous commands took effect
        (``Simulation.efd_interval_start``; None on the first frame)."""
        return sim.outputs()["efd"], sim.efd_interval_start()

    # ---------------------------------------------------------------- linearization hooks
    def controller_state(self) -> np.ndarray:
        return np.concatenate([law.get_state() for law in self.laws]) if self.laws else np.zeros(0)

    def set_controller_state(self, z):
        k = 0
        for law in self.laws:
            m = len(law.get_state())
            law.set_state(z[k:k + m])
            k += m

    def controller_state_names(self) -> list:
        return [f"{s}_G{law.ctx.gen:02d}" for law in self.laws for s in law.state_names]


def build_run(scenario: Scenario, controllers="AVR", states="true", config: PlantConfig = PlantConfig(),
              exchange_dt=0.01, tve_pct=0.1, seed=0, stop_on_loss_of_sync=True, estimator=None, grid=None):
    """The simulation and its closed loop.  ``grid``: the case (``grid_sim_node.data.load_case``; default
    the 68-bus data file): every generator of it gets its own law (and estimator)."""
    sim = Simulation(scenario, config=config, exchange_dt=exchange_dt, tve_pct=tve_pct, seed=seed,
                     stop_on_loss_of_sync=stop_on_loss_of_sync, grid=grid)
    loop = ClosedLoop(sim, controllers=controllers, states=states, estimator=estimator)
    return sim, loop


def simulate_to_folder(scenario: Scenario, out, controller="PSS", states="true", config: PlantConfig = PlantConfig(),
                       duration=20.0, exchange_dt=0.01, tve_pct=0.1, seed=0, stop_on_loss_of_sync=True,
                       plots=True, on_step=None, warnings=(), estimator=None, grid=None) -> dict:
    """One in-process run saved to ``out`` (trajectory.npz, summary.json, PNG plots): the work of
    ``lyapgrid simulate``.  ``on_step(sim)`` is called after every exchange step (progress, events).
    Returns the summary (also written as summary.json)."""
    import json
    import time
    from pathlib import Path

    from grid_sim_node.plant import exciter_name
    from machine_models import exciter_label
    sim, loop = build_run(scenario, controllers=controller, states=states, config=config, exchange_dt=exchange_dt,
                          tve_pct=tve_pct, seed=seed, stop_on_loss_of_sync=stop_on_loss_of_sync, estimator=estimator,
                          grid=grid)
    t0 = time.perf_counter()
    traj = sim.run(duration, loop, progress=on_step)
    wall = time.perf_counter() - t0
    a = traj.arrays()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if loop.estimates_log:
        a["X_est"] = np.array(loop.estimates_log)
    np.savez_compressed(out / "trajectory.npz", **a)
    names = list(a["state_names"])
    iw = names.index("omega_G01")
    w = a["X"][:, iw:iw + sim.plant.n]
    summary = {
        "case": sim.grid.name, "machines": sim.plant.n, "uncontrolled_machines": list(loop.uncontrolled),
        "scenario": scenario.name, "controller": controller, "states": states,
        "duration_s": duration, "simulated_s": float(a["t"][-1]),
        "in_synchronism": sim.in_synchronism, "lost_sync_time_s": sim.lost_sync_time,
        "max_angle_from_coi_deg": sim.max_angle_sep_deg,
        "max_speed_deviation_pu": float(np.max(np.abs(w))),
        "final_speed_deviation_pu": float(np.max(np.abs(w[-1]))),
        "max_vt_deviation_pu": float(np.max(np.abs(a["Vt"] - a["Vt"][0]))),
        "events": [{"step": k, "t": t, "event": e} for k, t, e in sim.event_log],
        "warnings": list(warnings),
        "wall_s": wall, "wall_per_sim_s": wall / max(a["t"][-1], 1e-9),
        "exciter": exciter_label(config.exciter), "exciter_variant": exciter_name(config.exciter),
        "efd_min_pu": float(np.min(a["efd"])), "efd_max_pu": float(np.max(a["efd"])),
        "efd_within_ceiling": bool(np.all(a["efd"] <= a["efd_hi"] + 1e-9) and np.all(a["efd"] >= a["efd_lo"] - 1e-9))
        if config.exciter.limits else None,
        "tve_pct": tve_pct, "seed": seed, "exchange_dt": sim.T, "dt": config.dt,
        "output": str(out / "trajectory.npz"),
        "plugin_errors": loop.plugin_errors(),
    }
    if estimator:
        summary["estimator"] = estimator
    if plots:
        from lyapgrid.plots import run_figures
        label = controller if isinstance(controller, str) else "mixed"
        summary["plots"] = [str(f) for f in run_figures(a, out, f"{scenario.name}, {label}")]
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    return summary
