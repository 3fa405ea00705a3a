"""Linearization of the closed loop for modal analysis (issue 3, NOTES 6.1).

What is linearized: the ONE-EXCHANGE-STEP MAP of exactly what the time simulation integrates,

    z_{k+1} = F(z_k),   z = [plant flat state, controller states],
    F = frame (true phasors, no PMU noise) -> controllers (ZOH over T) -> apply -> advance (RK4),

so sampled controllers with their zero-order hold, the network solution and the integrator are all
included.  ``dF/dz`` by central differences with ``h_j = 1e-6 max(1, |z_j|)``: F is smooth and O(1),
so the truncation error is O(h^2) ~ 1e-12 and the rounding error O(eps/h) ~ 1e-10.  Eigenvalues
``mu`` of ``dF/dz`` map to ``lambda = log(mu)/T``; eigenvectors are those of the continuous system.

States that the map leaves exactly unchanged whatever z is (row of dF/dz = unit row: e.g. the PSS
states of machines without a PSS in the AVR case, Tm/Psv without governors) are constant inputs, not
dynamics; they are removed (exactly) before the eigen-analysis and listed in ``meta["frozen_states"]``.

The continuous plant Jacobian ``dPlant.rhs/dX`` (network eliminated, analog PSS per the mask) is
available too, for the AVR and PSS configurations whose controllers are inside the plant; the two
agree there (tests/test_modal.py).

Lyapunov laws: any name in ``lyap_controller_node.registry`` works.  A law with ``freeze()`` (LYPF2:
stop the gamma adaptation) is frozen before linearizing.  LYP1/LYP2 move the equilibrium (NOTES 1.5):
``settle=`` runs the base case first and linearizes at the final state, after checking that it is
stationary (a common angle drift at an off-nominal frequency is allowed: the dynamics are invariant to
it).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field

import numpy as np

from grid_sim_node.modal import ModalResult, analyze
from grid_sim_node.plant import PlantConfig
from grid_sim_node.scenario import Scenario, ScenarioError

#: Table I of the paper: inter-area modes (damping %, frequency Hz) per controller (one copy: the modes command
#: and the modes study print it beside their results).
PAPER_TABLE_I = {
    "AVR": [(-0.44, 0.40), (0.94, 0.53), (-3.86, 0.61), (3.32, 0.78)],
    "PSS": [(15.72, 0.35), (14.78, 0.52), (4.69, 0.54), (3.50, 0.77)],
    "LYP1": [(83.17, 0.06), (35.35, 0.10), (32.59, 0.14), (26.26, 0.24)],
    "LYP2": [(99.48, 0.09), (99.90, 0.10), (32.13, 0.66)],
    "LYPF1": [(83.17, 0.06), (37.66, 0.10), (33.53, 0.14), (27.60, 0.24)],
    "LYPF2": [(36.01, 0.31), (20.21, 0.49), (24.58, 0.52), (19.63, 0.73)],
}


DEFAULT_REL_STEP = 1e-6


def _scenario(scenario):
    if isinstance(scenario, Scenario):
        return scenario
    from grid_sim_node.scenario import load_scenario
    return load_scenario(scenario)


@dataclass
class Stationarity:
    settle_s: float
    max_rate: float           # max |dz/dt| over non-angle states (1/s, state units)
    max_angle_rate: float     # max |d(delta - delta_COI)/dt| (rad/s)
    common_drift: float       # common angle drift rate (rad/s): off-nominal frequency
    max_speed_dev: float      # max |omega| (pu)
    stationary: bool
    worst_state: str

    def to_dict(self):
        return self.__dict__.copy()


class LinearizationError(ValueError):
    """The closed loop cannot be linearized as asked (diverged while settling, non-finite Jacobian)."""


class StepMap:
    """The closed-loop one-step map for one controller configuration (see module doc)."""

    def __init__(self, controller="AVR", scenario="none", config: PlantConfig = PlantConfig(),
                 exchange_dt: float = 0.01, freeze: bool = True, grid=None):
        from .closed_loop import build_run
        self.scenario = _scenario(scenario)
        self.controller = controller
        self.sim, self.loop = build_run(self.scenario, controllers=controller, states="true", config=config,
                                        exchange_dt=exchange_dt, tve_pct=0.0, seed=0,
                                        stop_on_loss_of_sync=False, grid=grid)
        # Only the operating point of the scenario is used: its disturbance events are dropped.
        self.ignored_events = [e.label for e in self.sim.events]
        self.sim.events = []
        self.frozen_laws = []
        if freeze:
            for law in self.loop.laws:
                if hasattr(law, "freeze"):
                    law.freeze()
                    self.frozen_laws.append(law.ctx.gen)
        self.T = self.sim.T
        self.plant = self.sim.plant
        self.n_plant = self.plant.X.size
        self.names = tuple(self.plant.state_names) + tuple(self.loop.controller_state_names())
        self.stationarity: Stationarity | None = None
        self._anchor()

    def _anchor(self):
        self.k0 = self.sim.k
        self.t0 = self.plant.t

    def state(self) -> np.ndarray:
        return np.concatenate([self.plant.flat_state(), self.loop.controller_state()])

    def set_state(self, z):
        self.plant.set_flat_state(z[:self.n_plant])
        self.loop.set_controller_state(z[self.n_plant:])

    def __call__(self, z) -> np.ndarray:
        sim = self.sim
        self.set_state(z)
        sim.k = self.k0
        sim.plant.t = self.t0
        fr = sim.frame()
        sim.apply(self.loop(fr, sim))
        sim.advance()
        sim.lost_sync_time = None
        return self.state()

    # ---------------------------------------------------------------- equilibrium
    def settle(self, duration: float = 40.0, chunk: float = 5.0, tol: float = 1e-5, max_duration=None):
        """Run the closed loop (no disturbance) for ``duration`` s, then in ``chunk`` s pieces until
        stationary or ``max_duration``; linearize at the final state."""
        sim, loop = self.sim, self.loop
        max_duration = max_duration if max_duration is not None else 3 * duration
        run = 0.0
        target = duration
        while True:
            sim.run(target - run, loop, record=False)
            run = target
            if not np.all(np.isfinite(self.state())) or not sim.in_synchronism:
                raise LinearizationError(f"controller {self.controller!r}: the closed loop diverged while "
                                         f"settling (t = {sim.t:.2f} s); no equilibrium to linearize at")
            sim.lost_sync_time = None
            st = self.check_stationary(tol, settle_s=run)
            if st.stationary or run >= max_duration:
                break
            target = run + chunk
        self._anchor()
        self.stationarity = st
        return st

    def check_stationary(self, tol=1e-5, settle_s=0.0) -> Stationarity:
        """Rates (F(z) - z)/T; the common angle drift (uniform frequency offset) is separated."""
        z = self.state()
        k, t = self.sim.k, self.plant.t
        self._anchor()
        r = (self(z) - z) / self.T
        self.set_state(z)
        self.sim.k, self.plant.t = k, t
        pl = self.plant
        nr = len(pl.state_rows)
        rr = r[:self.n_plant].reshape(nr, pl.n)
        M = 2.0 * pl.p.H
        drift = float(M @ rr[0] / M.sum())
        ang = rr[0] - drift
        other = np.concatenate([rr[1:].ravel(), r[self.n_plant:]])
        other_names = [nm for nm in self.names if not nm.startswith("delta_")]
        j = int(np.argmax(np.abs(other))) if other.size else 0
        mx = float(np.max(np.abs(other))) if other.size else 0.0
        st = Stationarity(settle_s=settle_s, max_rate=mx, max_angle_rate=float(np.max(np.abs(ang))),
                          common_drift=drift, max_speed_dev=float(np.max(np.abs(pl.X[1]))),
                          stationary=bool(mx < tol and np.max(np.abs(ang)) < tol),
                          worst_state=other_names[j] if other_names else "")
        return st

    # ---------------------------------------------------------------- Jacobian
    def jacobian(self, z0=None, rel_step=DEFAULT_REL_STEP):
        z0 = self.state() if z0 is None else np.asarray(z0, float)
        n = z0.size
        J = np.empty((n, n))
        for j in range(n):
            h = rel_step * max(1.0, abs(z0[j]))
            zp = z0.copy(); zp[j] += h
            zm = z0.copy(); zm[j] -= h
            J[:, j] = (self(zp) - self(zm)) / (2 * h)
        self.set_state(z0)
        return J

    def repeatability(self, z0=None):
        """max |F(z0) - F(z0)| over two calls: nonzero means hidden (unlinearizable) law state."""
        z0 = self.state() if z0 is None else z0
        a = self(z0)
        b = self(z0)
        self.set_state(z0)
        return float(np.max(np.abs(a - b)))


def reduce_frozen(J, names, tol=1e-9, unit_row_is=1.0):
    """Drop states whose row of J is the unit row (step map, ``unit_row_is=1``) or zero (continuous,
    ``unit_row_is=0``): they never change, so removing row and column is exact.  ``tol`` allows for
    the rounding of ``(z + h) - (z - h)`` (about eps |z| / h = 1e-10 for |z| ~ 5), far below any real
    coupling (the weakest physical entries are ~1e-4 per step)."""
    n = J.shape[0]
    keep = []
    frozen = []
    for i in range(n):
        row = J[i].copy()
        row[i] -= unit_row_is
        if np.max(np.abs(row)) <= tol:
            frozen.append(names[i])
        else:
            keep.append(i)
    keep = np.array(keep, dtype=int)
    return J[np.ix_(keep, keep)], tuple(names[i] for i in keep), frozen


def _pin_blas():
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")


def case_areas(grid):
    """The areas that name a case's inter-area modes: the 68-bus ``modal.AREAS`` (None), the case's own
    where it has two or more, else ``"coherency"`` (from its slow modes, ``grid_sim_node.modal``)."""
    if grid is None:
        return None
    return dict(grid.areas) if len(grid.areas or {}) >= 2 else "coherency"


def closed_loop_modes(controller="PSS", scenario="none", band=(0.1, 1.0), config: PlantConfig = PlantConfig(),
                      exchange_dt=0.01, settle=None, settle_tol=1e-5, freeze=True, rel_step=DEFAULT_REL_STEP,
                      em_share=0.4, significant=0.1, return_map=False, grid=None):
    """Modal analysis of the sampled closed loop.  ``settle``: seconds of base-case run before
    linearizing (LYP1/LYP2 shifted equilibrium), or None to linearize at the power-flow equilibrium.
    ``grid``: the case (default the 68-bus data file); its areas define the inter-area modes.

    Returns a ``ModalResult`` (with ``meta``: controller, timings, frozen states, stationarity);
    ``return_map=True`` returns ``(result, step_map, J_full)``."""
    _pin_blas()
    t0 = time.perf_counter()
    sm = StepMap(controller, scenario, config=config, exchange_dt=exchange_dt, freeze=freeze, grid=grid)
    t_build = time.perf_counter() - t0
    if settle:
        st = sm.settle(float(settle), tol=settle_tol)
    else:
        st = sm.check_stationary(settle_tol)
        sm.stationarity = st
    t1 = time.perf_counter()
    J = sm.jacobian(rel_step=rel_step)
    t_jac = time.perf_counter() - t1
    if not np.all(np.isfinite(J)):
        raise LinearizationError(f"controller {controller!r}: non-finite step-map Jacobian")
    Jr, names, frozen = reduce_frozen(J, sm.names, unit_row_is=1.0)
    t2 = time.perf_counter()
    meta = {"controller": controller if isinstance(controller, str) else list(controller),
            "scenario": sm.scenario.name, "method": "step-map central differences",
            "exchange_dt": sm.T, "rk4_dt": sm.plant.cfg.dt, "rel_step": rel_step,
            "governors": sm.plant.cfg.governors, "frozen_states": frozen,
            "frozen_laws": sm.frozen_laws, "ignored_events": sm.ignored_events,
            "stationarity": st.to_dict(), "repeatability": sm.repeatability()}
    meta["case"] = sm.sim.grid.name
    res = analyze(Jr, names, step=sm.T, band=band, em_share=em_share, significant=significant,
                  inertia=2.0 * sm.plant.p.H, meta=meta, areas=case_areas(grid))
    t3 = time.perf_counter()
    res.meta["timing_s"] = {"build": t_build, "jacobian": t_jac, "eigen_participation": t3 - t2,
                            "linearize_eigen_total": t3 - t1}
    if not st.stationary:
        res.meta["warning"] = (f"linearization point is not stationary (max rate {st.max_rate:.2e} at "
                               f"{st.worst_state}); use settle=")
    if return_map:
        return res, sm, J
    return res


# -------------------------------------------------------------------- continuous plant Jacobian
def plant_jacobian(plant, X=None, rel_step=DEFAULT_REL_STEP):
    """Central-difference Jacobian of ``plant.rhs`` (network eliminated, inputs held as set)."""
    X = plant.X if X is None else X
    x0 = np.asarray(X, float).reshape(-1)
    shape = plant.X.shape
    n = x0.size
    A = np.empty((n, n))
    for j in range(n):
        h = rel_step * max(1.0, abs(x0[j]))
        xp = x0.copy(); xp[j] += h
        xm = x0.copy(); xm[j] -= h
        A[:, j] = (plant.rhs(xp.reshape(shape)) - plant.rhs(xm.reshape(shape))).reshape(-1) / (2 * h)
    return A


def continuous_plant_modes(controller="AVR", scenario="none", band=(0.1, 1.0), config: PlantConfig = PlantConfig(),
                           em_share=0.4, significant=0.1):
    """Modes of the continuous plant ODE for the configurations realized inside the plant: 'AVR'
    (no PSS) and 'PSS' (analog PSS on the machines with TF data, G1-G12).  Cross-check of the
    step-map linearization."""
    from grid_sim_node.simulation import Simulation
    if controller not in ("AVR", "PSS"):
        raise ScenarioError(f"continuous plant Jacobian only for AVR or PSS (controllers inside the plant), "
                            f"not {controller!r}: use closed_loop_modes")
    _pin_blas()
    sim = Simulation(_scenario(scenario), config=config, tve_pct=0.0)
    pl = sim.plant
    if controller == "PSS":
        pl.set_pss(pl.pss_has_data)
    A = plant_jacobian(pl)
    Ar, names, frozen = reduce_frozen(A, pl.state_names, unit_row_is=0.0)
    return analyze(Ar, names, band=band, em_share=em_share, significant=significant, inertia=2.0 * pl.p.H,
                   meta={"controller": controller, "method": "continuous plant Jacobian",
                         "frozen_states": frozen})


# -------------------------------------------------------------------- mode tracking by continuation
def track_modes(law, scenario="none", config: PlantConfig = PlantConfig(), exchange_dt=0.01, band=(0.1, 1.0),
                ds0=0.05, ds_min=1.0 / 512, max_jump=0.4, rel_step=DEFAULT_REL_STEP, grid=None):
    """Follow the inter-area eigenvalues of the open loop while ``law`` is blended in (NOTES 6.1).

    ``lyap_controller_node.blend.BlendedLaw`` scales every machine's command from its AVR (s = 0) to
    the law (s = 1); at each s the step map is linearized at the power-flow equilibrium (LYP1/LYP2's
    shifted equilibrium is 1e-4 pu away, immaterial here) and each tracked eigenvalue moves to the
    nearest eigenvalue of the next s (greedy one-to-one assignment); a step whose largest jump
    exceeds ``max_jump`` 1/s is halved (down to ``ds_min``).  Laws with ``freeze()`` are frozen
    (LYPF2: gamma = gamma0).  ``grid``: the case (default the 68-bus data file), whose areas name the
    open-loop inter-area modes (:func:`case_areas`).  Returns ``{"law", "path": [(s, [lambda...]), ...], "final": [Mode
    dicts of the s = 1 eigenvalues reached], "start": [...]}``."""
    from lyap_controller_node.blend import BlendedLaw
    from lyap_controller_node.registry import make_law
    _pin_blas()
    sm = StepMap("AVR", scenario, config=config, exchange_dt=exchange_dt, freeze=False, grid=grid)
    z_plant = sm.plant.flat_state().copy()

    uncontrolled = set(sm.sim.grid.uncontrolled)       # keep their AVR, as in the closed loop

    def linearized(s):
        laws = []
        for c in sm.loop.ctx:
            inner = make_law("AVR" if c.gen in uncontrolled else law, c)
            if hasattr(inner, "freeze"):
                inner.freeze()
            laws.append(BlendedLaw(inner, s))
        sm.loop.laws = laws
        sm.names = tuple(sm.plant.state_names) + tuple(sm.loop.controller_state_names())
        sm.plant.set_flat_state(z_plant)
        J = sm.jacobian(sm.state(), rel_step=rel_step)
        if not np.all(np.isfinite(J)):
            raise LinearizationError(f"{law}: non-finite Jacobian at s = {s}")
        Jr, names, _ = reduce_frozen(J, sm.names, unit_row_is=1.0)
        return Jr, names

    def eig_lambda(Jr):
        from grid_sim_node.modal import step_to_continuous
        lam, _ = step_to_continuous(np.linalg.eigvals(Jr).astype(complex), sm.T)
        return lam[np.isfinite(lam) & (lam.imag > 0)]

    def assign(targets, lam):
        out, used = [None] * len(targets), set()
        pairs = sorted((abs(l - t), i, j) for i, t in enumerate(targets) for j, l in enumerate(lam))
        for d, i, j in pairs:
            if out[i] is None and j not in used:
                out[i] = lam[j]
                used.add(j)
        return out

    inertia = 2.0 * sm.plant.p.H
    J0, n0 = linearized(0.0)
    res0 = analyze(J0, n0, step=sm.T, band=band, inertia=inertia, areas=case_areas(grid))
    start = res0.inter_area_modes()
    cur = [m.eigenvalue for m in start]
    path = [(0.0, list(cur))]
    s, ds = 0.0, ds0
    while s < 1.0 - 1e-12:
        s_try = min(1.0, s + ds)
        Jr, names = linearized(s_try)
        nxt = assign(cur, eig_lambda(Jr))
        jump = max(abs(a - b) for a, b in zip(nxt, cur))
        if jump > max_jump and ds > ds_min:
            ds = max(ds / 2, ds_min)
            continue
        s, cur = s_try, nxt
        path.append((s, list(cur)))
        if jump < max_jump / 4:
            ds = min(ds * 2, ds0)
    res1 = analyze(Jr, names, step=sm.T, band=band, inertia=inertia, areas=case_areas(grid))
    final = []
    for lam in cur:
        m = min(res1.modes, key=lambda m: abs(m.eigenvalue - lam))
        final.append(m)
    return {"law": law, "path": path, "start": [m.to_dict() for m in start], "final": [m.to_dict() for m in final],
            "s0_modes_vs_continuous_avr": None}


def write_modes(res, out, fmax=2.0, top=5, plot=True) -> dict:
    """The ``lyapgrid modes`` document of a ModalResult: modes 0.1-``fmax`` Hz, Table I/II rows, the
    paper's Table I for a single law; writes ``out``/modes.json (with every eigenvalue) and the
    eigenvalue plot.  Returns the document (without the full eigenvalue list)."""
    import json
    from pathlib import Path

    from msgs_schema import jsonable
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    controller = res.meta["controller"]
    label = controller if isinstance(controller, str) else "mixed"
    doc = res.to_dict(0.1, fmax, top)
    doc["label"] = label
    doc["table"] = [{k: v for k, v in r.items() if k != "top_npf_short"} for r in res.table_rows(top)]
    if label in PAPER_TABLE_I:
        doc["paper_table_I"] = [{"damping_pct": z, "freq_hz": f} for z, f in PAPER_TABLE_I[label]]
    full = dict(doc, all_eigenvalues=res.all_eigenvalues_dict(), state_names=list(res.state_names))
    (out / "modes.json").write_text(json.dumps(full, indent=1, default=jsonable))
    doc["output"] = str(out / "modes.json")
    if plot:
        from lyapgrid.plots import eigen_plot
        doc["plot"] = str(eigen_plot(res, out / "eigenvalues.png", f"closed-loop eigenvalues, {label}"))
    return doc
