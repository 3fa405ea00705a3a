"""Benchmark: full linearization (step-map Jacobian by central differences) + eigen decomposition +
participation factors + inter-area identification of the 16-machine closed loop.  Target < 2 s.

    .venv/bin/python benchmarks/bench_modal.py [--repeat 5] [--threads N]

BLAS threads are pinned to 1 by default (OPENBLAS/OMP/MKL_NUM_THREADS, set before numpy loads):
for a ~200 x 200 eigenproblem threading only adds overhead.
"""
from __future__ import annotations

import argparse
import os
import sys


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1, help="BLAS threads (0 = leave the environment alone)")
    ap.add_argument("--controllers", default="AVR,PSS")
    a = ap.parse_args(argv)
    if a.threads:
        for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[v] = str(a.threads)
    import time

    import numpy as np

    from lyapgrid.linearize import closed_loop_modes
    closed_loop_modes("AVR")  # warm-up (imports, data file, network factorization)
    ok = True
    for c in a.controllers.split(","):
        walls, parts = [], []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            r = closed_loop_modes(c)
            walls.append(time.perf_counter() - t0)
            parts.append(r.meta["timing_s"])
        best = int(np.argmin(walls))
        p = parts[best]
        print(f"{c:6s} {len(r.state_names)} states: total {min(walls):.3f} s (median {np.median(walls):.3f} s)  "
              f"[build {p['build']:.3f}, Jacobian {p['jacobian']:.3f} ({2 * (len(r.state_names) + len(r.meta['frozen_states']))} "
              f"step-map calls), eigen+participation {p['eigen_participation']:.3f}]  "
              f"{len(r.inter_area_modes())} inter-area modes")
        ok &= min(walls) < 2.0
    print(f"BLAS threads: {os.environ.get('OPENBLAS_NUM_THREADS', 'default')}; target < 2 s: {'met' if ok else 'MISSED'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
