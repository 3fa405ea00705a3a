"""One executed source of the device equations (issue 14, docs/equations.md).

``machine_models`` holds the only executable form of each device family: Model 2.2 ``sixth_order`` with
its stator/network interface (``emf``, ``stator``, ``norton``, ``terminal_voltage``, ``ifd``), the
flux-decay ``third_order`` with ``stator3``, ``st1a``, ``tgov1`` and ``pss``.  Every consumer calls them;
these tests evaluate each consumer's right-hand side at random points far from the equilibrium on every
machine and compare it with the family functions called directly:

* the plant (``Plant.rhs``: every row of every machine: the six machine states, the ST1A transducer
  and regulator lag, TGOV1, the PSS) and its algebraic outputs, and ``rhs_reference``, the independent
  numpy transcription of the notes;
* the sixth- and third-order UKF process models, per generator and batched (right-hand side, RK4
  propagation, measurement);
* LYPF1's flux rates, LYPF2's design model f and its linearization, the conditioning's model voltage;
* the readable entry points (numpy on arrays) against the compiled functions (numba on numbers).

Plus: every module that compiles a kernel is part of the numba cache key (``machine_models._jit``).
"""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from machine_models.exciter import NATURAL, st1a, st1a_coefficients
from machine_models.governor import tgov1
from machine_models.pss import pss
from machine_models.sixth_order import I_TD10, emf, ifd, rotor, sixth_order, stator, terminal_voltage
from machine_models.third_order import stator3, third_order

ROOT = Path(__file__).resolve().parents[1]
REL = 1e-12          # |a - b| <= REL max(1, |b|): the same equations, summed in another order at most


def close(a, b, rel=REL):
    a, b = np.asarray(a), np.asarray(b)
    return bool(np.all(np.abs(a - b) <= rel * np.maximum(1.0, np.abs(b))))


@pytest.fixture(scope="module")
def grid_pf():
    from grid_sim_node.data import load_grid
    from grid_sim_node.powerflow import solve_power_flow
    g = load_grid()
    return g, solve_power_flow(g)


@pytest.fixture(scope="module")
def contexts():
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    from lyapgrid.closed_loop import local_contexts
    return local_contexts(Simulation(load_scenario("none"), tve_pct=0.0))


def _off_equilibrium(pl, rng):
    """A random plant state far from the equilibrium: angles +-0.6 rad, speeds +-2 %, fluxes +-0.15 pu,
    exciter and governor states +-20 %, PSS states of the size a swing gives them."""
    X = pl.X0.copy()
    r = pl.row
    X[0] += rng.uniform(-0.6, 0.6, pl.n)
    X[1] += rng.uniform(-0.02, 0.02, pl.n)
    for k in ("Ed", "Eq", "psi1d", "psi2q"):
        X[r[k]] += rng.uniform(-0.15, 0.15, pl.n)
    for k in ("Vr", "Tm", "Psv") + (("Va",) if "Va" in r else ()):
        X[r[k]] *= rng.uniform(0.8, 1.2, pl.n)
    for k in ("ps1", "ps2", "ps3"):
        X[r[k]] = rng.uniform(-0.1, 0.1, pl.n)
    return X


PLANT_VARIANTS = {
    "st1a": dict(),
    "ideal": dict(exciter="ideal"),
    "st1a-path": dict(exciter="st1a-path"),
    "lag-kc-limits": dict(ex=dict(TA=0.02, KC=0.1, VAMAX=4.0, VAMIN=-3.0, VIMAX=0.05, VIMIN=-0.04, VRMAX=3.0)),
    "pss-limits-no-gov": dict(pss_limits=True, governors=False),
}


def _plant(grid, pf, variant):
    from grid_sim_node.plant import Plant, PlantConfig, exciter_params
    v = PLANT_VARIANTS[variant]
    ex = exciter_params(v.get("exciter", "st1a"))
    if "ex" in v:
        ex = replace(ex, **v["ex"])
    cfg = PlantConfig(exciter=ex, pss_limits=v.get("pss_limits", False), governors=v.get("governors", True))
    return Plant(grid, pf, cfg)


