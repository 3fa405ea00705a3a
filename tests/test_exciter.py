"""The ST1A as IEEE Std 421.5 describes it (issue 17): equations, the default plant, and the laws under
the ceiling (saturation-aware versions: exact inside the limits, no limit cycle, no windup)."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from grid_sim_node.plant import PlantConfig, exciter_params
from machine_models import ST1AParams
from machine_models.exciter import (st1a_ceiling, st1a_direct_efd, st1a_efd, st1a_output_limit, st1a_regulator_input,
                                    st1a_va_rhs)
from machine_models.signals import LocalEstimate, LocalMeasurement

ROOT = Path(__file__).resolve().parents[1]


# --------------------------------------------------------------------------- equations
def test_st1a_equations():
    ex = ST1AParams()                                   # G9 data: KA 200, VRMAX/VRMIN +/-5, TA 0, KC 0
    assert ex.model == "421.5" and ex.limits and ex.KA == 200.0 and ex.VRMAX == 5.0 and ex.VRMIN == -5.0
    ideal = replace(ex, model="ideal")
    # inside the limits both models are KA (Vref + Vss - Vr)
    assert st1a_efd(ex, 1.0, 0.001, 0.995, Vt=1.0) == pytest.approx(200 * 0.006, abs=1e-12)
    assert st1a_efd(ex, 1.0, 0.001, 0.995, Vt=1.0) == st1a_efd(ideal, 1.0, 0.001, 0.995, Vt=1.0)
    # the ceiling is proportional to the terminal voltage: a fault that halves Vt halves it
    assert st1a_efd(ex, 1.0, 0.0, 0.9, Vt=0.5) == pytest.approx(2.5)
    assert st1a_efd(ex, 1.0, 0.0, 1.1, Vt=0.5) == pytest.approx(-2.5)
    assert st1a_efd(ideal, 1.0, 0.0, 0.9, Vt=0.5) == pytest.approx(20.0)
    # KC Ifd lowers the upper ceiling only
    kc = replace(ex, KC=0.1)
    assert st1a_ceiling(kc, 1.0, 3.0) == pytest.approx((-5.0, 4.7))
    # regulator input limits (421.5 model only), arrays work the same as scalars
    vi = replace(ex, VIMAX=0.01, VIMIN=-0.02)
    assert st1a_regulator_input(vi, 1.0, 0.0, 0.9) == pytest.approx(0.01)
    assert st1a_efd(vi, 1.0, 0.0, 1.1, Vt=1.0) == pytest.approx(-4.0)
    e = st1a_efd(ex, np.ones(3), 0.0, np.array([0.9, 1.0, 1.02]), Vt=np.array([1.0, 1.0, 0.5]))
    assert np.allclose(e, [5.0, 0.0, -2.5])
    # a direct command passes through the same ceiling (unless limit_direct is off)
    assert st1a_direct_efd(ex, 9.0, 0.8) == pytest.approx(4.0)
    assert st1a_direct_efd(replace(ex, limit_direct=False), 9.0, 0.8) == 9.0
    assert st1a_output_limit(ideal, -300.0, 0.2) == -300.0
    # the regulator lag's non-windup limit: at VAMAX the state may only fall
    lag = replace(ex, TA=0.02, VAMAX=3.0, VAMIN=-2.0)
    assert st1a_va_rhs(lag, 1.0, 0.0, 0.5, 3.0) == 0.0
    assert st1a_va_rhs(lag, 1.0, 0.0, 1.5, 3.0) == pytest.approx((200 * -0.5 - 3.0) / 0.02)
    assert st1a_va_rhs(lag, 1.0, 0.0, 1.5, -2.0) == 0.0
    with pytest.raises(ValueError, match="exciter model"):
        ST1AParams(model="dc1a")
    with pytest.raises(ValueError, match="unknown exciter"):
        exciter_params("st2cut")


def test_regulator_lag_variant_keeps_the_equilibrium():
    """TA > 0 adds the VA state (non-windup limited); the power-flow equilibrium stays exact."""
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    sim = Simulation(load_scenario("none"), config=PlantConfig(exciter=replace(exciter_params(), TA=0.02)))
    pl = sim.plant
    assert "Va" in pl.state_rows
    assert np.max(np.abs(pl.rhs(pl.X))) < 1e-9
    sim.run(1.0, None, record=False)
    assert np.max(np.abs(pl.X - pl.X0)) < 1e-9


# --------------------------------------------------------------------------- the default plant
def _cli(*args, timeout=600):
    r = subprocess.run([sys.executable, "-m", "lyapgrid", *args], capture_output=True, text=True, timeout=timeout,
                       cwd=ROOT)
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout)


def test_default_simulate_keeps_efd_inside_the_ceiling(tmp_path):
    """`lyapgrid simulate --json` (bus-54 fault, PSS, 20 s) with the 421.5 ceilings by default; the ideal
    exciter one flag away, where Efd reaches hundreds of pu."""
    d = _cli("simulate", "--json", "--no-plots", "--out", str(tmp_path / "a"))
    assert d["exciter"] == "ST1A 421.5" and d["in_synchronism"] and d["efd_within_ceiling"] is True
    z = np.load(tmp_path / "a" / "trajectory.npz")
    assert np.all(z["efd"] <= z["efd_hi"] + 1e-9) and np.all(z["efd"] >= z["efd_lo"] + -1e-9)
    assert d["efd_max_pu"] == pytest.approx(float(z["efd"].max())) and d["efd_min_pu"] < -4.0
    assert np.max(z["efd_hi"]) < 5.0 * 1.2                    # Vt * VRMAX with Vt below 1.2 pu
    d = _cli("simulate", "--json", "--no-plots", "--exciter", "ideal", "--duration", "3", "--out", str(tmp_path / "b"))
    assert d["exciter"] == "ideal" and d["efd_within_ceiling"] is None and d["efd_min_pu"] < -100.0


# --------------------------------------------------------------------------- laws under the ceiling
def _fault(law, duration, states="true", options=None, T_after=10.0, exciter="st1a"):
    """Bus-54 fault from t = 1 s, run to T_after s after clearing; per-law options replace the laws."""
    from grid_sim_node.scenario import load_scenario
    from lyap_controller_node.registry import make_law
    from lyapgrid import metrics
    from lyapgrid.closed_loop import build_run
    sc = load_scenario("fault54").with_fault_timing(1.0, duration)
    sim, loop = build_run(sc, law, states, PlantConfig(exciter=exciter_params(exciter)), tve_pct=0.1, seed=0,
                          stop_on_loss_of_sync=True)
    if options:
        loop.laws = [make_law(law, c, **options) for c in loop.ctx]
    a = sim.run(1.0 + duration + T_after, loop).arrays()
    t = a["t"]
    last = t > t[-1] - 5.0
    e, lo, hi = a["efd"][last], a["efd_lo"][last], a["efd_hi"][last]
    at_limit = ((e >= hi - 1e-9) | (e <= lo + 1e-9)).mean(axis=0)
    syn = metrics.synchronism(a)
    return dict(sync=sim.in_synchronism and syn["stable"], slip=syn["final_slip_pu"], at_limit=float(at_limit.max()),
                loop=loop, run=a)


@pytest.mark.parametrize("law,states,max_at_limit", [
    ("PSS", "true", 0.01), ("LYP1", "true", 0.01), ("LYPF1", "true", 0.01), ("LYPF2", "true", 0.01),
    ("PSS", "estimated", 0.01), ("LYPF1", "estimated", 0.01), ("LYPF2", "estimated", 0.01),
    # LYP1 on estimates: G11's noise-driven 8.3 Hz law-estimator resonance (docs/controllers.md, "The LYP1/G11
    # interaction": Efd std 4 pu here) reaches the ceiling about a quarter of the time; it is LYP1 inside
    # the limits, which must stay the paper's law, not a limit cycle of the saturation handling
    ("LYP1", "estimated", 0.4)])
def test_180ms_fault_under_the_ceiling(law, states, max_at_limit):
    """The 180 ms bus-54 fault under the default ceilings: in synchronism, residual slip 10 s after clearing
    below 1e-3 pu, no machine at a limit for more than 1 % of the last 5 s (no limit cycle).  LYP2's CCT
    under the ceiling is 125 ms (the paper's 125 ms): it is held to the same properties at 110 ms.  The AVR
    alone (no PSS) is not: its closed loop has unstable local modes in this data set (lyapgrid modes
    --controller AVR), whose growth the ceiling turns into a limit cycle even undisturbed."""
    r = _fault(law, 0.18, states)
    assert r["sync"] and r["slip"] < 1e-3 and r["at_limit"] <= max_at_limit, \
        {k: r[k] for k in ("sync", "slip", "at_limit")}


def test_lyp2_110ms_under_the_ceiling_and_its_conditional_adaptation():
    r = _fault("LYP2", 0.11)
    assert r["sync"] and r["slip"] < 1e-3 and r["at_limit"] <= 0.01
    # 115 ms: survived with adaptation halted at the ceiling, lost when it adapts on the saturated error
    assert _fault("LYP2", 0.115)["sync"]
    assert not _fault("LYP2", 0.115, options={"anti_windup": False})["sync"]


@pytest.mark.parametrize("law", ["LYP1", "LYPF1"])
def test_feedback_linearizing_laws_limit_cycle_without_their_anti_windup(law):
    """Without the model-recovery anti-windup the G10/G11 commands ride the ceiling (a relay-like limit
    cycle of the lightly damped 8 Hz G11 mode, then a slow G10-G11 swing) after the 180 ms fault."""
    r = _fault(law, 0.18, options={"anti_windup": False}, T_after=6.0)
    assert r["at_limit"] > 0.2 or not r["sync"]


def _inside_limits_commands(name, exciter, options=None, n=60):
    """A law's commands on a small oscillation (no ceiling reached) in its own context."""
    from lyap_controller_node.registry import make_law
    from tests.test_controllers import _context
    ctx = _context(9, exciter=exciter)
    law = make_law(name, ctx, **(options or {}))
    out = []
    for k in range(n):
        s = 5e-5 * math.sin(2 * math.pi * 1.3 * k * ctx.Ts)
        meas = LocalMeasurement(k, k * ctx.Ts, ctx.V0 * (1 + s), ctx.I0 * (1 - 2 * s))
        x = np.array([ctx.eq["delta"] + 10 * s, 0.1 * s, ctx.eq["Ed"], ctx.eq["Eq"] + s, ctx.eq["psi1d"], ctx.eq["psi2q"]])
        c = law.step(meas, LocalEstimate(k, k * ctx.Ts, x, True, None))
        out.append(c.value)
        lo, hi = law.field_ceiling(meas) or (-np.inf, np.inf)
        assert lo < c.value < hi or c.mode != "efd"
    return np.array(out), law


@pytest.mark.parametrize("name", ["LYP1", "LYP2", "LYPF1", "LYPF2"])
def test_laws_unchanged_while_no_limit_acts(name):
    """Same commands to 1e-12 as the paper's law (ideal exciter, no saturation handling) while no limit acts."""
    ref, _ = _inside_limits_commands(name, "ideal", {"anti_windup": False})
    new, law = _inside_limits_commands(name, "st1a")
    assert np.ptp(ref) > 1e-4                      # the commands really move
    assert np.max(np.abs(new - ref)) <= 1e-12 * max(1.0, np.max(np.abs(ref)))


def test_lypf2_critic_sees_the_ceiling():
    """LYPF2's critic: while the ST1A demand exceeds the ceiling, the HJB residual uses the clamped field
    voltage (saturation-consistent critic); cutting it changes the update; inside the limits it is the
    unclamped residual exactly."""
    from lyap_controller_node.lypf2 import LYPF2Law
    from tests.test_controllers import _context
    ctx = _context(9, exciter="st1a")
    law = LYPF2Law(ctx)
    xt = np.array([0.2, 0.01, 0.01, -0.05, 0.01, 0.01, -0.3])      # Vr 0.3 pu low: demand far above the ceiling
    g0 = law.gamma0
    free, _ = law.adapt_step(g0, xt, ctx.V0)
    clamped, _ = law.adapt_step(g0, xt, ctx.V0, ceil=(-5.0, 5.0))
    assert np.max(np.abs(free - clamped)) > 1e-6
    small = 1e-3 * xt
    a, _ = law.adapt_step(g0, small, ctx.V0)
    b, _ = law.adapt_step(g0, small, ctx.V0, ceil=(-5.0, 5.0))
    assert np.array_equal(a, b) or np.max(np.abs(a - b)) < 1e-15


def test_lypf2_commands_come_from_the_adapted_critic():
    """The command's mu' is formed with the critic weights as adapted so far, not gamma(0)."""
    from lyap_controller_node.lypf2 import LYPF2Law
    from tests.test_controllers import _context
    ctx = _context(9, exciter="st1a")
    law = LYPF2Law(ctx, signals=None)
    eq = ctx.eq
    for k in range(80):
        s = 0.02 * math.sin(2 * math.pi * 0.8 * k * ctx.Ts)
        meas = LocalMeasurement(k, k * ctx.Ts, ctx.V0 * (1 + 0.1 * s), ctx.I0 * (1 - s))
        x = np.array([eq["delta"] + 5 * s, 0.05 * s, eq["Ed"], eq["Eq"] + s, eq["psi1d"], eq["psi2q"]])
        law.step(meas, LocalEstimate(k, k * ctx.Ts, x, True, None))
    xt = law.last["xt"]
    g_before = law.gamma                                   # weights used by the next command
    law.step(meas, LocalEstimate(80, 0.8, x, True, None))
    assert np.linalg.norm(g_before - law.gamma0) > 1e-6 * np.linalg.norm(law.gamma0)
    assert law.last["mu1"] == pytest.approx(law.mu_prime(law.last["xt"], g_before), rel=1e-12, abs=1e-15)
    assert abs(law.mu_prime(law.last["xt"], law.gamma0) - law.last["mu1"]) > 1e-9
    assert xt is not None
