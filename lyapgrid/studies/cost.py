"""Control effort and state deviation after a 1 % Tm step on every machine (Table III, Fig. 8).

Scenario ``tm-step``: additive 0.01 Tm0 on every machine at t = 10 s; samples at 100 Hz; sums over
10 <= t <= 25 s (1501 samples); references just before 10 s, which for LYP1/LYP2 is their shifted
operating point (NOTES 6.2).  SD in the COI frame by default [choice C18]; the literal frame is
reported too.  ``--case NAME`` runs the same study on another grid (``tm-step`` acts on every machine
of any case); its table then has no paper columns (the paper's numbers are the 68-bus system's).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lyapgrid.execution import add_execution_arguments, engine_options
from lyapgrid.options import exciter_choice

from .common import RunSpec, add_law_arguments, available_laws, md_table, run_many

NAME = "cost"
TITLE = "Control effort and state deviation, 1 % Tm step (Table III, Fig. 8)"
LAWS = ("PSS", "LYPF2", "LYP1", "LYP2", "LYPF1")
PAPER = {"PSS": (14.44, 54.54, 68.98), "LYPF2": (59.61, 57.74, 117.35), "LYP1": (188.4, 1114, 1302.4),
         "LYP2": (3e4, 1.358, 3e4), "LYPF1": (178.3, 992.2, 1170.5)}
LABEL = {"PSS": "PSS+AVR", "LYPF2": "LYPF2+AVR"}
UNITS_NOTE = ("Units: CE in pu^2, SD in rad^2 + pu^2 (delta in rad, speed and fluxes in pu; delta and speed from the "
              "centre of inertia), total = CE + SD; each a sum over the {n} machines and the 1501 samples of 10-25 s at "
              "100 Hz. The paper states no units for its columns.")


def units_note(res) -> str:
    return UNITS_NOTE.format(n=res.get("machines", 16))


def study_case(opts):
    """(case, dyr, GridData) of a study's ``--case`` / ``--dyr`` (the 68-bus system by default); a bad name or
    file is a one-line error before any run."""
    from grid_sim_node.data import load_case
    case, dyr = opts.get("case") or "ieee68", opts.get("dyr")
    return case, dyr, load_case(case, dyr)


def on_paper_grid(res) -> bool:
    """The paper's numbers apply to a result: the 68-bus system (results saved before --case are its own)."""
    from .case_events import PAPER_CASE
    return res.get("case", PAPER_CASE) == PAPER_CASE


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    add_law_arguments(p, LAWS, states="estimated", tve=0.1)
    p.add_argument("--no-ideal", action="store_true",
                   help="skip the reference runs with true states and noise-free PMUs")
    add_execution_arguments(p)


def cost_specs(laws, scenario="tm-step", states="estimated", tve=0.1, seed=0, case="ieee68", dyr=None):
    """One 25 s run per law; ``scenario``: a name or a Scenario object (its name in the tag)."""
    name = getattr(scenario, "name", scenario)
    return [RunSpec(scenario=scenario, controller=c, duration=25.0, states=states, tve_pct=tve, seed=seed,
                    tag=f"{name} {c} TVE {tve}" + ("" if case == "ieee68" and not dyr else f" {case}"),
                    keep=("t", "X", "state_names", "efd", "Vt", "H"), case=case, dyr=dyr)
            for c in laws]


def score(r, t0=10.0, t1=25.0) -> dict:
    """CE, SD and total over [t0, t1]; NaN (with the reason) when the run did not reach t1 in synchronism."""
    from lyapgrid.metrics import cost
    t_end = float(r["t"][-1]) if len(r["t"]) else 0.0
    if not r["in_synchronism"] or t_end < t1 - 1e-6:
        nan = float("nan")
        why = (f"lost synchronism at {r['lost_sync_time']:.2f} s" if not r["in_synchronism"]
               else f"run ended at {t_end:.2f} s")
        return {"CE": nan, "SD": nan, "total": nan, "SD_literal": nan, "in_synchronism": r["in_synchronism"],
                "note": why}
    c = cost(r, t0, t1)
    lit = cost(r, t0, t1, frame="literal")
    return {"CE": c["CE"], "SD": c["SD"], "total": c["total"], "SD_literal": lit["SD"],
            "in_synchronism": r["in_synchronism"]}


def run(opts, progress):
    laws = opts.get("controller") or available_laws(LAWS)
    states = opts.get("states", "estimated")
    case, dyr, grid = study_case(opts)
    specs = cost_specs(laws, states=states, tve=float(opts.get("tve", 0.1)), seed=int(opts.get("seed", 0)),
                       case=case, dyr=dyr)
    ideal = not opts.get("no_ideal") and not (states == "true" and float(opts.get("tve", 0.1)) == 0.0)
    if ideal:   # the law's own cost, without estimator or PMU noise: separates dynamics from noise amplification
        specs += cost_specs(laws, states="true", tve=0.0, case=case, dyr=dyr)
    runs = run_many(specs, progress, exciter=exciter_choice(opts), **engine_options(opts))
    res = {"laws": laws, "states": states, "tve_pct": float(opts.get("tve", 0.1)), "cost": {}, "traj": {},
           "case": grid.name, "machines": grid.n_gen}
    if ideal:
        res["cost_ideal"] = {c: score(r) for c, r in zip(laws, runs[len(laws):])}
        res["ordering_total_ideal"] = ordering(res["cost_ideal"])
    for c, r in zip(laws, runs[:len(laws)]):
        res["cost"][c] = score(r)
        from lyapgrid.metrics import window_mask
        m = window_mask(r["t"], 8.0, 25.0)
        res["traj"][c] = {"t": r["t"][m], "efd_dev": r["efd"][m] - r["efd"][int(np.argmax(r["t"] >= 10.0 - 1e-9)) - 1]}
    res["ordering_total"] = ordering(res["cost"])
    return res


