"""lyapgrid powerflow: solve and print the Newton-Raphson power flow."""
from __future__ import annotations

import numpy as np

NAME = "powerflow"
HELP = "solve the power flow of the 68-bus system and print bus voltages"


def add_arguments(p):
    p.add_argument("--scenario", default="none", help="operating point of a scenario (default: base case)")


def run(args):
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import operating_point
    grid = load_grid()
    sc = load_scenario(args.scenario, grid)
    pf = operating_point(grid, sc)
    buses = [{"bus": int(b), "v_pu": float(v), "angle_deg": float(a),
              "p_gen_pu": float(s.real), "q_gen_pu": float(s.imag)}
             for b, v, a, s in zip(grid.bus_numbers, pf.vm, pf.va_deg, pf.S_gen)]
    ref_v = np.array([b["v_pf"] for b in grid.raw["buses"]])
    ref_a = np.array([b["angle_pf_deg"] for b in grid.raw["buses"]])
    out = {"buses": buses, "iterations": pf.iterations, "mismatch_pu": pf.mismatch,
           "slack_p_mw": float(pf.S_gen[grid.bus_index(16)].real * grid.base_mva)}
    if not sc.load_add:
        out["max_dev_from_published"] = {"v_pu": float(np.max(np.abs(pf.vm - ref_v))),
                                         "angle_deg": float(np.max(np.abs(pf.va_deg - ref_a)))}
    if not args.json:
        print(f"Power flow ({sc.name}): converged in {pf.iterations} iterations, mismatch {pf.mismatch:.1e} pu")
        print(f"{'bus':>4} {'V (pu)':>9} {'angle (deg)':>12} {'Pgen (pu)':>10} {'Qgen (pu)':>10}")
        for b in buses:
            pg = f"{b['p_gen_pu']:10.4f}" if abs(b["p_gen_pu"]) > 1e-9 or b["bus"] <= 16 else " " * 10
            qg = f"{b['q_gen_pu']:10.4f}" if b["bus"] <= 16 else ""
            print(f"{b['bus']:>4} {b['v_pu']:9.5f} {b['angle_deg']:12.4f} {pg} {qg}")
        print(f"slack G16: {out['slack_p_mw']:.2f} MW")
        if "max_dev_from_published" in out:
            d = out["max_dev_from_published"]
            print(f"max deviation from the published solution: {d['v_pu']:.2e} pu, {d['angle_deg']:.2e} deg")
    return out
