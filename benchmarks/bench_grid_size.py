"""How the cost grows with the grid (issue 12): the same work on cases of 4, 16, 29 and 48 machines.

    .venv/bin/python benchmarks/bench_grid_size.py [--repeat 2] [--duration 3] [--ros-duration 2] [--no-ros]

Per case (Kundur 4, the 68-bus system 16, WECC 29, NPCC 48 machines; ``lyapgrid cases``), in one process:

* the in-process closed loop with one sixth-order UKF and one LYPF2 law per machine on estimated states
  (undisturbed operating point, ``--duration`` simulated s), CPU s per simulated s;
* the plant alone (no controller), CPU s per simulated s;
* the closed-loop modal analysis with the AVR (the sampled one-step map's Jacobian, its eigenvalues and
  participation factors), CPU s;

* the ROS graph in lock-step (``lyapgrid launch --case NAME --layout grouped --states estimated``: the
  simulator, one DSE and one controller node per controllable machine, in three processes), the same
  LYPF2 on estimates for ``--ros-duration`` simulated s: wall s per simulated s from the simulator's own
  summary (the graph is several processes on this host's cores: the wall time is what a lock-step run
  costs), once per case;

each in-process figure the minimum over ``--repeat``, then the growth exponent b of cost ~ a n^b fitted by
least squares on log-log.  NPCC's 24 machines that are not controllable (21 classical, 3 without an
exciter record) keep the AVR and get no estimator and no nodes.
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

CASES = (("kundur", 4), ("ieee68", 16), ("wecc", 29), ("npcc", 48))


def _grid(name):
    from grid_sim_node.data import load_case
    return load_case(name)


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


def ros_cost(name, duration, tmp):
    """Wall s per simulated s of one lock-step run of the grouped graph (the simulator's summary)."""
    from grid_sim_node.scenario import Scenario
    from lyapgrid.launch import LaunchOptions
    from lyapgrid.launch.run import Launch
    g = _grid(name)
    o = LaunchOptions(scenario=Scenario("none"), duration=duration, controllers=["LYPF2"] * g.n_gen,
                      record=os.path.join(tmp, name), case=name, states="estimated", layout="grouped", quiet=True,
                      command_timeout_s=10.0, first_step_timeout_s=40.0, progress=False)
    out = Launch(o).run()
    if out["status"] != "ok" or out["sim"]["n_fallback_events"]:
        raise SystemExit(f"{name}: the lock-step run did not complete cleanly ({out['status']}, {out['sim']})")
    return float(out["sim"]["wall_per_sim_s"]), len(g.controllable)


def fit(ns, ys):
    b, a = np.polyfit(np.log(ns), np.log(ys), 1)
    return b, float(np.exp(a))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--ros-duration", type=float, default=2.0)
    ap.add_argument("--no-ros", action="store_true", help="leave out the ROS lock-step column")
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
    ros = {}
    if not a.no_ros:
        import tempfile
        with tempfile.TemporaryDirectory(prefix="bench_grid_ros_") as tmp:
            os.environ.setdefault("LYAPGRID_STATE_DIR", os.path.join(tmp, "state"))
            for name, _ in CASES:
                ros[name] = ros_cost(name, a.ros_duration, tmp)
    print("cost against the number of machines (in-process: CPU s, min over %d; ROS: wall s)" % a.repeat)
    print(f"  {'case':8s} {'machines':>8s} {'loop s/s':>10s} {'plant s/s':>10s} {'modes s':>9s}"
          + (f" {'nodes':>6s} {'ROS lock-step s/s':>18s}" if ros else ""))
    for name, (n, lp, pc, md) in rows.items():
        extra = f" {1 + 2 * ros[name][1]:6d} {ros[name][0]:18.3f}" if name in ros else ""
        print(f"  {name:8s} {n:8d} {lp:10.4f} {pc:10.4f} {md:9.2f}{extra}")
    ns = np.array([r[0] for r in rows.values()], float)
    for k, label in ((1, "closed loop, 1 UKF + 1 LYPF2 per machine"), (2, "plant alone"), (3, "modal analysis")):
        b, c = fit(ns, np.array([r[k] for r in rows.values()]))
        print(f"  growth exponent, {label}: cost ~ {c:.3g} n^{b:.2f}")
    if ros:
        b, c = fit(ns, np.array([ros[name][0] for name in rows]))
        print(f"  growth exponent, ROS lock-step graph (wall): cost ~ {c:.3g} n^{b:.2f}")
        nc = np.array([ros[name][1] for name in rows], float)
        b, c = fit(nc, np.array([ros[name][0] for name in rows]))
        print(f"  ... against the controllable machines (nodes per kind): cost ~ {c:.3g} n_c^{b:.2f}")


if __name__ == "__main__":
    main()