def ordering(costs: dict) -> list:
    """Laws by increasing total cost; laws without a finite cost (lost synchronism) last."""
    fin = {c: v["total"] for c, v in costs.items() if np.isfinite(v["total"])}
    return sorted(fin, key=fin.get) + [c for c in costs if c not in fin]


def change_pct(new: float, ref: float) -> float:
    """100 (new/ref - 1), NaN when either is not a finite positive number."""
    return 100.0 * (new / ref - 1.0) if np.isfinite(new) and np.isfinite(ref) and ref > 0 else float("nan")


def render(res) -> str:
    rows = []
    paper = on_paper_grid(res)
    for c in res["laws"]:
        v = res["cost"][c]
        p = PAPER.get(c, (None,) * 3)
        row = [LABEL.get(c, c), v["CE"], v["SD"], v["total"]] + ([p[0], p[1], p[2]] if paper else []) + [v["SD_literal"]]
        if "cost_ideal" in res:
            w = res["cost_ideal"][c]
            row += [w["CE"], w["SD"], w["total"]]
        rows.append(row)
    head = (["controller", "CE (pu^2)", "SD COI (rad^2+pu^2)", "total"]
            + (["CE paper", "SD paper", "total paper"] if paper else []) + ["SD literal (rad^2+(rad/s)^2+pu^2)"])
    if "cost_ideal" in res:
        head += ["CE ideal (pu^2)", "SD ideal (rad^2+pu^2)", "total ideal"]
    t = md_table(head, rows)
    order = " < ".join(res["ordering_total"])
    where = "" if paper else f"case {res['case']} ({res['machines']} machines), "
    txt = (f"{where}states: {res['states']}, TVE {res['tve_pct']} %" +
           ("; 'ideal' columns: true states, noise-free PMUs" if "cost_ideal" in res else "") +
           f"\n\n{t}\n\n{units_note(res)}\n\nour total-cost ordering: {order}\n")
    if "cost_ideal" in res:
        txt += f"ideal (true states, no noise): {' < '.join(res['ordering_total_ideal'])}\n"
    return txt + ("paper: PSS < LYPF2 << LYPF1 < LYP1 << LYP2" if paper else
                  "(the paper's Table III is the 68-bus system's: no paper column here)")


def COMMENT(res) -> str:
    """Agreement with Table III in words, computed from the result."""
    tot = {c: v["total"] for c, v in res["cost"].items()}
    lost = [f"{c} ({v['note']})" for c, v in res["cost"].items() if v.get("note")]
    paper = sorted((c for c in PAPER if c in tot), key=lambda c: PAPER[c][2])
    if not on_paper_grid(res):
        out = [f"Total-cost ordering on {res['case']}: {' < '.join(res['ordering_total'])} (the 68-bus paper's: "
               f"{' < '.join(paper)})."]
    else:
        out = [f"Total-cost ordering, ours: {' < '.join(res['ordering_total'])}; paper: {' < '.join(paper)}."]
    if on_paper_grid(res) and "PSS" in tot and np.isfinite(tot["PSS"]) and tot["PSS"] > 0:
        out.append("Totals relative to PSS, ours / paper: " + ", ".join(
            f"{c} {tot[c] / tot['PSS']:.3g} / {PAPER[c][2] / PAPER['PSS'][2]:.3g}"
            for c in tot if c in PAPER and np.isfinite(tot[c])) + ".")
    if lost:
        out.append("No cost for " + ", ".join(lost) + ".")
    ideal = res.get("cost_ideal")
    if ideal:
        amp = {c: tot[c] / ideal[c]["total"] for c in tot
               if np.isfinite(tot[c]) and np.isfinite(ideal[c]["total"]) and ideal[c]["total"] > 0}
        out.append("Cost with estimator and PMU noise over the ideal cost: " + ", ".join(f"{c} {v:.3g}x" for c, v in amp.items())
                   + ". Where this is far above 1, the law amplifies measurement noise into Efd (the control effort "
                   "is then mostly noise), which the paper's Table VIII does not show.")
    if on_paper_grid(res):
        out.append("Absolute values differ from the paper's because the paper does not state its SD units or frame "
                   "and its governor data; we use the COI frame (NOTES C18) and typical TGOV1 data.")
    return " ".join(out)


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for c, tr in res["traj"].items():
        ax.plot(tr["t"], np.sum(tr["efd_dev"] ** 2, axis=1), label=LABEL.get(c, c))
    ax.set_yscale("symlog", linthresh=1e-4)
    ax.set_xlabel("time (s)"); ax.set_ylabel("sum_i (Efd_i - Efd_i0)^2 (pu^2)")
    ax.set_title("Control effort after the 1 % Tm step at t = 10 s"); ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout()
    f = Path(out) / "cost_control_effort.png"
    fig.savefig(f, dpi=110); plt.close(fig)
    return [f]
