"""Robustness to the operating point (Table IX): the Tm-step cost at three operating points.

Case I base; II +50 MW at bus 61; III +70 MW at bus 47 (power flow re-solved, every reference
re-initialized, design constants kept; NOTES 6.7)."""
from __future__ import annotations

from lyapgrid.execution import add_execution_arguments, engine_options
from lyapgrid.options import exciter_choice

from .common import add_law_arguments, available_laws, md_table, run_many
from .cost import change_pct, cost_specs, score, units_note

NAME = "oppoints"
TITLE = "Control cost at three operating points (Table IX)"
LAWS = ("LYP1", "LYP2", "LYPF1", "LYPF2", "PSS")
CASES = (("I base", "tm-step"), ("II +50 MW bus 61", "load61-50mw"), ("III +70 MW bus 47", "load47-70mw"))
PAPER = {"I base": {"LYP1": 1303.5, "LYP2": 3e4, "LYPF1": 1170.61, "LYPF2": 117.35},
         "II +50 MW bus 61": {"LYP1": 1322.3, "LYP2": 3.1e4, "LYPF1": 1178.86, "LYPF2": 118.36},
         "III +70 MW bus 47": {"LYP1": 1334.2, "LYP2": 3.1e4, "LYPF1": 1187.4, "LYPF2": 119.96}}


def add_arguments(p):
    add_law_arguments(p, LAWS, states="estimated")
    add_execution_arguments(p)


def run(opts, progress):
    laws = opts.get("controller") or available_laws(LAWS)
    specs = []
    for label, sc in CASES:
        specs += cost_specs(laws, scenario=sc, states=opts.get("states", "estimated"), seed=int(opts.get("seed", 0)))
    runs = run_many(specs, progress, exciter=exciter_choice(opts), **engine_options(opts))
    res = {"laws": laws, "cases": [c for c, _ in CASES], "cost": {}}
    k = 0
    for label, _ in CASES:
        for c in laws:
            res["cost"].setdefault(label, {})[c] = score(runs[k]); k += 1
    base = CASES[0][0]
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
           + " (paper: at most 3.3 % for every law)."]
    if lost:
        out.append("No cost for " + "; ".join(lost) + ".")
    return " ".join(out)


def render(res) -> str:
    rows = []
    for lab in res["cases"]:
        for c in res["laws"]:
            v = res["cost"][lab][c]
            rows.append([lab, c, v["CE"], v["SD"], v["total"], res["change_pct"][lab][c], PAPER[lab].get(c)])
    return (md_table(["case", "controller", "CE (pu^2)", "SD (rad^2+pu^2)", "total", "change vs base (%)", "total paper"],
                     rows) + "\n\n" + units_note(res))


def figures(res, out):
    return []
