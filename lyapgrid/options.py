"""Command-line options shared by the commands and the studies (below the command layer, so that a
study's ``add_arguments`` can use them without importing ``lyapgrid.commands``)."""
from __future__ import annotations


def add_exciter_argument(p):
    """``--exciter`` (and the old ``--efd-limits``, now the default) on any command that builds a plant."""
    from grid_sim_node.plant import EXCITERS
    p.add_argument("--exciter", choices=list(EXCITERS), default="st1a",
                   help="exciter model: " + "; ".join(f"{k}: {v}" for k, v in EXCITERS.items()))
    p.add_argument("--efd-limits", action="store_true",
                   help="kept for old scripts: the ST1A ceilings are now the default (--exciter st1a)")


def exciter_choice(opts) -> str:
    """The exciter name of parsed options (an argparse Namespace or a study's opts dict)."""
    get = opts.get if isinstance(opts, dict) else (lambda k, d=None: getattr(opts, k, d))
    return "st1a" if get("efd_limits") else str(get("exciter") or "st1a")
