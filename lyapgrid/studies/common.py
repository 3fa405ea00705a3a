"""Shared machinery of the studies: run specifications, parallel execution, progress."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace

import numpy as np

LAWS_PAPER = ("PSS", "LYP1", "LYP2", "LYPF1", "LYPF2")
KEEP = ("t", "X", "state_names", "efd", "Vt", "H", "intertie_60_61_p", "Pe", "Vbus", "bus_numbers")


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines one in-process run (picklable, so it can go to a worker).  ``scenario``: a
    shipped name, a TOML path, or a :class:`grid_sim_node.scenario.Scenario` built in code (e.g.
    ``fault_scenario``)."""
    scenario: object = "none"
    controller: object = "PSS"
    duration: float = 20.0
    states: str = "true"
    tve_pct: float = 0.1
    seed: int = 0
    fault_start: float | None = None
    fault_duration: float | None = None
    exciter: str = "st1a"          # grid_sim_node.plant.EXCITERS
    governors: bool = True
    dt: float = 0.005
    keep: tuple = KEEP
    stop_on_loss: bool = True
    tag: str = ""
    case: str = "ieee68"           # the grid (grid_sim_node.data.load_case): a shipped name or a raw file
    dyr: str | None = None         # with case = FILE.raw


def execute(spec: RunSpec) -> dict:
    """Run one simulation and return the arrays the metrics need, plus run facts."""
    from lyapgrid.execution import single_thread_blas
    single_thread_blas()                 # the same numbers in any process (see there)
    from grid_sim_node.plant import PlantConfig
    from grid_sim_node.scenario import Scenario, load_scenario
    from grid_sim_node.plant import exciter_params
    from lyapgrid.closed_loop import build_run
    from grid_sim_node.data import imported_case, load_grid
    grid = imported_case(spec.case, spec.dyr)
    # a named scenario is checked against the run's own case (a bus it names must exist there)
    sc = spec.scenario if isinstance(spec.scenario, Scenario) else load_scenario(spec.scenario, grid or load_grid())
    sc = sc.with_fault_timing(spec.fault_start, spec.fault_duration)
    cfg = PlantConfig(exciter=exciter_params(spec.exciter), dt=spec.dt, governors=spec.governors)
    sim, loop = build_run(sc, controllers=spec.controller, states=spec.states, config=cfg,
                          tve_pct=spec.tve_pct, seed=spec.seed, stop_on_loss_of_sync=spec.stop_on_loss, grid=grid)
    t0 = time.perf_counter()
    a = sim.run(spec.duration, loop).arrays()
    out = {k: a[k] for k in spec.keep if k in a}
    if loop.estimates_log:
        out["X_est"] = np.array(loop.estimates_log)
    out.update(spec=spec, in_synchronism=sim.in_synchronism, lost_sync_time=sim.lost_sync_time,
               max_angle_sep_deg=sim.max_angle_sep_deg, wall_s=time.perf_counter() - t0,
               events=list(sim.event_log))
    return out


def workers() -> int:
    """Local worker processes: the cores, or ``LYAPGRID_WORKERS`` (``lyapgrid.execution.local_workers``)."""
    from lyapgrid.execution import local_workers
    return local_workers()


def run_many(specs, progress=None, n_workers=None, exciter=None, scheduler=None):
    """Run specs in parallel (``lyapgrid.execution.map_tasks``: the embedded Dask cluster, or the cluster
    at ``scheduler``), results in the order of ``specs``.  ``exciter``: run every spec with this exciter
    variant (grid_sim_node.plant.EXCITERS) instead of its own."""
    from lyapgrid.execution import map_tasks
    specs = list(specs)
    if exciter is not None:
        specs = [replace(s, exciter=exciter) for s in specs]
    return map_tasks(execute, specs, scheduler=scheduler, n_workers=n_workers, progress=progress, unit="runs",
                     label=lambda s, r: s.tag or str(s.controller), name="run")


def progress_printer(enabled=True, prefix=""):
    """``progress(msg)`` of the studies: one line per message on stderr, with the time since the start."""
    from lyapgrid.progress import write
    t0 = time.perf_counter()

    def p(msg):
        if enabled:
            write(f"  [{time.perf_counter() - t0:6.1f} s] {prefix}{msg}", file=sys.stderr)
    return p


# ---------------------------------------------------------------------------- options and JSON
def add_law_arguments(p, default_laws, states=None, seed=True, tve=None, exciter=True):
    """The options most studies share (one edit here changes every study's).  ``states``/``tve``: their
    default, or None for a study without that option."""
    p.add_argument("--controller", action="append", metavar="LAW",
                   help=f"law(s) to run, repeat the option for several (default {' '.join(default_laws)})")
    if states is not None:
        p.add_argument("--states", choices=["true", "estimated"], default=states,
                       help=f"laws act on the true plant states or on the local UKF estimates (default {states})")
    if tve is not None:
        p.add_argument("--tve", type=float, default=tve, help=f"PMU total vector error, percent (default {tve:g})")
    if seed:
        p.add_argument("--seed", type=int, default=0, help="PMU noise seed (default 0)")
    if exciter:
        from lyapgrid.options import add_exciter_argument
        add_exciter_argument(p)


def strip_arrays(d):
    """A result without its bulky trajectories ("traj" and "_" keys), for JSON files and --json."""
    if isinstance(d, dict):
        return {k: strip_arrays(v) for k, v in d.items() if k != "traj" and not str(k).startswith("_")}
    if isinstance(d, list):
        return [strip_arrays(v) for v in d]
    return d


def json_default(o):
    """``default=`` of the studies' JSON files: numpy via msgs_schema.jsonable, anything else as its str()
    (run specifications, paths)."""
    from msgs_schema import jsonable
    try:
        return jsonable(o)
    except TypeError:
        return str(o)


def available_laws(wanted=LAWS_PAPER):
    from lyap_controller_node.registry import controller_names
    have = set(controller_names())
    return [w for w in wanted if w in have]


def md_table(header, rows) -> str:
    """A GitHub Markdown table.  Cells are escaped (``|`` -> ``\\|``, line breaks -> spaces), so a cell
    such as "max |dEfd| (pu)" stays one cell; a row with another number of cells than the header is
    a bug (ValueError), not a silently broken table.  Preceded by a blank line where it is used."""
    out = ["| " + " | ".join(md_cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    for r in rows:
        r = list(r)
        if len(r) != len(header):
            raise ValueError(f"table row has {len(r)} cells, the header {len(header)}: {r!r}")
        out.append("| " + " | ".join(md_cell(c) for c in r) + " |")
    return "\n".join(out)


def md_cell(c) -> str:
    """One Markdown table cell: formatted (numbers, None, NaN), ``|`` escaped, on one line."""
    return " ".join(_fmt(c).replace("|", "\\|").split())


def _fmt(c):
    if c is None:
        return "-"
    if isinstance(c, float):
        if c != c:
            return "n/a"
        if c == 0 or (1e-3 <= abs(c) < 1e5):
            return f"{c:.4g}"
        return f"{c:.3e}"
    return str(c)
