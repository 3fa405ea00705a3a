"""Decentralized DSE (issue 4): tracking through the bus-54 fault, sixth vs third order, TVE scaling,
bad data, covariance health, locality (no grid_sim_node import)."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dse_node import DSETuning, make_estimator, make_estimator_for_context, wrap_angle
from lyapgrid.dse_study import rmse, run_tracking
from machine_models import SIXTH_STATES
from machine_models.signals import LocalEstimate, LocalMeasurement

from grid_sim_node.plant import PlantConfig, exciter_params

# The estimator tests were calibrated on the paper's ideal exciter, and their subject is the filter: they
# run there.  Under the IEEE 421.5 ceilings (the default plant) the swings are larger and the gate rejects
# more frames: measured and bounded in test_estimates_under_the_exciter_ceilings (docs/dse.md).
IDEAL = PlantConfig(exciter=exciter_params("ideal"))


ROOT = Path(__file__).resolve().parents[1]

# Per-state RMSE bounds at 0.1 % TVE over 0-10 s of the fault54 case, all 16 machines, sixth order.
# Measured worst cases (docs/dse.md, all on G8, the machine nearest the fault, or G1/G9): delta 8.3e-3
# rad, omega 3.2e-4 pu, Ed 5.8e-3, Eq 4.9e-3, psi1d 7.0e-3, psi2q 7.9e-3 pu.  The bounds are about
# 1.5-2x those, and the speed RMSE must also stay under 10 % of each machine's own speed excursion
# (measured: at most 4.5 %), i.e. the estimate follows the swing rather than sitting at equilibrium.
BOUNDS_01 = {"delta": 1.5e-2, "omega": 6e-4, "Ed": 1.2e-2, "Eq": 1e-2, "psi1d": 1.5e-2, "psi2q": 1.5e-2}


@pytest.fixture(scope="module")
def fault54_01():
    return run_tracking(config=IDEAL, scenario="fault54", tve_pct=0.1, seed=1, duration=10.0)


def test_sixth_order_tracks_all_16_machines(fault54_01):
    r = fault54_01
    tab = rmse(r, "sixth")
    for g, row in tab.items():
        for s, v in row.items():
            assert v < BOUNDS_01[s], f"G{g} {s} RMSE {v:.2e} >= {BOUNDS_01[s]:.1e}"
    # the estimate follows the swing: error much smaller than the excursion of the true speed
    t = r["true"][:, :, 1]
    span = t.max(axis=0) - t.min(axis=0)
    w_rmse = np.array([tab[g]["omega"] for g in range(1, 17)])
    assert np.all(w_rmse < 0.1 * span)
    assert all(e.n_cov_repairs == 0 for e in r["estimators"]["sixth"])


def test_third_order_speed_error_clearly_larger_on_g13(fault54_01):
    r6 = rmse(fault54_01, "sixth")[13]["omega"]
    r3 = rmse(fault54_01, "third")[13]["omega"]
    assert r3 > 2.5 * r6, (r3, r6)


def test_rmse_grows_with_tve_and_is_reproducible():
    vals = []
    for tve in (1.0, 1.5, 2.0):
        r = run_tracking(config=IDEAL, scenario="fault54", tve_pct=tve, seed=0, duration=10.0, gens=[13], models=("sixth",))
        vals.append(rmse(r, "sixth")[13])
    for s in ("delta", "omega", "Eq", "psi1d", "psi2q"):
        assert vals[0][s] < vals[1][s] < vals[2][s], (s, [v[s] for v in vals])
    r = run_tracking(config=IDEAL, scenario="fault54", tve_pct=1.0, seed=0, duration=10.0, gens=[13], models=("sixth",))
    assert rmse(r, "sixth")[13] == vals[0]


def test_bad_data_rejected_and_counted():
    bad = {300: "I20", 350: "V20", 400: "nan"}

    def corrupt(k, g, V, I):
        kind = bad.get(k)
        if kind == "I20":
            return V, I * 1.2
        if kind == "V20":
            return V * 1.2, I
        if kind == "nan":
            return complex(float("nan"), 0.0), I
        return V, I

    clean = run_tracking(config=IDEAL, scenario="fault54", tve_pct=0.1, seed=3, duration=6.0, gens=[13], models=("sixth",))
    dirty = run_tracking(config=IDEAL, scenario="fault54", tve_pct=0.1, seed=3, duration=6.0, gens=[13], models=("sixth",),
                         corrupt=corrupt)
    ec, ed = clean["estimators"]["sixth"][0], dirty["estimators"]["sixth"][0]
    assert ed.n_nonfinite == 1 and ec.n_nonfinite == 0
    assert ed.n_rejected >= ec.n_rejected + 2
    assert ed.n_gate_released == ec.n_gate_released
    assert any("innovation gate" in e[2] for e in ed.events)
    # the estimate stays within its normal error band (the clean run's worst error after the fault)
    true, est_c, est_d = clean["true"][:, 12], clean["est"]["sixth"][:, 0], dirty["est"]["sixth"][:, 0]
    err_c = np.abs(est_c - true)
    err_c[:, 0] = np.abs(wrap_angle(est_c[:, 0] - true[:, 0]))
    err_d = np.abs(est_d - true)
    err_d[:, 0] = np.abs(wrap_angle(est_d[:, 0] - true[:, 0]))
    band = err_c[200:].max(axis=0)
    assert np.all(err_d[295:420].max(axis=0) <= band), (err_d[295:420].max(axis=0), band)
    assert np.all(np.isfinite(est_d))


def _ctx13():
    from lyapgrid.closed_loop import build_run
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.data import load_grid
    sim, loop = build_run(load_scenario("none", load_grid()), "PSS", config=IDEAL, states="true", tve_pct=0.1, seed=0)
    return sim, loop, loop.ctx[12]


def test_covariance_spd_and_repair():
    sim, loop, ctx = _ctx13()
    for model in ("sixth", "third"):
        e = make_estimator_for_context(ctx, model=model)
        rng = np.random.default_rng(0)
        for k in range(200):
            n = 1e-3 * (rng.normal(size=2) + 1j * rng.normal(size=2))
            est = e.update(LocalMeasurement(k, 0.01 * k, ctx.V0 * (1 + n[0]), ctx.I0 * (1 + n[1])), efd=ctx.Efd0)
            assert isinstance(est, LocalEstimate) and est.x.shape == (6,) and est.Tm is not None
            assert np.allclose(e.P, e.P.T)
            np.linalg.cholesky(e.P)
        assert e.n_cov_repairs == 0
        # a broken covariance is repaired (reset to P0) and the event logged
        e.P = -np.eye(e.n)
        e.update(LocalMeasurement(200, 2.0, ctx.V0, ctx.I0), efd=ctx.Efd0)
        assert e.n_cov_repairs == 1 and any("covariance reset" in ev[2] for ev in e.events)
        np.linalg.cholesky(e.P)


def test_steady_state_and_offset_start_converge():
    sim, loop, ctx = _ctx13()
    e = make_estimator(ctx, "sixth", tuning=DSETuning(tve_pct=0.1))
    est = e.update(LocalMeasurement(0, 0.0, ctx.V0, ctx.I0), efd=ctx.Efd0)
    x0 = np.array([ctx.eq[s] for s in SIXTH_STATES])
    # the power-flow start is an equilibrium: the first update moves it only by the second-order
    # (sigma-point) bias of the predicted measurement mean with P0
    assert np.max(np.abs(est.x - x0)) < 2e-4
    off = make_estimator(ctx, "sixth", tuning=DSETuning(tve_pct=0.1),
                         x0_offset=[0.05, 0.0, 0.02, 0.03, 0.03, 0.0, 0.0])
    for k in range(300):
        est = off.update(LocalMeasurement(k, 0.01 * k, ctx.V0, ctx.I0), efd=ctx.Efd0)
    assert abs(wrap_angle(est.delta - x0[0])) < 5e-3 and abs(est.Eq - x0[3]) < 5e-3


def test_angle_wrapping():
    sim, loop, ctx = _ctx13()
    x0 = make_estimator(ctx).x.copy()
    x0[0] += 4 * math.pi
    e = make_estimator(ctx, x0=x0)
    est = e.update(LocalMeasurement(0, 0.0, ctx.V0, ctx.I0), efd=ctx.Efd0)
    assert -math.pi < est.delta <= math.pi
    assert abs(wrap_angle(est.delta - ctx.eq["delta"])) < 1e-3
    assert abs(wrap_angle(3.5 * math.pi) + 0.5 * math.pi) < 1e-12


def test_tuning_validation():
    with pytest.raises(ValueError):
        DSETuning(hold_v="middle")
    with pytest.raises(ValueError):
        DSETuning(substeps=0)
    sim, loop, ctx = _ctx13()
    with pytest.raises(ValueError):
        make_estimator(ctx, model="fifth")
    with pytest.raises(ValueError):
        make_estimator(ctx, tuning=DSETuning(q_sixth=(1e-4,) * 6))


def test_estimator_never_imports_grid_sim_node():
    code = ("import sys, numpy as np\n"
            "from dse_node import make_estimator\n"
            "from machine_models import MachineParams\n"
            "from machine_models.signals import LocalMeasurement\n"
            "p = MachineParams(gen=13, bus=13, mva_base=200, xl=0.0075, ra=0.0, xd=0.148, xd1=0.0131,"
            " xd2=0.002, Td10=14.0, Td20=0.05, xq=0.1505, xq1=0.0221, xq2=0.002, Tq10=1.5, Tq20=0.035,"
            " H=496.0, D=0.0)\n"
            "e = make_estimator(p, V0=1.0 + 0.1j, I0=30 - 5j)\n"
            "e.update(LocalMeasurement(0, 0.0, 1.0 + 0.1j, 30 - 5j), efd=2.0)\n"
            "assert not any(m.startswith('grid_sim_node') for m in sys.modules), 'grid_sim_node imported'\n"
            "assert not any(m.startswith('lyapgrid') for m in sys.modules), 'lyapgrid imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
    import re
    sim_pat = re.compile(r"^\s*(from|import)\s+grid_sim_node\b", re.M)
    cli_pat = re.compile(r"^\s*(from|import)\s+lyapgrid\b", re.M)
    for f in (ROOT / "dse_node").glob("*.py"):
        src = f.read_text()
        assert not sim_pat.search(src), f"{f} imports the simulator"
        assert not cli_pat.search(src), f"{f} imports lyapgrid"     # the node runs on ros_runtime


def test_closed_loop_runs_on_estimates():
    from lyapgrid.closed_loop import build_run
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.data import load_grid
    sim, loop = build_run(load_scenario("fault54", load_grid()), "PSS", config=IDEAL, states="estimated", tve_pct=0.1, seed=0)
    sim.run(1.5, loop, record=False)
    assert len(loop.estimates_log) == 150 and loop.estimates_log[0].shape == (16, 6)
    X = sim.plant.X
    err = loop.estimates_log[-1][:, 1] - X[1]
    assert np.max(np.abs(err)) < 2e-3


# ---------------------------------------------------------------------------------------------------
# UKFBank: the 16 per-generator filters stepped as stacked arrays (dse_node/bank.py)

@pytest.fixture(scope="module")
def fault54_frames():
    """3 s of fault54 frames (PSS on true states, 1 % TVE so that the gate works), with the contexts."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54", load_grid()), "PSS", config=IDEAL, states="true", tve_pct=1.0, seed=4)
    frames = []
    for _ in range(300):
        fr = sim.frame()
        frames.append([fr.step, fr.t, fr.V.copy(), fr.I.copy(), sim.plant.efd(sim.plant.X).copy()])
        sim.apply(loop(fr, sim))
        sim.advance()
    return loop.ctx, frames


