"""DSE tracking study (paper Sec. VI-B, Fig. 4, Table VII): the plant runs its PSS baseline on true
states while one local UKF per generator and per process model runs alongside on the noisy PMU
frames and the plant's field voltage; estimates are compared with the true plant states.

Reusable by the ``lyapgrid dse`` command, the tests and the report generator.
"""
from __future__ import annotations

import time

import numpy as np

from machine_models import SIXTH_STATES, wrap_angle
from lyapgrid.metrics import STATE_UNITS
from machine_models.signals import LocalMeasurement

#: Table VII of the paper, G13, RMSE at TVE 1 %, 1.5 %, 2 % (sixth-order DSE).
PAPER_TABLE_VII = {
    "delta": (6.54e-3, 1.43e-2, 2.31e-2),
    "omega": (4.08e-4, 7.03e-4, 1.11e-3),
    "Ed": (1.16e-3, 2.56e-3, 4.66e-3),
    "Eq": (1.71e-3, 3.09e-3, 5.27e-3),
    "psi1d": (1.98e-3, 7.10e-3, 1.13e-2),
    "psi2q": (2.33e-3, 6.86e-3, 1.06e-2),
}
PAPER_TVE = (1.0, 1.5, 2.0)


def run_tracking(scenario="fault54", tve_pct=1.0, seed=0, duration=10.0, models=("sixth", "third"),
                 gens=None, tuning=None, controller="PSS", corrupt=None, progress=None, config=None, grid=None):
    """Run the plant with ``controller`` on true states and estimators alongside.

    ``tuning``: a DSETuning or a dict {model: DSETuning}; its ``tve_pct`` is replaced by the run's TVE
    (the filter is told its PMU's accuracy class).  ``gens``: 1-based generators to estimate (default all 16).
    ``corrupt``: optional callable ``(k, gen, V, I) -> (V, I)`` applied to the measured phasors (bad-data
    tests).  ``progress``: optional callable ``progress(sim)`` after every step.  ``config``: the plant's
    PlantConfig (default: the default plant, 421.5 exciter).  ``grid``: the case (default the 68-bus system).
    Returns a dict with t (K,), true (K, 16, 6), est {model: (K, n_g, 6)}, gens, estimators.
    """
    from dataclasses import replace

    from dse_node import DSETuning, make_estimator
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.data import load_grid
    from lyapgrid.closed_loop import build_run

    if isinstance(scenario, str):
        scenario = load_scenario(scenario, grid or load_grid())
    kw = {} if config is None else {"config": config}
    sim, loop = build_run(scenario, controller, states="true", tve_pct=tve_pct, seed=seed, grid=grid, **kw)
    pl = sim.plant
    gens = list(range(1, pl.n + 1)) if gens is None else list(gens)
    tun = {}
    for m in models:
        base = (tuning.get(m) if isinstance(tuning, dict) else tuning) or DSETuning()
        tun[m] = replace(base, tve_pct=max(tve_pct, 1e-3))   # the filter is told the PMU's TVE class
    ests = {m: [make_estimator(loop.ctx[g - 1], model=m, tuning=tun[m]) for g in gens] for m in models}
    rows = [pl.row[s] for s in SIXTH_STATES]
    from grid_sim_node.simulation import steps_for
    n_steps = steps_for(duration, sim.T)
    T, TRUE, EST = [], [], {m: [] for m in models}
    Vt, It = [], []
    wall_est = 0.0
    t0 = time.perf_counter()
    for k in range(n_steps + 1):
        fr = sim.frame()
        efd = pl.efd(pl.X)
        T.append(fr.t)
        TRUE.append(pl.X[rows].T.copy())
        for m in models:
            row = []
            for j, g in enumerate(gens):
                i = g - 1
                V, I = complex(fr.V[i]), complex(fr.I[i])
                if corrupt is not None:
                    V, I = corrupt(k, g, V, I)
                w0 = time.perf_counter()
                e = ests[m][j].update(LocalMeasurement(step=fr.step, t=fr.t, V=V, I=I), efd=float(efd[i]))
                wall_est += time.perf_counter() - w0
                row.append(e.x)
            EST[m].append(np.array(row))
        if k == n_steps:
            break
        sim.apply(loop(fr, sim))
        sim.advance()
        if progress is not None:
            progress(sim)
        if sim.lost_sync_time is not None:
            break
    return dict(t=np.array(T), true=np.array(TRUE), est={m: np.array(v) for m, v in EST.items()},
                gens=gens, estimators=ests, wall_est_s=wall_est, wall_s=time.perf_counter() - t0,
                in_synchronism=sim.in_synchronism, tve_pct=tve_pct, seed=seed)


