"""lyapgrid scenarios: the shipped scenarios (``--scenario NAME``), each with its description; with
``--case NAME`` which of them apply to that case, and the case's own events (the faults and loads its
studies use, ``lyapgrid.studies.case_events``)."""
from __future__ import annotations

NAME = "scenarios"
HELP = "list the shipped scenarios (names for --scenario) with their descriptions and events"


def add_arguments(p):
    p.add_argument("name", nargs="?", default=None, help="show one scenario (a shipped name or a TOML file) in full")
    from ._common import add_case_arguments
    add_case_arguments(p)


def run(args):
    from grid_sim_node.scenario import SHIPPED, ScenarioError, load_scenario
    from ._common import case_grid
    grid = case_grid(args)
    names = [args.name] if args.name else list(SHIPPED)
    out = []
    for n in names:
        sc = load_scenario(n)
        d = {"name": sc.name, "description": sc.description, "events": sc.summary(), "file": sc.source,
             **({"toml": sc.to_dict()} if args.name else {})}
        try:                                     # the 68-bus scenarios name its buses
            sc.validate_values(grid)
            d["applies"], d["why"] = True, ""
        except ScenarioError as e:
            d["applies"], d["why"] = False, str(e).split(": ", 1)[-1]
        out.append(d)
    doc = {"case": grid.name, "scenarios": out}
    if grid.name != "ieee68":
        from lyapgrid.studies.case_events import default_faults, largest_loads
        doc["case_faults"] = [f"{f.bus}:{f.line[0]}-{f.line[1]}" for f in default_faults(grid, 3)]
        doc["case_loads"] = largest_loads(grid, 2)
    if not args.json:
        w = max(len(d["name"]) for d in out)
        for d in out:
            print(f"{d['name']:<{w}}  {d['description'] or '(no description)'}")
            print(f"{'':<{w}}  events: {d['events']}")
            if not d["applies"]:
                print(f"{'':<{w}}  not on case {grid.name}: {d['why']}")
        if args.name:
            print(f"{'':<{w}}  file: {out[0]['file']}")
        if "case_faults" in doc:
            print(f"\ncase {grid.name}: faults its studies use (--fault BUS:A-B; the first is the default run): "
                  f"{', '.join(doc['case_faults'])}; largest loads at buses {', '.join(map(str, doc['case_loads']))}")
        if not args.name:
            print("\nuse: lyapgrid simulate --scenario NAME (or a TOML file of your own; format: lyapgrid scenarios NAME "
                  "shows one in full, grid_sim_node/scenario.py documents every key), or --fault BUS:A-B")
    return doc
