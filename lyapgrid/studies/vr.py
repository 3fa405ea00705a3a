"""Voltage regulation after three events (Table VI, Fig. 12).

I fault at bus 54 cleared by opening 53-54; II fault at bus 27 cleared by opening 27-53; III loads
+10 % at bus 61 and +7 % at bus 47.  100 ms faults for every controller [choice C20]; VR_i from the
pre-event terminal voltage and the mean over the last 1 s of a 20 s post-event window."""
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
    add_law_arguments(p, LAWS, states="true", seed=False)
    p.add_argument("--fault-duration", type=float, default=0.1,
                   help="duration of the faults of events I and II, s (default 0.1)")
    add_execution_arguments(p)


def run(opts, progress):
    from lyapgrid.metrics import voltage_regulation
    laws = opts.get("controller") or available_laws(LAWS)
    fd = float(opts.get("fault_duration", 0.1))
    specs = []
    for label, sc, t_ev in EVENTS:
        for c in laws:
            specs.append(RunSpec(scenario=sc, controller=c, duration=t_ev + 0.1 + 20.0, states=opts.get("states", "true"),
                                 fault_duration=fd if sc.startswith("fault") else None,
                                 tag=f"{label} {c}", keep=("t", "X", "state_names", "Vt", "H")))
    runs = run_many(specs, progress, exciter=exciter_choice(opts), **engine_options(opts))
    res = {"laws": laws, "events": [e[0] for e in EVENTS], "vr": {}, "traj": {}}
    k = 0
    for label, sc, t_ev in EVENTS:
        t_after = t_ev + (fd if sc.startswith("fault") else 0.0)
        for c in laws:
            r = runs[k]; k += 1
            v = voltage_regulation(r, t_event=t_ev, post=20.0 + (t_after - t_ev))
            v["in_synchronism"] = r["in_synchronism"]
            res["vr"].setdefault(label, {})[c] = v
            if label.startswith("I "):
                res["traj"][c] = {"t": r["t"], "Vt": r["Vt"][:, [0, 7, 12]]}
    return res


def render(res) -> str:
    rows = []
    for ev in res["events"]:
        for c in res["laws"]:
            v = res["vr"][ev][c]
            p = PAPER[ev].get(c, (None, None))
            rows.append([ev, c, v["VR_avg"], v["VR_max"], p[0], p[1], v["in_synchronism"]])
    return md_table(["event", "controller", "VR_avg (%)", "VR_max (%)", "VR_avg paper", "VR_max paper", "stable"], rows)


def COMMENT(res) -> str:
    """Agreement with Table VI in words."""
    out = []
    for ev in res["events"]:
        per = res["vr"][ev]
        fin = {c: v["VR_avg"] for c, v in per.items() if v["in_synchronism"]}
        if fin:
            best = min(fin, key=fin.get); worst = max(fin, key=fin.get)
            out.append(f"{ev}: best {best} ({fin[best]:.3g} %), worst {worst} ({fin[worst]:.3g} %)"
                       + (f", lost synchronism: {', '.join(c for c, v in per.items() if not v['in_synchronism'])}"
                          if len(fin) < len(per) else "") + ".")
    out.append("Paper: LYP2 worst by two orders of magnitude (2-3 %), the other laws 0.005-0.03 %.")
    return " ".join(out)


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for c, tr in res["traj"].items():
        ax.plot(tr["t"], tr["Vt"][:, 2], label=c)
    ax.set_xlabel("time (s)"); ax.set_ylabel("Vt G13 (pu)"); ax.legend(); ax.grid(alpha=0.3)
    ax.set_title("Post-fault terminal voltage of G13, 100 ms fault at bus 54")
    fig.tight_layout(); f = Path(out) / "vr_voltages.png"; fig.savefig(f, dpi=110); plt.close(fig)
    return [f]
