"""``lyapgrid`` command line.  Each subcommand lives in ``lyapgrid/commands/<name>.py`` and defines
``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> dict``.  ``run`` parses, calls the
layer below (simulation, studies, analysis, launcher) and prints its readable output when
``args.json`` is false; with ``--json`` the returned dict is printed as one JSON document on stdout.
Errors a user can fix are reported as one line on stderr, never a traceback: bad options (argparse),
bad values (:class:`lyapgrid.errors.UserError`), bad scenario files, unknown laws, missing files.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import pkgutil
import sys

from lyapgrid import __version__
from lyapgrid import commands as _commands
from lyapgrid.errors import UserError  # noqa: F401  (re-exported: commands raise lyapgrid.cli.UserError)
from msgs_schema import jsonable


def _user_error_types():
    from grid_sim_node.data import CaseError
    from grid_sim_node.scenario import ScenarioError
    from lyap_controller_node.registry import UnknownControllerError
    return (UserError, ScenarioError, CaseError, UnknownControllerError, FileNotFoundError)


class _LiteralHelp(argparse.HelpFormatter):
    """Help strings are literal text ("1 % Tm step"), %-expanded only when they use "%(name)s"."""

    def _expand_help(self, action):
        return super()._expand_help(action) if "%(" in (action.help or "") else action.help


class Parser(argparse.ArgumentParser):
    """argparse with literal help texts and one-line errors
    ("lyapgrid simulate: error: ... (see: lyapgrid simulate --help)"); subparsers inherit both."""

    def __init__(self, *a, **kw):
        kw.setdefault("formatter_class", _LiteralHelp)
        super().__init__(*a, **kw)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see: {self.prog} --help)\n")


def finite_float(text: str) -> float:
    """float() that refuses inf and nan: every float option of every command is a finite number."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
    return v


def _finite_floats(parser):
    """Replace type=float by finite_float on every option of ``parser`` and its subparsers."""
    for a in parser._actions:
        if a.type is float:
            a.type = finite_float
        if isinstance(a, argparse._SubParsersAction):
            for sp in a.choices.values():
                _finite_floats(sp)


class _Version(argparse.Action):
    """``--version``: the version and the plugins found (a broken one named with its package, no traceback)."""

    def __call__(self, parser, namespace, values, option_string=None):
        from lyapgrid.plugin_status import version_text
        print(version_text(__version__))
        parser.exit(0)


def command_modules():
    mods = []
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        mods.append(importlib.import_module(f"{_commands.__name__}.{info.name}"))
    return mods


def build_parser():
    ap = Parser(prog="lyapgrid", description="Lyapunov excitation control of the IEEE 68-bus system "
                                             "(simulator, UKF estimators, controllers, ROS 2 graph, studies)",
                epilog="lyapgrid COMMAND --help shows the options of a command.")
    ap.add_argument("--version", action=_Version, nargs=0, help="show the version and the installed plugins, then exit")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for mod in command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        p.add_argument("--json", action="store_true", help="print one JSON document on stdout")
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    _finite_floats(ap)
    return ap


def main(argv=None):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    ap = build_parser()
    args = ap.parse_args(argv)
    if not getattr(args, "_run", None):
        ap.print_help()
        return 2
    from machine_models._jit import announce_compile
    announce_compile()          # a cold numba cache compiles the kernels first: say so (docs/equations.md)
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
        print(json.dumps(out, default=jsonable))
    return 0


if __name__ == "__main__":
    sys.exit(main())
