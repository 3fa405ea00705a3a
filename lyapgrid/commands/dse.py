"""lyapgrid dse: decentralized DSE tracking study (paper Sec. VI-B, Fig. 4, Table VII)."""
from __future__ import annotations

NAME = "dse"
HELP = ("track one generator's states with its local sixth- and third-order UKFs through a scenario "
        "(Fig. 4 plot, Table VII RMSE at TVE 1/1.5/2 %)")


def add_arguments(p):
    from ._common import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--scenario", default=None,
                   help="shipped scenario name or TOML file (default fault54; on another case its first default bus "
                        "fault, docs/cases.md)")
    p.add_argument("--generator", type=int, default=None,
                   help="generator to track (default 13; on another case the first controllable machine of its "
                        "largest area)")
    p.add_argument("--tve", type=float, default=1.0,
                   help="PMU TVE, percent, of the plotted run and the --json RMSE (default 1)")
    p.add_argument("--duration", type=float, default=10.0, help="simulated seconds (default 10)")
    p.add_argument("--seed", type=int, default=0, help="PMU noise seed (default 0)")
    p.add_argument("--out", default="runs/dse", help="output folder (PNG, summary.json; default runs/dse)")
    p.add_argument("--no-table", action="store_true", help="skip the Table VII runs at 1, 1.5 and 2 % TVE")


def run(args):
    from grid_sim_node.data import imported_case
    from ..dse_study import PAPER_TVE, check_generator, default_scenario, format_table_vii, tracking_study
    from ..errors import UserError
    from ..metrics import STATE_UNITS
    from ..progress import bar
    from ._common import check_positive
    grid = imported_case(args.case, args.dyr)
    args.generator = check_generator(grid, args.generator)
    scenario = args.scenario or default_scenario(grid)
    if not (args.tve >= 0):
        raise UserError(f"--tve must be >= 0, got {args.tve}")
    check_positive(args.duration, "--duration")
    bars = []

    def progress(tve):
        pb = bar(args.duration, f"dse G{args.generator} TVE {tve:g} %", seconds=True)
        bars.append(pb)
        return lambda sim: pb.update(sim.t - pb.n)

    try:
        s = tracking_study(scenario, args.generator, tve_pct=args.tve, duration=args.duration, seed=args.seed,
                           out=args.out, table=not args.no_table, progress=progress, grid=grid)
    finally:
        for pb in bars:
            pb.close()
    g, res, table = args.generator, s["rmse"], s.pop("_table")
    if not args.json:
        print(f"G{g}, TVE {args.tve:g} %: RMSE of the estimates against the true plant states")
        print(f"{'state':6s} {'unit':>5s} {'sixth':>10s} {'third':>10s}")
        for st in res["sixth"]:
            print(f"{st:6s} {STATE_UNITS[st]:>5s} {res['sixth'][st]:10.3e} {res['third'][st]:10.3e}")
        print(f"third/sixth omega RMSE ratio: {s['third_over_sixth_omega_rmse']:.2f}")
        print("filter counters: " + "; ".join(f"{m}: " + ", ".join(f"{k} {v}" for k, v in c.items())
                                             for m, c in s["counters"].items()))
        if len(table) == len(PAPER_TVE):
            print()
            print(format_table_vii(table, g, s["scenario"], paper=grid is None))
        print(f"wrote {s['plot']} and {args.out}/summary.json")
    return s
