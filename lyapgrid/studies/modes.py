"""Inter-area modes of the closed loop for every controller (Tables I-II, Figs. 6-7).

Uses ``lyapgrid.linearize.closed_loop_modes`` (linearization of the sampled one-step map).  Each
configuration is analysed twice: with the TGOV1 governors of the time simulations, and with Tm
held constant, which is how the paper's eigen-analysis appears to have been done (our PSS modes
then match its Table I; docs/modal.md).  LYP1/LYP2 are linearized at their shifted equilibrium
(base case run first), LYPF2 with gamma frozen at its initial (LQR) value.

``--case NAME`` runs the study on another grid: its inter-area modes are named by the case's areas or,
where it has fewer than two, by the coherent areas of the AVR loop's slow modes (the same for every
law, as ``study grid``); no paper rows there.
"""
from __future__ import annotations

from pathlib import Path

from lyapgrid.execution import add_execution_arguments, engine_options, map_tasks

from .common import available_laws, md_table

NAME = "modes"
TITLE = "Inter-area modes and participation factors (Tables I-II, Figs. 6-7)"
CONFIGS = ("AVR", "PSS", "LYP1", "LYP2", "LYPF1", "LYPF2")
SETTLE = {"LYP1": 60.0, "LYP2": 60.0}
from lyapgrid.linearize import PAPER_TABLE_I  # noqa: E402  (one copy of the paper's Table I)
LABEL = {"AVR": "Open loop (AVR)"}
TRACKED = ("LYP1", "LYP2", "LYPF1", "LYPF2")   # PSS commands are not blendable (analog device in the plant)


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--controller", action="append", metavar="LAW",
                   help="configuration(s), repeat the option for several (default AVR, PSS and the four laws)")
    p.add_argument("--band", type=float, nargs=2, default=(0.1, 1.0), metavar=("FMIN", "FMAX"),
                   help="inter-area frequency band, Hz (default 0.1 1.0)")
    p.add_argument("--no-track", action="store_true",
                   help="skip tracking the open-loop inter-area modes while each Lyapunov law is blended in")
    add_execution_arguments(p)


def _label(job, out):
    if job[0] == "track":
        return f"{job[1]}: open-loop inter-area modes tracked to the full law"
    return f"{job[0]} {'with' if job[1] else 'without'} governors"


def study_grid(case="ieee68", dyr=None, areas=None):
    """The grid a modal analysis runs on: None for the 68-bus system (the data file and its areas, the
    default of ``lyapgrid.linearize``), else the case, with ``areas`` in place of its own when given."""
    from dataclasses import replace
    from grid_sim_node.data import load_case
    if case == "ieee68" and not dyr and not areas:
        return None
    g = load_case(case, dyr)
    return replace(g, areas={a: tuple(v) for a, v in areas.items()}) if areas else g


def mode_areas(grid, config, progress=lambda m: None):
    """(areas, how they were found, coherent?) that name every law's inter-area modes on a case: its own
    area records where it has two or more, else the coherent areas of the AVR loop's slow modes
    (``grid_sim_node.modal.coherent_areas``), so that every law of a table is named alike."""
    from lyapgrid.linearize import closed_loop_modes
    from .case_events import is_paper_grid
    if is_paper_grid(grid):
        from grid_sim_node.modal import AREAS
        return {k: list(v) for k, v in AREAS.items()}, "the 68-bus system's areas (grid_sim_node.modal.AREAS)", False
    areas = {k: list(v) for k, v in (grid.areas or {}).items()}
    if len(areas) >= 2:
        return areas, "the case's area records", False
    progress("areas from the slow modes of the AVR loop (the case has fewer than two)")
    try:
        r = closed_loop_modes("AVR", grid=grid, config=config)
    except Exception:                          # the AVR loop cannot be linearized: the case's own areas
        return areas, "the case's area records", False
    return r.meta["areas"], r.meta["areas_from"] + ", AVR loop", True


