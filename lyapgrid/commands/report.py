"""lyapgrid report: regenerate every table and figure of the paper into one folder."""
from __future__ import annotations

import sys

NAME = "report"
HELP = "run every study and write report/README.md (tables beside the paper's) with PNG figures"


def add_arguments(p):
    from lyapgrid.report import ORDER
    p.add_argument("--out", default="report", help="output folder (default report/)")
    p.add_argument("--studies", nargs="+", default=None, choices=ORDER, metavar="STUDY",
                   help=f"subset of studies (default all: {' '.join(ORDER)})")


def run(args):
    from lyapgrid.report import ORDER, write_report
    from lyapgrid.studies import STUDY_MODULES
    studies = [s for s in (args.studies or ORDER) if s in STUDY_MODULES]
    log = (lambda m: print(m, file=sys.stderr, flush=True))
    summary = write_report(args.out, studies, progress=log)
    if not args.json:
        print(f"wrote {args.out}/README.md ({len(studies)} studies, {sum(summary['timing_s'].values()):.0f} s)")
        for v in summary["verdicts"]:
            print(f"  [{'yes' if v['reproduced'] else ('no' if v['reproduced'] is False else 'n/a'):>3s}] {v['claim']}")
    return {"out": args.out, "verdicts": summary["verdicts"], "timing_s": summary["timing_s"]}