def _stress(ctx, frames):
    """Frames with bad data on some generators, and one generator turned so that its angle crosses +-pi.

    G2: +30 % current outlier at 1.5 s and 2.2 s (gate rejections); G5: NaN voltage at 0.5 s and 1.05 s
    (during the fault), inf current at 2.5 s; G6: NaN field voltage at 1.3 s; G1: its phasors rotated by
    phi = pi - delta0 - 0.01 (the same physics in a turned frame), so that delta passes pi in the first swing.
    """
    phi = math.pi - ctx[0].eq["delta"] - 0.01
    rot = complex(math.cos(phi), math.sin(phi))
    out = []
    for k, t, V, I, e in frames:
        V, I, e = V.copy(), I.copy(), e.copy()
        V[0] *= rot
        I[0] *= rot
        if k in (150, 220):
            I[1] *= 1.3
        if k in (50, 105):
            V[4] = complex(float("nan"), 0.0)
        if k == 250:
            I[4] = complex(float("inf"), 0.0)
        if k == 130:
            e[5] = float("nan")
        out.append((k, t, V, I, e))
    return out, phi


def _filters(ctx, model, phi):
    from dataclasses import replace
    tun = replace(DSETuning(), tve_pct=1.0)
    ests = []
    for i, c in enumerate(ctx):
        e = make_estimator(c, model=model, tuning=tun)
        if i == 0:
            x0 = e.x.copy()
            x0[0] += phi
            e = make_estimator(c, model=model, tuning=tun, x0=x0)
        ests.append(e)
    return ests


