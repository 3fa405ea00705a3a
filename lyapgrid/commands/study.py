"""lyapgrid study NAME: one of the paper's studies, with progress on stderr and --json."""
from __future__ import annotations

import json
from pathlib import Path

NAME = "study"
HELP = "run one of the paper's studies: cost, cct, vr, noise, oppoints, dse, modes, computation"


def add_arguments(p):
    from lyapgrid.studies import STUDY_MODULES, study
    sub = p.add_subparsers(dest="study", metavar="NAME", required=True)
    for name in STUDY_MODULES:
        mod = study(name)
        sp = sub.add_parser(name, help=mod.TITLE, description=mod.TITLE)
        sp.add_argument("--json", action="store_true", help="print one JSON document on stdout")
        sp.add_argument("--out", default=f"runs/study_{name}", help="folder for tables and figures")
        mod.add_arguments(sp)


def strip_arrays(d):
    """Drop bulky trajectories from a result before printing it as JSON."""
    if isinstance(d, dict):
        return {k: strip_arrays(v) for k, v in d.items() if k != "traj" and not k.startswith("_")}
    if isinstance(d, list):
        return [strip_arrays(v) for v in d]
    return d


def run(args):
    from lyapgrid.studies import study
    from lyapgrid.studies.common import progress_printer
    mod = study(args.study)
    opts = {k: v for k, v in vars(args).items() if not k.startswith("_")}
    res = mod.run(opts, progress_printer(True, prefix=f"{args.study}: "))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    text = mod.render(res)
    note = getattr(mod, "COMMENT", None)
    if callable(note):
        text += "\n\n" + note(res)
    (out / f"{args.study}.md").write_text(f"# {mod.TITLE}\n\n{text}\n")
    files = [str(f) for f in mod.figures(res, out)]
    clean = strip_arrays(res)
    clean["figures"] = files
    (out / f"{args.study}.json").write_text(json.dumps(clean, indent=1, default=_default))
    if not args.json:
        print(text)
        print(f"\nwrote {out / (args.study + '.md')}" + (f" and {len(files)} figures" if files else ""))
    return clean


def _default(o):
    import numpy as np
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)
