"""Cost under PMU noise with the estimator in the loop (Table VIII, Fig. 13).  ``--case NAME``: the same on
another grid (no paper column there)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lyapgrid.execution import add_execution_arguments, engine_options
from lyapgrid.options import exciter_choice

from .common import add_law_arguments, available_laws, md_table, run_many
from .cost import change_pct, cost_specs, on_paper_grid, score, study_case, units_note

NAME = "noise"
TITLE = "Control cost at 0.5, 1 and 2 % TVE with the DSE in the loop (Table VIII, Fig. 13)"
LAWS = ("LYP1", "LYP2", "LYPF1", "LYPF2", "PSS")
TVES = (0.5, 1.0, 2.0)
PAPER = {0.5: {"LYP1": 1303.5, "LYP2": 3e4, "LYPF1": 1170.61, "LYPF2": 117.35},
         1.0: {"LYP1": 1306.7, "LYP2": 3.1e4, "LYPF1": 1172.43, "LYPF2": 117.39},
         2.0: {"LYP1": 1322.6, "LYP2": 3.6e4, "LYPF1": 1185.48, "LYPF2": 122.05}}


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    add_law_arguments(p, LAWS)
    p.add_argument("--tve", type=float, action="append",
                   help="TVE level, percent; repeat the option for several (default 0.5 1 2)")
    add_execution_arguments(p)


def run(opts, progress):
    laws = opts.get("controller") or available_laws(LAWS)
    tves = opts.get("tve") or list(TVES)
    case, dyr, grid = study_case(opts)
    specs = []
    for tve in tves:
        specs += cost_specs(laws, states="estimated", tve=tve, seed=int(opts.get("seed", 0)), case=case, dyr=dyr)
    runs = run_many(specs, progress, exciter=exciter_choice(opts), **engine_options(opts))
    res = {"laws": laws, "tves": tves, "cost": {}, "case": grid.name, "machines": grid.n_gen}
    for s, r in zip(specs, runs):
        res["cost"].setdefault(str(s.tve_pct), {})[s.controller] = score(r)
    base = str(tves[0])
    res["change_pct"] = {str(tv): {c: change_pct(res["cost"][str(tv)][c]["total"], res["cost"][base][c]["total"])
                                   for c in laws} for tv in tves}
    return res


def render(res) -> str:
    rows = []
    paper = on_paper_grid(res)
    for tv in res["tves"]:
        for c in res["laws"]:
            v = res["cost"][str(tv)][c]
            rows.append([f"{tv} %", c, v["CE"], v["SD"], v["total"], res["change_pct"][str(tv)][c]]
                        + ([PAPER.get(tv, {}).get(c)] if paper else []))
    head = ["TVE", "controller", "CE (pu^2)", "SD (rad^2+pu^2)", "total", f"change vs {res['tves'][0]} % (%)"]
    where = "" if paper else f"case {res['case']} ({res['machines']} machines)\n\n"
    return where + md_table(head + (["total paper"] if paper else []), rows) + "\n\n" + units_note(res)


def COMMENT(res) -> str:
    """Agreement with Table VIII in words."""
    last = str(res["tves"][-1])
    ch = res["change_pct"][last]
    parts = [f"{c} {v:+.1f} %" if v == v else f"{c} n/a" for c, v in ch.items()]
    lost = [f"{c} at {tv} % TVE ({v['note']})" for tv, per in res["cost"].items() for c, v in per.items() if v.get("note")]
    out = [f"Change of the total cost from {res['tves'][0]} % to {last} % TVE: " + ", ".join(parts)
           + (" (paper, 0.5 -> 2 %: LYP1 +1.5 %, LYP2 +20 %, LYPF1 +1.3 %, LYPF2 +4.0 %)." if on_paper_grid(res)
              else f" on {res['case']} (the paper's Table VIII is the 68-bus system's).")]
    if lost:
        out.append("No cost for " + "; ".join(lost) + ".")
    out.append("The PSS baseline is an analog device on the true rotor speed (no PMU, no estimator), so noise "
               "cannot reach it. The Lyapunov laws' costs grow about as TVE squared: the noise passes through the "
               "laws' high gains on estimated speed and terminal voltage (docs/controllers.md, Noise).")
    return " ".join(out)


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4))
    for c in res["laws"]:
        ax.plot(res["tves"], [res["cost"][str(tv)][c]["total"] for tv in res["tves"]], "o-", label=c)
    ax.set_yscale("log"); ax.set_xlabel("TVE (%)"); ax.set_ylabel("total cost CE + SD (pu^2 + rad^2)"); ax.legend(); ax.grid(alpha=0.3)
    ax.set_title("Total cost vs PMU noise (DSE in the loop)")
    fig.tight_layout(); f = Path(out) / "noise_cost.png"; fig.savefig(f, dpi=110); plt.close(fig)
    return [f]
