"""Arguments shared by the commands that run a simulation."""
from __future__ import annotations

from dataclasses import replace

from grid_sim_node.plant import PlantConfig
from machine_models import ST1AParams


def add_run_arguments(p, default_scenario="fault54", default_duration=None):
    p.add_argument("--scenario", default=default_scenario, help="shipped scenario name or TOML file")
    p.add_argument("--duration", type=float, default=default_duration, help="simulated seconds")
    p.add_argument("--controller", default=None,
                   help="law for every generator (AVR, PSS, LYP1, LYP2, LYPF1, LYPF2) or 16 comma-separated names")
    p.add_argument("--states", choices=["true", "estimated"], default=None,
                   help="controllers act on true plant states or on the local UKF estimates")
    p.add_argument("--tve", type=float, default=None, help="PMU total vector error, percent (default 0.1)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default 0)")
    p.add_argument("--exchange-dt", type=float, default=None, help="exchange interval, s (default 0.01)")
    p.add_argument("--dt", type=float, default=0.005, help="RK4 step, s (default 0.005)")
    p.add_argument("--fault-start", type=float, default=None, help="fault start, s (fault scenarios)")
    p.add_argument("--fault-duration", type=float, default=None, help="fault duration, s (fault scenarios)")
    add_exciter_argument(p)
    p.add_argument("--no-governor", action="store_true", help="hold Tm constant (no TGOV1)")


def add_exciter_argument(p):
    """``--exciter`` (and the old ``--efd-limits``, now the default) on any command that builds a plant."""
    from grid_sim_node.plant import EXCITERS
    p.add_argument("--exciter", choices=list(EXCITERS), default="st1a",
                   help="exciter model: " + "; ".join(f"{k}: {v}" for k, v in EXCITERS.items()))
    p.add_argument("--efd-limits", action="store_true",
                   help="kept for old scripts: the ST1A ceilings are now the default (--exciter st1a)")


def plant_config(args) -> PlantConfig:
    from ..cli import UserError
    if not (args.dt > 0):
        raise UserError(f"--dt must be positive, got {args.dt}")
    from grid_sim_node.plant import exciter_params
    name = "st1a" if getattr(args, "efd_limits", False) else getattr(args, "exciter", "st1a")
    return PlantConfig(exciter=exciter_params(name), dt=args.dt, governors=not args.no_governor)


def resolve_run(args):
    """Scenario and run settings: command line over scenario file over defaults."""
    from grid_sim_node.data import load_grid
    from grid_sim_node.scenario import load_scenario
    from ..cli import UserError
    grid = load_grid()
    sc = load_scenario(args.scenario, grid).with_fault_timing(args.fault_start, args.fault_duration)
    run = sc.run
    controller = args.controller or run.get("controller") or (sc.controller if sc.controller else None) or "PSS"
    if isinstance(controller, str) and "," in controller:
        controller = [c.strip() for c in controller.split(",")]
    duration = args.duration if args.duration is not None else run.get("duration", 20.0)
    if not (duration > 0):
        raise UserError(f"--duration must be positive, got {duration}")
    tve = args.tve if args.tve is not None else run.get("tve_pct", 0.1)
    if tve < 0:
        raise UserError(f"--tve must be >= 0, got {tve}")
    return dict(scenario=sc, controller=controller, duration=float(duration),
                states=args.states or run.get("states", "true"), tve_pct=float(tve),
                seed=args.seed if args.seed is not None else run.get("seed", 0),
                exchange_dt=args.exchange_dt or run.get("exchange_dt", 0.01), config=plant_config(args))
