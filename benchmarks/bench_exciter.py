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

``--count``: instead of CPU seconds, count the instructions each run executes (valgrind's callgrind,
instrumentation switched on only around the run itself by client requests from a small C helper compiled
with gcc).  Counts do not depend on what else the machine is doing, so the ratios hold on a shared
machine where CPU times scatter by 30 %; about 5 min for the four cases both ways (and the --before tree).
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


_COUNT_CHILD = """
import ctypes, json, os, sys
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from grid_sim_node.scenario import load_scenario
from lyapgrid.closed_loop import build_run
cg = ctypes.CDLL(sys.argv[2])
def build(sc, law, st, exc):
    if exc is None:                               # the tree's default plant (also a tree without exciter names)
        return build_run(load_scenario(sc), law, st)
    from grid_sim_node.plant import PlantConfig, exciter_params
    return build_run(load_scenario(sc), law, st, PlantConfig(exciter=exciter_params(exc)))
for i, (sc, law, st, T, exc) in enumerate(json.loads(sys.argv[1])):
    sim, loop = build(sc, law, st, exc)
    sim.run(0.05, loop)                           # imports, compiled code loaded, first-call paths
    cg.lg_start()
    sim.run(T, loop)
    cg.lg_stop(str(i).encode())
"""

_CG_HELPER = r"""
#include <valgrind/callgrind.h>
void lg_start(void) { CALLGRIND_START_INSTRUMENTATION; CALLGRIND_ZERO_STATS; }
void lg_stop(const char *label) { CALLGRIND_DUMP_STATS_AT(label); CALLGRIND_STOP_INSTRUMENTATION; }
"""


def instruction_counts(tree: str, runs: list, child: str = _COUNT_CHILD) -> list:
    """Instructions executed by each run of ``runs`` [(scenario, law, states, T, exciter or None)] in the
    checkout ``tree``, under callgrind with instrumentation on only while the run integrates.  ``child``:
    the script that runs them (argv[1] the runs as JSON, argv[2] the helper library; it calls
    ``lg_start()`` and ``lg_stop(str(i))`` around run i)."""
    import glob
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        src, lib = os.path.join(d, "cg.c"), os.path.join(d, "libcg.so")
        open(src, "w").write(_CG_HELPER)
        subprocess.run(["gcc", "-shared", "-fPIC", "-O1", "-o", lib, src], check=True)
        py = os.path.realpath(sys.executable)     # the interpreter itself: valgrind does not follow the venv link
        site = [p for p in sys.path if p.endswith("site-packages")]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([tree, *site]))
        out = os.path.join(d, "cg.out")
        subprocess.run(["valgrind", "--tool=callgrind", "--instr-atstart=no", f"--callgrind-out-file={out}",
                        py, "-c", child, json.dumps(runs), lib], env=env, cwd=tree, check=True,
                       capture_output=True, text=True)
        counts = {}
        for f in glob.glob(out + ".*"):
            label, total = None, None
            for line in open(f):
                if line.startswith("desc: Trigger: Client Request: "):
                    label = line.split(": ")[-1].strip()
                elif line.startswith(("summary:", "totals:")) and total is None:
                    total = int(line.split()[1])
            if label is not None and total is not None:
                counts[int(label)] = total
        return [counts[i] for i in range(len(runs))]


def count_mode(tree: str | None):
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    runs = [(sc, law, st, T, exc) for _, sc, law, st, T in CASES for exc in ("ideal", "st1a")]
    n = instruction_counts(here, runs)
    print("instructions per simulated s (callgrind, the run alone); ratio st1a / ideal")
    worst = 0.0
    for k, (label, *_, T) in enumerate(CASES):
        ideal, st1a = n[2 * k] / T, n[2 * k + 1] / T
        worst = max(worst, st1a / ideal)
        print(f"  {label:48s} ideal {ideal / 1e9:.3f} G  st1a {st1a / 1e9:.3f} G  ratio {st1a / ideal:.2f}")
    print(f"largest ratio {worst:.2f} (issue 17's budget: 1.20)")
    if tree:
        nb = instruction_counts(tree, [(sc, law, st, T, None) for _, sc, law, st, T in CASES])
        print(f"default plant, instructions per simulated s: before = {tree}, after = this tree")
        for k, (label, *_, T) in enumerate(CASES):
            b, a = nb[k] / T, n[2 * k + 1] / T
            print(f"  {label:48s} before {b / 1e9:.3f} G  after {a / 1e9:.3f} G  ratio {a / b:.2f}")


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
    ap.add_argument("--count", action="store_true", help="count instructions under callgrind instead of timing")
    a = ap.parse_args()
    if a.count:
        count_mode(a.before)
        return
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
