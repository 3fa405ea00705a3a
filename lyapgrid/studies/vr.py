"""Voltage regulation after three events (Table VI, Fig. 12).

I fault at bus 54 cleared by opening 53-54; II fault at bus 27 cleared by opening 27-53; III loads
+10 % at bus 61 and +7 % at bus 47.  100 ms faults for every controller [choice C20]; VR_i from the
pre-event terminal voltage and the mean over the last 1 s of a 20 s post-event window.

``--case NAME``: on another case, I and II are the case's two default faults and III steps its two
largest loads by +10 % and +7 % (``case_events``); the figure shows its largest controllable machine.
A case with fewer faults or loads runs the events it has.  The table then has no paper columns (Table VI is the
68-bus system's).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lyapgrid.execution import add_execution_arguments, engine_options
from lyapgrid.options import exciter_choice

from .common import RunSpec, add_law_arguments, available_laws, md_table, run_many

NAME = "vr"
TITLE = "Voltage regulation (Table VI, Fig. 12)"
LAWS = ("LYP1", "LYP2", "LYPF1", "LYPF2", "PSS")
EVENTS = (("I fault 54", "fault54", 1.0), ("II fault 27", "fault27", 1.0), ("III load +10 % 61, +7 % 47", "load-step", 1.0))
PAPER = {"I fault 54": {"LYP1": (.0269, .0363), "LYP2": (2.58, 5.26), "LYPF1": (.0228, .0261), "LYPF2": (.0226, .0258)},
         "II fault 27": {"LYP1": (.0277, .0391), "LYP2": (2.66, 5.47), "LYPF1": (.0226, .0258), "LYPF2": (.0229, .0262)},
         "III load +10 % 61, +7 % 47": {"LYP1": (.007, .011), "LYP2": (1.94, 3.73), "LYPF1": (.0047, .0049),
                                        "LYPF2": (.0052, .0057)}}


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    add_law_arguments(p, LAWS, states="true", seed=False)
    p.add_argument("--fault-duration", type=float, default=0.1,
                   help="duration of the faults of events I and II, s (default 0.1)")
    add_execution_arguments(p)


def study_events(grid) -> list:
    """(label, scenario, event time, is a fault) of the study's events on ``grid``: the paper's on the 68-bus
    system; on another case its two default faults and a step of its two largest loads (module doc).  No
    event at all is a one-line error."""
    from .case_events import default_faults, is_paper_grid, largest_loads, load_step_scenario
    if is_paper_grid(grid):
        return [(label, sc, t_ev, sc.startswith("fault")) for label, sc, t_ev in EVENTS]
    out = [(f"{num} fault {f.label}", f.scenario(), 1.0, True) for num, f in zip(("I", "II"), default_faults(grid, 2))]
    loads = largest_loads(grid, 2)
    if loads:
        steps = list(zip(loads, (10.0, 7.0)))
        out.append(("III load " + ", ".join(f"{pct:+g} % {b}" for b, pct in steps),
                    load_step_scenario(steps, time=1.0, grid=grid), 1.0, False))
    if not out:
        from lyapgrid.errors import UserError
        raise UserError(f"study vr: case {grid.name} has no bus fault that leaves the network connected "
                        "once cleared and no load to step")
    return out


def shown_machines(grid) -> list:
    """Machine numbers (1-based) of the figure's voltages: G1, G8, G13 on the 68-bus system, the three
    largest machines elsewhere."""
    from .case_events import figure_machines
    return figure_machines(grid)


def run(opts, progress):
    from lyapgrid.metrics import voltage_regulation

    from .case_events import is_paper_grid
    from .cost import study_case
    laws = opts.get("controller") or available_laws(LAWS)
    fd = float(opts.get("fault_duration", 0.1))
    case, dyr, grid = study_case(opts)
    paper = is_paper_grid(grid)
    events = study_events(grid)
    suffix = "" if case == "ieee68" and not dyr else f" {case}"
    specs = []
    for label, sc, t_ev, fault in events:
        for c in laws:
            specs.append(RunSpec(scenario=sc, controller=c, duration=t_ev + 0.1 + 20.0, states=opts.get("states", "true"),
                                 fault_duration=fd if fault else None,
                                 tag=f"{label} {c}{suffix}", keep=("t", "X", "state_names", "Vt", "H"),
                                 case=case, dyr=dyr))
    runs = run_many(specs, progress, exciter=exciter_choice(opts), **engine_options(opts))
    shown = shown_machines(grid)
    res = {"laws": laws, "events": [e[0] for e in events], "vr": {}, "traj": {}, "case": grid.name,
           "machines": grid.n_gen}
    if not paper:
        res["machines_shown"] = shown
    k = 0
    for label, sc, t_ev, fault in events:
        t_after = t_ev + (fd if fault else 0.0)
        for c in laws:
            r = runs[k]; k += 1
            v = voltage_regulation(r, t_event=t_ev, post=20.0 + (t_after - t_ev))
            v["in_synchronism"] = r["in_synchronism"]
            res["vr"].setdefault(label, {})[c] = v
            if label == events[0][0]:
                res["traj"][c] = {"t": r["t"], "Vt": r["Vt"][:, [m - 1 for m in shown]]}
    return res


def render(res) -> str:
    from .cost import on_paper_grid
    paper = on_paper_grid(res)
    rows = []
    for ev in res["events"]:
        for c in res["laws"]:
            v = res["vr"][ev][c]
            p = PAPER[ev].get(c, (None, None)) if paper else ()
            rows.append([ev, c, v["VR_avg"], v["VR_max"], *p, v["in_synchronism"]])
    head = ["event", "controller", "VR_avg (%)", "VR_max (%)"] + (["VR_avg paper", "VR_max paper"] if paper else [])
    t = md_table(head + ["stable"], rows)
    if paper:
        return t
    return (f"case {res['case']} ({res['machines']} machines): faults next to its largest controllable machines, "
            f"load steps at its largest loads\n\n{t}\n\n(the paper's Table VI is the 68-bus system's: no paper "
            "column here)")


def COMMENT(res) -> str:
    """Agreement with Table VI in words."""
    from .cost import on_paper_grid
    out = []
    for ev in res["events"]:
        per = res["vr"][ev]
        fin = {c: v["VR_avg"] for c, v in per.items() if v["in_synchronism"]}
        if fin:
            best = min(fin, key=fin.get); worst = max(fin, key=fin.get)
            out.append(f"{ev}: best {best} ({fin[best]:.3g} %), worst {worst} ({fin[worst]:.3g} %)"
                       + (f", lost synchronism: {', '.join(c for c, v in per.items() if not v['in_synchronism'])}"
                          if len(fin) < len(per) else "") + ".")
    if on_paper_grid(res):
        out.append("Paper: LYP2 worst by two orders of magnitude (2-3 %), the other laws 0.005-0.03 %.")
    else:
        out.append(f"On {res['case']}; the paper's events and numbers are the 68-bus system's.")
    return " ".join(out)


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from .cost import on_paper_grid
    paper = on_paper_grid(res)
    col, gen = (2, 13) if paper else (0, res["machines_shown"][0])
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for c, tr in res["traj"].items():
        ax.plot(tr["t"], tr["Vt"][:, col], label=c)
    ax.set_xlabel("time (s)"); ax.set_ylabel(f"Vt G{gen} (pu)"); ax.legend(); ax.grid(alpha=0.3)
    if paper:
        ax.set_title("Post-fault terminal voltage of G13, 100 ms fault at bus 54")
    else:
        ax.set_title(f"Terminal voltage of G{gen} (largest controllable machine of {res['case']}), "
                     f"event {res['events'][0]}")
    fig.tight_layout(); f = Path(out) / "vr_voltages.png"; fig.savefig(f, dpi=110); plt.close(fig)
    return [f]