@pytest.mark.parametrize("variant", list(PLANT_VARIANTS))
def test_plant_rhs_is_the_family_functions_on_every_machine(grid_pf, variant):
    """Every row of Plant.rhs, machine by machine, equals machine_models' functions called directly with
    that machine's coefficients at the network solution; rhs_reference (independent numpy) agrees too."""
    grid, pf = grid_pf
    pl = _plant(grid, pf, variant)
    rng = np.random.default_rng(14)
    r = pl.row
    for trial in range(4):
        pl.set_pss(rng.random(pl.n) < 0.7)
        pl.set_excitation(vss=rng.normal(size=pl.n) * 0.03, efd_direct=rng.random(pl.n) < 0.3,
                          efd_cmd=rng.normal(size=pl.n) * 4 + 2)
        pl.tm_dist = rng.normal(size=pl.n) * 0.02
        X = _off_equilibrium(pl, rng)
        dX = pl.rhs(X)
        out = pl.outputs(X)
        # the network part: E'' from emf, Norton currents, V = Zgg I_N
        E = np.array([emf(pl._C6[g], rotor(X[0, g]), X[2, g], X[3, g], X[4, g], X[5, g],
                          X[r["Edc"], g] if "Edc" in r else 0.0) for g in range(pl.n)])
        V = pl._sol.Zgg @ (E * pl.y_gen)
        assert close(out["E"], E) and close(out["V"], V)
        n_clamped = 0
        for g in range(pl.n):
            c, cx = pl._C6[g], pl._CX[g]
            ejd = rotor(X[0, g])
            Id, Iq, I, Te = stator(c, ejd, E[g], V[g])
            assert close([out["Id"][g], out["Iq"][g], out["Te"][g]], [Id, Iq, Te]) and close(out["I"][g], I)
            dps = pss(pl._CP[g], X[1, g], X[r["ps1"], g], X[r["ps2"], g], X[r["ps3"], g]) if pl.pss_on[g] \
                else (0.0, 0.0, 0.0, 0.0)
            Va = X[r["Va"], g] if "Va" in r else 0.0
            efd, va, dVr, dVa, nat, _, _ = st1a(cx, X[r["Vr"], g], Va, abs(V[g]), ifd(c, X[3, g], X[4, g], Id),
                                                pl.Vref[g] + pl.vss[g] + dps[3], bool(pl.efd_direct[g]),
                                                pl.efd_cmd[g], NATURAL)
            n_clamped += efd != va
            assert close(out["efd"][g], efd)
            d = sixth_order(c, X[1, g], X[2, g], X[3, g], X[4, g], X[5, g], 0.0, Id, Iq, efd,
                            X[r["Tm"], g] + pl.tm_dist[g], Te)
            want = {"delta": d[0], "omega": d[1], "Ed": d[2], "Eq": d[3], "psi1d": d[4], "psi2q": d[5], "Vr": dVr,
                    "ps1": dps[0], "ps2": dps[1], "ps3": dps[2]}
            if "Va" in r:
                want["Va"] = dVa
            dTm, dPsv = tgov1(pl._CG[g], X[1, g], X[r["Tm"], g], X[r["Psv"], g], pl.Pc[g])
            want["Tm"], want["Psv"] = (dTm, dPsv) if pl.cfg.governors else (0.0, 0.0)
            for k, v in want.items():
                assert close(dX[r[k], g], v), (variant, trial, g, k, dX[r[k], g], v)
        if variant != "ideal":
            assert 0 < n_clamped < pl.n, n_clamped          # the points reach the ceilings, not everywhere
        ref = pl.rhs_reference(X)
        assert close(dX, ref, 1e-11), float(np.max(np.abs(dX - ref)))


def test_plant_dummy_coil_row(grid_pf):
    """With subtransient saliency (x''q != x''d on some machines) the E'dc row is sixth_order's (A7)."""
    grid, pf = grid_pf
    from grid_sim_node.plant import Plant
    m = grid.machine_stack
    g2 = replace(grid, machine_stack=replace(m, xq2=m.xq2 * np.where(np.arange(16) % 2 == 0, 1.3, 1.0)))
    pl = Plant(g2, pf)
    assert pl.dummy_coil and "Edc" in pl.row
    rng = np.random.default_rng(3)
    X = _off_equilibrium(pl, rng)
    X[pl.row["Edc"]] = rng.normal(size=16) * 0.05
    dX = pl.rhs(X)
    o = pl.outputs(X)
    for g in range(16):
        d = sixth_order(pl._C6[g], X[1, g], X[2, g], X[3, g], X[4, g], X[5, g], X[pl.row["Edc"], g], o["Id"][g],
                        o["Iq"][g], o["efd"][g], X[pl.row["Tm"], g], o["Te"][g])
        assert close(dX[pl.row["Edc"], g], d[6]) and close(dX[2:6, g], d[2:6])
    assert close(dX, pl.rhs_reference(X), 1e-11)