def _track(law, case="ieee68", dyr=None, areas=None):
    """The four open-loop inter-area modes followed to the full law (NOTES 6.1, linearize.track_modes)."""
    from dataclasses import replace
    from grid_sim_node.plant import PlantConfig
    from lyapgrid.linearize import track_modes
    try:
        r = track_modes(law, config=replace(PlantConfig(), governors=False), grid=study_grid(case, dyr, areas))
    except Exception as e:
        return law, {"error": str(e).splitlines()[0]}
    keep = ("freq_hz", "damping_pct", "eigenvalue")
    return law, {"final": [{k: m[k] for k in keep} for m in r["final"]],
                 "start": [{k: m[k] for k in keep} for m in r["start"]], "steps": len(r["path"])}


def _one(args):
    if args[0] == "track":
        return ("track",) + _track(*args[1:])
    ctrl, governors, band, case, dyr, areas = args
    from dataclasses import replace
    from grid_sim_node.plant import PlantConfig
    from lyapgrid.linearize import closed_loop_modes
    try:
        res = closed_loop_modes(ctrl, "none", band=tuple(band), config=replace(PlantConfig(), governors=governors),
                                settle=SETTLE.get(ctrl), grid=study_grid(case, dyr, areas))
    except Exception as e:  # a law that cannot be linearized is reported, not hidden
        return ctrl, governors, {"error": str(e).splitlines()[0]}
    return ctrl, governors, {"table": [{k: v for k, v in r.items() if k != "top_npf_short"} | {"top": r["top_npf_short"]}
                                       for r in res.table_rows(5)],
                             "unstable": res.unstable_counts(), "zero_modes": len(res.zero_modes),
                             "least_damped": [(m.freq_hz, m.damping_pct) for m in res.least_damped(3)],
                             "warning": res.meta.get("warning")}


def run(opts, progress):
    from dataclasses import replace
    from grid_sim_node.plant import PlantConfig
    from .cost import study_case
    case, dyr, grid = study_case(opts)
    confs = opts.get("controller") or (["AVR"] + available_laws(CONFIGS[1:]))
    band = opts.get("band", (0.1, 1.0))
    areas, areas_from, coherent = mode_areas(grid, replace(PlantConfig(), governors=False), progress)
    named = areas if coherent else None          # coherent areas replace the case's own in every analysis
    jobs = [(c, g, band, case, dyr, named) for c in confs for g in (True, False)]
    if not opts.get("no_track"):
        jobs += [("track", c, case, dyr, named) for c in confs if c in TRACKED]
    res = {"configs": confs, "with_governors": {}, "tm_constant": {}, "tracked": {}, "case": grid.name,
           "machines": grid.n_gen, "areas": areas, "areas_from": areas_from, "areas_coherent": coherent,
           "pss_machines": len({int(r["gen"]) for r in grid.raw.get("pss") or []})}
    if case != grid.name or dyr:                 # a user's FILE.raw (+ dyr): how to load it again (figures)
        res.update(case_source=case, dyr=dyr)
    for out in map_tasks(_one, jobs, progress=progress, label=_label, unit="analyses", name="modes",
                         **engine_options(opts)):
        if out[0] == "track":
            res["tracked"][out[1]] = out[2]
            continue
        c, g, r = out
        res["with_governors" if g else "tm_constant"][c] = r
    return res


def _cells(entry):
    if "error" in entry:
        return ["error: " + entry["error"]]
    return [f"{r['damping_pct']:.2f} / {r['freq_hz']:.3f}" for r in entry["table"]]


