"""Critical clearing time by bisection and the transient-energy index W_tk (Tables IV-V, Figs. 9-11).

CCT: fault at t = 1 s, cleared by opening the named line; bisection on the fault duration to
``tol_ms`` (default 1 ms).  A case is unstable if some rotor angle leaves the centre of inertia
by more than 180 deg at any time, or the residual slip 10 s after clearing exceeds 1e-3 pu
(NOTES 6.3 [choice C17]).  The result depends on the fault admittance (1e6 pu), the exciter (IEEE 421.5
ST1A ceilings by default, ``--exciter ideal`` for the paper's unlimited one), the governors
(``--no-governor`` holds Tm) and the step: all recorded with the result.

``--case NAME`` runs the study on another grid: three faults chosen on its topology
(``case_events.default_faults``) or ``--fault BUS:A-B``; W_tk of the first; no paper columns there.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from lyapgrid.execution import add_execution_arguments, engine_options, map_tasks
from lyapgrid.options import exciter_choice

from .case_events import Fault  # noqa: F401  (re-exported: a fault anywhere on any grid)
from .common import LAWS_PAPER, RunSpec, add_law_arguments, available_laws, execute, md_table

NAME = "cct"
TITLE = "Critical clearing time and transient energy (Tables IV-V, Figs. 9-11)"
FAULTS = {54: ("fault54", "53-54"), 47: ("fault47", "47-48"), 60: ("fault60", "60-61")}
PAPER_CCT = {54: {"PSS": 190, "LYP1": 385, "LYP2": 125, "LYPF1": 330, "LYPF2": 348},
             47: {"PSS": 187, "LYP1": 368.2, "LYP2": 121, "LYPF1": 324.5, "LYPF2": 343},
             60: {"PSS": 189, "LYP1": 383.1, "LYP2": 122.8, "LYPF1": 328, "LYPF2": 345.5}}
PAPER_WTK = {"PSS": 1.531, "LYP1": 0.112, "LYP2": 4.576, "LYPF1": 0.121, "LYPF2": 0.117}


def fault_key(fault) -> str:
    """A fault's key in the result: the paper bus ("54") or the label of a :class:`Fault`."""
    return fault.label if isinstance(fault, Fault) else str(fault)


def _fault_arg(v):
    """A ``--fault`` value: a paper bus (54, 47, 60) as int, anything else as ``BUS:A-B`` (a Fault)."""
    from .case_events import parse_fault
    if isinstance(v, Fault):
        return v
    if str(v).strip().isdigit():
        if int(v) in FAULTS:
            return int(v)
        from lyapgrid.errors import UserError
        raise UserError(f"--fault {v}: the paper's faults are buses {', '.join(map(str, sorted(FAULTS)))}; "
                        "name any other as BUS:A-B (the line opened to clear it), e.g. 27:27-53")
    return parse_fault(v)


def study_faults(opts, grid) -> list:
    """The faults of ``opts`` on ``grid``: on the 68-bus system the paper's buses (default all three) or
    ``BUS:A-B``; on another case ``BUS:A-B`` or three faults chosen by ``case_events.default_faults``."""
    from .case_events import case_faults, is_paper_grid
    given = [_fault_arg(v) for v in (opts.get("fault") or [])]
    if is_paper_grid(grid):
        for f in given:
            if isinstance(f, Fault):
                f.scenario().validate_values(grid)
        return given or sorted(FAULTS)
    if any(not isinstance(f, Fault) for f in given):
        from lyapgrid.errors import UserError
        raise UserError(f"--fault {next(f for f in given if not isinstance(f, Fault))}: on case {grid.name} name the "
                        "fault as BUS:A-B (the line opened to clear it)")
    return case_faults(grid, given, count=3)