# --------------------------------------------------------------------------------------------- the DSE
def _sigma_cloud(ctx, model, rng, m=9):
    """m random state vectors around the machine's equilibrium (far off it) and a random terminal phasor."""
    x0 = model.init(ctx)
    X = np.repeat(x0[:, None], m, axis=1)
    X[0] += rng.uniform(-0.7, 0.7, m)
    X[1] += rng.uniform(-0.02, 0.02, m)
    X[2:-1] += rng.uniform(-0.15, 0.15, (model.n - 3, m))
    X[-1] *= rng.uniform(0.7, 1.3, m)
    V = ctx.V0 * rng.uniform(0.6, 1.1) * np.exp(1j * rng.uniform(-0.3, 0.3))
    return X, V, float(ctx.Efd0 * rng.uniform(0.3, 2.0))


def _expected_rates(kind, c, x, V, Efd):
    ejd = rotor(x[0])
    if kind == "sixth":
        Id, Iq, I, Te = stator(c, ejd, emf(c, ejd, x[2], x[3], x[4], x[5], 0.0), V)
        d = sixth_order(c, x[1], x[2], x[3], x[4], x[5], 0.0, Id, Iq, Efd, x[6], Te)
        return np.array(list(d[:6]) + [0.0]), I
    Id, Iq, I, Te = stator3(c, ejd, x[2], V)
    return np.array(list(third_order(c, x[1], x[2], Id, Efd, x[3], Te)) + [0.0]), I


@pytest.mark.parametrize("kind", ["sixth", "third"])
def test_ukf_process_models_are_the_family_functions_on_every_machine(contexts, kind):
    """Per generator and batched: rhs, RK4 propagation and the measurement h of both UKF process models
    equal machine_models' functions called directly, at random points on all 16 machines (Ra = 0 as in
    the data, and Ra > 0)."""
    from dse_node.process_models import make_batch, make_model
    rng = np.random.default_rng(7)
    for ra in (None, 0.004):
        models, clouds = [], []
        for ctx in contexts:
            p = ctx.machine if ra is None else replace(ctx.machine, ra=ra)
            m = make_model(kind, p)
            X, V, Efd = _sigma_cloud(ctx, m, rng)
            models.append(m)
            clouds.append((X, V, Efd))
            dX = m.rhs(X, V.real, V.imag, Efd)
            Z = m.h(X, V.real, V.imag)
            for j in range(X.shape[1]):
                want, I = _expected_rates(kind, m.c, X[:, j], V, Efd)
                assert close(dX[:, j], want), (ctx.gen, j)
                assert close(Z[:, j], [I.real, I.imag])
            # RK4 over one frame (2 sub-steps) of the same rates
            h, x = 0.005, X.copy()
            f = lambda y: np.column_stack([_expected_rates(kind, m.c, y[:, j], V, Efd)[0]  # noqa: E731
                                           for j in range(y.shape[1])])
            for _ in range(2):
                k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)  # noqa: E702
                x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            assert close(m.propagate(X, V.real, V.imag, Efd, 0.01, 2), x)
        # the batch of 16 (the bank's form): each generator's slice is its own model's
        b = make_batch(models)
        Xb = np.stack([X for X, _, _ in clouds], axis=1)
        Vb = np.array([V for _, V, _ in clouds])[:, None]
        Eb = np.array([E for _, _, E in clouds])[:, None]
        dXb = b.rhs(Xb, Vb.real, Vb.imag, Eb)
        Zb = b.h(Xb, Vb.real, Vb.imag)
        Pb = b.propagate(Xb, Vb.real, Vb.imag, Eb, 0.01, 1)
        for g, (m, (X, V, Efd)) in enumerate(zip(models, clouds)):
            assert np.array_equal(dXb[:, g], m.rhs(X, V.real, V.imag, Efd))
            assert np.array_equal(Zb[g].T, m.h(X, V.real, V.imag))
            assert np.array_equal(Pb[:, g], m.propagate(X, V.real, V.imag, Efd, 0.01, 1))