def rmse(res, model, t_min=None, t_max=None) -> dict:
    """Per-generator, per-state RMSE {gen: {state: value}} (delta error wrapped to (-pi, pi])."""
    t = res["t"]
    sel = np.ones(len(t), bool)
    if t_min is not None:
        sel &= t >= t_min
    if t_max is not None:
        sel &= t <= t_max + 1e-9
    est = res["est"][model][sel]
    out = {}
    for j, g in enumerate(res["gens"]):
        err = est[:, j, :] - res["true"][sel][:, g - 1, :]
        err[:, 0] = wrap_angle(err[:, 0])
        out[g] = {s: float(np.sqrt(np.mean(err[:, q] ** 2))) for q, s in enumerate(SIXTH_STATES)}
    return out


def table_vii(gen=13, tves=PAPER_TVE, seed=0, duration=10.0, scenario="fault54", progress=None, tuning=None,
              config=None, grid=None):
    """RMSE per state for generator ``gen`` at each TVE, both models.  {tve: {model: {state: rmse}}}."""
    out = {}
    runs = {}
    for tve in tves:
        r = run_tracking(scenario, tve_pct=tve, seed=seed, duration=duration, gens=[gen], progress=progress,
                         tuning=tuning, config=config, grid=grid)
        out[tve] = {m: rmse(r, m)[gen] for m in r["est"]}
        runs[tve] = r
    return out, runs


def format_table_vii(tab, gen=13, scenario="fault54", paper=True) -> str:
    """Table VII: our RMSE at each TVE beside the paper's (``paper``: the 68-bus system's G13 on fault54)."""
    tves = sorted(tab)
    what = "fault at bus 54 (cleared 1.18 s, 53-54 opened)" if scenario == "fault54" else str(scenario)
    head = f"RMSE of G{gen} estimates, {what}, 0-10 s\n"
    cols = "".join(f"  ours {t:g}%   paper {t:g}%" if paper else f"  ours {t:g}%" for t in tves)
    lines = [head, f"{'model':6s} {'state (unit)':13s}" + cols]
    for m in ("sixth", "third"):
        if m not in tab[tves[0]]:
            continue
        for s in SIXTH_STATES:
            cells = ""
            for t in tves:
                pv = PAPER_TABLE_VII[s][PAPER_TVE.index(t)] if (paper and m == "sixth" and t in PAPER_TVE) else None
                cells += f"  {tab[t][m][s]:9.3e}  " + ((f"{pv:9.2e}" if pv is not None else f"{'-':>9s}") if paper else "")
            lines.append(f"{m:6s} {s + ' (' + STATE_UNITS[s] + ')':13s}" + cells)
    return "\n".join(lines)


