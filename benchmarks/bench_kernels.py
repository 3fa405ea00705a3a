"""Speed of the compiled single source of the device equations (issue 14): before and after in one sitting.

    .venv/bin/python benchmarks/bench_kernels.py --before /tmp/before-14 [--before /tmp/before-14m]
                                                 [--repeat 3] [--count] [--startup] [--andes DIR]

The "before" trees are other checkouts of the project (``git worktree add /tmp/before-14 <commit>``); every
case runs in a fresh subprocess per tree, the trees interleaved, each figure the minimum over ``--repeat``.

* CPU seconds per simulated second (process CPU time of the run alone, after a warm-up that imports and
  loads or compiles the kernels), for: the plant alone (no controller callback, no recording) on the
  bus-54 fault and undisturbed; the in-process closed loop with 16 sixth-order UKFs on estimated states
  with the PSS and with LYPF2 (recording every frame, as ``lyapgrid simulate`` does); with true states
  and the PSS; one CCT bisection (bus 54, PSS, tolerance 1 ms, 12 runs of 11.2 s; CPU seconds in all).
  CPU time, not wall time: on this shared 2-core machine the wall clock of a run stretches with the
  load of the others, its CPU time much less.
* ``--count``: instructions executed by each run (valgrind's callgrind, instrumentation on around the
  run only: ``bench_exciter.instruction_counts``): independent of the load, so the ratios hold exactly.
* ``--startup``: ``lyapgrid simulate`` (LYPF2 on estimated states, 0.05 s) with a warm cache, and with an
  empty one (a fresh ``XDG_CACHE_HOME``: every kernel compiled): wall and CPU seconds of the whole process,
  and whether it said that it compiles.
* ``--andes DIR``: the yardstick, ANDES (``pip install --target DIR andes``; never imported by the project)
  on the same 68-bus case built by ``tests/reference/andes/make_reference.py`` (GENROU, SEXS as the
  unlimited ST1A, no governor, no PSS), bus-54 fault, 10 s at its default step, against this tree's plant
  with the same settings (``exciter_params('ideal')``, no governor): CPU s per simulated s and the ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(HERE / "benchmarks"))

CASES = [  # (label, kind, scenario, law, states, simulated s)
    ("plant alone, fault54, 10 s", "plant", "fault54", None, None, 10.0),
    ("plant alone, undisturbed, 20 s", "plant", "none", None, None, 20.0),
    ("closed loop, 16 UKFs, PSS, fault54, 10 s", "loop", "fault54", "PSS", "estimated", 10.0),
    ("closed loop, 16 UKFs, LYPF2, fault54, 10 s", "loop", "fault54", "LYPF2", "estimated", 10.0),
    ("closed loop, true states, PSS, fault54, 10 s", "loop", "fault54", "PSS", "true", 10.0),
    ("CCT bisection, bus 54, PSS (CPU s in all)", "cct", 54, "PSS", "true", None),
]
TARGETS = {"plant alone, fault54, 10 s": 0.005, "closed loop, 16 UKFs, PSS, fault54, 10 s": 0.02,
           "closed loop, 16 UKFs, LYPF2, fault54, 10 s": 0.03, "CCT bisection, bus 54, PSS (CPU s in all)": 2.0}

_CHILD = """
import json, os, sys, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from grid_sim_node.scenario import load_scenario
from grid_sim_node.simulation import Simulation
from lyapgrid.closed_loop import build_run
kind, sc, law, st, T = json.loads(sys.argv[1])
if kind == "cct":
    from lyapgrid.studies.cct import bisect_cct
    bisect_cct(sc, law, tol_ms=200.0)                       # warm: imports, kernels loaded
    t0 = time.process_time(); r = bisect_cct(sc, law)
    print(json.dumps([time.process_time() - t0, r["cct_ms"]]))
    sys.exit(0)
def make():
    if kind == "plant":
        sim = Simulation(load_scenario(sc))
        return sim, lambda d: sim.run(d, None, record=False)
    sim, loop = build_run(load_scenario(sc), law, st)
    return sim, lambda d: sim.run(d, loop)