# --------------------------------------------------------------------------------------------- the laws
def test_lypf1_flux_rates_are_model_22_without_efd(contexts):
    """LYPF1's dE'd, F_q, dpsi1d, dpsi2q at random estimates equal sixth_order with Efd = 0 (F_q is dE'q/dt
    without its Efd term), with Id, Iq from the measured current in the estimated rotor frame."""
    from lyap_controller_node.base import rotor_frame
    from lyap_controller_node.registry import make_law
    from machine_models.signals import LocalEstimate, LocalMeasurement
    rng = np.random.default_rng(11)
    for ctx in contexts:
        law = make_law("LYPF1", ctx, signals=None)
        for k in range(3):
            e = ctx.eq
            x = np.array([e["delta"] + rng.uniform(-0.4, 0.4), rng.uniform(-0.01, 0.01),
                          e["Ed"] + rng.uniform(-0.1, 0.1), e["Eq"] + rng.uniform(-0.1, 0.1),
                          e["psi1d"] + rng.uniform(-0.1, 0.1), e["psi2q"] + rng.uniform(-0.1, 0.1)])
            I = ctx.I0 * rng.uniform(0.5, 1.5) * np.exp(1j * rng.uniform(-0.5, 0.5))
            meas = LocalMeasurement(10 + k, 0.1, ctx.V0 * rng.uniform(0.9, 1.1), I)
            law.compute(meas, LocalEstimate(10 + k, 0.1, x, True, e["Te"]))
            Iq, Id = rotor_frame(I, x[0])
            d = sixth_order(ctx.c6, 0.0, x[2], x[3], x[4], x[5], 0.0, Id, Iq, 0.0, 0.0, 0.0)
            Fq_def = -ifd(ctx.c6, x[3], x[4], Id) * ctx.c6[I_TD10]      # -X_ad I_fd / T'd0
            assert close(law.last["Fq"], d[3]) and close(d[3], Fq_def)


def test_lypf2_design_model_and_its_linearization(contexts):
    """LYPF2's f(x~) at random deviations, on every machine, equals Model 2.2 + the ST1A transducer with
    Vss = 0 from machine_models; its LQR linearization A_loc is the Jacobian of that f."""
    from lyap_controller_node.registry import make_law
    rng = np.random.default_rng(5)
    for ctx in contexts:
        law = make_law("LYPF2", ctx)
        c = ctx.c6
        cx = st1a_coefficients(replace(ctx.exciter, model="ideal", TA=0.0))

        def f(xt, V, Tm):
            x = law.x0 + xt
            ejd = rotor(x[0])
            Id, Iq, _, Te = stator(c, ejd, emf(c, ejd, x[2], x[3], x[4], x[5], 0.0), V)
            efd, _, dVr, *_ = st1a(cx, x[6], 0.0, abs(V), 0.0, ctx.Vref, False, 0.0, NATURAL)
            assert efd == pytest.approx(ctx.exciter.KA * (ctx.Vref - x[6]), rel=1e-14)
            d = sixth_order(c, xt[1] / law.wscale, x[2], x[3], x[4], x[5], 0.0, Id, Iq, efd, Tm, Te)
            return np.array([d[0], law.wscale * d[1], d[2], d[3], d[4], d[5], dVr])

        for _ in range(3):
            xt = np.concatenate([rng.uniform(-0.3, 0.3, 1), rng.uniform(-0.01, 0.01, 1), rng.uniform(-0.1, 0.1, 5)])
            V = ctx.V0 * rng.uniform(0.8, 1.1) * np.exp(1j * rng.uniform(-0.2, 0.2))
            Tm = law.Tm0 * rng.uniform(0.9, 1.1)
            assert close(law.f_model(xt, V, Tm), f(xt, V, Tm))
        J = np.column_stack([(f(1e-6 * e, ctx.V0, law.Tm0) - f(-1e-6 * e, ctx.V0, law.Tm0)) / 2e-6 for e in np.eye(7)])
        assert np.max(np.abs(law.A_loc - J)) < 1e-6 * max(1.0, np.max(np.abs(J)))


