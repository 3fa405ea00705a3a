"""Plant simulator speed: wall seconds per simulated second (issue 2).

Prints, in one run: 100 s of the undisturbed case and 20 s of the bus-54 fault, for the plant
alone (ST1A AVR on all machines, no controller callback, no recording) and through the
in-process closed loop with the PSS baseline (commands every 10 ms, recording every frame).
Usage: .venv/bin/python benchmarks/bench_simulator.py
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import time  # noqa: E402

from grid_sim_node.scenario import load_scenario  # noqa: E402
from grid_sim_node.simulation import Simulation  # noqa: E402
from lyapgrid.closed_loop import build_run  # noqa: E402


def plant_alone(name, duration):
    sim = Simulation(load_scenario(name))
    t0 = time.perf_counter()
    sim.run(duration, controller=None, record=False)
    return (time.perf_counter() - t0) / duration


def closed_loop(name, duration, ctrl="PSS"):
    sim, loop = build_run(load_scenario(name), ctrl)
    t0 = time.perf_counter()
    sim.run(duration, loop)
    return (time.perf_counter() - t0) / duration


def main():
    print("wall seconds per simulated second (RK4 h = 5 ms, exchange 10 ms); target plant alone <= 0.02")
    rows = [("plant alone, undisturbed, 100 s", plant_alone("none", 100.0)),
            ("plant alone, fault54, 20 s", plant_alone("fault54", 20.0)),
            ("closed loop PSS + recording, undisturbed, 100 s", closed_loop("none", 100.0)),
            ("closed loop PSS + recording, fault54, 20 s", closed_loop("fault54", 20.0))]
    for label, v in rows:
        print(f"  {label:50s} {v:.4f} s/s")
    print(f"  ratio closed loop / plant alone (fault54): {rows[3][1] / rows[1][1]:.2f}")
    print("reference: ANDES 2.0, 39-bus 10-machine, 20 s fault, on this machine: ~0.2 s/s")


if __name__ == "__main__":
    main()