def COMMENT(res) -> str:
    """Agreement with Tables I-II in words, computed from the result (another case: its own findings)."""
    from .cost import on_paper_grid
    if not on_paper_grid(res):
        return _comment_other_case(res)
    out = []
    tab = res.get("tm_constant", {})
    for c in ("AVR", "PSS"):
        e = tab.get(c, {})
        if "table" in e and c in PAPER_TABLE_I:
            ours = sorted(r["freq_hz"] for r in e["table"])
            pap = sorted(f for _, f in PAPER_TABLE_I[c])
            if len(ours) == len(pap):
                dev = max(abs(a - b) for a, b in zip(ours, pap))
                out.append(f"{LABEL.get(c, c)}: {len(ours)} inter-area modes, frequencies within {dev:.3f} Hz of Table I.")
            else:
                out.append(f"{LABEL.get(c, c)}: {len(ours)} inter-area modes found, the paper lists {len(pap)}.")
    e = tab.get("AVR", {})
    if "table" in e:
        neg = [r for r in e["table"] if r["damping_pct"] < 0]
        out.append(f"Open loop: {len(neg)} of the inter-area modes negatively damped (paper: 2 of 4); the total count of "
                   f"unstable eigenvalues is {e.get('unstable', {}).get('unstable_eigenvalues')} (local and exciter modes "
                   "included), so every controller has unstable modes to fix.")
    for c in ("LYP1", "LYP2", "LYPF1", "LYPF2"):
        e = tab.get(c, {})
        if "error" in e:
            out.append(f"{c}: not linearized ({e['error']}).")
        elif "table" in e:
            u = e.get("unstable", {}).get("unstable_eigenvalues")
            fr = [r["freq_hz"] for r in e["table"]]
            out.append(f"{c}: {u} unstable eigenvalues, {len(fr)} inter-area modes in the band"
                       + (f", lowest {min(fr):.3f} Hz" if fr else " (all electromechanical modes outside 0.1-1 Hz or overdamped)") + ".")
    tr = res.get("tracked", {})
    for c, t in tr.items():
        if "final" in t:
            out.append(f"{c} tracked: " + ", ".join(f"{m['damping_pct']:.1f} %/{m['freq_hz']:.3f} Hz" for m in t["final"])
                       + f" (paper: {', '.join(f'{z:.1f} %/{f:.2f} Hz' for z, f in PAPER_TABLE_I.get(c, []))}).")
    out.append("Identification by frequency band and area shape alone finds fewer than four modes for the Lyapunov "
               "laws, because strongly damped modes lose the clear area-against-area speed shape; the tracked table "
               "follows each open-loop mode instead, as NOTES 6.1 recommends (docs/modal.md).")
    return " ".join(out)


def _comment_other_case(res) -> str:
    out = [f"Case {res['case']} ({res['machines']} machines), inter-area modes named by {res.get('areas_from')}."]
    if "pss_machines" in res and "PSS" in res["configs"] and res["pss_machines"] < res["machines"]:
        out.append(f"The case has PSS records for {res['pss_machines']} of its {res['machines']} machines; the others "
                   "run their AVR alone under 'PSS'.")
    tab = res.get("tm_constant", {})
    for c in res["configs"]:
        e = tab.get(c, {})
        if "error" in e:
            out.append(f"{c}: not linearized ({e['error']}).")
        elif "table" in e:
            fr = [r["damping_pct"] for r in e["table"]]
            out.append(f"{LABEL.get(c, c)}: {e.get('unstable', {}).get('unstable_eigenvalues')} unstable eigenvalues, "
                       f"{len(fr)} inter-area mode{'s' if len(fr) != 1 else ''} in the band"
                       + (f", least damped {min(fr):.2f} %" if fr else "") + ".")
    for c, t in res.get("tracked", {}).items():
        if "final" in t:
            out.append(f"{c} tracked: " + ", ".join(f"{m['damping_pct']:.1f} %/{m['freq_hz']:.3f} Hz"
                                                    for m in t["final"]) + ".")
    out.append("The paper's Table I is the 68-bus system's: no paper rows here.")
    return " ".join(out)