@pytest.mark.parametrize("model", ["sixth", "third"])
def test_bank_reproduces_16_local_ukfs(fault54_frames, model):
    from dse_node import UKFBank
    ctx, frames = fault54_frames
    frames, phi = _stress(ctx, frames)
    ref = _filters(ctx, model, phi)
    bank = UKFBank(_filters(ctx, model, phi))
    worst = 0.0
    wraps = 0
    prev = None
    for k, t, V, I, e in frames:
        if k == 200:         # a broken covariance in both: repaired (reset to P0) identically
            ref[8].P = -np.eye(ref[8].n)
            bank.P[8] = -np.eye(bank.n)
        if model == "sixth" and k > 0:
            # the applied field voltage at the start of the interval: a command step after the last frame
            es = e_prev + 0.5 * math.sin(0.1 * k)
            if k == 170:
                es[3] = float("nan")       # not available: the previous frame's Efd is used
        else:
            es = None
        r = [ref[i].update(LocalMeasurement(k, t, complex(V[i]), complex(I[i])), efd=float(e[i]),
                           efd_start=None if es is None else float(es[i])) for i in range(16)]
        b = bank.estimates(k, t, V, I, e, es)
        e_prev = e
        xr = np.array([q.x for q in r])
        xb = np.array([q.x for q in b])
        d = np.abs(xr - xb)
        d[:, 0] = np.abs(wrap_angle(xr[:, 0] - xb[:, 0]))
        worst = max(worst, float(d.max()))
        assert [q.valid for q in r] == [q.valid for q in b]
        assert np.allclose([q.Tm for q in r], [q.Tm for q in b], rtol=0, atol=1e-9)
        assert all(q.step == k and q.t == t for q in b)
        if prev is not None and abs(xb[0, 0] - prev) > math.pi:
            wraps += 1
        prev = xb[0, 0]
    assert worst < 1e-9, worst
    assert wraps >= 1, "G1's angle should have crossed +-pi"
    for f, g in zip(ref, bank.filters):
        assert f.counters == g.counters
        assert f.consecutive_rejects == g.consecutive_rejects
        assert [ev[2] for ev in f.events] == [ev[2] for ev in g.events]
        assert np.max(np.abs(f.P - g.P)) < 1e-12
    # the stress actually exercised every path
    assert bank.filters[1].n_rejected >= 2 and bank.filters[4].n_nonfinite == 3
    assert bank.filters[8].n_cov_repairs == 1
    assert sum(f.n_gate_released for f in bank.filters) > 0
    assert sum(f.n_rejected for f in bank.filters) > 10


