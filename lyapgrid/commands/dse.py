"""lyapgrid dse: decentralized DSE tracking study (paper Sec. VI-B, Fig. 4, Table VII)."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

NAME = "dse"
HELP = ("track one generator's states with its local sixth- and third-order UKFs through a scenario "
        "(Fig. 4 plot, Table VII RMSE at TVE 1/1.5/2 %)")


def add_arguments(p):
    p.add_argument("--scenario", default="fault54", help="shipped scenario name or TOML file (default fault54)")
    p.add_argument("--generator", type=int, default=13, help="generator 1..16 (default 13)")
    p.add_argument("--tve", type=float, default=1.0, help="PMU TVE, percent, of the plotted run and the --json RMSE")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    p.add_argument("--seed", type=int, default=0, help="PMU noise seed (default 0)")
    p.add_argument("--out", default="runs/dse", help="output folder (PNG, summary.json)")
    p.add_argument("--no-table", action="store_true", help="skip the Table VII runs at 1, 1.5 and 2 %% TVE")


def run(args):
    from ..cli import UserError
    from ..dse_study import PAPER_TVE, format_table_vii, plot_speed, rmse, run_tracking

    if not 1 <= args.generator <= 16:
        raise UserError(f"--generator must be 1..16, got {args.generator}")
    if not (args.tve >= 0):
        raise UserError(f"--tve must be >= 0, got {args.tve}")
    if not (args.duration > 0):
        raise UserError(f"--duration must be positive, got {args.duration}")
    g = args.generator
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    runs = {}
    tves = [args.tve] + ([] if args.no_table else [t for t in PAPER_TVE if t != args.tve])
    for tve in tves:
        print(f"dse: {args.scenario}, G{g}, TVE {tve} %, seed {args.seed}, {args.duration} s ...", file=sys.stderr)
        runs[tve] = run_tracking(args.scenario, tve_pct=tve, seed=args.seed, duration=args.duration, gens=[g],
                                 progress=True)
    main = runs[args.tve]
    res = {m: rmse(main, m)[g] for m in main["est"]}
    png = plot_speed(main, g, out / f"dse_G{g:02d}_speed_tve{args.tve:g}.png",
                     f"G{g} speed, {args.scenario}, TVE {args.tve:g} %: true vs sixth- and third-order UKF")
    table = {tve: {m: rmse(r, m)[g] for m in r["est"]} for tve, r in runs.items() if tve in PAPER_TVE}
    counters = {m: main["estimators"][m][0].counters for m in main["est"]}
    summary = {
        "rmse": res,
        "generator": g, "scenario": args.scenario, "tve_pct": args.tve, "seed": args.seed,
        "duration_s": args.duration,
        "third_over_sixth_omega_rmse": res["third"]["omega"] / res["sixth"]["omega"],
        "table_vii": {f"{t:g}": v for t, v in table.items()},
        "counters": counters,
        "plot": str(png),
        "wall_s": time.perf_counter() - t0,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    if not args.json:
        print(f"G{g}, TVE {args.tve:g} %: RMSE (omega in pu of synchronous speed)")
        print(f"{'state':6s} {'sixth':>10s} {'third':>10s}")
        for s in res["sixth"]:
            print(f"{s:6s} {res['sixth'][s]:10.3e} {res['third'][s]:10.3e}")
        print(f"third/sixth omega RMSE ratio: {summary['third_over_sixth_omega_rmse']:.2f}")
        print(f"counters: {counters}")
        if len(table) == len(PAPER_TVE):
            print()
            print(format_table_vii(table, g))
        print(f"wrote {png} and {out / 'summary.json'}")
    return summary
