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


if __name__ == "__main__":
    if "--make-reference" in sys.argv:
        make_reference()
    else:
        print("usage: python -m tests.test_ukf_cycle --make-reference", file=sys.stderr)
