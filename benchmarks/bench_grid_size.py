"""How the cost grows with the grid (issue 12): the same work on cases of 4, 16, 29 and 48 machines.

    .venv/bin/python benchmarks/bench_grid_size.py [--repeat 2] [--duration 3]

Per case (Kundur 4, the 68-bus system 16, WECC 29, NPCC 48 machines; ``lyapgrid cases``), in one process:

* the in-process closed loop with one sixth-order UKF and one LYPF2 law per machine on estimated states
  (undisturbed operating point, ``--duration`` simulated s), CPU s per simulated s;
* the plant alone (no controller), CPU s per simulated s;
* the closed-loop modal analysis with the AVR (the sampled one-step map's Jacobian, its eigenvalues and
  participation factors), CPU s;

each the minimum over ``--repeat``, then the growth exponent b of cost ~ a n^b fitted by least squares on
log-log.  NPCC's 21 classical machines keep the AVR (no law; their UKFs still run).  The ROS lock-step
graph is still the 68-bus one (issue 12 open): not in this table.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

CASES = (("kundur", 4), ("ieee68", 16), ("wecc", 29), ("npcc", 48))


def _grid(name):
    from grid_sim_node.data import imported_case, load_grid
    return imported_case(name) or load_grid()


def loop_cost(name, duration):
    from grid_sim_node.scenario import Scenario
    from grid_sim_node.simulation import Simulation
    from lyapgrid.closed_loop import ClosedLoop
    sim = Simulation(Scenario("none"), grid=_grid(name), stop_on_loss_of_sync=False)
    loop = ClosedLoop(sim, "LYPF2", "estimated")
    sim.run(0.05, loop)
    t0, s0 = time.process_time(), sim.t
    sim.run(duration, loop)
    return (time.process_time() - t0) / (sim.t - s0)


def plant_cost(name, duration):
    from grid_sim_node.scenario import Scenario
    from grid_sim_node.simulation import Simulation
    sim = Simulation(Scenario("none"), grid=_grid(name), stop_on_loss_of_sync=False)
    sim.run(0.05, None, record=False)
    t0, s0 = time.process_time(), sim.t
    sim.run(duration, None, record=False)
    return (time.process_time() - t0) / (sim.t - s0)


def modes_cost(name):
    from grid_sim_node.data import imported_case
    from lyapgrid.linearize import closed_loop_modes
    grid = imported_case(name)
    t0 = time.process_time()
    closed_loop_modes("AVR", grid=grid)
    return time.process_time() - t0


def fit(ns, ys):
    b, a = np.polyfit(np.log(ns), np.log(ys), 1)
    return b, float(np.exp(a))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--duration", type=float, default=3.0)
    a = ap.parse_args(argv)
    for name, _ in CASES:                          # warm: kernels compiled or loaded, case files parsed
        plant_cost(name, 0.1)
        loop_cost(name, 0.1)
    rows = {}
    for name, n in CASES:
        best = [float("inf")] * 3
        for _ in range(a.repeat):
            best = [min(b, v) for b, v in zip(best, (loop_cost(name, a.duration), plant_cost(name, a.duration),
                                                       modes_cost(name)))]
        rows[name] = (n, *best)
    print("cost against the number of machines (CPU s; min over %d)" % a.repeat)
    print(f"  {'case':8s} {'machines':>8s} {'loop s/s':>10s} {'plant s/s':>10s} {'modes s':>9s}")
    for name, (n, lp, pc, md) in rows.items():
        print(f"  {name:8s} {n:8d} {lp:10.4f} {pc:10.4f} {md:9.2f}")
    ns = np.array([r[0] for r in rows.values()], float)
    for k, label in ((1, "closed loop, 1 UKF + 1 LYPF2 per machine"), (2, "plant alone"), (3, "modal analysis")):
        b, c = fit(ns, np.array([r[k] for r in rows.values()]))
        print(f"  growth exponent, {label}: cost ~ {c:.3g} n^{b:.2f}")


if __name__ == "__main__":
    main()
