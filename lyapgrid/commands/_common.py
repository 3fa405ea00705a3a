"""Options shared by the commands: defined below the command layer, in ``lyapgrid.run_options``, so the
launcher uses the same ones without importing a command."""
from __future__ import annotations

from ..run_options import (add_case_arguments, add_exciter_argument, add_plant_arguments, add_run_arguments, check_positive,  # noqa: F401
                           case_grid, exciter_choice, plant_config, resolve_run)
