"""Decentralized state estimation: Table VII (G13 RMSE at 1, 1.5, 2 % TVE) and Fig. 4 (speed tracking).

Thin study wrapper over ``lyapgrid.dse_study`` (the ``lyapgrid dse`` command uses the same code)."""
from __future__ import annotations

from pathlib import Path

from .common import md_table

NAME = "dse"
TITLE = "Decentralized UKF state estimation (Table VII, Fig. 4)"


def add_arguments(p):
    p.add_argument("--generator", type=int, default=13)
    p.add_argument("--seed", type=int, default=0)


def run(opts, progress):
    from lyapgrid import dse_study
    gen = int(opts.get("generator", 13))
    progress(f"tracking G{gen} at TVE {dse_study.PAPER_TVE}")
    tab, runs = dse_study.table_vii(gen=gen, seed=int(opts.get("seed", 0)))
    r1 = runs[dse_study.PAPER_TVE[0]]
    ratio = dse_study.rmse(r1, "third")[gen]["omega"] / dse_study.rmse(r1, "sixth")[gen]["omega"]
    return {"generator": gen, "table": {str(k): v for k, v in tab.items()}, "third_over_sixth_omega_1pct": ratio,
            "_run": r1, "_text": dse_study.format_table_vii(tab, gen)}


def render(res) -> str:
    return (f"```\n{res['_text']}\n```\n\nthird-order / sixth-order speed RMSE at 1 % TVE: "
            f"{res['third_over_sixth_omega_1pct']:.1f}")


def figures(res, out):
    from lyapgrid import dse_study
    f = Path(out) / f"dse_speed_G{res['generator']}.png"
    dse_study.plot_speed(res["_run"], res["generator"], f, f"G{res['generator']} speed, fault at bus 54, 1 % TVE")
    return [f]
