"""Benchmark of the control laws: microseconds per control step (one generator), floating-point
operations per step, and the whole in-process closed loop in seconds per simulated second.

    .venv/bin/python benchmarks/bench_controllers.py [--frames 500] [--repeat 5] [--sim-seconds 10]
                                                     [--controller LYP1 --controller ...]

* us/step: ``law.step(meas, est)`` replayed over recorded inputs (16 machines' PMU frames and true
  states of the bus-54 fault run, TVE 0.1 %, from t = 0.5 s so the fault and the swings are in it),
  fresh laws per pass, best of ``--repeat`` (``lyapgrid.studies.computation.time_law``).
* FLOPs/step: estimated from the code line by line (``computation.FLOP_COUNTS``; elementary
  functions counted as one operation and listed separately).
* closed loop: plant (RK4, 5 ms) + network + 16 laws with true states, TVE 0, undisturbed, per
  simulated second (the paper: 0.29-0.39 s per simulated s with DSEs on an i7 PC).
* whole loop, where the time goes: fault54 with true and with estimated states (16 UKFs), TVE 0.1 %,
  split into plant, frame, record, estimators and laws (``computation.closed_loop_breakdown``).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None):
    from lyapgrid.studies import computation as C
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--sim-seconds", type=float, default=10.0)
    ap.add_argument("--controller", action="append")
    a = ap.parse_args(argv)
    laws = a.controller or list(C.LAWS) + ["PSS", "AVR"]
    ctxs, rec = C.record_inputs(a.frames)
    print(f"recorded {len(rec)} frames x {len(ctxs)} machines; best of {a.repeat}")
    print(f"{'law':6s} {'us/step':>9s} {'us/frame(16)':>13s} {'flops/step':>11s} {'elem.fn':>8s} "
          f"{'flops/s@100Hz':>14s} {'loop s/sim s':>13s} {'paper s/sim s':>14s}")
    for law in laws:
        us = C.time_law(law, ctxs, rec, a.repeat)
        fc = C.flop_count(law) if law in C.FLOP_COUNTS else None
        sps = C.closed_loop_speed(law, a.sim_seconds)
        paper = C.PAPER_S_PER_100S.get(law)
        print(f"{law:6s} {us:9.2f} {16 * us:13.1f} {fc['flops_per_step'] if fc else '-':>11} "
              f"{fc['special'] if fc else '-':>8} {100 * fc['flops_per_step'] if fc else '-':>14} {sps:13.4f} "
              f"{f'{paper / 100:.3f}' if paper else '-':>14}")
    print("FLOPs: line-by-line estimate of the code (lyapgrid/studies/computation.py FLOP_COUNTS); "
          "paper: every law < 1e5 FLOPS.")
    print(f"\nwhole loop, fault54, {a.sim_seconds:g} s, TVE 0.1 %: wall s per simulated s and where it goes "
          "(issue 5 target: 0.05 with estimated states)")
    parts = ("plant", "frame", "record", "estimators", "laws")
    print(f"{'law':6s} {'states':9s} {'total':>7s} " + " ".join(f"{p:>10s}" for p in parts))
    for law in laws:
        for states in ("true", "estimated"):
            b = C.closed_loop_breakdown(law, states, a.sim_seconds)
            print(f"{law:6s} {states:9s} {b['total']:7.4f} " + " ".join(f"{b[p]:10.4f}" for p in parts)
                  + ("" if b["in_synchronism"] else f"  (lost synchronism at {b['simulated_s']:.2f} s)"))
    print("plant: integration over the intervals; frame: network solution + PMU at the frame instants; "
          "record: trajectory sample; estimators: the 16 UKFs (one bank update); laws: the 16 laws + loop glue.")


if __name__ == "__main__":
    main()
