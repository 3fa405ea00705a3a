"""Which hidden assumption reproduces the paper's CCT ordering?  (issue 17; paper Table IV)

The bus-54 CCT (fault at t = 1 s cleared by opening 53-54, bisection to ``tol_ms``) of every controller
under each combination of

* exciter: ``ideal`` (the paper's, no limits), ``st1a-path`` (IEEE 421.5 ceilings through the regulator
  only: PSS and LYPF2 limited, LYP1/LYP2/LYPF1's direct Efd commands not), ``st1a`` (the ceilings on
  every path, the default of every other command);
* governors: TGOV1, or Tm constant;

with Kendall's rank correlation tau of each combination's ordering against the paper's
(LYP1 > LYPF2 > LYPF1 > PSS > LYP2).  A CCT without a bracket is ranked at its bound (stable up to
1.2 s ranks as 1200 ms, unstable already at 50 ms as 0): censored, not dropped.  The verdict names
the combination that agrees best and says whether any reproduces the ordering.

``--case NAME`` (or ``FILE.raw --dyr FILE.dyr``): the same on another grid, with the case's first default
fault (``case_events.default_faults``) or ``--fault BUS:A-B`` instead of bus 54.  tau is then taken against
the paper's 68-bus ordering (ranks only: does it hold on this grid?); the paper's CCT values are neither
stored nor shown, and the verdict speaks of that case.
"""
from __future__ import annotations

import numpy as np

from lyapgrid.execution import add_execution_arguments, engine_options, map_tasks

from .cct import PAPER_CCT, bisect_cct
from .common import LAWS_PAPER, add_law_arguments, available_laws, md_table

NAME = "ceilings"
TITLE = "Exciter ceilings and governors: which assumption reproduces the paper's CCT ordering (Table IV)"
EXCITERS = ("ideal", "st1a-path", "st1a")
PAPER_ORDER = ("LYP1", "LYPF2", "LYPF1", "PSS", "LYP2")


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    add_law_arguments(p, LAWS_PAPER, states="true", seed=False, exciter=False)
    p.add_argument("--fault", metavar="BUS:A-B", default=None,
                   help="another case only: fault at BUS cleared by opening line A-B (default: the case's first "
                        "default fault; the 68-bus system keeps bus 54)")
    p.add_argument("--exciters", default=",".join(EXCITERS), help=f"comma-separated subset of {', '.join(EXCITERS)}")
    p.add_argument("--governors", default="on,off", help="'on' (TGOV1), 'off' (Tm constant) or both")
    p.add_argument("--tol-ms", type=float, default=1.0, help="bisection tolerance, ms (default 1)")
    add_execution_arguments(p)


def _job(args):
    exc, gov, c, states, tol, fault, case, dyr = args
    if fault == 54:
        return exc, gov, c, bisect_cct(54, c, states, exc, tol_ms=tol, governors=gov)
    try:
        return exc, gov, c, bisect_cct(fault, c, states, exc, tol_ms=tol, governors=gov, case=case, dyr=dyr)
    except Exception as e:                      # a law that cannot run on this case: said, left out of the ranks
        return exc, gov, c, {"cct_ms": None, "note": f"{type(e).__name__}: {str(e).splitlines()[0]}"}


def _ranked(per: dict) -> dict:
    """The results that can be ranked (a bisection's, bracketed or censored; not a failed run)."""
    return {c: v for c, v in per.items() if "bracket_ms" in v}


def study_fault(opts, grid):
    """(fault, label): bus 54 on the 68-bus system; elsewhere ``--fault`` or the case's first default fault."""
    from .case_events import case_faults, is_paper_grid
    from .cct import FAULTS
    given = opts.get("fault")
    if is_paper_grid(grid):
        if given:
            from lyapgrid.errors import UserError
            raise UserError("--fault is for another case (--case): on ieee68 the study is the paper's bus-54 fault")
        return 54, f"bus 54, line {FAULTS[54][1]}"
    f = case_faults(grid, [given] if given else None, count=1)[0]
    return f, f.label


def ranked_value(v: dict) -> float:
    """CCT for ranking: the bisected value, or the bound of a censored result."""
    if v.get("cct_ms") is not None:
        return float(v["cct_ms"])
    lo, hi = v.get("bracket_ms", [0.0, 0.0])
    return float(lo) if np.isfinite(hi) else float(lo)


def kendall_tau(ours: dict, laws) -> float | None:
    from scipy.stats import kendalltau
    ours = _ranked(ours)
    common = [c for c in laws if c in PAPER_CCT[54] and c in ours]
    if len(common) < 3:
        return None
    tau = kendalltau([ranked_value(ours[c]) for c in common], [PAPER_CCT[54][c] for c in common]).statistic
    return None if tau != tau else float(tau)


