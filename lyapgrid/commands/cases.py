"""lyapgrid cases: the shipped cases (``--case NAME``) with their sources, sizes and model mapping."""
from __future__ import annotations

from .powerflow import print_mapping

NAME = "cases"
HELP = ("list the shipped cases (names for --case) with their source, bus and machine counts and how their "
        "dynamic models were mapped; or show one case (a name or FILE.raw --dyr FILE.dyr) in full")


def add_arguments(p):
    p.add_argument("name", nargs="?", default=None,
                   help="show one case in full: a shipped name or a PSS/E FILE.raw (with --dyr)")
    p.add_argument("--dyr", default=None, help="PSS/E dynamics file of a FILE.raw")


def run(args):
    from grid_sim_node.data import load_case
    from grid_sim_node.data.cases import SHIPPED_CASES, case_summary
    names = [args.name] if args.name else list(SHIPPED_CASES)
    out = [case_summary(load_case(n, args.dyr if args.name else None)) for n in names]
    if not args.json:
        w = max(len(d["name"]) for d in out)
        for d in out:
            extra = f", {d['classical']} classical" if d["classical"] else ""
            print(f"{d['name']:<{w}}  {d['buses']} buses, {d['branches']} branches, {d['machines']} machines"
                  f"{extra} ({d['controllable']} with an exciter, {d['pss']} PSS, {d['governors']} governors)")
            print(f"{'':<{w}}  {d['description']}")
            print(f"{'':<{w}}  source: {d['source']}")
            if d["mapping"] and not args.name:
                topics = sorted({m["topic"] for m in d["mapping"]})
                print(f"{'':<{w}}  {len(d['mapping'])} mapping notes ({', '.join(topics)}): lyapgrid cases {d['name']}")
        if args.name:
            d = out[0]
            print(f"{'':<{w}}  files: {', '.join(d['files']) or '-'}; slack bus {', '.join(map(str, d['slack_buses']))}")
            print(f"{'':<{w}}  areas: " + "; ".join(f"{a} ({len(g)})" for a, g in d["areas"].items()))
            grid = load_case(args.name, args.dyr)
            if grid.mapping:
                print_mapping(grid)
        else:
            print("\nuse: lyapgrid powerflow --case NAME (or --case FILE.raw --dyr FILE.dyr; rules: docs/cases.md)")
    return {"cases": out}