def plot_speed(res, gen, path, title=""):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    j = res["gens"].index(gen)
    t = res["t"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(t, res["true"][:, gen - 1, 1], "k", lw=1.6, label="true")
    styles = {"sixth": ("tab:blue", "--", "sixth-order UKF"), "third": ("tab:red", ":", "third-order UKF")}
    for m, e in res["est"].items():
        c, ls, lab = styles.get(m, ("tab:green", "-.", m))
        ax.plot(t, e[:, j, 1], color=c, ls=ls, lw=1.2, label=lab)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"G{gen} speed deviation (pu)")
    ax.set_title(title or f"G{gen} speed: true vs estimated")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def default_generator(grid) -> int:
    """The machine a DSE study tracks by default: G13 on the 68-bus system (the paper's), else the first
    controllable machine of the case's largest area (of all controllable machines if it has no areas)."""
    from lyapgrid.studies.case_events import is_paper_grid
    if is_paper_grid(grid):
        return 13
    ctl = list(grid.controllable)
    areas = sorted((grid.areas or {}).values(), key=len, reverse=True)
    for members in areas:
        own = [g for g in sorted(members) if g in ctl]
        if own:
            return own[0]
    return ctl[0]


def check_generator(grid, gen) -> int:
    """``gen`` (None: ``default_generator``) if it is a controllable machine of ``grid`` (None: the 68-bus
    system), else a one-line UserError naming the case's machines."""
    from grid_sim_node.data import machine_span
    from lyapgrid.errors import UserError
    gen = default_generator(grid) if gen is None else int(gen)
    ctl = list(grid.controllable) if grid is not None else list(range(1, 17))
    if gen not in ctl:
        name = grid.name if grid is not None else "ieee68"
        raise UserError(f"--generator: not a controllable machine of {name}; choose a controllable machine of "
                        f"{name} ({machine_span(ctl)}), got {gen}")
    return gen


def default_scenario(grid):
    """The DSE study's disturbance: fault54 on the 68-bus system, else the case's first default bus fault
    (``lyapgrid.studies.case_events.default_faults``: at the largest controllable machine, cleared by
    opening a line at that bus),
    applied at 1 s for 80 ms."""
    from lyapgrid.studies.case_events import default_scenario as case_default
    return case_default(grid, duration=0.08)


def tracking_study(scenario="fault54", gen=13, tve_pct=1.0, duration=10.0, seed=0, out="runs/dse", table=True,
                   progress=None, grid=None) -> dict:
    """The ``lyapgrid dse`` work: G``gen`` tracked at ``tve_pct`` (plot, RMSE) and, with ``table``, at the
    other TVE levels of Table VII; writes the speed plot and summary.json into ``out``.
    ``progress(tve)`` returns the per-step callable of that run (or None).  ``grid``: the case (default the
    68-bus system); ``scenario`` may be a Scenario built for it."""
    import json
    from pathlib import Path
    name = scenario if isinstance(scenario, str) else scenario.name
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs = {}
    for tve in [tve_pct] + ([t for t in PAPER_TVE if t != tve_pct] if table else []):
        runs[tve] = run_tracking(scenario, tve_pct=tve, seed=seed, duration=duration, gens=[gen],
                                 progress=progress(tve) if progress else None, grid=grid)
    main = runs[tve_pct]
    res = {m: rmse(main, m)[gen] for m in main["est"]}
    png = plot_speed(main, gen, out / f"dse_G{gen:02d}_speed_tve{tve_pct:g}.png",
                     f"G{gen} speed, {name}, TVE {tve_pct:g} %: true vs sixth- and third-order UKF")
    tab = {tve: {m: rmse(r, m)[gen] for m in r["est"]} for tve, r in runs.items() if tve in PAPER_TVE}
    summary = {
        "rmse": res, "rmse_units": {s: STATE_UNITS[s] for s in SIXTH_STATES},
        "case": grid.name if grid is not None else "ieee68",
        "generator": gen, "scenario": name, "tve_pct": tve_pct, "seed": seed, "duration_s": duration,
        "third_over_sixth_omega_rmse": res["third"]["omega"] / res["sixth"]["omega"],
        "table_vii": {f"{t:g}": v for t, v in tab.items()},
        "counters": {m: main["estimators"][m][0].counters for m in main["est"]},
        "plot": str(png), "wall_s": time.perf_counter() - t0,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    summary["_table"] = tab
    return summary
