"""One UKF cycle (dse_node/bank.py): stored estimates from before the cycle was merged, and filterpy.

* ``test_estimates_equal_stored_reference``: the per-generator filter (LocalUKF) and the bank (UKFBank),
  sixth and third order, Julier and Merwe sigma points, fed stored PMU frames with bad data (gate
  rejections and release, NaN/inf phasors, a NaN field voltage, a broken covariance, an angle that
  crosses +-pi), give the estimates stored in tests/reference/dse/ukf_estimates.npz to 1e-10.  That
  file was written by the code as it was before LocalUKF became a bank of one (two cycles: ukf.py
  and bank.py); regenerate it only on purpose: ``python -m tests.test_ukf_cycle --make-reference``.
* ``test_cycle_equals_filterpy_ukf``: on a small nonlinear problem, with the gate open, our cycle and
  filterpy's ``UnscentedKalmanFilter`` with the same ``MerweScaledSigmaPoints`` (and Julier) give the
  same posterior mean and covariance to 1e-10 over many predict/update cycles.
"""
from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dse_node import DSETuning, UKFBank, make_estimator
from machine_models.signals import LocalMeasurement

REF = Path(__file__).parent / "reference" / "dse" / "ukf_estimates.npz"
K0, K1 = 80, 240                 # frames of the bus-54 fault run kept (fault at k = 100, cleared at 118)
KEEP = [0, 1, 4, 5, 8, 12]       # G1 (angle wraps), G2 (gate), G5 (NaN/inf phasors), G6 (NaN Efd), G9 (P reset), G13
VARIANTS = {
    # name: (filter kind, model, tuning changes)
    "local-sixth": ("local", "sixth", {}),
    "local-third": ("local", "third", {}),
    "local-sixth-merwe": ("local", "sixth", dict(sigma="merwe", alpha=0.5, beta=2.0, kappa=0.0,
                                                 hold_v="mean", hold_efd="start")),
    "bank-sixth": ("bank", "sixth", {}),
    "bank-third": ("bank", "third", {}),
}


def contexts():
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    _, loop = build_run(load_scenario("none", load_grid()), "PSS", states="true", tve_pct=1.0, seed=4)
    return loop.ctx


def make_frames():
    """Frames K0..K1-1 of the bus-54 fault (PSS, 1 % TVE, seed 4) with bad data added (as test_dse._stress)."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54", load_grid()), "PSS", states="true", tve_pct=1.0, seed=4)
    ctx = loop.ctx
    phi = math.pi - ctx[0].eq["delta"] - 0.01
    rot = complex(math.cos(phi), math.sin(phi))
    V, I, E, ES = [], [], [], []
    for k in range(K1):
        fr = sim.frame()
        es = sim.efd_interval_start()
        v, i, e = fr.V.copy(), fr.I.copy(), sim.plant.efd(sim.plant.X).copy()
        es = np.full(16, np.nan) if es is None else es.copy()
        v[0] *= rot
        i[0] *= rot
        if k in (150, 220):
            i[1] *= 1.3
        if k in (105, 160):
            v[4] = complex(float("nan"), 0.0)
        if k == 230:
            i[4] = complex(float("inf"), 0.0)
        if k == 130:
            e[5] = float("nan")
        if k == 170:
            es[3] = float("nan")
        if k >= K0:
            V.append(v); I.append(i); E.append(e); ES.append(es)
        sim.apply(loop(fr, sim))
        sim.advance()
    return dict(V=np.array(V), I=np.array(I), efd=np.array(E), efd_start=np.array(ES), phi=phi)


def drive(kind, model, tuning_changes, ctx, fr):
    """Run one variant over the frames; returns estimates (steps, len(KEEP), 7: x6 + Tm), valid flags and
    the members' counters."""
    tun = replace(DSETuning(tve_pct=1.0), **tuning_changes)

    def build():
        out = []
        for i, c in enumerate(ctx):
            e = make_estimator(c, model=model, tuning=tun)
            if i == 0:
                x0 = e.x.copy()
                x0[0] += float(fr["phi"])
                e = make_estimator(c, model=model, tuning=tun, x0=x0)
            out.append(e)
        return out

    filters = build()
    bank = UKFBank(filters) if kind == "bank" else None
    est, valid = [], []
    for j in range(fr["V"].shape[0]):
        k = K0 + j
        t = 0.01 * k
        if k == 200:                                     # a broken covariance: repaired (reset to P0)
            if bank is None:
                filters[8].P = -np.eye(filters[8].n)
            else:
                bank.P[8] = -np.eye(bank.n)
        es = fr["efd_start"][j] if j > 0 else None
        if bank is None:
            r = [filters[i].update(LocalMeasurement(k, t, complex(fr["V"][j, i]), complex(fr["I"][j, i])),
                                   efd=float(fr["efd"][j, i]), efd_start=None if es is None else float(es[i]))
                 for i in KEEP]
            x = np.array([np.append(q.x, q.Tm) for q in r])
            v = np.array([q.valid for q in r])
        else:
            x6, vv, tm = bank.update(k, t, fr["V"][j], fr["I"][j], fr["efd"][j], es)
            x = np.column_stack((x6, tm))[KEEP]
            v = np.asarray(vv)[KEEP]
        est.append(x)
        valid.append(v)
    members = filters if bank is None else bank.filters
    counters = np.array([[m.counters[c] for c in ("steps", "rejected", "nonfinite", "gate_released", "cov_repairs")]
                         for m in (members[i] for i in KEEP)])
    return np.array(est), np.array(valid), counters