def test_bank_members_are_independent(fault54_frames):
    """Decentralization: disturbing generator j's inputs (V, I, Efd: noise, outliers, NaN) leaves every
    other generator's estimate bit-for-bit unchanged."""
    from dse_node import make_bank
    ctx, frames = fault54_frames
    j = 6
    rng = np.random.default_rng(7)
    a, b = make_bank(ctx, tuning=DSETuning(tve_pct=1.0)), make_bank(ctx, tuning=DSETuning(tve_pct=1.0))
    differs = False
    for k, t, V, I, e in frames[:200]:
        V2, I2, e2 = V.copy(), I.copy(), e.copy()
        V2[j] *= 1 + 0.05 * rng.normal()
        I2[j] *= 1 + 0.05 * rng.normal()
        e2[j] += rng.normal()
        if k % 37 == 0:
            V2[j] = complex(float("nan"), 1.0)
        if k % 41 == 0:
            e2[j] = float("inf")
        if k == 120:
            b.P[j] = -np.eye(b.n)            # j's covariance broken (and repaired) in one bank only
        xa, va, ta = a.update(k, t, V, I, e)
        xb, vb, tb = b.update(k, t, V2, I2, e2)
        others = np.arange(16) != j
        assert np.array_equal(xa[others], xb[others])
        assert np.array_equal(a.P[others], b.P[others])
        assert np.array_equal(va[others], vb[others]) and np.array_equal(ta[others], tb[others])
        differs |= not np.array_equal(xa[j], xb[j])
    assert differs
    assert b.filters[j].n_nonfinite > 0 and b.filters[j].n_rejected > a.filters[j].n_rejected
    assert b.filters[j].n_cov_repairs == 1 and a.filters[j].n_cov_repairs == 0
    for i in range(16):
        if i != j:
            assert a.filters[i].counters == b.filters[i].counters


