"""lyapgrid scenarios: the shipped scenarios (``--scenario NAME``), each with its description."""
from __future__ import annotations

NAME = "scenarios"
HELP = "list the shipped scenarios (names for --scenario) with their descriptions and events"


def add_arguments(p):
    p.add_argument("name", nargs="?", default=None, help="show one scenario (a shipped name or a TOML file) in full")


def run(args):
    from grid_sim_node.scenario import SHIPPED, load_scenario
    names = [args.name] if args.name else list(SHIPPED)
    out = []
    for n in names:
        sc = load_scenario(n)
        out.append({"name": sc.name, "description": sc.description, "events": sc.summary(),
                    "file": sc.source, **({"toml": sc.to_dict()} if args.name else {})})
    if not args.json:
        w = max(len(d["name"]) for d in out)
        for d in out:
            print(f"{d['name']:<{w}}  {d['description'] or '(no description)'}")
            print(f"{'':<{w}}  events: {d['events']}")
        if args.name:
            print(f"{'':<{w}}  file: {out[0]['file']}")
        else:
            print("\nuse: lyapgrid simulate --scenario NAME (or a TOML file of your own; format: lyapgrid scenarios NAME "
                  "shows one in full, grid_sim_node/scenario.py documents every key)")
    return {"scenarios": out}