def make_reference():
    ctx = contexts()
    fr = make_frames()
    out = {k: v for k, v in fr.items()}
    for name, (kind, model, ch) in VARIANTS.items():
        e, v, c = drive(kind, model, ch, ctx, fr)
        out[f"{name}/x"], out[f"{name}/valid"], out[f"{name}/counters"] = e, v, c
        print(f"{name}: counters {c.sum(axis=0).tolist()}", file=sys.stderr)
    REF.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REF, **out)
    print(f"wrote {REF}", file=sys.stderr)


# ---------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def stored():
    with np.load(REF) as z:
        return {k: z[k] for k in z.files}


@pytest.fixture(scope="module")
def ctx():
    return contexts()


@pytest.mark.parametrize("name", list(VARIANTS))
def test_estimates_equal_stored_reference(stored, ctx, name):
    kind, model, ch = VARIANTS[name]
    fr = {k: stored[k] for k in ("V", "I", "efd", "efd_start", "phi")}
    x, v, c = drive(kind, model, ch, ctx, fr)
    ref = stored[f"{name}/x"]
    d = np.abs(x - ref)
    d[:, :, 0] = np.abs((x[:, :, 0] - ref[:, :, 0] + math.pi) % (2 * math.pi) - math.pi)
    assert d.max() < 1e-10, (name, float(d.max()))
    assert np.array_equal(v, stored[f"{name}/valid"])
    assert np.array_equal(c, stored[f"{name}/counters"])
    # the stored run exercised every path of the cycle (sums over the kept members)
    if kind == "local" or model == "sixth":
        steps, rejected, nonfinite, released, repairs = c.sum(axis=0)
        assert rejected >= 2 and nonfinite >= 3 and repairs >= 1


# ---------------------------------------------------------------------------------------------------
# filterpy: the same cycle as filterpy's UnscentedKalmanFilter on a small nonlinear problem
from filterpy.kalman import JulierSigmaPoints, MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform


class _NoRedraw(UnscentedKalmanFilter):
    """filterpy's UKF whose update uses the propagated sigma points (filterpy 1.4.5 does; 2.0 draws fresh
    points of the prior after ``predict``): the prior from filterpy's own ``compute_process_sigmas`` and
    ``unscented_transform``, nothing redrawn."""

    def predict(self, dt=None, **fx_args):
        self.compute_process_sigmas(self._dt if dt is None else dt, **fx_args)
        self.x, self.P = unscented_transform(self.sigmas_f, self.Wm, self.Wc, self.Q)


class _Redraw(_NoRedraw):
    """filterpy's UKF drawing fresh sigma points of the prior for the update (filterpy 2.0's ``predict``)."""

    def predict(self, dt=None, **fx_args):
        super().predict(dt, **fx_args)
        self.sigmas_f = self.points_fn.sigma_points(self.x, self.P)


def _stock_redraws() -> bool:
    """Whether the installed filterpy's own UnscentedKalmanFilter redraws sigma points after predict."""
    pts = MerweScaledSigmaPoints(2, alpha=0.5, beta=2.0, kappa=0.0)
    kf = UnscentedKalmanFilter(2, 1, 1.0, hx=lambda x: x[:1], fx=lambda x, dt: 2.0 * x, points=pts)
    kf.x, kf.P, kf.Q = np.array([1.0, 0.5]), np.eye(2), np.eye(2)
    kf.predict()
    return not np.allclose(kf.sigmas_f, 2.0 * pts.sigma_points(np.array([1.0, 0.5]), np.eye(2)))


