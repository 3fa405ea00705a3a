"""Benchmark of the local UKF: microseconds per estimator step per generator, and the in-process cost
of 16 estimators at 100 frames/s as a fraction of real time.

    .venv/bin/python benchmarks/bench_dse.py [--steps 2000] [--model sixth|third|both]

Measured on recorded frames of the fault54 case (so the filter does real work: fault, clearing, swings),
TVE 1 %, one estimator per generator, called exactly as the closed loop calls it.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def record_frames(n_steps, tve=1.0, seed=0):
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54", load_grid()), "PSS", states="true", tve_pct=tve, seed=seed)
    frames = []
    for _ in range(n_steps):
        fr = sim.frame()
        frames.append((fr.step, fr.t, fr.V.copy(), fr.I.copy(), sim.plant.efd(sim.plant.X).copy()))
        sim.apply(loop(fr, sim))
        sim.advance()
    return loop.ctx, frames


def bench(model, ctx, frames, tve):
    from dataclasses import replace
    from dse_node import DSETuning, make_estimator
    from machine_models.signals import LocalMeasurement
    ests = [make_estimator(c, model=model, tuning=replace(DSETuning(), tve_pct=tve)) for c in ctx]
    meas = [[LocalMeasurement(k, t, complex(V[i]), complex(I[i])) for i in range(16)] for k, t, V, I, _ in frames]
    efds = [[float(e[i]) for i in range(16)] for *_, e in frames]
    t0 = time.perf_counter()
    per_step = []
    for k in range(len(frames)):
        s0 = time.perf_counter()
        for i in range(16):
            ests[i].update(meas[k][i], efd=efds[k][i])
        per_step.append(time.perf_counter() - s0)
    wall = time.perf_counter() - t0
    n = len(frames)
    us = 1e6 * wall / (16 * n)
    ps = np.array(per_step) * 1e6 / 16
    return dict(us_mean=us, us_median=float(np.median(ps)), us_p99=float(np.percentile(ps, 99)),
                real_time_fraction_16_at_100Hz=16 * 100 * us * 1e-6,
                rejected=sum(e.n_rejected for e in ests), repairs=sum(e.n_cov_repairs for e in ests))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000, help="frames (10 ms each) to replay (default 1000 = 10 s)")
    ap.add_argument("--model", default="both", choices=["sixth", "third", "both"])
    ap.add_argument("--tve", type=float, default=1.0)
    a = ap.parse_args(argv)
    print(f"recording {a.steps} frames of fault54 (TVE {a.tve} %) ...", file=sys.stderr)
    ctx, frames = record_frames(a.steps, a.tve)
    models = ["sixth", "third"] if a.model == "both" else [a.model]
    print(f"{'model':6s} {'us/step/gen mean':>17s} {'median':>8s} {'p99':>8s} {'16 gens @100 Hz':>16s}")
    out = {}
    for m in models:
        bench(m, ctx, frames[:50], a.tve)  # warm-up
        r = bench(m, ctx, frames, a.tve)
        out[m] = r
        print(f"{m:6s} {r['us_mean']:17.1f} {r['us_median']:8.1f} {r['us_p99']:8.1f} "
              f"{100 * r['real_time_fraction_16_at_100Hz']:15.1f}%")
    print("(target: 16 estimators under 5 % of real time, i.e. about 31 us per step per generator)")
    return out


if __name__ == "__main__":
    main()
