"""Another grid: the five controllers' inter-area modes and bus-fault CCTs on an imported case (issue 12).

The 68-bus study of Tables I and IV repeated on any case ``lyapgrid cases`` lists (default WECC, 29
machines) or a user's raw + dyr pair, with the case's own exciters and governors (docs/cases.md):

* modes: the sampled closed loop linearized at the operating point (``lyapgrid.linearize``), Tm constant
  as in the paper's eigen-analysis, inter-area modes named by the case's areas; the least-damped
  electromechanical mode and the count of unstable eigenvalues for every law;
* CCT: three-phase faults at 1 s cleared by opening one line at the faulted bus, bisection to ``tol_ms``
  (criterion C17, as ``study cct``), true states.  Default faults: at the two generator-side buses of the
  largest controllable machines that have a line whose opening leaves the network connected (``default_faults``).

Every law runs with the gains it has on the 68-bus system, per unit of each machine's own rating, and
LYPF2 with its own LQR per machine: the rule for a case the paper did not tune (docs/cases.md).
"""
from __future__ import annotations

from lyapgrid.execution import add_execution_arguments, engine_options, map_tasks

from .case_events import case_faults, default_faults, parse_fault  # noqa: F401  (re-exported for the tests)
from .cct import bisect_cct
from .common import LAWS_PAPER, add_law_arguments, available_laws, md_table

NAME = "grid"
TITLE = "Another grid: inter-area modes and bus-fault CCTs of the five controllers (issue 12)"
SETTLE = {"LYP1": 60.0, "LYP2": 60.0}           # their shifted equilibrium, as in the modes study


def add_arguments(p):
    p.add_argument("--case", default="wecc", help="shipped case (lyapgrid cases) or a PSS/E FILE.raw with --dyr "
                                                  "(default wecc)")
    p.add_argument("--dyr", default=None, help="PSS/E dynamics file of --case FILE.raw")
    add_law_arguments(p, LAWS_PAPER, states=None, seed=False)
    p.add_argument("--fault", action="append", metavar="BUS:A-B",
                   help="fault at BUS cleared by opening line A-B (circuit 1), repeatable (default: two chosen "
                        "by default_faults)")
    p.add_argument("--tol-ms", type=float, default=16.0, help="bisection tolerance, ms (default 16)")
    p.add_argument("--no-modes", action="store_true", help="skip the modal analysis")
    p.add_argument("--no-cct", action="store_true", help="skip the CCT bisections")
    add_execution_arguments(p)


def _grid(case, dyr=None):
    from grid_sim_node.data import load_case
    return load_case(case, dyr)


def _job(args):
    kind = args[0]
    if kind == "modes":
        _, case, dyr, law, exciter, areas = args
        return args, _modes(case, dyr, law, exciter, areas)
    _, case, dyr, fault, law, exciter, tol = args
    try:
        return args, bisect_cct(fault, law, "true", exciter, tol_ms=tol, case=case, dyr=dyr)
    except Exception as e:                      # a law that cannot run on this case: said, not fatal
        return args, {"cct_ms": None, "note": f"{type(e).__name__}: {str(e).splitlines()[0]}"}


def _modes(case, dyr, law, exciter, areas=None):
    """One law's modes (Tm constant).  ``areas``: the areas that name inter-area modes when the case has
    none of its own (the AVR loop's coherent areas, the same for every law of the table)."""
    from lyapgrid.linearize import closed_loop_modes
    from .modes import study_grid
    grid = study_grid(case, dyr, areas)
    cfg = _config(exciter)
    try:
        r = closed_loop_modes(law, grid=grid, config=cfg, settle=SETTLE.get(law))
    except Exception as e:
        return {"error": f"{type(e).__name__}: {str(e).splitlines()[0]}"}
    em = [m for m in r.modes if m.electromechanical and m.freq_hz >= 0.1]
    worst = min(em, key=lambda m: m.damping_pct) if em else None
    u = r.unstable_counts()
    return {"inter_area": [{"freq_hz": m.freq_hz, "damping_pct": m.damping_pct, "groups": m.group_areas}
                           for m in r.inter_area_modes()],
            "least_damped": None if worst is None else {"freq_hz": worst.freq_hz, "damping_pct": worst.damping_pct,
                                                        "top": [k for k, _ in worst.top(3)]},
            "unstable_eigenvalues": u["unstable_eigenvalues"], "states": len(r.state_names)}


def _config(exciter):
    from dataclasses import replace
    from grid_sim_node.plant import PlantConfig, exciter_params
    return replace(PlantConfig(exciter=exciter_params(exciter)), governors=False)