def test_model_voltage_is_the_stator_equation(contexts):
    """The conditioning's V_hat = E''(x) - (Ra + j x''d) I: terminal_voltage of the emf, and the inverse
    of stator (V -> I -> V), at random estimates on every machine (with Ra > 0 too)."""
    from lyap_controller_node.conditioning import model_voltage
    from machine_models.sixth_order import coefficients
    rng = np.random.default_rng(2)
    for ctx in contexts:
        for ra in (ctx.machine.ra, 0.003):
            p = replace(ctx.machine, ra=ra)
            c = coefficients(p)
            e = ctx.eq
            x = np.array([e["delta"] + rng.uniform(-1, 1), 0.0, e["Ed"] + rng.uniform(-0.1, 0.1),
                          e["Eq"] + rng.uniform(-0.1, 0.1), e["psi1d"], e["psi2q"]])
            V = ctx.V0 * rng.uniform(0.7, 1.2) * np.exp(1j * rng.uniform(-0.5, 0.5))
            ejd = rotor(x[0])
            E = emf(c, ejd, x[2], x[3], x[4], x[5], 0.0)
            I = stator(c, ejd, E, V)[2]
            Vh = model_voltage(p, x, I)
            assert Vh == terminal_voltage(c, E, I)
            assert abs(Vh - V) < 1e-13


# --------------------------------------------------------------------------------------------- entry points
def test_readable_entry_points_run_the_same_source(grid_pf):
    """The MachineParams/ST1AParams/... entry points (numpy on arrays, the same source) equal the compiled
    functions called machine by machine."""
    import machine_models as mm
    from machine_models.governor import tgov1_coefficients
    from machine_models.pss import pss_coefficients
    from machine_models.sixth_order import coefficients
    from machine_models.third_order import coefficients3
    grid, _ = grid_pf
    p = grid.machine_stack
    rng = np.random.default_rng(9)
    n = 16
    w, Ed, Eq, p1, p2 = (rng.normal(size=n) * s for s in (0.01, 0.3, 1.0, 1.0, 0.3))
    Id, Iq, Efd, Tm, Te = (rng.normal(size=n) * s for s in (3.0, 3.0, 2.0, 5.0, 5.0))
    a = mm.sixth_order_rhs(p, w, Ed, Eq, p1, p2, Id, Iq, Efd, Tm, Te)
    b = mm.third_order_rhs(p, w, Eq, Id, Efd, Tm, Te)
    C6, C3 = coefficients(p), coefficients3(p)
    for g in range(n):
        assert close([v[g] for v in a], sixth_order(C6[g], w[g], Ed[g], Eq[g], p1[g], p2[g], 0.0, Id[g], Iq[g],
                                                    Efd[g], Tm[g], Te[g])[:6])
        assert close([v[g] for v in b], third_order(C3[g], w[g], Eq[g], Id[g], Efd[g], Tm[g], Te[g]))
    gov = mm.TGOV1Params(R=rng.uniform(0.01, 0.05, n))
    dTm, dPsv = mm.tgov1_rhs(gov, w, Tm, Te, Efd)
    CG = tgov1_coefficients(gov)
    assert all(close([dTm[g], dPsv[g]], tgov1(CG[g], w[g], Tm[g], Te[g], Efd[g])) for g in range(n))
    pp = mm.PSSParams(limits=True)
    s, q = rng.normal(size=n) * 0.01, rng.normal(size=(3, n)) * 0.05
    CP = pss_coefficients(pp)
    out = mm.pss_output(pp, s, *q)
    assert all(close(out[g], pss(CP, s[g], *q[:, g])[3]) for g in range(n)) and np.any(np.abs(out) == 0.2)
    ex = replace(mm.ST1AParams(), KC=0.1, VIMAX=0.05, VIMIN=-0.05)
    Vr, Vt = rng.uniform(0.9, 1.1, n), rng.uniform(0.3, 1.2, n)
    e = mm.st1a_efd(ex, 1.0, 0.0, Vr, Vt=Vt, Ifd=Efd)
    cx = st1a_coefficients(ex)
    assert all(close(e[g], st1a(cx, Vr[g], 0.0, Vt[g], Efd[g], 1.0, False, 0.0, NATURAL)[0]) for g in range(n))


def test_every_compiled_module_is_in_the_cache_key():
    """numba does not track an inlined callee in another file: the cache is keyed by every source that
    compiles or is compiled (machine_models._jit.JIT_SOURCES); a module missing from that list could run
    stale equations."""
    from machine_models._jit import JIT_SOURCES
    users = set()
    for pkg in ("machine_models", "grid_sim_node", "dse_node", "lyap_controller_node", "lyapgrid"):
        for f in (ROOT / pkg).rglob("*.py"):
            t = f.read_text()
            if "@njit" in t:                # defines compiled functions (cached with what they inline)
                users.add(str(f.relative_to(ROOT)))
    missing = sorted(u for u in users if u not in JIT_SOURCES)
    assert not missing, missing
    assert all((ROOT / s).exists() for s in JIT_SOURCES)
