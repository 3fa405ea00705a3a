"""lyapgrid study NAME: one of the paper's studies, with progress on stderr and --json."""
from __future__ import annotations

NAME = "study"
from lyapgrid.studies import STUDY_MODULES

HELP = (f"run one of the paper's studies ({', '.join(STUDY_MODULES)}) with its table beside the paper's; "
        "NAME --help for its options")


def add_arguments(p):
    from lyapgrid.studies import STUDY_MODULES, study
    sub = p.add_subparsers(dest="study", metavar="NAME", required=True)
    for name in STUDY_MODULES:
        mod = study(name)
        sp = sub.add_parser(name, help=mod.TITLE, description=mod.TITLE)
        sp.add_argument("--json", action="store_true", help="print one JSON document on stdout")
        sp.add_argument("--out", default=f"runs/study_{name}",
                        help=getattr(mod, "OUT_HELP", f"folder for {name}.md, {name}.json and the figures")
                        + f" (default runs/study_{name})")
        mod.add_arguments(sp)


def run(args):
    from lyapgrid.report import run_study
    opts = {k: v for k, v in vars(args).items() if not k.startswith("_")}
    out = run_study(args.study, opts, args.out)
    if not args.json:
        print(out["text"])
        print(f"\nwrote {out['markdown']}" + (f" and {len(out['figures'])} figures" if out["figures"] else ""))
    return out["result"]
