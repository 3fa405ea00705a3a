"""Benchmark of the atlas on Dask: engine overhead per task, parallel efficiency 1 -> 2 workers, the cost
of one case and the projected time of the full atlas on N workers.

    .venv/bin/python benchmarks/bench_atlas.py [--part overhead,efficiency,cost] [--tasks 400]
                                               [--eff-tol-ms 16] [--cost-faults 2]

* overhead: ``--tasks`` no-op tasks through ``lyapgrid.execution`` (submission, scheduling, result
  transfer, the ordered gather) on an embedded cluster of 1 and of 2 worker processes; seconds per
  task, compared with the measured cost of one atlas case (< 5 % wanted).
* efficiency: the same atlas cases (PSS and LYPF2 at six faults, ``--eff-tol-ms`` bisection, no W_tk)
  on an embedded cluster of 1 worker, then of 2, then 2 and 1 again (drift of the shared machine
  averages out); efficiency = T1 / (2 T2) (>= 85 % wanted).  The machine's load average is printed: other
  processes on the two cores take their share and show up as lost efficiency.
* cost: full-setting cases (1 ms bisection, W_tk of the 180 ms clearing, true states) of each of the
  five laws at ``--cost-faults`` faults, on 2 workers; CPU seconds per case by law (what a case takes
  on an idle core, whatever else runs on the machine), and the full atlas (136 faults x 5 laws)
  projected on N idle workers from them.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def noop(x):
    return x


def _engine(n):
    from lyapgrid.execution import Engine
    e = Engine(n_workers=n)
    t0 = time.perf_counter()
    e.start()                                # a Dask cluster even for one worker (no in-process shortcut)
    e.map(noop, list(range(2 * n)))          # workers up and importing done
    return e, time.perf_counter() - t0


def overhead(tasks):
    out = {}
    for n in (1, 2):
        e, start = _engine(n)
        try:
            t0 = time.perf_counter()
            e.map(noop, list(range(tasks)))
            dt = time.perf_counter() - t0
        finally:
            e.close()
        out[n] = {"start_s": start, "per_task_s": dt / tasks}
        print(f"  {n} worker(s): cluster start {start:.2f} s, {tasks} no-op tasks {dt:.2f} s "
              f"= {1e3 * dt / tasks:.2f} ms per task")
    return out


def eff_cases(tol):
    from lyapgrid.studies.atlas import Case, Settings
    from lyapgrid.studies.cct import Fault
    faults = [Fault(54, (53, 54)), Fault(60, (60, 61)), Fault(47, (47, 48)), Fault(27, (27, 53)),
              Fault(41, (40, 41)), Fault(36, (36, 61))]
    st = Settings(tol_ms=tol, wtk_clear_ms=None)
    return [Case(f, c, 0, st) for f in faults for c in ("PSS", "LYPF2")]


def efficiency(tol):
    from lyapgrid.studies.atlas import run_case
    cases = eff_cases(tol)
    walls = {1: [], 2: []}
    util = {}
    rows = None
    for n in (1, 2, 2, 1):
        e, _ = _engine(n)
        try:
            t0 = time.perf_counter()
            r = e.map(run_case, cases)
            walls[n].append(time.perf_counter() - t0)
        finally:
            e.close()
        res = [(x["cct_ms"], x["bracket_lo_ms"], x["bracket_hi_ms"]) for x in r]
        assert rows is None or res == rows, "results differ between runs"
        rows = res
        busy = sum(x["wall_s"] for x in r)
        util.setdefault(n, []).append(busy / (n * walls[n][-1]))
        print(f"  {n} worker(s): {len(cases)} cases in {walls[n][-1]:.1f} s; the workers were inside a case "
              f"{100 * util[n][-1]:.1f} % of the time (case walls {busy:.1f} s, case CPU "
              f"{sum(x['cpu_s'] for x in r):.1f} s); load average {os.getloadavg()[0]:.1f}")
    t1, t2 = sum(walls[1]) / 2, sum(walls[2]) / 2
    eff = t1 / (2 * t2)
    print(f"  T1 {t1:.1f} s, T2 {t2:.1f} s: speed-up {t1 / t2:.2f}, efficiency {100 * eff:.0f} % (wall clock; "
          "meaningful on an idle machine)")
    print("  worker utilization (time inside cases / workers x wall, what the engine and the scheduling lose, "
          "independent of other load): " + ", ".join(f"{n} worker(s) {100 * sum(u) / len(u):.1f} %" for n, u in util.items()))
    return {"T1_s": t1, "T2_s": t2, "efficiency": eff, "cases": len(cases), "runs": walls, "utilization": util}


def cost(n_faults):
    from lyapgrid.execution import map_tasks
    from lyapgrid.studies.atlas import Case, Settings, contingencies, run_case
    from lyapgrid.studies.common import LAWS_PAPER
    faults, _ = contingencies()
    pick = [faults[round(k * (len(faults) - 1) / max(1, n_faults - 1))] for k in range(n_faults)]
    cases = [Case(f, c, 0, Settings()) for f in pick for c in LAWS_PAPER]
    t0 = time.perf_counter()
    rows = map_tasks(run_case, cases, n_workers=2,
                     progress=lambda m: print("   ", m, flush=True), label=lambda c, r: c.label, unit="cases")
    wall = time.perf_counter() - t0
    by = {c: [r["cpu_s"] for r in rows if r["controller"] == c] for c in LAWS_PAPER}
    mean = {c: sum(v) / len(v) for c, v in by.items()}
    per_case = sum(mean.values()) / len(mean)
    n_full = len(faults) * len(LAWS_PAPER)
    print(f"  {len(cases)} cases in {wall:.0f} s on 2 workers (load average {os.getloadavg()[0]:.1f}; case walls "
          f"{sum(r['wall_s'] for r in rows):.0f} s, case CPU {sum(r['cpu_s'] for r in rows):.0f} s)")
    print("  CPU seconds per case (1 ms, W_tk; = wall seconds on an idle core): "
          + ", ".join(f"{c} {v:.1f}" for c, v in mean.items()) + f"; mean {per_case:.1f}")
    longest = max(r["cpu_s"] for r in rows)
    print(f"  full atlas, true states: {len(faults)} faults x {len(LAWS_PAPER)} laws = {n_full} cases, "
          f"{n_full * per_case / 3600:.1f} worker-hours")
    print(f"  {'workers':>8s} {'projected wall':>15s}")
    for n in (1, 2, 8, 32, 128, n_full):
        t = max(n_full * per_case / n, longest)
        print(f"  {n:8d} {t / 3600:13.2f} h" if t >= 3600 else f"  {n:8d} {t / 60:13.1f} min")
    return {"per_case_s": mean, "mean_s": per_case, "cases": len(cases), "full_cases": n_full,
            "longest_case_s": longest}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", default="overhead,efficiency,cost")
    ap.add_argument("--tasks", type=int, default=400)
    ap.add_argument("--eff-tol-ms", type=float, default=16.0)
    ap.add_argument("--cost-faults", type=int, default=2)
    a = ap.parse_args(argv)
    parts = a.part.split(",")
    print(f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}")
    res = {}
    if "overhead" in parts:
        print("engine overhead (no-op tasks):")
        res["overhead"] = overhead(a.tasks)
    if "efficiency" in parts:
        print(f"parallel efficiency, 1 -> 2 workers ({a.eff_tol_ms:g} ms bisection, no W_tk):")
        res["efficiency"] = efficiency(a.eff_tol_ms)
    if "cost" in parts:
        print("cost of a case (full settings) and the full atlas:")
        res["cost"] = cost(a.cost_faults)
    if "overhead" in res and ("cost" in res or "efficiency" in res):
        case = res["cost"]["mean_s"] if "cost" in res else res["efficiency"]["T1_s"] / res["efficiency"]["cases"]
        for n, o in res["overhead"].items():
            print(f"engine overhead with {n} worker(s): {o['per_task_s'] * 1e3:.2f} ms per task = "
                  f"{100 * o['per_task_s'] / case:.3f} % of a case ({case:.1f} s)")
    return res


if __name__ == "__main__":
    main()