def run(opts, progress):
    laws = opts.get("controller") or available_laws(LAWS_PAPER)
    excs = [e.strip() for e in str(opts.get("exciters") or ",".join(EXCITERS)).split(",") if e.strip()]
    bad = [e for e in excs if e not in EXCITERS]
    if bad:
        from lyapgrid.errors import UserError
        raise UserError(f"unknown exciter(s) {', '.join(bad)}; choose from {', '.join(EXCITERS)}")
    govs = [{"on": True, "off": False}[g.strip()] for g in str(opts.get("governors", "on,off")).split(",") if g.strip()]
    states, tol = opts.get("states", "true"), float(opts.get("tol_ms", 1.0))
    from .cost import on_paper_grid, study_case
    case, dyr, grid = study_case(opts)
    fault, where = study_fault(opts, grid)
    jobs = [(e, g, c, states, tol, fault, case, dyr) for e in excs for g in govs for c in laws]
    res = {"laws": laws, "states": states, "paper_order": list(PAPER_ORDER), "combos": [],
           "case": grid.name, "machines": grid.n_gen, "fault": where}
    if on_paper_grid(res):
        res["paper"] = PAPER_CCT[54]
    found = {}
    label = (lambda j, out: f"{j[0]}, {'TGOV1' if j[1] else 'Tm const'}, {j[2]}"
             + ("" if out is None else f": {out[3]['cct_ms']} ms"))
    for e, g, c, val in map_tasks(_job, jobs, progress=progress, label=label, unit="bisections", name="ceilings",
                                  **engine_options(opts)):
        found.setdefault((e, g), {})[c] = val
    for e in excs:
        for g in govs:
            per = found.get((e, g), {})
            rk = _ranked(per)
            order = sorted(rk, key=lambda c: ranked_value(rk[c]), reverse=True)
            res["combos"].append({"exciter": e, "governors": g, "cct": per, "order": order,
                                  "kendall_tau": kendall_tau(per, laws),
                                  "lyapunov_beats_pss": _best_lyap_vs_pss(per)})
    res["verdict"] = verdict(res)
    return res


def _best_lyap_vs_pss(per):
    per = _ranked(per)
    if "PSS" not in per:
        return None
    lyap = {c: ranked_value(v) for c, v in per.items() if c != "PSS" and c != "AVR"}
    if not lyap:
        return None
    best = max(lyap, key=lyap.get)
    return {"law": best, "cct_ms": lyap[best], "pss_ms": ranked_value(per["PSS"]), "beats": lyap[best] > ranked_value(per["PSS"])}


def verdict(res) -> str:
    from .cost import on_paper_grid
    paper = on_paper_grid(res)
    # on another case every sentence is about that case, against the paper's 68-bus ordering (ranks only)
    where = "" if paper else f"On {res['case']} (fault at {res['fault']}): "
    theirs = "the paper's ordering" if paper else "the paper's 68-bus ordering"
    combos = [c for c in res["combos"] if c["kendall_tau"] is not None]
    if not combos:
        return (where + "no combination has enough bracketed CCTs to compare." if paper else
                where + "no combination has enough CCTs to compare with " + theirs + ".")
    best = max(combos, key=lambda c: c["kendall_tau"])
    name = f"{best['exciter']} exciter with {'TGOV1' if best['governors'] else 'Tm constant'}"
    exact = [c for c in combos if c["order"] == [x for x in PAPER_ORDER if x in c["order"]]]
    txt = (where + f"{'B' if paper else 'b'}est agreement with {theirs}: {name} "
           f"(Kendall tau {best['kendall_tau']:+.2f}, ours {' > '.join(best['order'])}).")
    txt += (f" {theirs[0].upper()}{theirs[1:]} is reproduced exactly by: "
            + ", ".join(f"{c['exciter']}/{'TGOV1' if c['governors'] else 'Tm const'}" for c in exact) + "."
            if exact else f" No combination reproduces {theirs} exactly.")
    real = [c for c in combos if c["exciter"] == "st1a"]
    claim = "as the paper claims." if paper else "as the paper claims on the 68-bus system."
    for c in real:
        b = c["lyapunov_beats_pss"]
        if b:
            txt += (f" With real ceilings on every path ({'TGOV1' if c['governors'] else 'Tm constant'}) the best "
                    f"Lyapunov law is {b['law']} at {b['cct_ms']:.0f} ms against the PSS's {b['pss_ms']:.0f} ms: "
                    + (f"it beats the PSS, {claim}" if b["beats"] else "it does not beat the PSS."))
    return txt


def render(res) -> str:
    from .cost import on_paper_grid
    paper = on_paper_grid(res)
    laws = res["laws"]
    rows = []
    for c in res["combos"]:
        label = f"{c['exciter']}, {'TGOV1' if c['governors'] else 'Tm constant'}"
        rows.append([label] + [c["cct"].get(x, {}).get("cct_ms") for x in laws]
                    + [" > ".join(c["order"]), None if c["kendall_tau"] is None else round(c["kendall_tau"], 2)])
    if paper:
        rows.append(["paper"] + [res["paper"].get(x) for x in laws] + [" > ".join(res["paper_order"]), 1.0])
    notes = [f"{c['exciter']}/{'TGOV1' if c['governors'] else 'Tm'} {x}: {v['note']}"
             for c in res["combos"] for x, v in c["cct"].items() if v.get("note") and "bracket_ms" in v]
    failed = [f"{c['exciter']}/{'TGOV1' if c['governors'] else 'Tm'} {x}: {v['note']}"
              for c in res["combos"] for x, v in c["cct"].items() if "bracket_ms" not in v]
    if paper:
        head = f"Bus-54 CCT (ms), states {res['states']}; tau = Kendall rank correlation with the paper's ordering"
        tau = "tau"
    else:
        head = (f"CCT (ms) of the fault at {res['fault']} (that line opened to clear it), case {res['case']} "
                f"({res['machines']} machines), states {res['states']}; tau = Kendall rank correlation with the "
                f"paper's 68-bus ordering {' > '.join(res['paper_order'])} (ranks only; the paper has no CCT on "
                "this case)")
        tau = "tau vs paper's 68-bus ordering"
    txt = [head, "", md_table(["exciter, governors"] + laws + ["ordering", tau], rows)]
    if notes:
        txt += ["", "Unbracketed: " + "; ".join(notes) + " (ranked at their bound)."]
    if failed:
        txt += ["", "Could not run (left out of the ordering): " + "; ".join(failed) + "."]
    return "\n".join(txt)


def COMMENT(res) -> str:
    return "Verdict: " + res["verdict"]


def figures(res, out):
    return []
