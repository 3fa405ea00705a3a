"""Options shared by everything that runs a simulation (one edit here adds an option to every command
that uses it).  Below the command layer: the commands (``lyapgrid.commands._common`` re-exports these)
and the launcher (``lyapgrid.launch.cli``) both use them.

* :func:`add_plant_arguments`: the plant model (RK4 step, exchange interval, exciter, governors);
  ``simulate``, ``launch`` and ``modes``.  The exciter option itself is
  :func:`lyapgrid.options.add_exciter_argument`, below the command layer, so the studies use it too.
* :func:`add_run_arguments`: a scenario run (scenario, duration, controllers, states, PMU noise,
  fault timing) plus the plant options; ``simulate`` and ``launch``.
* :func:`resolve_run`: command line over scenario file over defaults, every value checked (one-line
  :class:`lyapgrid.errors.UserError`), warnings for scenario events the run will not reach.

Every float option of every command also rejects ``inf`` and ``nan`` at parse time (``lyapgrid.cli``).
"""
from __future__ import annotations

import math
import sys

from lyapgrid.errors import UserError
from lyapgrid.options import add_exciter_argument, exciter_choice  # noqa: F401  (shared with the studies)


def add_plant_arguments(p, exchange_dt_default=None):
    p.add_argument("--dt", type=float, default=0.005, help="RK4 integration step, s (default 0.005)")
    p.add_argument("--exchange-dt", type=float, default=exchange_dt_default,
                   help="PMU / control exchange interval, s (default 0.01, or the scenario's)")
    add_exciter_argument(p)
    p.add_argument("--no-governor", action="store_true", help="hold Tm constant (no TGOV1 governors)")


def add_run_arguments(p, default_scenario="fault54", default_duration=None):
    p.add_argument("--scenario", default=None,
                   help=f"shipped scenario name (list: lyapgrid scenarios) or a TOML file (default {default_scenario}; "
                        "on another --case a fault at its largest controllable machine: lyapgrid scenarios "
                        "--case NAME)")
    p.add_argument("--fault", default=None, metavar="BUS:A-B",
                   help="instead of --scenario: a three-phase fault at BUS at t = 1 s, cleared after 180 ms (or "
                        "--fault-duration) by opening line A-B, on any case")
    p.set_defaults(_default_scenario=default_scenario)
    p.add_argument("--duration", type=float, default=default_duration,
                   help="simulated seconds (default: the scenario's, else 20)")
    p.add_argument("--controller", default=None,
                   help="law for every generator (AVR, PSS, LYP1, LYP2, LYPF1, LYPF2) or 16 comma-separated names "
                        "(default: the scenario's, else PSS)")
    p.add_argument("--states", choices=["true", "estimated"], default=None,
                   help="controllers act on the true plant states or on each generator's local UKF estimate "
                        "(default: the scenario's, else true)")
    p.add_argument("--tve", type=float, default=None, help="PMU total vector error, percent (default 0.1)")
    p.add_argument("--seed", type=int, default=None, help="PMU noise seed (default 0)")
    p.add_argument("--fault-start", type=float, default=None, help="fault start, s (scenarios with a fault)")
    p.add_argument("--fault-duration", type=float, default=None, help="fault duration, s (scenarios with a fault)")
    add_plant_arguments(p)


def add_case_arguments(p):
    """``--case NAME | FILE.raw`` and ``--dyr FILE.dyr``: which grid (docs/cases.md)."""
    p.add_argument("--case", default="ieee68",
                   help="shipped case name (list: lyapgrid cases; default ieee68) or a PSS/E FILE.raw "
                        "(revision 32/33) given with --dyr, or a JSON case file")
    p.add_argument("--dyr", default=None, help="PSS/E dynamics file of --case FILE.raw")


def case_grid(args):
    """GridData of ``args.case`` / ``args.dyr``; a bad name or file is a one-line error (CaseError)."""
    from grid_sim_node.data import load_case
    return load_case(getattr(args, "case", "ieee68") or "ieee68", getattr(args, "dyr", None))