def test_closed_loop_bank_equals_per_generator_filters():
    """The default estimated-state loop (bank) and the custom-factory loop (16 LocalUKF) give the same run."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    from lyapgrid.closed_loop import ClosedLoop
    from dse_node import LocalUKF, UKFBank
    logs = []
    for factory in (None, make_estimator_for_context):
        sim = Simulation(load_scenario("fault54", load_grid()), config=IDEAL, tve_pct=0.1, seed=0)
        loop = ClosedLoop(sim, "PSS", states="estimated", estimator_factory=factory)
        if factory is None:
            assert isinstance(loop.bank, UKFBank) and len(loop.estimators) == 16
        else:
            assert loop.bank is None and all(isinstance(e, LocalUKF) for e in loop.estimators)
        sim.run(1.5, loop, record=False)
        logs.append((np.array(loop.estimates_log), sim.plant.X.copy(), [e.counters for e in loop.estimators]))
    (la, Xa, ca), (lb, Xb, cb) = logs
    assert la.shape == (150, 16, 6)
    assert np.max(np.abs(la - lb)) < 1e-9
    assert np.max(np.abs(Xa - Xb)) < 1e-9
    assert ca == cb


def test_efd_start_is_the_hold_start():
    """efd_start replaces the previous frame's Efd as the start of the hold; equal values give equal results."""
    sim, loop, ctx = _ctx13()
    a, b, c = (make_estimator_for_context(ctx) for _ in range(3))
    held = []
    pred = c.predict
    c.predict = lambda dt, V, efd: held.append(efd) or pred(dt, V, efd)
    E0 = ctx.Efd0
    for k in range(50):
        m = LocalMeasurement(k, 0.01 * k, ctx.V0, ctx.I0)
        ea = a.update(m, efd=E0 + 0.01 * k)
        eb = b.update(m, efd=E0 + 0.01 * k, efd_start=E0 + 0.01 * (k - 1) if k else None)
        c.update(m, efd=E0 + 0.01 * k, efd_start=E0 + 0.01 * k + 1.0 if k else float("nan"))
        assert np.array_equal(ea.x, eb.x) and np.array_equal(a.P, b.P)
    assert held[0] == 0.5 * (E0 + E0)                       # NaN start: the previous Efd (here the initial one)
    assert all(h == 0.5 * ((E0 + 0.01 * k) + (E0 + 0.01 * k + 1.0)) for k, h in enumerate(held) if k)


