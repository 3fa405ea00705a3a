"""``lyapgrid`` command line.  Each subcommand lives in ``lyapgrid/commands/<name>.py`` and defines
``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> dict``.  ``run`` prints its
readable output when ``args.json`` is false; with ``--json`` the returned dict is printed as
one JSON document on stdout.  Errors a user can fix are reported as one line, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import pkgutil
import sys

import numpy as np

from lyapgrid import commands as _commands
from lyapgrid.errors import UserError  # noqa: F401  (re-exported: commands raise lyapgrid.cli.UserError)


def _user_error_types():
    from grid_sim_node.scenario import ScenarioError
    from lyap_controller_node.registry import UnknownControllerError
    return (UserError, ScenarioError, UnknownControllerError, FileNotFoundError)


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, complex):
        return [o.real, o.imag]
    raise TypeError(f"not JSON serializable: {type(o)}")


def command_modules():
    mods = []
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"{_commands.__name__}.{info.name}"))
    return mods


def build_parser():
    ap = argparse.ArgumentParser(prog="lyapgrid", description="Lyapunov excitation control of the IEEE 68-bus system")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    for mod in command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        p.add_argument("--json", action="store_true", help="print one JSON document on stdout")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return ap


def main(argv=None):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "_run", None):
        ap.print_help()
        return 2
    try:
        out = args._run(args)
    except _user_error_types() as e:
        msg = e.args[0] if e.args else str(e)
        print(f"lyapgrid {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"lyapgrid {args.command}: interrupted", file=sys.stderr)
        return 130
    if args.json:
        print(json.dumps(out, default=_jsonable))
    return 0


if __name__ == "__main__":
    sys.exit(main())
