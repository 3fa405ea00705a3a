"""Compatibility of each law with the sixth-order plant: undisturbed base case (Section VI-C, Fig. 5).

The system starts at the power-flow equilibrium (every machine, exciter and governor initialized
there) and runs undisturbed for 20 s with true states and noise-free PMU frames (TVE 0), so that
any motion comes from the law alone.  LYPF1/LYPF2 are designed on the plant's own model and must
keep the equilibrium; LYP1/LYP2 are designed on the third-order model, whose equilibrium field
voltage |E_q| differs from the sixth-order Efd0 = |E_q0| - (xd - xq) Id0 by (xd - xq)|Id0|, so the
paper observes a transition to a new steady state (NOTES 1.5, choice C9 R).

Per law: Efd shift per machine (mean over the last 2 s minus the initial value), the final COI
frequency (Hz), the largest speed deviation of any machine (pu), the terminal-voltage shift and
whether the end state is still moving.  ``--case NAME``: the same on another grid (every shipped case is a
60 Hz system, as the frequencies below assume).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from lyapgrid.execution import add_execution_arguments, engine_options
from lyapgrid.options import exciter_choice

from .common import RunSpec, add_law_arguments, available_laws, md_table, run_many

NAME = "compat"
TITLE = "Compatibility with the sixth-order plant: undisturbed base case (Section VI-C, Fig. 5)"
LAWS = ("LYP1", "LYP2", "LYPF1", "LYPF2")
KEEP = ("t", "X", "state_names", "efd", "Vt", "H")
#: A law "moves the equilibrium" when some field voltage settles more than MOVED_TOL pu away from its
#: power-flow value or some machine's speed leaves synchronous speed by more than MOVED_TOL pu: six orders
#: of magnitude above the round-off of a law that keeps the equilibrium (LYPF1/LYPF2: ~1e-13 pu).
MOVED_TOL = 1e-6


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    add_law_arguments(p, LAWS, seed=False)
    p.add_argument("--duration", type=float, default=20.0, help="seconds of undisturbed run (default 20)")
    add_execution_arguments(p)


def compat_spec(law, duration=20.0, case="ieee68", dyr=None) -> RunSpec:
    return RunSpec(scenario="none", controller=law, duration=float(duration), states="true", tve_pct=0.0,
                   keep=KEEP, stop_on_loss=False, tag=f"base case {law}", case=case, dyr=dyr)


def score(r, window=2.0) -> dict:
    """Steady-state shift of one undisturbed run (see module doc)."""
    from lyapgrid.metrics import block, coi, new_steady_state
    t = np.asarray(r["t"])
    ss = new_steady_state(r, window=window)
    w = block(r, "omega")
    _, wc = coi(r)
    Vt = np.asarray(r["Vt"])
    m = t >= t[-1] - window
    vt_shift = Vt[m].mean(axis=0) - Vt[0]
    # rate of change over the last window: is the new state settled?
    m1 = t >= t[-1] - 1.0
    freq = 60.0 * (1.0 + wc)
    efd = np.asarray(r["efd"])
    return {"efd_shift": [float(x) for x in ss["efd_shift"]],
            "final_freq_hz": float(ss["freq_hz"]),
            "freq_shift_hz": float(ss["freq_hz"] - 60.0),
            "max_speed_dev_pu": float(np.max(np.abs(w))),
            "max_coi_freq_dev_hz": float(np.max(np.abs(freq - 60.0))),
            "vt_shift": [float(x) for x in vt_shift],
            "max_abs_efd_shift": float(np.max(np.abs(ss["efd_shift"]))),
            "max_abs_vt_shift": float(np.max(np.abs(vt_shift))),
            "efd_rate_end_pu_per_s": float(np.max(np.abs(efd[m1][-1] - efd[m1][0])) / max(t[m1][-1] - t[m1][0], 1e-9)),
            "in_synchronism": bool(r["in_synchronism"]), "duration_s": float(t[-1])}


def moved(v: dict) -> bool:
    """Did the undisturbed run of ``v`` (one law's :func:`score`) leave the power-flow equilibrium?
    (The one criterion of the table and of the report's conclusion.)"""
    return bool(v["max_abs_efd_shift"] > MOVED_TOL or v["max_speed_dev_pu"] > MOVED_TOL)


def run(opts, progress):
    from .cost import study_case
    laws = opts.get("controller") or available_laws(LAWS)
    duration = float(opts.get("duration", 20.0) or 20.0)
    case, dyr, grid = study_case(opts)
    runs = run_many([compat_spec(c, duration, case, dyr) for c in laws], progress, exciter=exciter_choice(opts),
                    **engine_options(opts))
    res = {"laws": {}, "order": list(laws), "duration_s": duration, "states": "true", "tve_pct": 0.0,
           "traj": {}, "case": grid.name, "machines": grid.n_gen}
    for c, r in zip(laws, runs):
        res["laws"][c] = score(r)
        from lyapgrid.metrics import coi
        _, wc = coi(r)
        res["traj"][c] = {"t": np.asarray(r["t"]), "freq_hz": 60.0 * (1.0 + wc)}
    res["moved"] = {c: moved(v) for c, v in res["laws"].items()}
    return res


def render(res) -> str:
    laws = res["order"]
    rows = []
    for c in laws:
        v = res["laws"][c]
        rows.append([c, f"{v['final_freq_hz']:.6f}", f"{v['freq_shift_hz'] * 1e3:+.4f}", v["max_speed_dev_pu"],
                     v["max_abs_efd_shift"], v["max_abs_vt_shift"], "yes" if moved(v) else "no"])
    head = md_table(["law", "final COI f (Hz)", "f shift (mHz)", "max |speed dev| (pu)", "max |dEfd| (pu)",
                     "max |dVt| (pu)", f"new equilibrium (|dEfd| or |speed dev| > {MOVED_TOL:g} pu)"], rows)
    n = len(res["laws"][laws[0]]["efd_shift"]) if laws else 0
    per = [[f"G{i + 1}"] + [f"{res['laws'][c]['efd_shift'][i]:+.4f}" for c in laws] for i in range(n)]
    tab = md_table(["machine"] + [f"dEfd {c}" for c in laws], per)
    case = res.get("case", "ieee68")
    return (f"Undisturbed base case{'' if case == 'ieee68' else f' of {case}'}, {res['duration_s']:g} s, true states, "
            f"TVE 0.\n\n{head}\n\n"
            f"Efd shift per machine (mean of the last 2 s minus the initial value, pu):\n\n{tab}\n\n"
            "paper (Fig. 5, the 68-bus system): LYP1 and LYP2 move to a new steady state (frequency changes); "
            "LYPF1 and LYPF2 stay at the pre-calculated equilibrium.")


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for c in res["order"]:
        tr = res["traj"][c]
        ax.plot(tr["t"], tr["freq_hz"], label=c)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("system (COI) frequency (Hz)")
    ax.set_title("Base case, no disturbance (paper Fig. 5)")
    ax.ticklabel_format(axis="y", useOffset=False)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    f = Path(out) / "compat_frequency.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return [f]
