"""The paper's studies (Sections VI-B to VI-J), each ``lyapgrid study NAME``.

Each study module defines ``NAME``, ``TITLE``, ``add_arguments(p)``, ``run(opts, progress) -> dict``,
``render(result) -> str`` (Markdown table with the paper's numbers beside ours) and
``figures(result, out) -> [paths]``.  Simulations go through ``lyapgrid.execution.map_tasks`` (directly
or by ``common.run_many``: an embedded Dask cluster over the cores, or ``--scheduler``), and every number
is computed by ``lyapgrid.metrics`` from the project's own runs.
"""
from __future__ import annotations

import importlib

STUDY_MODULES = ("cost", "cct", "ceilings", "vr", "noise", "oppoints", "dse", "modes", "compat", "computation", "grid",
                 "atlas", "netem")


def study(name: str):
    if name not in STUDY_MODULES:
        from lyapgrid.errors import UserError
        raise UserError(f"unknown study '{name}'; known: {', '.join(STUDY_MODULES)}")
    return importlib.import_module(f"{__name__}.{name}")