def _scenario_of(fault):
    """The scenario of a paper bus (its shipped file) or of a :class:`Fault`."""
    return fault.scenario() if isinstance(fault, Fault) else FAULTS[fault][0]


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--fault", action="append", metavar="BUS|BUS:A-B",
                   help="the paper's fault bus (54, 47, 60), or any fault as BUS:A-B (cleared by opening line A-B); "
                        "repeatable; default the paper's three, or on another --case three chosen on its topology")
    add_law_arguments(p, LAWS_PAPER, states="true")
    p.add_argument("--tol-ms", type=float, default=1.0, help="bisection tolerance on the fault duration, ms (default 1)")
    p.add_argument("--no-governor", action="store_true", help="hold Tm constant (no TGOV1)")
    p.add_argument("--no-wtk", action="store_true",
                   help="skip the W_tk runs (180 ms fault at 54, or at the first fault of another case, 30 s)")
    p.add_argument("--limits-variant", action="store_true",
                   help="also bisect the bus-54 fault (another case: its first fault) with the paper's ideal "
                        "(unlimited) exciter, all laws")
    add_execution_arguments(p)


def _exciter_opt(opts) -> str:
    return exciter_choice(opts)


def is_stable(fault_bus, controller, duration, states="true", exciter="st1a", seed=0, post=10.0, governors=True,
              info=None, tve_pct=0.1, case="ieee68", dyr=None):
    """Does the fault (a paper bus of ``FAULTS`` or a :class:`Fault`) cleared after ``duration`` s keep
    synchronism (criterion C17, ``post`` s after clearing)?  ``info`` (a dict) receives the run's max angle
    from the COI (deg).  ``case`` (and ``dyr`` for a FILE.raw): the grid (a :class:`Fault` names its buses)."""
    from lyapgrid.metrics import synchronism
    spec = RunSpec(scenario=_scenario_of(fault_bus), controller=controller, duration=1.0 + duration + post,
                   states=states, fault_start=1.0, fault_duration=duration, exciter=exciter, governors=governors,
                   seed=seed, tve_pct=tve_pct, keep=("t", "X", "state_names", "H"), case=case, dyr=dyr)
    r = execute(spec)
    if info is not None:
        info["max_angle_from_coi_deg"] = float(r["max_angle_sep_deg"])
    if not r["in_synchronism"]:
        return False
    return synchronism(r)["stable"]


