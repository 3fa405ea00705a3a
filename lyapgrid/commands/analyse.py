"""lyapgrid analyse: metrics and plots of a recorded run (rosbag) - see lyapgrid/bag_analysis.py."""
from __future__ import annotations

NAME = "analyse"
HELP = "read a run recorded by 'lyapgrid launch' (bags/<run>), print the metrics of its scenario, write plots"


def add_arguments(p):
    p.add_argument("bag", help="run folder (bags/<run>), its bag/ folder or a file in it (bag.db3)")
    p.add_argument("--plots", default=None, help="folder for the PNG plots (default <run>/analysis)")
    p.add_argument("--no-plots", action="store_true", help="write no PNG plots")


def run(args):
    from ..bag_analysis import analyse, format_table
    res = analyse(args.bag, plots_dir=args.plots, plots=not args.no_plots)
    if not args.json:
        print(format_table(res))
    return res
