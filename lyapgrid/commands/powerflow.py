"""lyapgrid powerflow: solve and print the Newton-Raphson power flow of a case."""
from __future__ import annotations

import numpy as np

from ._common import add_case_arguments, case_grid

NAME = "powerflow"
HELP = "solve the power flow of a case (default: the 68-bus system) and print bus voltages"


def add_arguments(p):
    add_case_arguments(p)
    p.add_argument("--scenario", default="none", help="operating point of a scenario (default: base case)")


def run(args):
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import operating_point
    grid = case_grid(args)
    sc = load_scenario(args.scenario, grid)
    pf = operating_point(grid, sc)
    gen_buses = {int(b) for b in grid.gen_bus}
    buses = [{"bus": int(b), "v_pu": float(v), "angle_deg": float(a),
              "p_gen_pu": float(s.real), "q_gen_pu": float(s.imag)}
             for b, v, a, s in zip(grid.bus_numbers, pf.vm, pf.va_deg, pf.S_gen)]
    ref_v = np.array([b["v_pf"] for b in grid.raw["buses"]])
    ref_a = np.array([b["angle_pf_deg"] for b in grid.raw["buses"]])
    slack = grid.slack_buses
    out = {"case": grid.name, "buses": buses, "iterations": pf.iterations, "mismatch_pu": pf.mismatch,
           "slack_p_mw": float(sum(pf.S_gen[grid.bus_index(b)].real for b in slack) * grid.base_mva),
           "slack_buses": list(slack), "machines": grid.n_gen,
           "q_limited": [{"bus": b, "limit": side} for b, side in pf.q_limited],
           "mapping": [dict(m) for m in grid.mapping]}
    if not sc.load_add:
        dv, da = np.abs(pf.vm - ref_v), np.abs(pf.va_deg - ref_a)
        out["max_dev_from_published"] = {"v_pu": float(np.max(dv)), "angle_deg": float(np.max(da)),
                                         "v_bus": int(grid.bus_numbers[np.argmax(dv)]),
                                         "angle_bus": int(grid.bus_numbers[np.argmax(da)])}
    if not args.json:
        print(f"Power flow of {grid.name} ({sc.name}): {grid.n_bus} buses, {grid.n_gen} machines, converged in "
              f"{pf.iterations} iterations, mismatch {pf.mismatch:.1e} pu")
        print(f"{'bus':>6} {'V (pu)':>9} {'angle (deg)':>12} {'Pgen (pu)':>10} {'Qgen (pu)':>10}")
        for b in buses:
            at_gen = b["bus"] in gen_buses
            pg = f"{b['p_gen_pu']:10.4f}" if abs(b["p_gen_pu"]) > 1e-9 or at_gen else " " * 10
            qg = f"{b['q_gen_pu']:10.4f}" if at_gen else ""
            print(f"{b['bus']:>6} {b['v_pu']:9.5f} {b['angle_deg']:12.4f} {pg} {qg}")
        print(f"slack bus{'es' if len(slack) > 1 else ''} {', '.join(map(str, slack))}: {out['slack_p_mw']:.2f} MW")
        if pf.q_limited:
            print("held at a reactive limit (PV -> PQ): "
                  + ", ".join(f"bus {b} ({side})" for b, side in pf.q_limited))
        if "max_dev_from_published" in out:
            d = out["max_dev_from_published"]
            print(f"max deviation from the published solution: {d['v_pu']:.2e} pu (bus {d['v_bus']}), "
                  f"{d['angle_deg']:.2e} deg (bus {d['angle_bus']})")
        if grid.mapping:
            print_mapping(grid)
    return out


def print_mapping(grid, file=None):
    """The mapping report of an imported case: what each source model became (docs/cases.md)."""
    print(f"model mapping of {grid.name} ({len(grid.mapping)} notes, rules in docs/cases.md):", file=file)
    for m in grid.mapping:
        gens = _gens(m["gens"])
        print(f"  {m['topic']}: {m['note']}" + (f" [{gens}]" if gens else ""), file=file)


def _gens(gens):
    """G1-G4, G7, G9-G12."""
    if not gens:
        return ""
    gens = sorted(gens)
    runs, start, prev = [], gens[0], gens[0]
    for g in gens[1:] + [None]:
        if g is not None and g == prev + 1:
            prev = g
            continue
        runs.append(f"G{start}" if start == prev else f"G{start}-G{prev}")
        if g is not None:
            start = prev = g
    return ", ".join(runs)
