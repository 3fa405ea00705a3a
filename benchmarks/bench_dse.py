"""Benchmark of the local UKF: microseconds per estimator step per generator, and the in-process cost
of 16 estimators at 100 frames/s as a fraction of real time; and the same 16 filters stepped as one
``UKFBank`` (dse_node/bank.py): microseconds per bank update (all 16) against 16 LocalUKF updates.

    .venv/bin/python benchmarks/bench_dse.py [--steps 1000] [--model sixth|third|both] [--repeats 3]

Measured on recorded frames of the fault54 case (so the filter does real work: fault, clearing, swings),
TVE 1 %, one estimator per generator, called exactly as the closed loop calls it.  The machine is shared:
each figure is the best of ``--repeats`` interleaved runs, in wall and in process CPU time; the ratio
bank / 16 LocalUKF is the figure to compare across machines.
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


def bench_pair(model, ctx, frames, tve, repeats=3):
    """Per frame (all 16 generators): 16 LocalUKF.update calls vs one UKFBank.estimates call on the same
    frames.  Best of ``repeats`` interleaved runs, wall and CPU; returns us per frame and the ratios."""
    from dataclasses import replace
    from dse_node import DSETuning, make_bank, make_estimator
    from machine_models.signals import LocalMeasurement
    tun = replace(DSETuning(), tve_pct=tve)
    meas = [[LocalMeasurement(k, t, complex(V[i]), complex(I[i])) for i in range(16)] for k, t, V, I, _ in frames]
    efds = [[float(e[i]) for i in range(16)] for *_, e in frames]
    best = {"local": [float("inf")] * 2, "bank": [float("inf")] * 2}
    for _ in range(repeats):
        ests = [make_estimator(c, model=model, tuning=tun) for c in ctx]
        w0, c0 = time.perf_counter(), time.process_time()
        for k in range(len(frames)):
            mk, ek = meas[k], efds[k]
            for i in range(16):
                ests[i].update(mk[i], efd=ek[i])
        w, c = time.perf_counter() - w0, time.process_time() - c0
        best["local"] = [min(best["local"][0], w), min(best["local"][1], c)]
        bank = make_bank(ctx, model=model, tuning=tun)
        w0, c0 = time.perf_counter(), time.process_time()
        for k, t, V, I, e in frames:
            bank.estimates(k, t, V, I, e)
        w, c = time.perf_counter() - w0, time.process_time() - c0
        best["bank"] = [min(best["bank"][0], w), min(best["bank"][1], c)]
    n = len(frames)
    out = {f"{k}_us_per_frame_{u}": 1e6 * best[k][j] / n for k in best for j, u in enumerate(("wall", "cpu"))}
    out["ratio_wall"] = best["bank"][0] / best["local"][0]
    out["ratio_cpu"] = best["bank"][1] / best["local"][1]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=1000, help="frames (10 ms each) to replay (default 1000 = 10 s)")
    ap.add_argument("--model", default="both", choices=["sixth", "third", "both"])
    ap.add_argument("--tve", type=float, default=1.0)
    ap.add_argument("--repeats", type=int, default=3, help="interleaved repeats of the bank comparison (best is kept)")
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
    print()
    print("one frame, all 16 generators: 16 LocalUKF.update calls vs one UKFBank update "
          f"(best of {a.repeats} interleaved runs)")
    print(f"{'model':6s} {'16 LocalUKF us':>15s} {'UKFBank us':>11s} {'bank/16 LocalUKF':>17s}   (wall | cpu)")
    for m in models:
        bench_pair(m, ctx, frames[:50], a.tve, repeats=1)  # warm-up
        r = bench_pair(m, ctx, frames, a.tve, repeats=a.repeats)
        out[m]["bank"] = r
        print(f"{m:6s} {r['local_us_per_frame_wall']:7.0f} | {r['local_us_per_frame_cpu']:5.0f} "
              f"{r['bank_us_per_frame_wall']:5.0f} | {r['bank_us_per_frame_cpu']:4.0f} "
              f"{r['ratio_wall']:8.3f} | {r['ratio_cpu']:.3f}   "
              f"(bank: {100 * r['bank_us_per_frame_cpu'] * 100 * 1e-6:.1f} % of real time at 100 frames/s, cpu)")
    return out


if __name__ == "__main__":
    main()
