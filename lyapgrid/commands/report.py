"""lyapgrid report: regenerate every table and figure of the paper into one folder."""
from __future__ import annotations

import sys

NAME = "report"
HELP = "run every study and write report/README.md (tables beside the paper's) with PNG figures"


def add_arguments(p):
    from lyapgrid.report import ORDER
    p.add_argument("--out", default=None, help="output folder (default report/, or report-NAME/ with --case NAME)")
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--studies", nargs="+", default=None, choices=ORDER, metavar="STUDY",
                   help=f"subset of studies (default all: {' '.join(ORDER)})")
    p.add_argument("--exciters", default="st1a,ideal", metavar="LIST",
                   help="exciter passes, comma-separated, the first is the main one (default st1a,ideal: every "
                        "table with the IEEE 421.5 ceilings and with the paper's ideal exciter); st1a alone halves the time")
    from lyapgrid.execution import add_execution_arguments
    add_execution_arguments(p)
    p.add_argument("--controllers", default=None, metavar="LIST",
                   help="laws every study runs, comma-separated, e.g. PSS,LYPF2,DEMO (a plugin law beside the paper's; "
                        "default: each study's own set)")
    p.add_argument("--rerender", action="store_true",
                   help="run nothing: write OUT/README.md again from OUT/report.json (same numbers, current table format)")


def run(args):
    from pathlib import Path
    from lyapgrid.report import ORDER, PAPER_CASE, rerender_report, write_report
    case, dyr = args.case or PAPER_CASE, args.dyr
    if args.out is None:
        args.out = "report" if case == PAPER_CASE and not dyr else f"report-{Path(case).stem}"
    if args.rerender:
        saved = rerender_report(args.out)
        if not args.json:
            print(f"wrote {args.out}/README.md from {args.out}/report.json (results of {saved['code_version']})")
            for v in saved["verdicts"]:
                print(f"  [{'yes' if v['reproduced'] else ('no' if v['reproduced'] is False else 'n/a'):>3s}] {v['claim']}")
        return {"out": args.out, "verdicts": saved["verdicts"], "timing_s": saved["timing_s"]}
    from lyapgrid.studies import STUDY_MODULES
    studies = [s for s in (args.studies or ORDER) if s in STUDY_MODULES]
    log = (lambda m: print(m, file=sys.stderr, flush=True))
    from grid_sim_node.plant import EXCITERS
    from lyapgrid.errors import UserError
    exciters = tuple(e.strip() for e in args.exciters.split(",") if e.strip())
    bad = [e for e in exciters if e not in EXCITERS]
    if bad or not exciters:
        raise UserError(f"--exciters: unknown {', '.join(bad) or '(empty)'}; choose from {', '.join(EXCITERS)}")
    opts_by_study = None
    if args.controllers is not None:
        from lyap_controller_node.registry import controller_names, unknown_controller
        laws = [c.strip() for c in args.controllers.split(",") if c.strip()]
        if not laws:
            raise UserError("--controllers: give at least one law, e.g. PSS,LYPF2,DEMO")
        for c in laws:
            if c not in controller_names():
                raise unknown_controller(c)
        opts_by_study = {s: {"controller": laws} for s in studies}
    from lyapgrid.execution import engine_options, session
    with session(**engine_options(args)):          # one cluster for every study of the report
        summary = write_report(args.out, studies, progress=log, exciters=exciters, opts_by_study=opts_by_study,
                               case=case, dyr=dyr)
    if not args.json:
        print(f"wrote {args.out}/README.md ({len({k.split(' (')[0] for k in summary['timing_s']})} studies, {sum(summary['timing_s'].values()):.0f} s)")
        for v in summary["verdicts"]:
            print(f"  [{'yes' if v['reproduced'] else ('no' if v['reproduced'] is False else 'n/a'):>3s}] {v['claim']}")
    return {"out": args.out, "verdicts": summary["verdicts"], "timing_s": summary["timing_s"]}