@pytest.mark.parametrize("sigma", ["merwe", "julier"])
@pytest.mark.parametrize("redraw", [False, True])
def test_cycle_equals_filterpy_ukf(ctx, sigma, redraw):
    """The problem: one generator's sixth-order model with a Tm random walk (7 states; sin/cos of the rotor
    angle in the measurement, products of states and currents in the dynamics), V and Efd held per
    interval, the stator current measured; 400 cycles with a swinging terminal voltage, noisy
    measurements and an offset start, gate open.  filterpy gets the same sigma-point object (weights),
    Q, R, the same fx/hx (the bank's batched process and measurement functions, one point at a time),
    and the same held inputs; posterior mean and covariance after every cycle agree to 1e-10 (relative
    to the filter's own standard deviations), both with the propagated sigma points (our default) and
    with fresh ones of the prior (``redraw``: filterpy 2.0's UnscentedKalmanFilter)."""
    c = ctx[12]
    tun = DSETuning(tve_pct=0.1, sigma=sigma, alpha=0.5, beta=2.0, kappa=0.0 if sigma == "merwe" else 1.0,
                    gate_alpha=None, redraw=redraw)
    x0 = make_estimator(c, tuning=tun).x + np.array([0.02, 1e-4, 0.01, -0.01, 0.01, 0.0, 0.01])
    ours = make_estimator(c, tuning=tun, x0=x0)
    b = ours.bank
    n = ours.n
    pts = (MerweScaledSigmaPoints(n, alpha=0.5, beta=2.0, kappa=0.0) if sigma == "merwe"
           else JulierSigmaPoints(n, kappa=1.0))
    assert np.array_equal(pts.Wm, ours.Wm) and np.array_equal(pts.Wc, ours.Wc)

    def fx(x, dt, V, efd):
        return b.batch.propagate(x.reshape(n, 1, 1), np.array([[V.real]]), np.array([[V.imag]]),
                                 np.array([[efd]]), dt, 1)[:, 0, 0]

    def hx(x, V):
        return b.batch.h(x.reshape(n, 1, 1), np.array([[V.real]]), np.array([[V.imag]]))[0, 0]

    cls = _Redraw if redraw else _NoRedraw
    kf = cls(dim_x=n, dim_z=2, dt=c.Ts, hx=hx, fx=fx, points=pts)
    kf.x, kf.P = x0.copy(), ours.P0.copy()
    stock = UnscentedKalmanFilter(dim_x=n, dim_z=2, dt=c.Ts, hx=hx, fx=fx, points=pts)
    use_stock = _stock_redraws() == redraw      # the installed filterpy's own class, where it is this variant
    stock.x, stock.P = x0.copy(), ours.P0.copy()
    rng = np.random.default_rng(3)
    x_true = np.array([c.eq[k] for k in ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q")] + [c.eq["Te"]])
    e_prev = None
    worst = 0.0
    for k in range(400):
        t = 0.01 * k
        V = c.V0 * (1.0 + 0.05 * math.sin(2 * math.pi * 1.3 * t)) * complex(math.cos(0.02 * math.sin(t)),
                                                                            math.sin(0.02 * math.sin(t)))
        efd = c.Efd0 * (1.0 + 0.1 * math.sin(2 * math.pi * 0.7 * t))
        if k:
            x_true = fx(x_true, 0.01, V, 0.5 * (efd + e_prev))
        I_true = complex(*hx(x_true, V))
        I = I_true + 1e-3 * abs(I_true) * complex(*rng.normal(size=2))
        est = ours.update(LocalMeasurement(k, t, V, I), efd=efd)
        r = ours.z_var * (abs(I) ** 2 + (abs(V) / ours.model.x_meas) ** 2)
        for f in (kf, stock) if use_stock else (kf,):
            if k:
                dt = t - 0.01 * (k - 1)
                f.Q = ours.Q * (dt / c.Ts)
                f.predict(dt=dt, V=V, efd=0.5 * (efd + e_prev))
            else:                                      # our first frame: no prediction, the update only
                f.sigmas_f = pts.sigma_points(f.x, f.P)
            f.update(np.array([I.real, I.imag]), R=np.diag([r, r]), V=V)
            sd = np.sqrt(np.diag(f.P))
            dxk = np.abs(ours.x - f.x) / sd
            dPk = np.abs(ours.P - f.P) / np.outer(sd, sd)
            worst = max(worst, float(dxk.max()), float(dPk.max()))
            assert np.abs(ours.x - f.x).max() < 1e-10
        e_prev = efd
    assert worst < 1e-10, worst
    # a real estimation problem: the estimate converged from its offset start
    assert abs(est.delta - x_true[0]) < 5e-3 and ours.n_rejected == 0


if __name__ == "__main__":
    if "--make-reference" in sys.argv:
        make_reference()
    else:
        print("usage: python -m tests.test_ukf_cycle --make-reference", file=sys.stderr)
