"""Decentralized state estimation: Table VII (G13 RMSE at 1, 1.5, 2 % TVE) and Fig. 4 (speed tracking).

Thin study wrapper over ``lyapgrid.dse_study`` (the ``lyapgrid dse`` command uses the same code)."""
from __future__ import annotations

from pathlib import Path

from .common import md_table

NAME = "dse"
TITLE = "Decentralized UKF state estimation (Table VII, Fig. 4)"


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--generator", type=int, default=None,
                   help="generator whose estimates are scored (default 13; on another case the first controllable "
                        "machine of its largest area)")
    p.add_argument("--seed", type=int, default=0, help="PMU noise seed (default 0)")
    from lyapgrid.options import add_exciter_argument
    add_exciter_argument(p)


def run(opts, progress):
    from grid_sim_node.plant import PlantConfig, exciter_params
    from lyapgrid import dse_study
    from lyapgrid.options import exciter_choice
    from grid_sim_node.data import imported_case
    grid = imported_case(opts.get("case"), opts.get("dyr"))
    gen = dse_study.check_generator(grid, opts.get("generator"))
    scenario = dse_study.default_scenario(grid)
    progress(f"tracking G{gen} at TVE {dse_study.PAPER_TVE}")
    tab, runs = dse_study.table_vii(gen=gen, seed=int(opts.get("seed", 0)), scenario=scenario, grid=grid,
                                    config=PlantConfig(exciter=exciter_params(exciter_choice(opts))))
    r1 = runs[dse_study.PAPER_TVE[0]]
    ratio = dse_study.rmse(r1, "third")[gen]["omega"] / dse_study.rmse(r1, "sixth")[gen]["omega"]
    return {"generator": gen, "table": {str(k): v for k, v in tab.items()}, "third_over_sixth_omega_1pct": ratio,
            "case": grid.name if grid is not None else "ieee68",
            "scenario": scenario if isinstance(scenario, str) else scenario.name, "_run": r1}


def render(res) -> str:
    from lyapgrid import dse_study
    from .cost import on_paper_grid
    paper = on_paper_grid(res)
    text = dse_study.format_table_vii({float(k): v for k, v in res["table"].items()}, res["generator"],
                                      res.get("scenario", "fault54"), paper=paper)
    if not paper:
        text = f"case {res['case']}\n{text}"
    return (f"```\n{text}\n```\n\nthird-order / sixth-order speed RMSE at 1 % TVE: "
            f"{res['third_over_sixth_omega_1pct']:.1f}")


PAPER_OMEGA_SIXTH = {"1.0": 4.08e-4, "1.5": 7.03e-4, "2.0": 1.11e-3}   # Table VII, G13 speed RMSE


def COMMENT(res) -> str:
    """Agreement with Table VII / Fig. 4 in words."""
    tab = res["table"]
    w = {k: v["sixth"]["omega"] for k, v in tab.items()}
    grows = all(a < b for a, b in zip(*(lambda v: (v[:-1], v[1:]))([w[k] for k in sorted(w, key=float)])))
    ratios = ", ".join(f"{float(k):g} %: {w[k] / PAPER_OMEGA_SIXTH[k]:.2f}" for k in sorted(w, key=float)
                       if k in PAPER_OMEGA_SIXTH)
    from .cost import on_paper_grid
    if not on_paper_grid(res):
        return (f"On {res['case']}: the sixth-order speed RMSE of G{res['generator']} grows with TVE: "
                f"{'yes' if grows else 'no'}; the third-order estimator's speed RMSE is "
                f"{res['third_over_sixth_omega_1pct']:.1f} times the sixth-order one (Table VII is the 68-bus "
                "system's: no paper column).")
    return (f"Sixth-order speed RMSE grows with TVE: {'yes' if grows else 'no'}. Ours / paper's speed RMSE "
            f"(sixth order): {ratios}: our filter is more accurate than the paper's, so absolute agreement is not "
            f"claimed (the paper does not give its Q, R or noise model details; ours: docs/dse.md). The third-order "
            f"estimator does not track the sixth-order plant (E'd and psi2q are not in its model, its speed RMSE is "
            f"{res['third_over_sixth_omega_1pct']:.1f} times the sixth-order one), as in Fig. 4.")


def figures(res, out):
    from lyapgrid import dse_study
    f = Path(out) / f"dse_speed_G{res['generator']}.png"
    where = "fault at bus 54" if res.get("scenario", "fault54") == "fault54" else f"{res['case']}, {res['scenario']}"
    dse_study.plot_speed(res["_run"], res["generator"], f, f"G{res['generator']} speed, {where}, 1 % TVE")
    return [f]