_, run = make(); run(0.3)                                      # warm: imports, kernels loaded, first-call paths
sim, run = make(); run(0.02)
t0 = time.process_time(); run(T)
print(json.dumps([(time.process_time() - t0) / T, bool(sim.in_synchronism)]))
"""

_COUNT = """
import ctypes, json, os, sys
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from grid_sim_node.scenario import load_scenario
from grid_sim_node.simulation import Simulation
from lyapgrid.closed_loop import build_run
cg = ctypes.CDLL(sys.argv[2])
for i, (kind, sc, law, st, T) in enumerate(json.loads(sys.argv[1])):
    if kind == "plant":
        sim = Simulation(load_scenario(sc)); run = lambda d: sim.run(d, None, record=False)
    else:
        sim, loop = build_run(load_scenario(sc), law, st); run = lambda d: sim.run(d, loop)
    run(0.05)
    cg.lg_start()
    run(T)
    cg.lg_stop(str(i).encode())
"""


def child(tree: str, case) -> list:
    _, kind, sc, law, st, T = case
    env = dict(os.environ, PYTHONPATH=str(tree))
    r = subprocess.run([sys.executable, "-c", _CHILD, json.dumps([kind, sc, law, st, T])], env=env, cwd=tree,
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{tree}: {case[0]}: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def speed(trees: dict, repeat: int):
    names = list(trees)
    print(f"CPU s per simulated s (min over {repeat}, trees interleaved); ratio = after / before")
    for case in CASES:
        best = {k: float("inf") for k in names}
        extra = {}
        for _ in range(repeat):
            for k in names:
                v, x = child(trees[k], case)
                best[k] = min(best[k], v)
                extra[k] = x
        after = best["after"]
        parts = [f"{k} {best[k]:.4f}" for k in names if k != "after"]
        ratios = [f"x{after / best[k]:.2f} vs {k}" for k in names if k != "after"]
        tgt = TARGETS.get(case[0])
        mark = "" if tgt is None else f"  target {tgt:g}: {'met' if after <= tgt else 'NOT met'}"
        print(f"  {case[0]:46s} after {after:.4f}  " + "  ".join(parts) + "  (" + ", ".join(ratios) + ")" + mark
              + (f"  [sync/CCT {extra['after']}]" if case[1] != "plant" else ""))


def counts(trees: dict):
    from bench_exciter import instruction_counts
    runs = [[kind, sc, law, st, T] for _, kind, sc, law, st, T in CASES if kind != "cct"]
    n = {k: instruction_counts(str(t), runs, child=_COUNT) for k, t in trees.items()}
    print("instructions per simulated s (callgrind, the run alone); ratio = after / before")
    labels = [c[0] for c in CASES if c[1] != "cct"]
    for i, (label, run) in enumerate(zip(labels, runs)):
        T = run[4]
        a = n["after"][i] / T
        rest = "  ".join(f"{k} {n[k][i] / T / 1e9:.3f} G (x{a / (n[k][i] / T):.3f})" for k in trees if k != "after")
        print(f"  {label:46s} after {a / 1e9:.3f} G  {rest}")


def startup():
    """``lyapgrid simulate`` as a user runs it: warm cache, then an empty one."""
    import resource
    with tempfile.TemporaryDirectory() as d:
        cmd = [sys.executable, "-m", "lyapgrid", "simulate", "--controller", "LYPF2", "--states", "estimated",
               "--duration", "0.05", "--no-plots", "--json", "--out", str(Path(d) / "run")]
        env = dict(os.environ, PYTHONPATH=str(HERE))

        def one(e):
            r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
            t0 = time.perf_counter()
            p = subprocess.run(cmd, env=e, cwd=d, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
            if p.returncode != 0:
                raise RuntimeError(p.stderr[-2000:])
            return wall, cpu, "compiling the numerical kernels" in p.stderr
        one(env)                                               # make sure the user's cache is warm
        warm = min((one(env) for _ in range(3)), key=lambda x: x[1])
        cold = one(dict(env, XDG_CACHE_HOME=str(Path(d) / "cache")))
    print("lyapgrid simulate --controller LYPF2 --states estimated --duration 0.05 (whole process)")
    print(f"  warm cache: wall {warm[0]:.2f} s, CPU {warm[1]:.2f} s (target: computing within 2 s)"
          f"{'  (said it compiles!)' if warm[2] else ''}")
    print(f"  cold cache: wall {cold[0]:.2f} s, CPU {cold[1]:.2f} s (target < 60 s), "
          f"{'printed that it compiles' if cold[2] else 'did NOT print that it compiles'}")


_ANDES = """
import json, os, sys, time
sys.path.append(sys.argv[1])                       # ANDES's own install, after the project's environment
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import andes
sys.path.insert(0, sys.argv[2])
import make_reference as mr
andes.config_logger(stream_level=40)
raw = json.loads(mr.DATA.read_text())
ss = mr.build(andes, raw, avr=True, fault=True)
mr.run_pf(ss)
ss.TDS.config.tf = 10.0
ss.TDS.config.no_tqdm = 1
ss.TDS.init()
t0 = time.process_time(); ok = ss.TDS.run(); cpu = time.process_time() - t0
print(json.dumps([cpu / 10.0, float(ss.TDS.config.tstep), bool(ok)]))
"""

_OURS_LIKE_ANDES = """
import json, os, sys, time
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
from grid_sim_node.plant import PlantConfig, exciter_params
from grid_sim_node.scenario import load_scenario
from grid_sim_node.simulation import Simulation
cfg = PlantConfig(exciter=exciter_params("ideal"), governors=False)
Simulation(load_scenario("fault54"), config=cfg).run(0.3, None, record=False)
sim = Simulation(load_scenario("fault54"), config=cfg)
t0 = time.process_time(); sim.run(10.0, None, record=False)
print(json.dumps((time.process_time() - t0) / 10.0))
"""


def andes_yardstick(site: str, repeat: int):
    ref = str(HERE / "tests" / "reference" / "andes")
    env = dict(os.environ, PYTHONPATH=str(HERE))
    best_a, best_o, step = float("inf"), float("inf"), None
    for _ in range(repeat):
        r = subprocess.run([sys.executable, "-c", _ANDES, site, ref], env=env, cwd=str(HERE), capture_output=True,
                           text=True)
        if r.returncode != 0:
            print(f"ANDES: failed: {r.stderr[-1500:]}")
            return
        a, step, ok = json.loads(r.stdout.strip().splitlines()[-1])
        best_a = min(best_a, a)
        o = subprocess.run([sys.executable, "-c", _OURS_LIKE_ANDES], env=env, cwd=str(HERE), capture_output=True,
                           text=True, check=True)
        best_o = min(best_o, json.loads(o.stdout.strip().splitlines()[-1]))
    print(f"yardstick: ANDES 2.0 on the same 68-bus case (GENROU, SEXS, no governor), bus-54 fault, 10 s, its "
          f"default step {step:.4f} s: CPU {best_a:.4f} s per simulated s; this plant with the same settings "
          f"(RK4 5 ms): {best_o:.4f}; ANDES / this plant = {best_a / best_o:.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", action="append", default=[], metavar="TREE",
                    help="a checkout to compare with (repeatable; the first is 'before')")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--count", action="store_true", help="also count instructions under callgrind")
    ap.add_argument("--startup", action="store_true", help="also time lyapgrid simulate, warm and cold")
    ap.add_argument("--andes", metavar="DIR", help="ANDES installed with pip --target DIR: the yardstick")
    ap.add_argument("--no-speed", action="store_true", help="skip the CPU-time table")
    a = ap.parse_args(argv)
    trees = {"after": str(HERE)}
    for i, t in enumerate(a.before):
        trees["before" if i == 0 else f"before{i + 1}"] = str(Path(t).resolve())
    for k, t in trees.items():
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=t, capture_output=True, text=True).stdout
        print(f"{k}: {t} ({rev.strip()})")
    if not a.no_speed:
        speed(trees, a.repeat)
    if a.count:
        counts(trees)
    if a.startup:
        startup()
    if a.andes:
        andes_yardstick(a.andes, a.repeat)


if __name__ == "__main__":
    main()
