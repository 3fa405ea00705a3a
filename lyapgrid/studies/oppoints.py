"""Robustness to the operating point (Table IX): the Tm-step cost at three operating points.

Case I base; II +50 MW at bus 61; III +70 MW at bus 47 (power flow re-solved, every reference
re-initialized, design constants kept; NOTES 6.7).

``--case NAME``: on another case, II and III add the 50 MW and 70 MW at its two largest loads
(``case_events.largest_loads``; a case with one load has no case III); the Tm step of every case acts
on all its machines.  The table then has no paper column (Table IX is the 68-bus system's).
"""
from __future__ import annotations

from lyapgrid.execution import add_execution_arguments, engine_options
from lyapgrid.options import exciter_choice

from .common import add_law_arguments, available_laws, md_table, run_many
from .cost import change_pct, cost_specs, on_paper_grid, score, study_case, units_note

NAME = "oppoints"
TITLE = "Control cost at three operating points (Table IX)"
LAWS = ("LYP1", "LYP2", "LYPF1", "LYPF2", "PSS")
CASES = (("I base", "tm-step"), ("II +50 MW bus 61", "load61-50mw"), ("III +70 MW bus 47", "load47-70mw"))
PAPER = {"I base": {"LYP1": 1303.5, "LYP2": 3e4, "LYPF1": 1170.61, "LYPF2": 117.35},
         "II +50 MW bus 61": {"LYP1": 1322.3, "LYP2": 3.1e4, "LYPF1": 1178.86, "LYPF2": 118.36},
         "III +70 MW bus 47": {"LYP1": 1334.2, "LYP2": 3.1e4, "LYPF1": 1187.4, "LYPF2": 119.96}}


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    add_law_arguments(p, LAWS, states="estimated")
    add_execution_arguments(p)


def case_points(grid) -> list:
    """(label, scenario) of the operating points on ``grid``: the paper's on the 68-bus system, else the base
    and +50 MW / +70 MW at the case's two largest loads (module doc); a case without a load is a one-line
    error."""
    from .case_events import is_paper_grid, largest_loads, operating_point_scenario
    if is_paper_grid(grid):
        return list(CASES)
    loads = largest_loads(grid, 2)
    if not loads:
        from lyapgrid.errors import UserError
        raise UserError(f"study oppoints: case {grid.name} has no load to change the operating point with")
    return [CASES[0]] + [(f"{num} +{mw:g} MW bus {b}", operating_point_scenario(b, mw, grid=grid))
                              for num, mw, b in zip(("II", "III"), (50.0, 70.0), loads)]


def run(opts, progress):
    laws = opts.get("controller") or available_laws(LAWS)
    case, dyr, grid = study_case(opts)
    points = case_points(grid)
    specs = []
    for label, sc in points:
        specs += cost_specs(laws, scenario=sc, states=opts.get("states", "estimated"), seed=int(opts.get("seed", 0)),
                            case=case, dyr=dyr)
    runs = run_many(specs, progress, exciter=exciter_choice(opts), **engine_options(opts))
    res = {"laws": laws, "cases": [c for c, _ in points], "cost": {}, "case": grid.name, "machines": grid.n_gen}
    k = 0
    for label, _ in points:
        for c in laws:
            res["cost"].setdefault(label, {})[c] = score(runs[k]); k += 1
    base = points[0][0]
    res["change_pct"] = {lab: {c: change_pct(res["cost"][lab][c]["total"], res["cost"][base][c]["total"]) for c in laws}
                         for lab in res["cases"]}
    return res


def COMMENT(res) -> str:
    """Agreement with Table IX in words."""
    worst = {c: max((abs(res["change_pct"][lab][c]) for lab in res["cases"] if res["change_pct"][lab][c] == res["change_pct"][lab][c]),
                    default=float("nan")) for c in res["laws"]}
    lost = [f"{c} in {lab} ({v['note']})" for lab, per in res["cost"].items() for c, v in per.items() if v.get("note")]
    out = ["Largest change of the total cost across the operating points: "
           + ", ".join(f"{c} {v:.1f} %" for c, v in worst.items())
           + (" (paper: at most 3.3 % for every law)." if on_paper_grid(res)
              else f" on {res['case']} (the paper's Table IX is the 68-bus system's).")]
    if lost:
        out.append("No cost for " + "; ".join(lost) + ".")
    return " ".join(out)


def render(res) -> str:
    paper = on_paper_grid(res)
    rows = []
    for lab in res["cases"]:
        for c in res["laws"]:
            v = res["cost"][lab][c]
            rows.append([lab, c, v["CE"], v["SD"], v["total"], res["change_pct"][lab][c]]
                        + ([PAPER[lab].get(c)] if paper else []))
    head = ["case", "controller", "CE (pu^2)", "SD (rad^2+pu^2)", "total", "change vs base (%)"]
    where = "" if paper else (f"case {res['case']} ({res['machines']} machines); loads added at its largest "
                              "loads, power flow re-solved\n\n")
    return where + md_table(head + (["total paper"] if paper else []), rows) + "\n\n" + units_note(res)


def figures(res, out):
    return []
