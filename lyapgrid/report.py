"""``lyapgrid report``: run every study and write one folder of Markdown tables and PNG figures.

The report states the modelling choices, puts the paper's numbers beside ours for every table,
comments on agreement, and says for each of the paper's qualitative conclusions whether our runs
reproduce it (computed from the results, not written by hand).

``--case NAME`` writes the same report for another grid (issue 12): every study runs on that case with
the events of ``lyapgrid.studies.case_events``, the tables have no paper columns, the conclusions table
asks whether each of the paper's conclusions holds there, and the modelling section lists the case's
mapping notes.  ``study grid`` (another case beside the 68-bus one) is left out: it would repeat the
modes and CCT tables of the same case.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from lyapgrid import code_version
from lyapgrid.studies import study

ORDER = ("modes", "compat", "cost", "cct", "ceilings", "atlas", "vr", "noise", "oppoints", "dse", "computation",
         "grid")
# The report's atlas is a reduced one (six faults including the paper's three, every law, 16 ms bisection,
# no W_tk: about 30 cases); the full one is `lyapgrid study atlas` (docs/studies.md).
DEFAULT_OPTS = {"atlas": {"buses": ["54", "47", "60", "27", "41"], "lines": ["53-54", "47-48", "60-61", "27-53", "40-41"],
                          "tol_ms": 16.0, "no_wtk": True}}
# Every table is computed twice: with the default IEEE 421.5 ceilings and with the paper's ideal exciter.
# Not repeated: modes and computation do not depend on the exciter (the linearization is taken at the
# equilibrium, inside the limits; the per-step cost of a law is the same), and the ceilings study is
# itself the comparison of exciter models.
EXCITER_PASSES = ("st1a", "ideal")
ONE_PASS = ("modes", "computation", "ceilings", "atlas", "grid")   # grid: another case, with the default exciter
PASS_TITLE = {"st1a": "with the IEEE 421.5 ceilings (default)", "ideal": "with the paper's ideal exciter"}
from lyapgrid.studies.case_events import PAPER_CASE  # noqa: E402,F401  (re-exported for the command)

CHOICES = """\
* Machines: IEEE Model 2.2 (sixth order) with the TF v3.3 data (S3), converted once to the 100 MVA
  system base; consistent signs of NOTES 1.1 (positive K2, d axis leading); x''d = x''q so E'dc = 0; D = 0.
* Network: the S2 network and published power flow (reproduced to 7.6e-6 pu / 0.001 deg), constant-impedance
  loads, generator Norton admittances, sparse LU per topology; bus faults as 1e6 pu shunts at t = 1 s,
  cleared by opening the named circuit (one circuit of the double line 47-48).
* Exciters: ST1A (KA = 200, Tr = 0.01 s) on all 16 machines with the IEEE 421.5 ceilings
  Vt*VRMIN <= Efd <= Vt*VRMAX - KC*Ifd on every path (`--exciter st1a`, the default); the paper's
  unlimited exciter is `--exciter ideal` (the CCT variant table, the ceilings study).
* Governors: TGOV1 with typical data (T_SV 0.2 s, T_CH 0.3 s, 5 % droop on rating) - no benchmark data exist.
* PSS baseline: analog (continuous) speed-input PSS, TF data, G1-G12 only, two lead-lags.
* PMUs: 100 frames/s at every generator terminal, complex TVE noise (sigma = TVE/3 per component), seeded.
* Controllers: sampled at 100 Hz with zero-order hold; LYP1/LYP2/LYPF1 set Efd directly, LYPF2 adds Vss
  to the ST1A; estimator-in-the-loop runs use one sixth-order UKF per generator.
* Integration: RK4, 5 ms, events exact in time.  Modal analysis linearizes the sampled one-step map.
* Indices: CE/SD over 10-25 s at 100 Hz after a 1 % Tm step, SD in the centre-of-inertia frame;
  CCT by bisection to 1 ms (loss of synchronism: angle from COI > 180 deg or residual slip > 1e-3 pu);
  W_tk with k_n = 1/sum(M) and ratios to PSS; VR from the mean of the last second of a 20 s window.
