"""Controller laws (issue 5): each law on its own design model, the switches, and the closed loop.

Design-model tests drive one law on a single machine - infinite bus (SMIB) built from
``machine_models``: the machine is G9 at its power-flow operating point (V0, I0), connected through
x_e = 0.1 pu to the infinite source E_b = V0 - j x_e I0, so the SMIB equilibrium is exactly the
68-bus one.  LYP1/LYP2 run on the third-order model (A11)-(A13) with the printed x'q (their
design model, NOTES 1.3/4.1), LYPF1 on the sixth-order Model 2.2; the law sees only the terminal
phasors and the true states, like in the closed loop.  The closed-loop tests use the 68-bus system.
Design-model tests see the paper's ideal exciter (their subject is the law inside the limits, where it
must be exactly the paper's); the exciter's ceiling has its own tests ("Under the ceiling").
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from machine_models import OMEGA_S
from machine_models.signals import LocalEstimate, LocalMeasurement
from machine_models.sixth_order import emf_network, sixth_order_rhs

ROOT = Path(__file__).resolve().parents[1]
LYAP = ("LYP1", "LYP2", "LYPF1", "LYPF2")


# --------------------------------------------------------------------------- design models
def _context(gen=9, Ts=0.01, exciter="ideal"):
    from grid_sim_node.plant import PlantConfig, exciter_params
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    from lyapgrid.closed_loop import local_contexts
    sim = Simulation(load_scenario("none"), tve_pct=0.0, exchange_dt=Ts,
                     config=PlantConfig(exciter=exciter_params(exciter)))
    return local_contexts(sim)[gen - 1]


@pytest.fixture(scope="module")
def ctx9():
    return _context(9)


@pytest.fixture(scope="module")
def contexts():
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    from lyapgrid.closed_loop import local_contexts
    return local_contexts(Simulation(load_scenario("none"), tve_pct=0.0))


class SMIB3:
    """Third-order flux-decay model, printed x'q: Vd = -x'q Iq, Vq = E'q + x'd Id, behind x_e."""

    def __init__(self, ctx, xe=0.1):
        p = self.p = ctx.machine
        self.xe = xe
        V0, I0 = ctx.V0, ctx.I0
        self.Eb = V0 - 1j * xe * I0
        d0 = np.angle(V0 + 1j * p.xq1 * I0)          # Im((V + j x'q I) e^{-j delta}) = Vd + x'q Iq = 0
        Ir, Vr = I0 * np.exp(-1j * d0), V0 * np.exp(-1j * d0)
        Eq0 = Vr.real - p.xd1 * Ir.imag
        self.x0 = np.array([d0, 0.0, Eq0])
        self.Tm = (V0 * np.conj(I0)).real
        self.Efd0 = Eq0 - (p.xd - p.xd1) * Ir.imag

    def alg(self, x):
        p, xe = self.p, self.xe
        Ebr = self.Eb * np.exp(-1j * x[0])
        Iq = -Ebr.imag / (xe + p.xq1)
        Id = (Ebr.real - x[2]) / (p.xd1 + xe)
        Vq, Vd = x[2] + p.xd1 * Id, -p.xq1 * Iq
        e = np.exp(1j * x[0])
        return (Vq + 1j * Vd) * e, (Iq + 1j * Id) * e, Id, Iq

    def rhs(self, x, efd):
        p = self.p
        V, I, Id, Iq = self.alg(x)
        Pe = (V * np.conj(I)).real
        return np.array([OMEGA_S * x[1], (self.Tm - Pe) / (2 * p.H),
                         (efd - x[2] + (p.xd - p.xd1) * Id) / p.Td10])

    def estimate(self, x, k, t):
        return LocalEstimate(k, t, np.array([x[0], x[1], 0.0, x[2], 0.0, 0.0]), True, self.Tm)


class SMIB6:
    """Sixth-order Model 2.2 (the plant's equations) behind x_e."""

    def __init__(self, ctx, xe=0.1):
        self.p = ctx.machine
        self.xe = xe
        self.Eb = ctx.V0 - 1j * xe * ctx.I0
        e = ctx.eq
        self.x0 = np.array([e["delta"], 0.0, e["Ed"], e["Eq"], e["psi1d"], e["psi2q"]])
        self.Tm, self.Efd0 = e["Te"], e["Efd"]

    def alg(self, x):
        p = self.p
        E = emf_network(p, x[0], x[2], x[3], x[4], x[5])
        I = (E - self.Eb) / (p.ra + 1j * (p.xd2 + self.xe))
        V = self.Eb + 1j * self.xe * I
        Ir = I * np.exp(-1j * x[0])
        return V, I, Ir.imag, Ir.real

    def rhs(self, x, efd):
        V, I, Id, Iq = self.alg(x)
        Te = (V * np.conj(I)).real
        return np.array(sixth_order_rhs(self.p, x[1], x[2], x[3], x[4], x[5], Id, Iq, efd, self.Tm, Te))

    def estimate(self, x, k, t):
        return LocalEstimate(k, t, x.copy(), True, self.Tm)


def simulate(m, law, x, Ts, T, n_sub=4):
    """Sampled loop: frame -> law.step -> Efd held over Ts (RK4 sub-steps)."""
    rec = []
    k = 0
    while k * Ts < T - 1e-12:
        V, I, _, _ = m.alg(x)
        cmd = law.step(LocalMeasurement(k, k * Ts, complex(V), complex(I)), m.estimate(x, k, k * Ts))
        assert cmd.mode == "efd" and not cmd.fallback
        efd = cmd.value
        rec.append(dict(t=k * Ts, x=x.copy(), Vt=abs(V), efd=efd, last=dict(law.last), z=law.get_state()))
        h = Ts / n_sub
        for _ in range(n_sub):
            k1 = m.rhs(x, efd)
            k2 = m.rhs(x + h / 2 * k1, efd)
            k3 = m.rhs(x + h / 2 * k2, efd)
            k4 = m.rhs(x + h * k3, efd)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        k += 1
    return rec


def _dvt_tracking_error(name, ctx9, Ts, N):
    from lyap_controller_node.conditioning import RAW
    from lyap_controller_node.lyp1 import LYP1Law
    from lyap_controller_node.lypf1 import LYPF1Law
    ctx = dataclasses.replace(ctx9, Ts=Ts)
    if name == "LYP1":
        # P: the design model's own Eq; RAW: the third-order plant's terminal voltage is not the
        # sixth-order stator equation of the default model-voltage signal (conditioning.py)
        m, law = SMIB3(ctx), LYP1Law(ctx, eq_choice="P", N=N, signals=RAW)
    else:
        m, law = SMIB6(ctx), LYPF1Law(ctx, N=N)
    x = m.x0.copy()
    assert np.max(np.abs(m.rhs(x, m.Efd0))) < 1e-12          # the SMIB is at equilibrium
    _, _, Id, Iq = m.alg(x)
    law.set_state([Id, Iq, 0.0])                             # derivative filters at rest, no anti-windup deficit
    x[0] += 0.05                                             # rotor-angle step of 0.05 rad
    rec = simulate(m, law, x, Ts, 0.5)
    t = np.array([r["t"] for r in rec])
    Vt = np.array([r["Vt"] for r in rec])
    v = np.array([r["last"]["v"] for r in rec])
    dVt = np.diff(Vt) / Ts                                   # dVt/dt over each held interval
    sel = t[:-1] > 0.02                                      # after the filter start-up (1/N << 20 ms)
    err = dVt[sel] - v[:-1][sel]
    return float(np.sqrt(np.mean(err ** 2)) / np.sqrt(np.mean(v[:-1][sel] ** 2))), float(np.abs(v[:-1][sel]).max())


@pytest.mark.parametrize("name", ["LYP1", "LYPF1"])
def test_feedback_linearization_makes_dvt_dt_follow_v(name, ctx9):
    """LYP1 (third-order) and LYPF1 (sixth-order) enforce dVt/dt = v on their design model; the
    residual comes from the sampling and the derivative filter and vanishes as Ts -> 0."""
    e1, vmax = _dvt_tracking_error(name, ctx9, 1e-3, 2000.0)
    e2, _ = _dvt_tracking_error(name, ctx9, 2.5e-4, 8000.0)
    assert vmax > 0.1                                        # a real excursion of v (pu/s)
    assert e1 < 0.06, e1
    assert e2 < 0.012, e2
    assert e2 < 0.35 * e1                                    # converges with the step: no model error


def test_lyp2_errors_decay_and_estimates_stay_bounded(ctx9):
    from lyap_controller_node.conditioning import RAW
    from lyap_controller_node.lyp2 import LYP2Law
    for gain in ("nominal", "measured"):
        m, law = SMIB3(ctx9), LYP2Law(ctx9, eq_choice="P", input_gain=gain, signals=RAW)
        x = m.x0.copy()
        x[0] += 0.1
        rec = simulate(m, law, x, ctx9.Ts, 6.0)
        z = np.array([[r["last"][k] for k in ("z1", "z2", "z3")] for r in rec])
        nz = np.linalg.norm(z, axis=1)
        assert nz[0] > 1.0
        assert nz[300] < 1e-4 * nz[0] and nz[-1] < 1e-8 * nz[0], (gain, nz[300], nz[-1])
        st = np.array([r["z"] for r in rec])
        assert np.all(np.isfinite(st))
        theta, beta = st[:, :2], st[:, 2:5]
        assert np.max(np.abs(theta - law.theta_star)) < 0.1 * np.max(np.abs(law.theta_star))
        assert np.all(beta >= 0) and np.max(beta) < 1.0
        # absolute angle pinned to the law's delta0 (x1 -> 0; delta0 is the plant's sixth-order angle)
        assert abs(rec[-1]["x"][0] - law.delta0) < 1e-8 and abs(rec[-1]["x"][1]) < 1e-10
        # the adaptive laws really run: the estimates moved, and without them the run is another one
        assert np.max(np.abs(theta[-1] - law.theta_star)) > 1e-4 and np.max(beta[-1]) > 1e-4
        m0, frozen = SMIB3(ctx9), LYP2Law(ctx9, eq_choice="P", input_gain=gain, signals=RAW, adapt_gain=0.0)
        rec0 = simulate(m0, frozen, x, ctx9.Ts, 1.0)
        assert np.all(np.array([r["z"] for r in rec0])[:, :5] == np.array([*frozen.theta_star, 0, 0, 0]))
        assert max(abs(a["efd"] - b["efd"]) for a, b in zip(rec, rec0)) > 1e-3


def test_lyp2_theta_star_and_error_dynamics(ctx9):
    """theta* makes z3' exact on the nominal model; the error system matrix is Hurwitz."""
    from lyap_controller_node.lyp2 import LYP2Law
    law = LYP2Law(ctx9)
    q1, q2, q3, a2 = law.q1, law.q2, law.q3, law.a2
    A = np.array([[-q1, 1, 0], [-1, -q2, a2], [0, -a2, -q3]])
    assert np.max(np.linalg.eigvals(A).real) < -4.9
    # -du2/dt along x1' = x2, x2' = a2 x3 equals theta*' [x2, x3]
    rng = np.random.default_rng(1)
    for _ in range(5):
        x1, x2, x3 = rng.standard_normal(3)
        u2 = lambda a, b: law.errors(a, b, 0.0)[3]
        h = 1e-6
        du2 = ((u2(x1 + h * x2, x2 + h * a2 * x3) - u2(x1 - h * x2, x2 - h * a2 * x3)) / (2 * h))
        assert abs(-du2 - law.theta_star @ [x2, x3]) < 1e-6


def test_lypf2_hjb_residual_decreases_while_adapting(ctx9):
    from lyap_controller_node.lypf2 import LYPF2Law
    law = LYPF2Law(ctx9)
    e0, _, _ = law.hjb_residual(np.zeros(7), ctx9.V0, law.gamma0)
    assert abs(e0) < 1e-12                                   # equilibrium: no residual
    rng = np.random.default_rng(0)
    # a post-disturbance-sized deviation: 0.1 rad, 1e-3 pu slip, 0.05 pu fluxes and Vr (law units)
    xt = np.array([0.1, 1e-3, 0.05, 0.05, 0.05, 0.05, 0.05]) * rng.standard_normal(7)
    g, es = law.gamma0.copy(), []
    for _ in range(300):
        g, e = law.adapt_step(g, xt, ctx9.V0)
        es.append(abs(e))
    es = np.array(es)
    assert np.all(np.diff(es) <= 1e-15)                      # monotone along the adaptation
    assert es[-1] < 0.1 * es[0]
    assert np.linalg.norm(g) <= law.gamma_max
    # the LQR initialization solves the HJB of the linearization: residual is higher order in x~
    small = [abs(law.hjb_residual(s * xt, ctx9.V0, law.gamma0)[0]) for s in (0.01, 0.02)]
    assert small[1] / small[0] > 6.0                          # ~ cubic, not quadratic


# --------------------------------------------------------------------------- filters and switches
def test_derivative_filter_is_N_s_over_s_plus_N():
    from lyap_controller_node.filters import deriv_step
    N, Ts = 100.0, 1e-4
    for w in (1.0, 10.0, 100.0, 300.0):
        t = np.arange(0, 12 * 2 * np.pi / w + 0.2, Ts)
        xf, y = 0.0, np.empty_like(t)
        for k, tk in enumerate(t):
            xf, y[k] = deriv_step(xf, math.sin(w * tk), N, Ts)
        m = t > t[-1] - 4 * 2 * np.pi / w                      # steady state: last four periods
        c = np.exp(-1j * w * t[m])
        resp = 2 * np.mean(y[m] * c) / (2 * np.mean(np.sin(w * t[m]) * c))
        H = N * 1j * w / (1j * w + N)
        assert abs(resp - H) / abs(H) < 0.02, (w, resp, H)
    xf = 0.0
    for _ in range(2000):                                    # constant input: output 0
        xf, y0 = deriv_step(xf, 3.0, N, 0.01)
    assert abs(y0) < 1e-12
    xf = 0.0
    for k in range(2000):                                    # ramp 0.7 t: output the slope
        xf, yr = deriv_step(xf, 0.7 * k * 0.01, N, 0.01)
    assert abs(yr - 0.7) < 1e-9


def _meas(ctx, step=10):
    return LocalMeasurement(step, step * ctx.Ts, ctx.V0, ctx.I0)


def _est(ctx, step=10, **kw):
    e = ctx.eq
    x = np.array([e["delta"], 0.0, e["Ed"], e["Eq"], e["psi1d"], e["psi2q"]])
    return LocalEstimate(step, step * ctx.Ts, kw.pop("x", x), kw.pop("valid", True), e["Te"])


@pytest.mark.parametrize("name", LYAP)
def test_avr_fallback_on_bad_estimate(name, ctx9):
    from lyap_controller_node.registry import make_law
    law = make_law(name, ctx9)
    good = law.step(_meas(ctx9), _est(ctx9))
    assert not good.fallback and good.mode == law.output
    nan = _est(ctx9).x.copy()
    nan[3] = np.nan
    cases = {"missing": None, "invalid": _est(ctx9, valid=False), "non-finite": _est(ctx9, x=nan),
             "stale": _est(ctx9, step=5)}
    for why, est in cases.items():
        c = law.step(_meas(ctx9), est)
        assert c.fallback and c.mode == "vss" and c.value == 0.0, why
        assert law.last_fallback_reason == why
    bad = LocalMeasurement(10, 0.1, complex(np.nan, 0.0), ctx9.I0)
    c = law.step(bad, _est(ctx9))
    assert c.fallback and c.mode == "vss" and law.last_fallback_reason == "bad measurement"
    back = law.step(_meas(ctx9, 11), _est(ctx9, 11))              # a good frame: the law is back
    assert not back.fallback and back.mode == law.output and np.isfinite(back.value)


@pytest.mark.parametrize("name", LYAP)
def test_laws_see_the_rotor_angle_modulo_2pi(name, ctx9):
    """An estimator's wrapped delta and the plant's unwrapped one are the same angle: adding
    2 pi k to delta_hat (k changing from step to step, as when the estimate wraps at +-pi while
    the system turns in the GPS frame) leaves every command unchanged.  Before the fix, LYPF2 on
    estimates lost synchronism on fault54 at 16.7 s: G4's estimate wrapped at 15.66 s and the
    law saw a 2 pi angle error."""
    from lyap_controller_node.registry import make_law
    a, b = make_law(name, ctx9), make_law(name, ctx9)
    rng = np.random.default_rng(3)
    x0 = _est(ctx9).x
    for k in range(40):
        x = x0 + rng.normal(0.0, [2e-2, 2e-4, 5e-3, 5e-3, 5e-3, 5e-3])
        meas = LocalMeasurement(k, k * ctx9.Ts, ctx9.V0 * (1 + rng.normal(0, 3e-3)), ctx9.I0 * (1 + rng.normal(0, 3e-3)))
        ca = a.step(meas, LocalEstimate(k, k * ctx9.Ts, x, True, None))
        xs = x.copy()
        xs[0] += 2.0 * math.pi * ((-1) ** k) * (1 + k % 3)
        cb = b.step(meas, LocalEstimate(k, k * ctx9.Ts, xs, True, None))
        assert cb.mode == ca.mode and abs(cb.value - ca.value) < 1e-9 * (1 + abs(ca.value)), (k, ca, cb)


def test_efd_limits_and_rate_limit_switches(ctx9):
    from lyap_controller_node.limits import CommandLimits
    from lyap_controller_node.conditioning import RAW
    from lyap_controller_node.registry import make_law
    # a voltage dip in the frame alone (estimate at equilibrium): the measured-voltage signal path
    bump = LocalMeasurement(10, 0.1, ctx9.V0 * 0.9, ctx9.I0)      # 10 % voltage dip: big Efd command
    free = make_law("LYPF1", ctx9, signals=RAW).step(bump, _est(ctx9)).value
    assert free > 6.0
    lim = make_law("LYPF1", ctx9, signals=RAW, limits=CommandLimits(efd_limits=True, efd_max=5.0, efd_min=-5.0))
    assert lim.step(bump, _est(ctx9)).value == 5.0
    rate = make_law("LYPF1", ctx9, signals=RAW, limits=CommandLimits(efd_rate=10.0))
    assert rate.state_names[-1] == "efd_prev" and rate.get_state()[-1] == pytest.approx(ctx9.Efd0)
    vals = [rate.step(LocalMeasurement(10 + k, 0.1 + k * ctx9.Ts, ctx9.V0 * 0.9, ctx9.I0), _est(ctx9, 10 + k)).value
            for k in range(5)]
    steps = np.diff([ctx9.Efd0] + vals)
    assert np.all(np.abs(steps) <= 10.0 * ctx9.Ts + 1e-12) and np.all(steps > 0)
    vlim = make_law("LYPF2", ctx9, signals=RAW, limits=CommandLimits(vss_limits=True, vss_max=1e-4, vss_min=-1e-4))
    c = vlim.step(LocalMeasurement(10, 0.1, ctx9.V0 * 0.9, ctx9.I0), _est(ctx9))
    assert abs(c.value) <= 1e-4 and c.mode == "vss"


def test_unknown_controller_error_and_cli_one_line(ctx9, tmp_path):
    from lyap_controller_node.registry import UnknownControllerError, controller_names, make_law
    assert set(controller_names()) >= {"AVR", "PSS", *LYAP}
    with pytest.raises(UnknownControllerError, match="unknown controller 'LYP9'.*LYPF2"):
        make_law("LYP9", ctx9)
    p = subprocess.run([str(ROOT / ".venv/bin/lyapgrid"), "simulate", "--controller", "LYP9", "--duration", "0.1",
                        "--out", str(tmp_path), "--no-plots"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "unknown controller 'LYP9'" in lines[0] and "Traceback" not in p.stderr


def test_laws_are_local_no_simulator_import():
    code = ("import lyap_controller_node.registry, sys; "
            "assert 'grid_sim_node' not in sys.modules, 'grid_sim_node imported'; "
            "assert not any(m.startswith('rclpy') or m.startswith('dse_node') for m in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 0, p.stderr


# --------------------------------------------------------------------------- 68-bus closed loop
@pytest.fixture(scope="module")
def base_case():
    from lyapgrid.studies.common import execute
    from lyapgrid.studies.compat import compat_spec, score
    return {law: score(execute(compat_spec(law, 20.0))) for law in LYAP}


def test_base_case_lypf_keep_equilibrium_lyp_shift_it(base_case):
    for law in ("LYPF1", "LYPF2"):
        r = base_case[law]
        assert r["max_speed_dev_pu"] < 1e-6 and r["max_abs_efd_shift"] < 1e-9 and r["max_abs_vt_shift"] < 1e-9, law
    for law in ("LYP1", "LYP2"):
        r = base_case[law]
        # a real move: many orders of magnitude above LYPF1/2, in Vt, Efd and speed
        assert r["max_abs_vt_shift"] > 1e-5 and r["max_abs_efd_shift"] > 1e-4 and r["max_speed_dev_pu"] > 1e-7, law
        assert r["in_synchronism"] and r["max_speed_dev_pu"] < 1e-4
        assert len(r["efd_shift"]) == 16


def _fault_run(law, duration, T=None, **kw):
    """Bus-54 fault of ``duration`` s from t = 1 s, run to 10 s after clearing (the CCT criterion's
    residual-slip instant) unless ``T`` says otherwise; true states, default (421.5) exciter."""
    T = 1.0 + duration + 10.0 if T is None else T
    from grid_sim_node.scenario import load_scenario
    from lyapgrid import metrics
    from lyapgrid.closed_loop import build_run
    sc = load_scenario("fault54").with_fault_timing(None, duration)
    sim, loop = build_run(sc, controllers=law, states="true", tve_pct=0.0, stop_on_loss_of_sync=False, **kw)
    a = sim.run(T, loop).arrays()
    return metrics.synchronism(a), a, loop


@pytest.mark.parametrize("law", ["LYP1", "LYPF1", "LYPF2"])
def test_fault54_180ms_stays_in_synchronism(law):
    s, a, loop = _fault_run(law, 0.18)
    assert s["stable"], s
    assert np.all(np.isfinite(a["X"]))
    if law == "LYPF2":                                       # the critic adapted and stayed bounded
        for lw in loop.laws:
            g = lw.gamma
            assert np.all(np.isfinite(g)) and np.linalg.norm(g) <= lw.gamma_max + 1e-9
        assert max(np.linalg.norm(lw.gamma - lw.gamma0) for lw in loop.laws) > 1e-6


def test_lypf2_on_estimates_holds_synchronism_over_the_default_20s_run():
    """`lyapgrid simulate --scenario fault54 --states estimated --controller LYPF2` (20 s, 0.1 % TVE):
    after the fault the system turns in the GPS frame and G4's estimated delta wraps at +-pi near
    15.7 s; before the laws wrapped their angle deviations this run lost synchronism at 16.7 s."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54"), controllers="LYPF2", states="estimated", tve_pct=0.1, seed=0)
    sim.run(20.0, loop, record=False)
    assert sim.in_synchronism and sim.max_angle_sep_deg < 120.0, sim.max_angle_sep_deg
    d = np.array(loop.estimates_log)[:, :, 0]
    assert np.any(np.abs(np.diff(d, axis=0)) > np.pi)          # some estimate did wrap during the run


def test_lyp2_fault_command_bounded_and_100ms_in_sync():
    s, a, _ = _fault_run("LYP2", 0.10)
    assert s["stable"], s
    w = a["X"][:, [i for i, n in enumerate(a["state_names"]) if n.startswith("omega_")]]
    assert np.max(np.abs(w)) < 0.05
    s, a, _ = _fault_run("LYP2", 0.18, T=3.0)                # no numerical explosion either way
    assert np.all(np.isfinite(a["X"])) and np.max(np.abs(a["X"][:, [i for i, n in enumerate(a["state_names"])
                                                                      if n.startswith("omega_")]])) < 0.1


# --------------------------------------------------------------------------- modal
MODAL_ROWS = {"AVR": None, "PSS": None, "LYP1": 40, "LYP2": 40, "LYPF1": None, "LYPF2": None}


@pytest.fixture(scope="module")
def modal_json(tmp_path_factory):
    """``lyapgrid modes --controller X --json`` for the six rows of Table I (run two at a time)."""
    out = tmp_path_factory.mktemp("modes")
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    procs = {}
    res = {}
    names = list(MODAL_ROWS)
    while names or procs:
        while names and len(procs) < max(2, os.cpu_count() or 1):
            c = names.pop(0)
            cmd = [str(ROOT / ".venv/bin/lyapgrid"), "modes", "--controller", c, "--json", "--no-plot",
                   "--out", str(out / c)]
            if MODAL_ROWS[c]:
                cmd += ["--settle", str(MODAL_ROWS[c])]
            if c == "LYP1":
                cmd += ["--fmax", "10"]            # list its 5-8 Hz control modes too (G11's below)
            procs[c] = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        c, p = next(iter(procs.items()))
        so, se = p.communicate(timeout=300)
        del procs[c]
        assert p.returncode == 0, (c, se[-2000:])
        res[c] = json.loads(so)
    return res


def test_every_law_stabilizes_the_open_loop_inter_area_modes(modal_json):
    ol = modal_json["AVR"]
    assert ol["unstable"]["unstable_inter_area"] >= 1           # open loop has an unstable inter-area mode
    for c in ("PSS", "LYP1", "LYP2", "LYPF1", "LYPF2"):
        d = modal_json[c]
        assert d["stationarity"]["stationary"], c               # LYP1/LYP2: at their shifted equilibrium
        assert d["unstable"]["unstable_eigenvalues"] == 0, (c, d["unstable"])
        em = [m for m in d["modes"] if m["electromechanical"]]
        assert em and min(m["damping_pct"] for m in em) > 2.0, c
    for c in ("LYP1", "LYP2", "LYPF1"):                         # the Lyapunov laws damp far more than the PSS
        em = [m["damping_pct"] for m in modal_json[c]["modes"] if m["electromechanical"]]
        assert min(em) > 30.0, (c, min(em))
    # LYPF2: above the PSS's damping with the inter-area frequencies kept near the PSS's (paper VI-D)
    pss_em = [m["damping_pct"] for m in modal_json["PSS"]["modes"] if m["electromechanical"]]
    f2_em = [m["damping_pct"] for m in modal_json["LYPF2"]["modes"] if m["electromechanical"]]
    assert min(f2_em) > min(pss_em) + 2.0
    f_pss = sorted(m["freq_hz"] for m in modal_json["PSS"]["inter_area"])
    f_f2 = sorted(m["freq_hz"] for m in modal_json["LYPF2"]["inter_area"])
    assert len(f_f2) == len(f_pss) == 4 and max(abs(a - b) for a, b in zip(f_f2, f_pss)) < 0.1
    assert modal_json["LYPF2"]["frozen_laws"] == list(range(1, 17))   # gamma frozen at its LQR value
    assert modal_json["LYP1"]["stationarity"]["settle_s"] >= 40


def test_lyp1_g11_control_mode_is_the_least_damped(modal_json):
    """docs/controllers.md, "The LYP1/G11 interaction": LYP1's sampled loop has a G11 control mode at
    about 8.3 Hz with < 1 % damping (E'q, speed and psi1d of G11), the resonance the estimator noise
    drives; the other machines' modes of that kind are damped 14 % or more."""
    fast = [m for m in modal_json["LYP1"]["modes"] if 3.0 < m["freq_hz"] < 10.0]
    m = min(fast, key=lambda m: m["damping_pct"])
    assert 8.0 < m["freq_hz"] < 8.6 and 0.0 < m["damping_pct"] < 1.0, m
    assert [n for n, _ in m["top_npf"][:3]] == ["Eq_G11", "omega_G11", "psi1d_G11"]
    others = [x["damping_pct"] for x in fast if x is not m and not x["top_npf"][0][0].endswith("G11")]
    assert min(others) > 10.0


def test_compat_and_computation_studies_cli(tmp_path):
    """``lyapgrid study compat|computation --json`` (short settings) give the keys the report reads."""
    exe = str(ROOT / ".venv/bin/lyapgrid")
    p = subprocess.run([exe, "study", "compat", "--json", "--duration", "1", "--controller", "LYPF1",
                        "--controller", "LYP1", "--out", str(tmp_path / "c")], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(p.stdout)
    for law in ("LYPF1", "LYP1"):
        v = d["laws"][law]
        assert len(v["efd_shift"]) == 16 and isinstance(v["final_freq_hz"], float) and "max_speed_dev_pu" in v
    assert d["figures"] and Path(d["figures"][0]).exists()
    p = subprocess.run([exe, "study", "computation", "--json", "--frames", "20", "--repeat", "1", "--sim-seconds", "0.2",
                        "--out", str(tmp_path / "k")], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    d = json.loads(p.stdout)
    for law in LYAP:
        v = d["laws"][law]
        assert v["us_per_step"] > 0 and 0 < v["flops_per_step"] < 1e5
    f = {law: d["laws"][law]["flops_per_step"] for law in LYAP}
    assert f["LYP1"] < f["LYPF1"] < f["LYPF2"] and f["LYP1"] < f["LYP2"] < f["LYPF2"]


@pytest.mark.parametrize("name", LYAP)
def test_blended_law_end_points(name, ctx9):
    """The continuation wrapper (mode tracking) is the AVR at s = 0 and exactly the law at s = 1."""
    from lyap_controller_node.blend import BlendedLaw
    from lyap_controller_node.registry import make_law
    meas = [LocalMeasurement(10 + k, 0.1 + 0.01 * k, ctx9.V0 * (1 - 0.01 * k), ctx9.I0 * (1 + 0.02 * k)) for k in range(4)]
    ref, b1, b0 = make_law(name, ctx9), BlendedLaw(make_law(name, ctx9), 1.0), BlendedLaw(make_law(name, ctx9), 0.0)
    a = math.exp(-ctx9.Ts / ctx9.exciter.TR)
    vr = ctx9.Vt0
    for m in meas:
        e = _est(ctx9, m.step)
        c, c1, c0 = ref.step(m, e), b1.step(m, e), b0.step(m, e)
        assert c1.mode == c.mode and c1.value == pytest.approx(c.value, rel=1e-12, abs=1e-12)
        vr = a * vr + (1 - a) * abs(m.V)
        expect0 = ctx9.exciter.KA * (ctx9.Vref - vr) if ref.output == "efd" else 0.0
        assert c0.value == pytest.approx(expect0, rel=1e-12, abs=1e-12)


# --------------------------------------------------------------------------- noise (docs "Noise")
def test_signal_config_and_conditioner_filters(ctx9):
    """SignalConfig validation; the low-passes are exact held-input first-order lags with states
    initialised at the equilibrium; re-seeding after a fallback; LYPF2 keeps them across freeze()."""
    from lyap_controller_node.conditioning import RAW, Conditioner, SignalConfig, as_signal_config
    from lyap_controller_node.registry import make_law
    with pytest.raises(ValueError):
        SignalConfig(voltage="scada")
    with pytest.raises(ValueError):
        SignalConfig(w_lp=0.0)
    assert as_signal_config(None) == RAW and as_signal_config("estimate") == SignalConfig(voltage="estimate")
    cfg = SignalConfig(voltage="pmu", v_lp=50.0, i_lp=100.0, w_lp=10.0)
    c = Conditioner(ctx9, cfg)
    assert c.state_names == ("cV_re", "cV_im", "cI_re", "cI_im", "c_w")
    assert np.allclose(c.z0, [ctx9.V0.real, ctx9.V0.imag, ctx9.I0.real, ctx9.I0.imag, 0.0])
    z = c.z0.copy()
    m, e = c.apply(z, _meas(ctx9), _est(ctx9))                  # equilibrium in, equilibrium out (a x + (1 - a) x
    assert abs(m.V - ctx9.V0) <= 2e-16 * abs(ctx9.V0)             # is x to the last bit or one unit off)
    assert abs(m.I - ctx9.I0) <= 2e-16 * abs(ctx9.I0) and e.x[1] == 0.0
    x = _est(ctx9).x.copy()
    x[1] = 1e-3                                                  # speed step: first-order lag at 10 rad/s
    ws = []
    for k in range(100):
        _, e = c.apply(z, _meas(ctx9, 11 + k), _est(ctx9, 11 + k, x=x))
        ws.append(e.x[1])
    tk = ctx9.Ts * np.arange(1, 101)
    assert np.allclose(ws, 1e-3 * (1 - np.exp(-10.0 * tk)), rtol=0, atol=1e-15)
    c.reseed(z, _meas(ctx9), _est(ctx9))
    assert z[-1] == 0.0
    law = make_law("LYPF2", ctx9, signals=SignalConfig(voltage="estimate", v_lp=50.0))
    assert law.state_names[-2:] == ("cV_re", "cV_im") and len(law.state_names) == 2 + 28 + 2
    law.step(_meas(ctx9), _est(ctx9))
    law.freeze()
    assert law.state_names == ("Vr_hat", "w_wash", "cV_re", "cV_im")
    assert np.allclose(law.get_state()[2:], [ctx9.V0.real, ctx9.V0.imag])
    law.unfreeze()
    assert len(law.get_state()) == 32 and np.allclose(law.get_state()[-2:], [ctx9.V0.real, ctx9.V0.imag])


def test_model_voltage_is_the_pmu_voltage_without_noise():
    """V_hat = E''(x) - (Ra + j x''d) I equals the PMU voltage when x and the phasors are exact
    (the plant's own stator equation): through the bus-54 fault, on all 16 machines.  So with true
    states and TVE 0 the default signal path is the measured-voltage path, and every default law's
    command equals its RAW command on the same frames (LYP1's speed low-pass aside: same frames,
    different speed filter, so LYP1 is checked with the voltage choice alone)."""
    from grid_sim_node.scenario import load_scenario
    from lyap_controller_node.conditioning import RAW, SignalConfig, model_voltage
    from lyap_controller_node.registry import make_law
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54"), controllers="LYPF1", states="true", tve_pct=0.0)
    pairs = {n: [(make_law(n, c), make_law(n, c, signals=RAW)) for c in loop.ctx] for n in ("LYP2", "LYPF1", "LYPF2")}
    pairs["LYP1"] = [(make_law("LYP1", c, signals=SignalConfig(voltage="estimate")), make_law("LYP1", c, signals=RAW))
                     for c in loop.ctx]
    worst_v, worst_cmd = 0.0, 0.0

    def ctrl(frame, s):
        nonlocal worst_v, worst_cmd
        cmds = loop(frame, s)
        for i, c in enumerate(loop.ctx):
            est = loop.true_estimate(i, frame.step, frame.t)
            Vh = model_voltage(c.machine, est.x, frame.I[i])
            worst_v = max(worst_v, abs(Vh - frame.V[i]))
            meas = LocalMeasurement(frame.step, frame.t, complex(frame.V[i]), complex(frame.I[i]))
            for n, laws in pairs.items():
                a, b = laws[i]
                ua, ub = a.step(meas, est).value, b.step(meas, est).value
                worst_cmd = max(worst_cmd, abs(ua - ub) / max(1.0, abs(ub)))
        return cmds
    sim.run(1.5, ctrl)
    assert worst_v < 1e-12, worst_v
    assert worst_cmd < 1e-9, worst_cmd


def _noise_run(law, signals, tve=0.1, T=4.0, seed=0):
    from grid_sim_node.scenario import load_scenario
    from lyap_controller_node.registry import make_law
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("none"), controllers=law, states="estimated", tve_pct=tve, seed=seed)
    if signals is not None:
        loop.laws = [make_law(law, c, signals=signals) for c in loop.ctx]
    a = sim.run(T, loop).arrays()
    m = np.asarray(a["t"]) >= 1.0
    return np.asarray(a["efd"])[m].std(axis=0)


@pytest.mark.parametrize("law", ["LYPF1", "LYP2"])
def test_efd_noise_on_estimates_at_01pct_tve_is_bounded(law):
    """Undisturbed 68-bus case, estimator in the loop, 0.1 % TVE (seed 0), 1-4 s: the default signal
    path (model voltage at the estimate) keeps the field-voltage noise (std per machine) below a
    bound and below the RAW path's (measured PMU V).  Measured (docs "Noise"): mean / max over the 16
    machines LYPF1 0.84 / 1.88 pu default vs 1.17 / 2.44 RAW; LYP2 0.119 / 0.242 vs 0.138 / 0.272."""
    from lyap_controller_node.conditioning import RAW
    new, old = _noise_run(law, None), _noise_run(law, RAW)
    bound = {"LYPF1": (1.0, 2.5), "LYP2": (0.15, 0.3)}[law]
    assert new.mean() < bound[0] and new.max() < bound[1], (law, new)
    assert new.mean() < {"LYPF1": 0.85, "LYP2": 0.95}[law] * old.mean(), (law, new.mean(), old.mean())


def test_model_voltage_error_is_below_the_pmu_voltage_error():
    """The property the default relies on: at 1 % TVE (PSS baseline, estimator alongside, undisturbed,
    1-3 s) |V_hat| = |E''(x_hat) - j x''d I| is closer to the true |V| than the PMU's |V| on every
    machine.  Measured: error std ratio 0.12-0.38 (mean 0.28) per machine."""
    from grid_sim_node.scenario import load_scenario
    from lyap_controller_node.conditioning import model_voltage
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("none"), controllers="PSS", states="estimated", tve_pct=1.0, seed=0)
    e_pmu, e_hat = [], []

    def ctrl(frame, s):
        cmds = loop(frame, s)
        if frame.t >= 1.0:
            xs = loop.estimates_log[-1]
            vh = [model_voltage(c.machine, xs[i], frame.I[i]) for i, c in enumerate(loop.ctx)]
            e_pmu.append(np.abs(frame.V) - np.abs(frame.V_true))
            e_hat.append(np.abs(vh) - np.abs(frame.V_true))
        return cmds
    sim.run(3.0, ctrl)
    ratio = np.std(e_hat, axis=0) / np.std(e_pmu, axis=0)
    assert np.all(ratio < 0.5) and ratio.mean() < 0.4, ratio