def bisect_cct(fault_bus, controller, states="true", exciter="st1a", seed=0, lo=0.05, hi=0.6, tol_ms=1.0,
               hi_max=1.2, governors=True, tve_pct=0.1, case="ieee68", dyr=None):
    """CCT in ms by bisection; returns dict with cct_ms, bracket and number of simulations.  ``fault_bus``:
    a paper bus (54, 47, 60) or a :class:`Fault` (any bus, any line at it; of the grid ``case``)."""
    n = 0
    info = {}

    def stable(d):
        return is_stable(fault_bus, controller, d, states, exciter, seed, governors=governors, info=info,
                         tve_pct=tve_pct, case=case, dyr=dyr)
    stable_lo = stable(lo); n += 1
    if not stable_lo:
        return {"cct_ms": None, "note": f"unstable already at {1000 * lo:.0f} ms", "bracket_ms": [0, 1000 * lo],
                "simulations": n}
    while True:
        st = stable(hi); n += 1
        if not st:
            break
        lo, hi = hi, hi * 2
        if hi > hi_max:
            ang = info.get("max_angle_from_coi_deg", float("nan"))
            return {"cct_ms": None, "note": f"stable up to {1000 * lo:.0f} ms (max angle from the COI "
                                            f"{ang:.0f} deg at {1000 * lo:.0f} ms)",
                    "bracket_ms": [1000 * lo, math.inf], "simulations": n, "max_angle_from_coi_deg": ang}
    while (hi - lo) * 1000 > tol_ms:
        mid = 0.5 * (lo + hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
        n += 1
    return {"cct_ms": round(1000 * lo, 1), "bracket_ms": [1000 * lo, 1000 * hi], "simulations": n}


def wtk_run(fault, controller, states="true", exciter="st1a", governors=True, seed=0, clear_s=0.18,
            duration=30.0, tve_pct=0.1, case="ieee68", dyr=None):
    """The run of the transient-energy index: the fault (paper bus or :class:`Fault`) at 1 s cleared
    after ``clear_s``, integrated on for ``duration`` s even if synchronism is lost."""
    return execute(RunSpec(scenario=_scenario_of(fault), controller=controller, duration=duration, states=states,
                           fault_start=1.0, fault_duration=clear_s, exciter=exciter, governors=governors,
                           seed=seed, tve_pct=tve_pct, stop_on_loss=False,
                           keep=("t", "X", "state_names", "H", "Vt", "intertie_60_61_p"), case=case, dyr=dyr))


def wtk_of(r) -> dict:
    """W_tk (raw, k_n) and whether the run stayed in synchronism (simulator and criterion C17)."""
    from lyapgrid.metrics import synchronism, transient_energy
    w = transient_energy(r)
    return {"W_tk_raw": w["W_tk"], "k_n": w["k_n"], "stable": synchronism(r)["stable"] and r["in_synchronism"]}


def _job(args):
    kind = args[0]
    if kind in ("cct", "cct_lim"):
        _, fb, c, states, exc, gov, seed, tol, case, dyr = args
        return (kind, fb, c, bisect_cct(fb, c, states, exc, seed, tol_ms=tol, governors=gov, case=case, dyr=dyr))
    _, fb, c, states, exc, gov, seed, case, dyr, shown = args
    from lyapgrid.metrics import block
    r = wtk_run(fb, c, states, exc, gov, seed, case=case, dyr=dyr)
    cols = [g - 1 for g in shown]
    return ("wtk", fb, c, {**wtk_of(r),
                           "traj": {"t": r["t"], "Vt": r["Vt"][:, cols], "tie": r["intertie_60_61_p"],
                                    "omega_all": block(r, "omega"), "H": r["H"], "machines": list(shown)}})


def _job_label(job, out):
    if out is None:
        return f"{job[0]} {' '.join(map(str, job[1:3]))}"
    kind, fb, c, val = out
    if kind == "cct_lim":
        return f"CCT fault {fault_key(fb)}, ideal exciter, {c}: {val['cct_ms']} ms"
    if kind == "cct":
        return f"CCT fault {fault_key(fb)} {c}: {val['cct_ms']} ms ({val['simulations']} runs)"
    return f"W_tk {c}: {val['W_tk_raw']:.4g}"


def run(opts, progress):
    from .case_events import figure_machines, is_paper_grid
    from .cost import study_case
    case, dyr, grid = study_case(opts)
    paper = is_paper_grid(grid)
    faults = study_faults(opts, grid)
    # W_tk and the ideal-exciter variant: the paper's bus 54, or the first fault of another case
    wtk_fault = (54 if 54 in faults else None) if paper else faults[0]
    shown = tuple(figure_machines(grid))
    laws = opts.get("controller") or available_laws(LAWS_PAPER)
    states = opts.get("states", "true")
    exc = _exciter_opt(opts)
    gov = not opts.get("no_governor", False)
    seed = int(opts.get("seed", 0))
    tol = float(opts.get("tol_ms", 1.0))
    jobs = [("cct", fb, c, states, exc, gov, seed, tol, case, dyr) for fb in faults for c in laws]
    if not opts.get("no_wtk") and wtk_fault is not None:
        jobs += [("wtk", wtk_fault, c, states, exc, gov, seed, case, dyr, shown) for c in laws]
    lim_fault = 54 if paper else faults[0]
    variant = bool(opts.get("limits_variant")) and exc != "ideal"
    if variant:
        jobs += [("cct_lim", lim_fault, c, states, "ideal", gov, seed, tol, case, dyr) for c in laws]
    res = {"cct": {fault_key(fb): {} for fb in faults}, "wtk": {}, "laws": laws, "states": states,
           "case": grid.name, "machines": grid.n_gen,
           "faults": [{"key": fault_key(f), "label": _label(f)} for f in faults],
           "exciter": exc, "governors": gov, "efd_limits": exc != "ideal",
           "criterion": "max |delta - delta_COI| > 180 deg, or residual slip > 1e-3 pu 10 s after clearing",
           "fault_admittance_pu": 1e6}
    if wtk_fault is not None and not opts.get("no_wtk"):
        res["wtk_fault"] = _label(wtk_fault)
    if variant:
        res["cct_limits_variant"] = {fault_key(lim_fault): {}}
        res["variant_fault"] = _label(lim_fault)
    for kind, fb, c, val in map_tasks(_job, jobs, progress=progress, label=_job_label, unit="jobs", name="cct",
                                      **engine_options(opts)):
        if kind == "cct_lim":
            res["cct_limits_variant"][fault_key(fb)][c] = val
        elif kind == "cct":
            res["cct"][fault_key(fb)][c] = val
        else:
            res["wtk"][c] = val
    if res["wtk"]:
        ref = res["wtk"].get("PSS", {}).get("W_tk_raw")
        for c, v in res["wtk"].items():
            v["ratio_to_pss"] = (v["W_tk_raw"] / ref) if ref else None
            if paper:
                v["W_tk_paper_scale"] = (PAPER_WTK["PSS"] * v["W_tk_raw"] / ref) if ref else None
    if len(faults) == 1 and len(laws) == 1:
        res["cct_ms"] = res["cct"][fault_key(faults[0])][laws[0]]["cct_ms"]
    return res


def _label(fault) -> str:
    """A fault in words: "bus 54, line 53-54" for a paper bus or any :class:`Fault`."""
    return fault.label if isinstance(fault, Fault) else f"bus {fault}, line {FAULTS[int(fault)][1]}"


def fault_labels(res) -> dict:
    """key -> label of a result's faults (results saved before --case list only paper buses)."""
    return {f["key"]: f["label"] for f in res.get("faults", [])} or {k: _label(int(k)) for k in res["cct"]}


_EXC_TITLE = {"st1a": "ST1A 421.5 (ceilings Vt*VRMIN..Vt*VRMAX on every path)",
              "st1a-path": "ST1A 421.5 ceilings on the regulator path only", "ideal": "ideal (no limits)"}


def _exciter_of(res) -> str:
    """The exciter a result was computed with; results saved before the 421.5 model (no "exciter" key)
    had either no limits (the paper's ideal exciter) or fixed +/-5 pu limits."""
    return res.get("exciter") or ("pm5" if res.get("efd_limits") else "ideal")


def _variant_of(res) -> tuple:
    """(caption, case label, note label) of the bus-54 variant table: the ideal exciter, or for results
    saved before the 421.5 model, fixed +/-5 pu limits."""
    if "exciter" in res:
        return ("the paper's ideal exciter (no ceiling on any path)", "ideal exciter", "with the ideal exciter")
    return ("Efd limited to +/-5 pu on every machine (the G9 ST1A ceiling, applied to direct Efd commands too)",
            "Efd +/-5 pu", "with +/-5 pu limits")


_EXC_TITLE_OLD = {"pm5": "Efd limits +/-5 pu"}


def _cell(v: dict):
    """A CCT table cell: the value, '> T ms' for a fault survived up to the search bound, or None ('-')."""
    if v.get("cct_ms") is not None:
        return v["cct_ms"]
    lo, hi = v.get("bracket_ms", [None, None])
    if hi is not None and not math.isfinite(hi):
        return f"> {lo:.0f}"
    return None


def render(res) -> str:
    from .cost import on_paper_grid
    laws = res["laws"]
    paper = on_paper_grid(res)
    names = fault_labels(res)
    rows = []
    for fb, per in res["cct"].items():
        rows.append([names[fb] + (" (ours)" if paper else "")] + [_cell(per.get(c, {})) for c in laws])
        if paper and fb in map(str, PAPER_CCT):
            rows.append([f"{names[fb]} (paper)"] + [PAPER_CCT[int(fb)].get(c) for c in laws])
    where = "" if paper else f"case {res['case']} ({res['machines']} machines; faults chosen on its topology), "
    txt = [where + "CCT (ms), exciter " + {**_EXC_TITLE, **_EXC_TITLE_OLD}.get(_exciter_of(res), "?")
           + (", TGOV1" if res.get("governors", True) else ", Tm constant") + f", states {res['states']}"
           + "; '> T' = stable for every fault up to T ms (angles in the notes), '-' = no bracket", "",
           md_table(["case"] + laws, rows)]
    notes = [f"{c} {'bus ' + fb if fb.isdigit() else names[fb]}: {v['note']}" for fb, per in res["cct"].items()
             for c, v in per.items() if v.get("note")]
    if "cct_limits_variant" in res:
        (key, per), = res["cct_limits_variant"].items()
        vname = res.get("variant_fault", names.get(key, "bus 54, line 53-54"))
        caption, case, note = _variant_of(res)
        vrows = [[f"{vname}, {case}" + (" (ours)" if paper else "")] + [per.get(c, {}).get("cct_ms") for c in laws]]
        if paper:
            vrows.append(["bus 54, line 53-54 (paper)"] + [PAPER_CCT[54].get(c) for c in laws])
        txt += ["", f"Variant: {caption}", "", md_table(["case"] + laws, vrows)]
        notes += [f"{c} {'bus 54' if paper else vname} {note}: {v['note']}" for c, v in per.items() if v.get("note")]
    if notes:
        txt += ["", "Notes: " + "; ".join(notes) + "."]
    if res["wtk"]:
        rows = [["W_tk raw (pu^2, k_n = 1/sum M)"] + [res["wtk"].get(c, {}).get("W_tk_raw") for c in laws]]
        if paper:
            rows.append(["W_tk scaled to PSS = 1.531"] + [res["wtk"].get(c, {}).get("W_tk_paper_scale") for c in laws])
        rows.append(["stable (180 ms fault)"] + [res["wtk"].get(c, {}).get("stable") for c in laws])
        if paper:
            rows.append(["W_tk paper"] + [PAPER_WTK.get(c) for c in laws])
        else:
            rows.append(["W_tk relative to PSS"] + [res["wtk"].get(c, {}).get("ratio_to_pss") for c in laws])
        wf = res.get("wtk_fault", "bus 54, line 53-54")
        txt += ["", f"Transient energy W_tk, 180 ms fault at {wf.split(', line ')[0]} cleared by opening "
                    f"{wf.split(', line ')[-1]}, 30 s", "", md_table(["index"] + laws, rows)]
    return "\n".join(txt)


def COMMENT(res) -> str:
    """Agreement with Tables IV-V in words, computed from the result (on another case: its own orderings,
    beside the paper's 68-bus ones)."""
    from .cost import on_paper_grid
    if not on_paper_grid(res):
        return _comment_other_case(res)
    per = res["cct"].get("54", {})
    cc = {c: v.get("cct_ms") for c, v in per.items()}
    fin = {c: v for c, v in cc.items() if v is not None}
    out = []
    if fin:
        order = sorted(fin, key=fin.get, reverse=True)
        paper = sorted(PAPER_CCT[54], key=PAPER_CCT[54].get, reverse=True)
        paper = [c for c in paper if c in fin]
        out.append(f"Bus-54 CCT ordering, ours: {' > '.join(order)}; paper: {' > '.join(paper)}.")
        lyap = [c for c in ("LYP1", "LYPF1", "LYPF2") if c in fin]
        if lyap:
            out.append("Lyapunov laws vs paper: " + ", ".join(
                f"{c} {fin[c]:.0f} ms ({100 * (fin[c] / PAPER_CCT[54][c] - 1):+.0f} %)" for c in lyap) + ".")
    if "PSS" in fin and _exciter_of(res) == "ideal":
        out.append(f"Without Efd limits the PSS+AVR (KA = 200) CCT is {fin['PSS']:.0f} ms against the paper's 190 ms: "
                   "unbounded field forcing of all 16 ST1A exciters holds the machines together; the paper's PSS "
                   "figure is only approached with an exciter ceiling (variant table).")
    lv = res.get("cct_limits_variant", {}).get("54", {})
    never = {}
    for fb, per in res["cct"].items():
        for c, v in per.items():
            if v.get("cct_ms") is None and "stable up to" in v.get("note", ""):
                never.setdefault(fb, []).append((c, v.get("max_angle_from_coi_deg")))
    for fb, lst in sorted(never.items()):
        angs = [a for _, a in lst if a is not None and a == a]
        where = fault_labels(res)[fb].replace(", line ", " (line ")
        out.append(f"A fault at {where} opened) is survived by {', '.join(c for c, _ in lst)} "
                   f"for every duration up to 1.2 s" + (f": even then no machine goes further than "
                                                        f"{max(angs):.0f} deg from the centre of inertia" if angs else "")
                   + " (in this data set the fault is electrically far from every machine), so the paper's nearly "
                   "equal CCTs at the three buses are not reproduced there.")
    if lv:
        fl = {c: v.get("cct_ms") for c, v in lv.items()}
        out.append(f"{_variant_of(res)[2].capitalize()} instead: " + ", ".join(
            f"{c} {'-' if v is None else f'{v:.0f} ms'}" for c, v in fl.items()) + ".")
    if res["wtk"]:
        r = {c: v.get("ratio_to_pss") for c, v in res["wtk"].items()}
        fin_r = {c: v for c, v in r.items() if v is not None and np.isfinite(v)}
        if fin_r:
            out.append("W_tk relative to PSS, ours: " + ", ".join(f"{c} {v:.3g}" for c, v in fin_r.items())
                       + "; paper: " + ", ".join(f"{c} {PAPER_WTK[c] / PAPER_WTK['PSS']:.3g}" for c in fin_r if c in PAPER_WTK) + ".")
    return " ".join(out)


def _comment_other_case(res) -> str:
    names = fault_labels(res)
    out = []
    for fb, per in res["cct"].items():
        fin = {c: v["cct_ms"] for c, v in per.items() if v.get("cct_ms") is not None}
        if fin:
            out.append(f"CCT ordering on {res['case']}, {names[fb]}: {' > '.join(sorted(fin, key=fin.get, reverse=True))}.")
    paper = [c for c in sorted(PAPER_CCT[54], key=PAPER_CCT[54].get, reverse=True) if c in res["laws"]]
    out.append(f"The paper's ordering on the 68-bus system: {' > '.join(paper)}.")
    if res["wtk"]:
        r = {c: v.get("ratio_to_pss") for c, v in res["wtk"].items()}
        fin_r = {c: v for c, v in r.items() if v is not None and np.isfinite(v)}
        if fin_r:
            out.append(f"W_tk relative to PSS ({res.get('wtk_fault')}): "
                       + ", ".join(f"{c} {v:.3g}" for c, v in fin_r.items()) + "; the paper's, 68-bus: "
                       + ", ".join(f"{c} {PAPER_WTK[c] / PAPER_WTK['PSS']:.3g}" for c in fin_r if c in PAPER_WTK) + ".")
    return " ".join(out)


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out = Path(out)
    files = []
    if not res["wtk"]:
        return files
    from .case_events import PAPER_FIGURE_MACHINES
    shown = next(iter(res["wtk"].values()))["traj"].get("machines", list(PAPER_FIGURE_MACHINES))
    wf = res.get("wtk_fault", "bus 54, line 53-54")
    fig, axs = plt.subplots(len(shown), 1, figsize=(8, 8), sharex=True, squeeze=False)
    axs = axs[:, 0]
    for c, v in res["wtk"].items():
        tr = v["traj"]
        M = 2 * np.asarray(tr["H"])
        wc = tr["omega_all"] @ M / M.sum()
        for ax, g in zip(axs, shown):
            ax.plot(tr["t"], tr["omega_all"][:, g - 1] - wc, label=c)
            ax.set_ylabel(f"slip G{g} (pu)")
    axs[0].legend(fontsize=7); axs[-1].set_xlabel("time (s)")
    axs[0].set_title(f"180 ms fault at {wf.split(', line ')[0]} ({wf.split(', line ')[-1]} opened): slips from COI")
    fig.tight_layout(); f = out / "cct_slips.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    tie = any(np.any(np.asarray(v["traj"]["tie"])) for v in res["wtk"].values())   # only the 68-bus 60-61 intertie
    fig, axs = plt.subplots(2 if tie else 1, 1, figsize=(8, 6 if tie else 3.5), sharex=True, squeeze=False)
    axs = axs[:, 0]
    g = shown[-1]
    for c, v in res["wtk"].items():
        tr = v["traj"]
        if tie:
            axs[0].plot(tr["t"], 100 * np.asarray(tr["tie"]), label=c)
        axs[-1].plot(tr["t"], tr["Vt"][:, len(shown) - 1], label=c)
    if tie:
        axs[0].set_ylabel("P 60->61 (MW)")
    axs[-1].set_ylabel(f"Vt G{g} (pu)"); axs[-1].set_xlabel("time (s)")
    axs[0].legend(fontsize=7); axs[0].set_title("Intertie flow and G13 terminal voltage" if tie
                                                else f"Terminal voltage of G{g}")
    fig.tight_layout(); f = out / "cct_intertie_voltage.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    return files