* Details and every choice's reason: docs/*.md and docs/reconstruction_notes.md (labels NOTES 0-8 and C1-C20).
"""


def case_options(grid) -> dict:
    """Study options of a report on another case: the reduced atlas screens the buses of five faults of
    ``case_events.default_faults`` (the 68-bus report's screens the paper's buses)."""
    from lyapgrid.studies.case_events import default_faults
    faults = default_faults(grid, 5)
    return {"atlas": {"buses": sorted({str(f.bus) for f in faults}, key=int),
                      "lines": sorted({f"{f.line[0]}-{f.line[1]}" for f in faults}), "tol_ms": 16.0, "no_wtk": True}}


def case_section(grid) -> str:
    """The modelling section of a report on another case: the case, its source and its mapping notes
    (the models are the 68-bus report's; docs/cases.md)."""
    raw = grid.raw
    prov = raw.get("provenance") or {}
    lines = [f"* Case **{grid.name}**: {raw.get('title', '').strip()}; {grid.n_bus} buses, {grid.n_gen} machines, "
             f"{len(grid.controllable)} controllable (an estimator and a controller each); source "
             f"{prov.get('source', prov.get('raw', 'a user file'))}.",
             "* Models as in the 68-bus report: IEEE Model 2.2 machines, ST1A exciters with the IEEE 421.5 "
             "ceilings (`--exciter ideal`: none), TGOV1 governors, constant-impedance loads, RK4 at 5 ms, laws "
             "at 100 Hz; every law with its 68-bus gains per unit of each machine's rating, LYPF2 with its own "
             "LQR per machine (docs/cases.md).",
             "* Events: the paper's buses do not exist here; faults at the largest controllable machines, each "
             "cleared by "
             "opening a line whose loss leaves the network connected, and load events at the largest loads "
             "(lyapgrid/studies/case_events.py).",
             "* How the case's records were mapped:"]
    for m in raw.get("mapping", []):
        gens = m.get("gens") or []
        lines.append(f"  * {m['topic']}: {m['note']}" + (f" ({len(gens)} machines)" if gens else ""))
    return "\n".join(lines)


def verdicts(results: dict) -> list:
    """(claim, reproduced: True/False/None, evidence) for the paper's qualitative conclusions."""
    out = []
    c = results.get("compat")
    if c and "laws" in c:
        from lyapgrid.studies.compat import MOVED_TOL, moved
        laws = c["laws"]
        mv = {k: moved(v) for k, v in laws.items()}
        ok = all(mv.get(k) for k in ("LYP1", "LYP2") if k in mv) and not any(
            mv.get(k) for k in ("LYPF1", "LYPF2") if k in mv)
        out.append(("LYP1/LYP2 move the base-case equilibrium, LYPF1/LYPF2 do not", ok,
                    f"moved = max |dEfd| or max |speed dev| > {MOVED_TOL:g} pu; " +
                    "; ".join(f"{k} {'moved' if mv[k] else 'kept'}: max |dEfd| {v['max_abs_efd_shift']:.3g} pu, "
                              f"max |speed dev| {v['max_speed_dev_pu']:.2g} pu, final f {v['final_freq_hz']:.6f} Hz"
                              for k, v in laws.items())))
    r = results.get("cct")
    first = (r.get("faults") or [{"key": "54", "label": "bus 54"}])[0] if r else None
    if r and first["key"] in r.get("cct", {}):           # bus 54, or the first fault of another case
        from lyapgrid.studies.cct import _cell
        from lyapgrid.studies.ceilings import ranked_value
        per = r["cct"][first["key"]]
        want = [k for k in ("LYP1", "LYPF2", "LYPF1", "PSS", "LYP2") if k in per]
        vals = [ranked_value(per[k]) for k in want]     # a censored CCT at its bound: "> 1200" or "< 50" ms
        ok = all(a > b for a, b in zip(vals, vals[1:])) if len(want) == 5 else None
        where = "bus 54" if first["key"] == "54" else first["label"]

        def words(v):
            c = _cell(v)
            return f"{c} ms" if c is not None else v.get("note", "no bracket")
        out.append((f"CCT ordering LYP1 > LYPF2 > LYPF1 > PSS > LYP2 ({where})", ok,
                    ", ".join(f"{k} {words(per[k])}" for k in want)))
    m = results.get("modes")
    if m:
        tab = m["tm_constant"]
        try:
            pss_f = [x["freq_hz"] for x in tab["PSS"]["table"]]
            pss_z = [x["damping_pct"] for x in tab["PSS"]["table"]]
            tr = m.get("tracked", {})
            if "final" in tr.get("PSS", {}):        # the paper's four modes, followed by continuation
                pss_f = [x["freq_hz"] for x in tr["PSS"]["final"]]
                pss_z = [x["damping_pct"] for x in tr["PSS"]["final"]]
            lf2 = tr.get("LYPF2", {}).get("final") or tab.get("LYPF2", {}).get("table")
            low = {k: [x["freq_hz"] for x in (tr.get(k, {}).get("final") or tab.get(k, {}).get("table", []))]
                   for k in ("LYP1", "LYP2", "LYPF1")}
            ok1 = None
            if lf2 and len(lf2) == len(pss_f) and "final" in tr.get("LYPF2", {}) and "final" in tr.get("PSS", {}):
                # mode by mode (both tracked from the same open-loop mode)
                ok1 = all(x["damping_pct"] > z and abs(x["freq_hz"] - f) < 0.1 for x, z, f in zip(lf2, pss_z, pss_f))
            elif lf2:
                ok1 = (min(x["damping_pct"] for x in lf2) > min(pss_z) and
                       all(abs(a - b) < 0.1 for a, b in zip(sorted(x["freq_hz"] for x in lf2), sorted(pss_f))))
            modes = (lambda pairs: ", ".join(f"{z:.2f} %/{f:.3f} Hz" for z, f in pairs) or "n/a")
            out.append(("LYPF2 keeps inter-area frequencies near the PSS values with higher damping", ok1,
                        f"damping/frequency, PSS: {modes(zip(pss_z, pss_f))}; LYPF2: "
                        f"{modes((x['damping_pct'], x['freq_hz']) for x in (lf2 or []))}"))
            have = {k: v for k, v in low.items() if v}
            ok2 = all(min(v) < 0.2 for v in have.values()) if len(have) == 3 else None
            out.append(("LYP1/LYP2/LYPF1 push inter-area frequencies below 0.2 Hz", ok2,
                        "; ".join(f"{k} lowest {min(v):.3f} Hz" for k, v in have.items()) or "n/a"))
        except (KeyError, ValueError):
            pass
    co = results.get("cost")
    if co:
        tot = {k: v["total"] for k, v in co["cost"].items()}
        want = [k for k in ("PSS", "LYPF2", "LYPF1", "LYP1", "LYP2") if k in tot]
        ok = all(tot[a] < tot[b] for a, b in zip(want, want[1:])) if len(want) == 5 else None
        ev = "total cost (CE + SD): " + ", ".join(f"{k} {tot[k]:.4g}" for k in want)
        if co.get("cost_ideal"):
            idl = {k: v["total"] for k, v in co["cost_ideal"].items()}
            ev += "; true states, no noise: " + ", ".join(f"{k} {idl[k]:.4g}" for k in want if k in idl)
        out.append(("Total cost ordering PSS < LYPF2 << LYPF1 < LYP1 << LYP2", ok, ev))
    v = results.get("vr")
    if v:
        ev = v["events"][0]
        avg = {k: x["VR_avg"] for k, x in v["vr"][ev].items()}
        others = [avg[k] for k in ("LYP1", "LYPF1", "LYPF2") if k in avg]
        ok = (avg["LYP2"] > 5 * max(others)) if ("LYP2" in avg and others) else None
        out.append(("LYP2 regulates voltage poorly (VR far above the others)", ok,
                    f"VR_avg, {ev}: " + ", ".join(f"{k} {x:.3g} %" for k, x in avg.items())))
    n = results.get("noise")
    if n:
        tv = [t for t in n["tves"] if t <= 1.0]
        ch = {k: n["change_pct"][str(tv[-1])][k] for k in n["laws"]} if tv else {}
        ok = all(abs(x) < 5 for k, x in ch.items() if k != "LYP2") if ch else None
        out.append(("Costs barely change up to 1 % TVE (Lyapunov laws except LYP2: < 5 %)", ok,
                    (f"total-cost change {n['tves'][0]:g} -> {tv[-1]:g} % TVE: " if tv else "")
                    + ", ".join(f"{k} {x:+.2f} %" for k, x in ch.items())))
    o = results.get("oppoints")
    if o:
        worst = {k: max(abs(o["change_pct"][c][k]) for c in o["cases"]) for k in o["laws"]}
        ok = all(x < 5 for x in worst.values())
        out.append(("Costs barely change with the operating point (< 5 %)", ok,
                    "largest total-cost change from the base case: "
                    + ", ".join(f"{k} {x:.2f} %" for k, x in worst.items())))
    return out


def run_study(name: str, opts: dict, out, progress=None) -> dict:
    """Run one study and write ``out``/NAME.md, NAME.json and its figures (``lyapgrid study NAME``).
    Returns {"result": the result without trajectories (+ "figures"), "text": its Markdown,
    "markdown": the .md path, "figures": [paths]}."""
    from lyapgrid.studies.common import json_default, progress_printer, strip_arrays
    mod = study(name)
    progress = progress or progress_printer(True, prefix=f"{name}: ")
    res = mod.run(opts, progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = study_text(mod, res)
    md = out / f"{name}.md"
    md.write_text(f"# {mod.TITLE}\n\n{text}\n")
    files = [str(f) for f in mod.figures(res, out)]
    clean = strip_arrays(res)
    clean["figures"] = files
    (out / f"{name}.json").write_text(json.dumps(clean, indent=1, default=json_default))
    return {"result": clean, "text": text, "markdown": str(md), "figures": files}


def study_text(mod, res) -> str:
    """A study's Markdown: its tables (``render``) and, if it has one, its comment in words."""
    text = mod.render(res)
    note = getattr(mod, "COMMENT", None)
    return text + ("\n\n" + note(res) if callable(note) else "")


def _verdict_rows(results: dict, ideal: dict | None):
    """Conclusions table rows: claim, holds with real ceilings, reproduced with the ideal exciter, evidence."""
    def word(ok):
        return "yes" if ok else ("no" if ok is False else "n/a")
    v = verdicts(results)
    if not ideal:
        return ["conclusion", "reproduced", "our evidence"], [[c, word(ok), ev] for c, ok, ev in v]
    vi = {c: (ok, ev) for c, ok, ev in verdicts({**results, **ideal})}
    rows = []
    for c, ok, ev in v:
        oki, evi = vi.get(c, (None, "n/a"))
        rows.append([c, word(ok), word(oki), f"ceilings: {ev}; ideal exciter: {evi}" if evi != ev else ev])
    return ["conclusion", "holds with real ceilings", "reproduced with the ideal exciter", "our evidence"], rows


def render_report(results: dict, figures: dict, timing: dict, version: str, generated: str | None = None,
                  note: str = "", ideal: dict | None = None, figures_ideal: dict | None = None,
                  case: dict | None = None) -> str:
    """The report's Markdown from the studies' results (``results[name]`` as ``run`` returns it, or as
    report.json stores it: tables re-rendered from saved results are the same).  ``ideal``: the same
    studies run with the paper's ideal exciter (each table is then shown both ways).  ``case``: another
    grid's {"name", "machines", "section"} (``write_report``), None for the 68-bus system."""
    from lyapgrid.studies.common import md_table
    names = [n for n in ORDER if n in results] + [n for n in results if n not in ORDER]
    ideal = ideal or {}
    figures_ideal = figures_ideal or {}
    header, vrows = _verdict_rows(results, ideal)
    system = "the IEEE 68-bus system" if not case else f"case {case['name']} ({case['machines']} machines)"
    lines = [f"# lyapgrid report: Lyapunov excitation control of {system}",
             "", f"Code version `{version}`; generated {generated or time.strftime('%Y-%m-%d %H:%M:%S')}; "
             f"total {sum(timing.values()):.0f} s." + (f" {note}" if note else ""), ""]
    if not case:
        lines += ["Every number below is computed by this project from its own runs; the paper's numbers stand "
                  "beside ours. Absolute values depend on modelling choices the paper does not state (governor "
                  "data, exciter limits, SD frame); orderings and ratios are the comparable part.", "",
                  "## Modelling choices", "", CHOICES, "",
                  "## The paper's conclusions: reproduced?", ""]
    else:
        lines += ["Every number below is computed by this project from its own runs on this case. The paper studied "
                  "the 68-bus system only, so no table has paper columns; the conclusions table asks whether each "
                  "of its conclusions holds on this grid.", "",
                  "## The case and the modelling choices", "", case["section"], "",
                  f"## The paper's conclusions: do they hold on {case['name']}?", ""]
    lines.append(md_table(header, vrows))
    for name in names:
        mod = study(name)
        lines += ["", f"## {mod.TITLE}", ""]
        if name in ideal:
            lines += [f"### {PASS_TITLE['st1a']}", ""]
        lines += [study_text(mod, results[name]), ""]
        for f in figures.get(name, []):
            lines.append(f"![{f}]({f})")
        if name in ideal:
            lines += ["", f"### {PASS_TITLE['ideal']}", "", study_text(mod, ideal[name]), ""]
            for f in figures_ideal.get(name, []):
                lines.append(f"![{f}]({f})")
    lines += ["", "## Time per study (s)", "",
              md_table(["study", "wall s"], [[k, f"{t:.1f}"] for k, t in timing.items()]
                       + [["total", f"{sum(timing.values()):.1f}"]])]
    return "\n".join(lines) + "\n"


def write_report(out: Path, studies=ORDER, progress=print, opts_by_study=None, exciters=EXCITER_PASSES,
                 case=PAPER_CASE, dyr=None) -> dict:
    """Run ``studies`` once per exciter in ``exciters`` (the first is the main one; studies in ONE_PASS run
    once) and write README.md, report.json and the figures (figures of the second pass get a suffix).
    ``case`` (and ``dyr``): another grid for every study (module doc)."""
    from lyapgrid.studies.common import json_default, strip_arrays
    out = Path(out)
    opts_by_study = opts_by_study or {}
    defaults, info, on_case = DEFAULT_OPTS, None, {}
    if case != PAPER_CASE or dyr:
        from grid_sim_node.data import load_case
        grid = load_case(case, dyr)              # a bad name or file: one line, before any study runs
        if "grid" in studies:
            progress("   (study grid left out: it would repeat this case's modes and CCT tables)")
        studies = [s for s in studies if s != "grid"]
        defaults, on_case = case_options(grid), {"case": case, "dyr": dyr}
        info = {"name": grid.name, "machines": grid.n_gen, "section": case_section(grid)}
    out.mkdir(parents=True, exist_ok=True)
    passes = {e: ({}, {}) for e in exciters}         # exciter -> (results, figures)
    timing = {}
    for name in studies:
        mod = study(name)
        for k, exc in enumerate(exciters):
            if k > 0 and name in ONE_PASS:
                continue
            t0 = time.perf_counter()
            tag = name if k == 0 else f"{name} ({exc})"
            progress(f"== {tag}: {mod.TITLE}")
            opts = {**defaults.get(name, {}), **opts_by_study.get(name, {}), "exciter": exc, **on_case}
            res = mod.run(opts, lambda m, n=tag: progress(f"   {n}: {m}"))
            sub = out if k == 0 else out / exc
            sub.mkdir(parents=True, exist_ok=True)
            files = [Path(f).relative_to(out).as_posix() for f in mod.figures(res, sub)]
            passes[exc][0][name], passes[exc][1][name] = res, files
            timing[tag] = time.perf_counter() - t0
            progress(f"   {tag} done in {timing[tag]:.1f} s")
    main = exciters[0]
    results, figs = passes[main]
    ideal, figs_ideal = passes.get("ideal", ({}, {})) if main != "ideal" else ({}, {})
    version = code_version()
    when = time.strftime("%Y-%m-%d %H:%M:%S")
    (out / "README.md").write_text(render_report(results, figs, timing, version, generated=when, ideal=ideal,
                                                 figures_ideal=figs_ideal, case=info))
    v = verdicts(results)
    summary = {"verdicts": [{"claim": c, "reproduced": ok, "evidence": e} for c, ok, e in v],
               "timing_s": timing, "code_version": version, "figures": figs, "exciter": main,
               "generated": when, "case": info["name"] if info else PAPER_CASE,
               "results": {k: strip_arrays(r) for k, r in results.items()}}
    if info:
        summary["case_info"] = info
    if ideal:
        vi = verdicts({**results, **ideal})
        summary.update(verdicts_ideal=[{"claim": c, "reproduced": ok, "evidence": e} for c, ok, e in vi],
                       results_ideal={k: strip_arrays(r) for k, r in ideal.items()}, figures_ideal=figs_ideal)
    (out / "report.json").write_text(json.dumps(summary, indent=1, default=json_default))
    return summary


def rerender_report(out) -> dict:
    """Write ``out``/README.md again from ``out``/report.json, without running any study (after a change
    to how the tables are written).  The numbers are those of the saved runs; the header names both the
    code version that computed them and the one that wrote the tables.  Updates the verdicts in
    report.json.  Figures: as listed in report.json, else the images the old README.md showed per section."""
    import re
    from lyapgrid.errors import UserError
    out = Path(out)
    try:
        saved = json.loads((out / "report.json").read_text())
        results, timing, computed_by = saved["results"], saved["timing_s"], saved.get("code_version", "unknown")
    except (OSError, ValueError, KeyError) as e:
        raise UserError(f"{out}/report.json: not a saved report ({type(e).__name__}: {e})") from None
    old = (out / "README.md").read_text() if (out / "README.md").exists() else ""
    when = saved.get("generated") or next(iter(re.findall(r"; generated ([^;]+);", old)), "unknown")
    figs = saved.get("figures")
    if figs is None:
        figs, cur = {}, None
        titles = {study(n).TITLE: n for n in results}
        for line in old.splitlines():
            if line.startswith("## "):
                cur = titles.get(line[3:])
            m = re.match(r"!\[(.*?)\]", line)
            if m and cur:
                figs.setdefault(cur, []).append(m.group(1))
    if "compat" in results:              # a derived key whose criterion changed since (studies.compat.moved)
        from lyapgrid.studies.compat import moved
        results["compat"]["moved"] = {c: moved(v) for c, v in results["compat"]["laws"].items()}
    version = code_version()
    generated = time.strftime("%Y-%m-%d %H:%M:%S")
    note = (f"Tables re-rendered from the saved results (report.json) by `{version}` on {generated} "
            f"(lyapgrid report --rerender); the numbers are those of `{computed_by}`.") if computed_by != version else ""
    for name, info in saved.get("sections", {}).items():      # a section added from another run, with its provenance
        note += f" Section '{name}': {info}"
    (out / "README.md").write_text(render_report(results, figs, timing, computed_by, note=note,
                                                 generated=when, ideal=saved.get("results_ideal"),
                                                 figures_ideal=saved.get("figures_ideal"), case=saved.get("case_info")))
    v = verdicts(results)
    saved.update(verdicts=[{"claim": c, "reproduced": ok, "evidence": e} for c, ok, e in v], figures=figs,
                 generated=when, rendered_by=version)
    (out / "report.json").write_text(json.dumps(saved, indent=1))
    return saved
