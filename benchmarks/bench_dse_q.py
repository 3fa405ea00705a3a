"""Why the DSE's process noise Q is what it is: tracking RMSE on the bus-54 fault for several Q settings.

The filter's Q (dse_node/tuning.py, ``q_sixth``: std per 10 ms frame) differs from a simple reading of
the paper's Q, which gives every state 1e-4 per step with omega in rad/s: delta 1e-4 rad (ours 1e-5, 10x
smaller) and omega 1e-4 rad/s = 2.65e-7 pu (ours 3e-6 pu, 11x larger).  This runs the DSE tracking study
(``lyapgrid.dse_study.run_tracking``: the plant with its analog PSS on true states, the 16 sixth-order
filters alongside on noisy PMU frames) for the four combinations of those two choices, a few seeds, and
prints per setting the delta and omega RMSE over 0-10 s (median and worst of the 16 machines, mean over
seeds), the mean over machines of the RMSE of the other states, and the gate's rejections and releases.

    python benchmarks/bench_dse_q.py                 # 0.1 % TVE, seeds 0 1 2 (about 2 min)
    python benchmarks/bench_dse_q.py --tve 1 --seeds 0 1 2 3
    python benchmarks/bench_dse_q.py --exciter ideal      # the paper's unlimited exciter
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from dse_node import DSETuning
from grid_sim_node.plant import EXCITERS, PlantConfig, exciter_params
from lyapgrid.dse_study import rmse, run_tracking
from machine_models import OMEGA_S, SIXTH_STATES

DEFAULT_Q = DSETuning().q_sixth
PAPER_DELTA, PAPER_OMEGA = 1e-4, 1e-4 / OMEGA_S      # 1e-4 rad and 1e-4 rad/s per step

SETTINGS = {
    "ours (delta 1e-5, omega 3e-6 pu)": DEFAULT_Q,
    "paper reading (delta 1e-4, omega 2.65e-7 pu)": (PAPER_DELTA, PAPER_OMEGA) + DEFAULT_Q[2:],
    "delta 1e-4, omega 3e-6 pu": (PAPER_DELTA,) + DEFAULT_Q[1:],
    "delta 1e-5, omega 2.65e-7 pu": (DEFAULT_Q[0], PAPER_OMEGA) + DEFAULT_Q[2:],
}


def measure(q, tve, seeds, duration, scenario="fault54", config=None):
    tun = replace(DSETuning(), q_sixth=tuple(q))
    per_seed = []
    for s in seeds:
        res = run_tracking(scenario, tve_pct=tve, seed=s, duration=duration, models=("sixth",), tuning=tun,
                           config=config)
        r = rmse(res, "sixth")
        a = np.array([[r[g][k] for k in SIXTH_STATES] for g in res["gens"]])      # (16, 6)
        ests = res["estimators"]["sixth"]
        per_seed.append(dict(rmse=a, rejected=sum(e.n_rejected for e in ests),
                             released=sum(e.n_gate_released for e in ests)))
    A = np.mean([p["rmse"] for p in per_seed], axis=0)
    return dict(rmse=A, rejected=np.mean([p["rejected"] for p in per_seed]),
                released=np.mean([p["released"] for p in per_seed]))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tve", type=float, default=0.1, help="PMU TVE in %% (default 0.1)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--exciter", default="st1a", choices=list(EXCITERS), help="plant exciter (default %(default)s)")
    args = ap.parse_args(argv)
    config = PlantConfig(exciter=exciter_params(args.exciter))
    print(f"bus-54 fault, PSS on true states, exciter {args.exciter}, 16 sixth-order filters, TVE {args.tve} %, "
          f"seeds {args.seeds}, 0-{args.duration:g} s; RMSE mean over seeds", file=sys.stderr)
    rows = []
    for name, q in SETTINGS.items():
        t0 = time.perf_counter()
        m = measure(q, args.tve, args.seeds, args.duration, config=config)
        A = m["rmse"]
        rows.append((name, np.median(A[:, 0]), A[:, 0].max(), np.median(A[:, 1]), A[:, 1].max(),
                     A[:, 2:].mean(), m["rejected"], m["released"]))
        print(f"  {name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    hdr = (f"{'Q setting':<46} {'delta med':>10} {'delta max':>10} {'omega med':>10} {'omega max':>10} "
           f"{'fluxes':>9} {'rejected':>9} {'released':>9}")
    print(hdr)
    print(f"{'':<46} {'(rad)':>10} {'(rad)':>10} {'(pu)':>10} {'(pu)':>10} {'(pu)':>9} {'(frames)':>9} {'(frames)':>9}")
    for r in rows:
        print(f"{r[0]:<46} {r[1]:10.2e} {r[2]:10.2e} {r[3]:10.2e} {r[4]:10.2e} {r[5]:9.2e} {r[6]:9.0f} {r[7]:9.0f}")


if __name__ == "__main__":
    main()