def run(opts, progress):
    from .modes import mode_areas
    case, dyr = opts.get("case") or "wecc", opts.get("dyr")
    grid = _grid(case, dyr)
    laws = opts.get("controller") or available_laws(LAWS_PAPER)
    exciter = opts.get("exciter") or "st1a"
    faults = case_faults(grid, opts.get("fault"))   # a bus or line the case lacks: one line, before any run
    tol = float(opts.get("tol_ms", 16.0))
    jobs = []
    areas, areas_from, coherent = ({k: list(v) for k, v in (grid.areas or {}).items()}, "the case's area records",
                                   False)
    if not opts.get("no_modes"):    # no areas of its own: the AVR loop's coherent areas name every law's modes
        areas, areas_from, coherent = mode_areas(grid, _config(exciter), progress)
    if not opts.get("no_modes"):
        jobs += [("modes", case, dyr, law, exciter, areas if coherent else None) for law in ["AVR"] + list(laws)]
    if not opts.get("no_cct"):
        jobs += [("cct", case, dyr, f, law, exciter, tol) for f in faults for law in laws]
    res = {"case": grid.name, "machines": grid.n_gen, "areas": areas, "areas_from": areas_from,
           "laws": list(laws), "exciter": exciter, "tol_ms": tol,
           "faults": [{"bus": f.bus, "line": list(f.line), "label": f.label} for f in faults],
           "modes": {}, "cct": {f.label: {} for f in faults}}

    def label(j, out):
        if j[0] == "modes":
            return f"modes {j[3]}"
        return f"CCT {j[3].label} {j[4]}" + ("" if out is None else f": {out[1].get('cct_ms')} ms")
    for args, val in map_tasks(_job, jobs, progress=progress, label=label, unit="analyses", name="grid",
                               **engine_options(opts)):
        if args[0] == "modes":
            res["modes"][args[3]] = val
        else:
            res["cct"][args[3].label][args[4]] = val
    return res


def _ia(v):
    if "error" in v:
        return v["error"]
    return "; ".join(f"{m['damping_pct']:.2f} % / {m['freq_hz']:.3f} Hz" for m in v["inter_area"]) or "none"


def render(res) -> str:
    txt = [f"Case **{res['case']}**, {res['machines']} machines, areas "
           + (", ".join(f"{a} ({len(g)})" for a, g in res["areas"].items()) or "none given")
           + (f" ({res['areas_from']}: " + "; ".join(f"{a} G{', G'.join(map(str, g))}" for a, g in res["areas"].items())
              + ")" if res.get("areas_from", "the case's area records") != "the case's area records" else "")
           + f"; exciter {res['exciter']}."]
    if res["modes"]:
        rows = []
        for law, v in res["modes"].items():
            ld = v.get("least_damped")
            rows.append([law, _ia(v),
                         "" if not ld else f"{ld['damping_pct']:.2f} % / {ld['freq_hz']:.3f} Hz ({', '.join(ld['top'])})",
                         v.get("unstable_eigenvalues")])
        txt += ["", "Modes of the sampled closed loop (Tm constant): inter-area modes (damping / frequency), the "
                    "least-damped electromechanical mode, unstable eigenvalues.", "",
                md_table(["controller", "inter-area modes", "least-damped EM mode", "unstable"], rows)]
    if any(res["cct"].values()):
        laws = res["laws"]
        rows = [[f] + [per.get(c, {}).get("cct_ms") for c in laws] for f, per in res["cct"].items()]
        txt += ["", f"CCT (ms), true states, bisection to {res['tol_ms']:g} ms (fault at 1 s, cleared by opening "
                    "the line):", "", md_table(["fault"] + laws, rows)]
        notes = [f"{f} {c}: {v['note']}" for f, per in res["cct"].items() for c, v in per.items() if v.get("note")]
        if notes:
            txt += ["", "Unbracketed: " + "; ".join(notes) + "."]
    return "\n".join(txt)


def COMMENT(res) -> str:
    bad = [law for law, v in res["modes"].items() if law != "AVR" and (v.get("unstable_eigenvalues") or 0) > 0]
    ok = [law for law, v in res["modes"].items() if law != "AVR" and v.get("unstable_eigenvalues") == 0]
    out = []
    if ok:
        out.append(f"Stable at the operating point of {res['case']}: {', '.join(ok)}.")
    if bad:
        out.append(f"Unstable at the operating point (positive eigenvalues of the closed loop): {', '.join(bad)}.")
    return " ".join(out)


def figures(res, out):
    return []
