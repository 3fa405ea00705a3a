"""The indices the results stand on, each checked against a computation written here from the raw
trajectory (not through lyapgrid.metrics): loss of synchronism, CE/SD of the analysis, and the CCT."""
from __future__ import annotations

import math

import numpy as np
import pytest

from grid_sim_node.scenario import load_scenario
from lyapgrid.closed_loop import build_run


def _angles_speeds(a):
    names = list(a["state_names"])
    d = np.array([a["X"][:, names.index(f"delta_G{g:02d}")] for g in range(1, 17)]).T
    w = np.array([a["X"][:, names.index(f"omega_G{g:02d}")] for g in range(1, 17)]).T
    return d, w


def _independent_stability(a, slip_tol=1e-3):
    """(max |delta_i - delta_COI| in degrees, residual max |omega_i - omega_COI| at the end), by hand."""
    d, w = _angles_speeds(a)
    M = [2.0 * h for h in a["H"]]
    tot = sum(M)
    worst, resid = 0.0, 0.0
    for k in range(len(d)):
        dc = sum(M[i] * d[k, i] for i in range(16)) / tot
        worst = max(worst, max(abs(d[k, i] - dc) for i in range(16)))
    wc = sum(M[i] * w[-1, i] for i in range(16)) / tot
    resid = max(abs(w[-1, i] - wc) for i in range(16))
    return math.degrees(worst), resid


def test_loss_of_synchronism_is_the_first_180_degree_separation():
    """A run that loses synchronism (LYP2, 180 ms fault under the ceilings, integrated on): the simulator's
    loss time is the first frame at which some angle is more than 180 deg from the COI, computed here."""
    sc = load_scenario("fault54").with_fault_timing(1.0, 0.18)
    sim, loop = build_run(sc, "LYP2", stop_on_loss_of_sync=False)
    a = sim.run(4.0, loop).arrays()
    assert sim.lost_sync_time is not None
    d, _ = _angles_speeds(a)
    M = 2.0 * np.asarray(a["H"])
    sep = np.abs(d - (d @ M / M.sum())[:, None]).max(axis=1)
    k = int(np.argmax(sep > math.pi))
    assert sep[k] > math.pi and np.all(sep[:k] <= math.pi)
    assert sim.lost_sync_time == pytest.approx(a["t"][k], abs=1e-9)
    assert math.degrees(sep[k]) < 200.0        # caught at the crossing, not at some later, larger threshold


def test_cost_window_starts_at_the_event():
    """CE and SD of the analysis (lyapgrid.bag_analysis.scenario_metrics, the function that scores bags)
    summed here over the samples from the event (fault start, not clearing) to the end of the window,
    Efd and states referenced to the last sample before the event, angles and speeds to the COI."""
    from lyapgrid.bag_analysis import COST_WINDOW_S, scenario_metrics
    sc = load_scenario("fault54")
    sim, loop = build_run(sc, "LYPF2")
    a = sim.run(4.0, loop).arrays()
    m = scenario_metrics(a, sc.to_dict())
    t = a["t"]
    t_ev = sc.fault["start"]
    k0 = max(k for k in range(len(t)) if t[k] < t_ev - 1e-9)
    win = [k for k in range(len(t)) if t_ev - 1e-9 <= t[k] <= t_ev + COST_WINDOW_S + 1e-9]
    assert t[win[0]] == pytest.approx(t_ev)
    ce = sum((a["efd"][k, i] - a["efd"][k0, i]) ** 2 for k in win for i in range(16))
    names = list(a["state_names"])
    M = 2.0 * np.asarray(a["H"])
    sd = 0.0
    for k in win:
        for s in ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q"):
            row = np.array([a["X"][:, names.index(f"{s}_G{g:02d}")] for g in range(1, 17)]).T
            ref = row[k0].copy()
            val = row[k].copy()
            if s in ("delta", "omega"):
                val = val - val @ M / M.sum()
                ref = ref - ref @ M / M.sum()
            sd += float(np.sum((val - ref) ** 2))
    assert m["CE"] == pytest.approx(ce, rel=1e-10)
    assert m["SD"] == pytest.approx(sd, rel=1e-10)


def test_cct_bracket_holds_under_an_independent_criterion():
    """study cct's bisection for the PSS under the default ceilings (4 ms tolerance): the lower end of the
    bracket is stable and the upper end unstable by the criterion computed here (angle from the COI above
    180 deg at any time, or residual slip above 1e-3 pu 10 s after clearing)."""
    from lyapgrid.studies.cct import bisect_cct
    r = bisect_cct(54, "PSS", tol_ms=4.0)
    lo, hi = (x / 1000.0 for x in r["bracket_ms"])
    assert hi - lo <= 0.004 + 1e-12 and 0.15 < lo < 0.35
    verdict = {}
    for d in (lo, hi):
        sc = load_scenario("fault54").with_fault_timing(1.0, d)
        sim, loop = build_run(sc, "PSS", stop_on_loss_of_sync=False)
        a = sim.run(1.0 + d + 10.0, loop).arrays()
        if not np.all(np.isfinite(a["X"])):
            verdict[d] = False
            continue
        sep, resid = _independent_stability(a)
        verdict[d] = sep <= 180.0 and resid <= 1e-3
    assert verdict[lo] and not verdict[hi], (r, verdict)