def test_lypf2_on_estimates_keeps_synchronism():
    """LYPF2 (omega in rad/s) steps Vss, which moves Efd by up to ~14 pu per frame on G11 (KA = 200); with
    only the pre-command Efd samples the estimator's held Efd was off by half of each step, G11's estimate
    diverged and the run lost synchronism at 1.52 s.  With the applied Efd at both ends of each interval
    (the closed loop's efd_start) it keeps synchronism."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    from lyap_controller_node.lypf2 import LYPF2Law
    from lyapgrid.closed_loop import ClosedLoop

    class PreCommandEfdOnly:           # the estimator as it was: update(meas, efd) without efd_start
        def __init__(self, ctx):
            self.e = make_estimator_for_context(ctx)

        def update(self, meas, efd):
            return self.e.update(meas, efd=efd)

    sim = Simulation(load_scenario("fault54", load_grid()), config=IDEAL, tve_pct=0.1, seed=0)
    loop = ClosedLoop(sim, "LYPF2", states="estimated")
    loop.laws = [LYPF2Law(c, omega_unit="rad/s") for c in loop.ctx]
    sim.run(2.5, loop, record=False)
    assert sim.in_synchronism and sim.max_angle_sep_deg < 90
    err = loop.estimates_log[-1][:, 1] - sim.plant.X[1]
    assert np.max(np.abs(err)) < 2e-3
    # (the law-independent check of the Efd handling is the square-wave test below: whether LYPF2 with
    # the pre-command Efd estimator loses synchronism depends on the law's own conditioning)


class _SquareWaveVss:
    """A test law: Vss = +-a, switching every ``period`` frames, whatever the estimate (so the plant
    trajectory is the same for any estimator); with KA = 200 each switch steps Efd by 400 a at a frame."""
    name = "square"
    state_names = ()

    def __init__(self, ctx, a=0.02, period=10):
        self.ctx, self.a, self.period = ctx, a, period

    def step(self, meas, est):
        from machine_models.signals import LocalCommand
        v = self.a if (meas.step // self.period) % 2 == 0 else -self.a
        return LocalCommand(step=meas.step, mode="vss", value=v, law=self.name)

    def get_state(self):
        return np.zeros(0)


def test_efd_command_steps_are_no_model_error():
    """Efd steps at frame instants (a Vss square wave: 8 pu Efd steps every 0.1 s on every machine): with
    the applied Efd at both ends of each interval the estimates stay as good as without steps; with only
    the pre-command samples (the estimator before efd_start) E'q and the speed are clearly worse."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    from lyapgrid.closed_loop import ClosedLoop

    class PreCommandEfdOnly:
        def __init__(self, ctx):
            self.e = make_estimator_for_context(ctx)

        def update(self, meas, efd):
            return self.e.update(meas, efd=efd)

    rows = None
    res = {}
    for name, factory in (("applied", None), ("pre-command", PreCommandEfdOnly)):
        sim = Simulation(load_scenario("none", load_grid()), config=IDEAL, tve_pct=0.1, seed=0)
        loop = ClosedLoop(sim, "AVR", states="estimated", estimator_factory=factory)
        loop.laws = [_SquareWaveVss(c) for c in loop.ctx]
        rows = [sim.plant.row[s] for s in SIXTH_STATES]
        true = []
        for _ in range(200):
            fr = sim.frame()
            true.append(sim.plant.X[rows].T.copy())
            sim.apply(loop(fr, sim))
            sim.advance()
        err = np.array(loop.estimates_log) - np.array(true)
        res[name] = np.sqrt(np.mean(err[50:] ** 2, axis=0))          # (16, 6) RMSE after 0.5 s
    a, p = res["applied"], res["pre-command"]
    # measured: E'q ratio 0.03-0.31 (G11 0.71), median 0.15; speed ratio 0.34-0.75, median 0.5
    assert np.all(a[:, 3] < 0.8 * p[:, 3]), (a[:, 3], p[:, 3])        # E'q better on every machine,
    assert np.median(a[:, 3] / p[:, 3]) < 0.3                          # several times on most
    assert np.all(a[:, 1] < p[:, 1]) and np.median(a[:, 1] / p[:, 1]) < 0.6     # and the speed


@pytest.mark.parametrize("variant", [
    dict(sigma="merwe", alpha=0.5, beta=2.0, kappa=0.0, hold_v="mean", hold_efd="start"),
    dict(sigma="julier", kappa=1.0, gate_alpha=None, update_first=False, substeps=3, hold_v="start"),
])
def test_bank_reproduces_local_ukfs_other_tunings(fault54_frames, variant):
    """Merwe sigma points (filterpy's weights, negative centre weight), other holds, no gate, more substeps."""
    from dataclasses import replace
    from dse_node import UKFBank
    ctx, frames = fault54_frames
    tun = replace(DSETuning(tve_pct=1.0), **variant)
    ref = [make_estimator(c, tuning=tun) for c in ctx]
    bank = UKFBank([make_estimator(c, tuning=tun) for c in ctx])
    assert np.array_equal(bank.Wm, ref[0].points.Wm) and np.array_equal(bank.Wc, ref[0].points.Wc)
    for k, t, V, I, e in frames[80:200]:
        r = np.array([ref[i].update(LocalMeasurement(k, t, complex(V[i]), complex(I[i])), efd=float(e[i])).x
                      for i in range(16)])
        x6, valid, tm = bank.update(k, t, V, I, e)
        d = np.abs(r - x6)
        d[:, 0] = np.abs(wrap_angle(r[:, 0] - x6[:, 0]))
        assert d.max() < 1e-9, (k, d.max())
    assert [f.counters for f in ref] == [g.counters for g in bank.filters]