def render(res) -> str:
    from .cost import on_paper_grid
    paper = on_paper_grid(res)
    ours = " ours" if paper else ""
    out = [] if paper else [f"Case **{res['case']}**, {res['machines']} machines; inter-area modes named by "
                            f"{res.get('areas_from')}: " + "; ".join(f"{a} G{', G'.join(map(str, g))}"
                                                                      for a, g in res.get("areas", {}).items()), ""]
    tr = res.get("tracked", {})
    if tr:
        rows = []
        e = res["tm_constant"].get("AVR", {})
        k = 4 if paper else max([len(e.get("table", []))] + [len(t.get("final", [])) for t in tr.values()] + [1])
        if "table" in e:
            cells = [f"{r['damping_pct']:.2f} / {r['freq_hz']:.3f}" for r in e["table"]][:k]
            rows.append(["Open loop (AVR)" + ours] + cells + [""] * (k - len(cells)))
            if paper:
                rows.append(["Open loop (AVR) paper"] + [f"{z:.2f} / {f:.2f}" for z, f in PAPER_TABLE_I["AVR"]])
        for c in res["configs"]:
            if c not in tr:
                continue
            t = tr[c]
            cells = (["error: " + t["error"]] + [""] * (k - 1)) if "error" in t else \
                [f"{m['damping_pct']:.2f} / {m['freq_hz']:.3f}" for m in t["final"]][:k]
            rows.append([LABEL.get(c, c) + ours + " (tracked)"] + cells + [""] * (k - len(cells)))
            if paper:
                pap = PAPER_TABLE_I.get(c, [])
                rows.append([LABEL.get(c, c) + " paper"] + [f"{z:.2f} / {f:.2f}" for z, f in pap] + ["-"] * (4 - len(pap)))
        out += [f"Table I, the {'four' if paper else k} open-loop inter-area mode{'s' if k != 1 else ''} followed by continuation while each "
                "controller is blended in from the AVR (NOTES 6.1), damping % / frequency Hz, Tm constant; columns = "
                "open-loop modes in ascending frequency", "",
                md_table(["controller"] + [f"mode {j}" for j in range(1, k + 1)], rows), ""]
    for key, title in (("tm_constant", "Tm constant (no governor dynamics; comparable with the paper's eigen-analysis)"),
                       ("with_governors", "with TGOV1 governors (the model of the time simulations)")):
        rows = []
        n = max([4 if paper else 1] + [len(_cells(res[key][c])) for c in res["configs"]])  # a law may show more
        for c in res["configs"]:
            e = res[key][c]
            cells = _cells(e)
            rows.append([LABEL.get(c, c) + ours] + cells + [""] * (n - len(cells)) +
                        [e.get("unstable", {}).get("unstable_eigenvalues", "")])
            if paper:
                pap = PAPER_TABLE_I.get(c, [])
                rows.append([LABEL.get(c, c) + " paper"] + [f"{z:.2f} / {f:.2f}" for z, f in pap]
                            + ["-"] * (n - len(pap)) + [""])
        out += [f"Table I, inter-area modes, damping % / frequency Hz, {title}", "",
                md_table(["controller"] + [f"mode {j}" for j in range(1, n + 1)] + ["unstable eigenvalues"], rows), ""]
    rows = []
    for c in res["configs"]:
        e = res["tm_constant"][c]
        for r in e.get("table", []):
            rows.append([c, r["mode"], ", ".join(f"{n} {v:.2f}" for n, v in r["top"])])
    out += ["Table II, top-5 normalized participation factors (Tm constant)", "",
            md_table(["controller", "mode", "state NPF"], rows)]
    return "\n".join(out)


def figures(res, out):
    """One eigenvalue plot per configuration (Tm constant), via the modes command's plotter."""
    from dataclasses import replace
    from grid_sim_node.plant import PlantConfig
    from lyapgrid.plots import eigen_plot
    from lyapgrid.linearize import closed_loop_modes
    files = []
    case = res.get("case_source", res.get("case", "ieee68"))
    grid = study_grid(case, res.get("dyr"), res.get("areas") if res.get("areas_coherent") else None)
    for c in res["configs"]:
        if "error" in res["tm_constant"][c]:
            continue
        r = closed_loop_modes(c, "none", config=replace(PlantConfig(), governors=False), settle=SETTLE.get(c),
                              grid=grid)
        files.append(eigen_plot(r, Path(out) / f"eigenvalues_{c}.png", f"closed-loop eigenvalues, {c} (Tm constant)"))
    return files