def run_scenario(args, grid=None):
    """The Scenario of ``--scenario`` or ``--fault BUS:A-B`` on ``grid`` (None: the 68-bus system); neither
    given: the command's default (fault54), or on another case a fault at its largest controllable machine,
    said on stderr."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.studies.case_events import default_scenario, parse_fault
    fault = getattr(args, "fault", None)
    if fault and args.scenario:
        raise UserError("give --scenario or --fault, not both")
    if fault:
        f = parse_fault(fault)
        from grid_sim_node.scenario import fault_scenario
        return fault_scenario(f.bus, f.line, f.circuit, grid=grid or _paper_grid())
    if args.scenario:
        return load_scenario(args.scenario, grid or _paper_grid())
    default = getattr(args, "_default_scenario", "fault54")
    sc = default_scenario(grid)
    if isinstance(sc, str):                      # the 68-bus system: the command's own default
        return load_scenario(default, grid or _paper_grid())
    prog = " ".join(["lyapgrid"] + ([args.command] if getattr(args, "command", None) else []))
    print(f"{prog}: no --scenario on case {grid.name}: a fault at its largest controllable machine "
          f"({sc.description.rstrip('.')}); --fault BUS:A-B or --scenario FILE for another", file=sys.stderr)
    return sc


def _paper_grid():
    from grid_sim_node.data import load_grid
    return load_grid()


def check_positive(value, option: str) -> float:
    """``value`` as a float; UserError unless finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise UserError(f"{option} must be a number, got {value!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise UserError(f"{option} must be a finite number > 0, got {value!r}")
    return v


def _check_laws(controller):
    """Unknown law names are an error before anything runs (and before any warning is printed)."""
    from lyap_controller_node.registry import controller_names, unknown_controller
    from lyapgrid.closed_loop import controller_assignment
    known = controller_names()
    for name in controller_assignment(controller):
        if name not in known:
            raise unknown_controller(name)


def plant_config(args):
    from grid_sim_node.plant import PlantConfig, exciter_params
    check_positive(args.dt, "--dt")
    return PlantConfig(exciter=exciter_params(exciter_choice(args)), dt=float(args.dt), governors=not args.no_governor)


def resolve_run(args):
    """Scenario and run settings: command line over scenario file over defaults, every value checked.
    Then (nothing left to refuse) prints a warning on stderr for each scenario event the run ends
    before, and returns them under ``warnings``."""
    from grid_sim_node.data import imported_case
    # --case (simulate): another grid; the 68-bus data file otherwise (also for commands without the option)
    other = imported_case(getattr(args, "case", None), getattr(args, "dyr", None))
    for opt, v in (("--fault-start", args.fault_start), ("--fault-duration", args.fault_duration)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise UserError(f"{opt} must be a finite number >= 0, got {v}")
    sc = run_scenario(args, other).with_fault_timing(args.fault_start, args.fault_duration)
    run = sc.run
    controller = args.controller or run.get("controller") or (sc.controller if sc.controller else None) or "PSS"
    if isinstance(controller, str) and "," in controller:
        controller = [c.strip() for c in controller.split(",")]
    _check_laws(controller)
    duration = check_positive(args.duration if args.duration is not None else run.get("duration", 20.0), "--duration")
    tve = args.tve if args.tve is not None else run.get("tve_pct", 0.1)
    if not (math.isfinite(tve) and tve >= 0):
        raise UserError(f"--tve must be a finite number >= 0, got {tve}")
    exchange_dt = check_positive(args.exchange_dt or run.get("exchange_dt", 0.01), "--exchange-dt")
    config = plant_config(args)
    late = sc.events_after(duration)
    if late and late[0][0].startswith("fault at") and len(late) > 1 and late[1][0].startswith("clearing"):
        late = late[:1] + late[2:]               # a fault that never starts is never cleared either: one line
    warnings = [f"the {what} at t = {t:g} s is after the end of the run ({duration:g} s): it will not happen"
                for what, t in late]
    prog = " ".join(["lyapgrid"] + ([args.command] if getattr(args, "command", None) else []))
    for w in warnings:
        print(f"{prog}: warning: {w}", file=sys.stderr)
    return dict(scenario=sc, controller=controller, duration=duration,
                states=args.states or run.get("states", "true"), tve_pct=float(tve),
                seed=args.seed if args.seed is not None else run.get("seed", 0),
                exchange_dt=exchange_dt, config=config, warnings=warnings, grid=other)