def test_closed_loop_filters_know_the_pmu_tve():
    """The default closed loop tells each filter its PMU's TVE class; told 0.1 % on 1 % frames the gate
    rejected ~70 % of all frames (measured: 11263 of 16000 in 10 s of fault54)."""
    from lyapgrid.closed_loop import build_run
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.data import load_grid
    sim, loop = build_run(load_scenario("fault54", load_grid()), "PSS", config=IDEAL, states="estimated", tve_pct=1.0, seed=0)
    sim.run(2.0, loop, record=False)
    assert all(t.tve_pct == 1.0 for t in loop.bank.tunings)
    assert loop.bank.n_rejected.sum() < 0.05 * 16 * 200
    assert np.all(np.abs(loop.estimates_log[-1][:, 1] - sim.plant.X[1]) < 2e-3)


@pytest.mark.parametrize("model", ["sixth", "third"])
def test_bank_general_path_with_armature_resistance(fault54_frames, model):
    """Members with Ra != 0 (the Ra terms of machine_models' stator functions in the bank's kernels)."""
    from dataclasses import replace
    from dse_node import UKFBank
    ctx, frames = fault54_frames
    gens = [0, 5, 12]
    def build():
        return [make_estimator(replace(ctx[i].machine, ra=0.001 * (j + 1) * ctx[i].machine.xd2 / 0.002),
                               model=model, tuning=DSETuning(tve_pct=1.0), V0=ctx[i].V0, I0=ctx[i].I0, Ts=0.01)
                for j, i in enumerate(gens)]
    ref, bank = build(), UKFBank(build())
    assert np.all(bank.batch.C[:, 4 if model == "sixth" else 0] > 0)       # Ra of every member
    for k, t, V, I, e in frames[:150]:
        r = np.array([f.update(LocalMeasurement(k, t, complex(V[i]), complex(I[i])), efd=float(e[i])).x
                      for f, i in zip(ref, gens)])
        x6, valid, tm = bank.update(k, t, V[gens], I[gens], e[gens])
        d = np.abs(r - x6)
        d[:, 0] = np.abs(wrap_angle(r[:, 0] - x6[:, 0]))
        assert d.max() < 1e-9, (k, d.max())
    assert [f.counters for f in ref] == [g.counters for g in bank.filters]


def test_estimates_under_the_exciter_ceilings():
    """The default plant (IEEE 421.5 ceilings): the PSS loop on estimates at 1 % TVE through the bus-54
    fault.  The swings are larger than with the ideal exciter, so the innovation gate rejects more frames
    (measured 330 of 3200 here, against < 160 with the ideal exciter): bounded at 15 %, and the speed
    estimates converge as before."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54", load_grid()), "PSS", states="estimated", tve_pct=1.0, seed=0)
    assert sim.plant.ex.limits
    sim.run(2.0, loop)
    assert loop.bank.n_rejected.sum() < 0.15 * 16 * 200
    assert np.all(np.abs(loop.estimates_log[-1][:, 1] - sim.plant.X[1]) < 2e-3)


def test_sigma_point_weights_equal_filterpy():
    """dse_node.sigma's weights and scale are filterpy's, for both sets and the tunings in use (filterpy
    is the yardstick; importing it at run time would import scipy.stats on every start)."""
    from filterpy.kalman import JulierSigmaPoints, MerweScaledSigmaPoints
    from dse_node.sigma import Julier, MerweScaled
    for n in (3, 6, 15):
        for alpha, beta, kappa in ((1e-3, 2.0, 0.0), (0.5, 2.0, 3.0 - n), (1.0, 0.0, 1.0)):
            ours, ref = MerweScaled(n, alpha, beta, kappa), MerweScaledSigmaPoints(n, alpha, beta, kappa)
            assert np.allclose(ours.Wm, ref.Wm, rtol=1e-15, atol=0) and np.allclose(ours.Wc, ref.Wc, rtol=1e-15, atol=0)
            lam = alpha ** 2 * (n + kappa) - n
            assert ours.c == pytest.approx(lam + n, rel=1e-15)
        for kappa in (0.0, 1.0, 3.0 - n):
            ours, ref = Julier(n, kappa), JulierSigmaPoints(n, kappa)
            assert np.allclose(ours.Wm, ref.Wm, rtol=1e-15, atol=0) and np.allclose(ours.Wc, ref.Wc, rtol=1e-15, atol=0)
    import subprocess, sys
    r = subprocess.run([sys.executable, "-c", "import sys, dse_node, dse_node.ukf, dse_node.bank; "
                        "print('filterpy' in sys.modules, 'scipy.stats' in sys.modules)"],
                       capture_output=True, text=True, check=True)
    assert r.stdout.split() == ["False", "False"], r.stdout
