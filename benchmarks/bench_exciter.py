"""What the IEEE 421.5 ceilings cost: the same runs with the ideal exciter (the plant's folded RHS alone,
the code path of the paper's unlimited exciter) and with the default ceilings (the compiled exciter kernel
and the located limit crossings), interleaved in one process, CPU seconds per simulated second.

The runs are the building blocks of the studies: a CCT bisection step (bus-54 fault, 11.2 s, true
states), a cost run on estimates, a fault run of LYP1 (whose commands ride the ceiling during the fault).
Usage: .venv/bin/python benchmarks/bench_exciter.py [--repeat 3] [--before TREE]

``--before TREE``: also time the same runs with the default plant of another checkout of the project
(for example ``git worktree add /tmp/before <commit>``; before issue 17 its default was the ideal
exciter with the numpy right-hand side), in subprocesses interleaved with this tree's: before/after in one
sitting.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import time  # noqa: E402

from grid_sim_node.plant import PlantConfig, exciter_params  # noqa: E402
from grid_sim_node.scenario import load_scenario  # noqa: E402
from lyapgrid.closed_loop import build_run  # noqa: E402

CASES = [("CCT step: PSS, fault54 180 ms, true, 11.2 s", "fault54", "PSS", "true", 11.2),
         ("CCT step: LYP1, fault54 180 ms, true, 11.2 s", "fault54", "LYP1", "true", 11.2),
         ("CCT step: LYPF2, fault54 180 ms, true, 11.2 s", "fault54", "LYPF2", "true", 11.2),
         ("cost run: PSS, tm-step, estimated, 12 s", "tm-step", "PSS", "estimated", 12.0)]


def one(scenario, law, states, duration, exciter):
    sim, loop = build_run(load_scenario(scenario), law, states, PlantConfig(exciter=exciter_params(exciter)))
    t0 = time.process_time()
    sim.run(duration, loop)
    return (time.process_time() - t0) / duration


_CHILD = """
import json, os, sys, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from grid_sim_node.scenario import load_scenario
from lyapgrid.closed_loop import build_run
out = []
for sc, law, st, T in json.loads(sys.argv[1]):          # warm up: import, compile or load compiled code
    sim, loop = build_run(load_scenario(sc), law, st); sim.run(1.2, loop)
for sc, law, st, T in json.loads(sys.argv[1]):
    sim, loop = build_run(load_scenario(sc), law, st)
    t0 = time.process_time(); sim.run(T, loop); out.append((time.process_time() - t0) / T)
print(json.dumps(out))
"""


def default_plant_times(tree: str) -> list:
    """CPU s per simulated s of CASES with the default plant of the checkout ``tree`` (a subprocess)."""
    env = dict(os.environ, PYTHONPATH=tree)
    cases = json.dumps([(sc, law, st, T) for _, sc, law, st, T in CASES])
    r = subprocess.run([sys.executable, "-c", _CHILD, cases], env=env, cwd=tree, capture_output=True, text=True,
                       check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def before_after(tree: str, repeat: int):
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    default_plant_times(here)
    best = {"before": [float("inf")] * len(CASES), "after": [float("inf")] * len(CASES)}
    for _ in range(repeat):
        for key, t in (("before", tree), ("after", here)):
            best[key] = [min(a, b) for a, b in zip(best[key], default_plant_times(t))]
    print(f"default plant, CPU s per simulated s: before = {tree}, after = this tree (min over {repeat})")
    for (label, *_), b, a in zip(CASES, best["before"], best["after"]):
        print(f"  {label:48s} before {b:.4f}  after {a:.4f}  ratio {a / b:.2f}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--before", metavar="TREE", help="another checkout whose default plant to time beside this one")
    a = ap.parse_args()
    if a.before:
        before_after(a.before, a.repeat)
    one("fault54", "PSS", "true", 1.3, "st1a")          # compile / warm the caches once
    print("CPU s per simulated s (min over repeats, ideal and st1a interleaved); ratio st1a / ideal")
    worst = 0.0
    for label, sc, law, st, T in CASES:
        best = {"ideal": float("inf"), "st1a": float("inf")}
        for _ in range(a.repeat):
            for exc in ("ideal", "st1a"):
                best[exc] = min(best[exc], one(sc, law, st, T, exc))
        r = best["st1a"] / best["ideal"]
        worst = max(worst, r)
        print(f"  {label:48s} ideal {best['ideal']:.4f}  st1a {best['st1a']:.4f}  ratio {r:.2f}")
    print(f"largest ratio {worst:.2f} (issue 17's budget: 1.20)")


if __name__ == "__main__":
    main()
