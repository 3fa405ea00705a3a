"""lyapgrid simulate: one in-process closed-loop run, trajectories to an .npz file and PNG plots."""
from __future__ import annotations

from ._common import add_case_arguments, add_run_arguments, resolve_run

NAME = "simulate"
HELP = "run one scenario in-process (plant + controllers [+ estimators]) and save trajectories and plots"


def add_arguments(p):
    add_run_arguments(p, default_scenario="fault54")
    add_case_arguments(p)
    p.add_argument("--out", default="runs/latest",
                   help="output folder for trajectory.npz, summary.json and the PNGs (default runs/latest, "
                        "overwritten by the next run)")
    p.add_argument("--estimator", default=None, metavar="NAME",
                   help="with --states estimated: the local estimator, a UKF process model (sixth, the default; "
                        "third) or a plugin estimator (lyapgrid plugins lists them)")
    p.add_argument("--no-plots", action="store_true", help="write no PNG plots (faster)")
    p.add_argument("--continue-after-loss", action="store_true",
                   help="keep integrating after loss of synchronism (default: stop and report)")


def _estimator(args, r):
    from ..errors import UserError
    if args.estimator is None:
        return None
    from dse_node.factory import estimator_names
    if r["states"] != "estimated":
        raise UserError(f"--estimator {args.estimator} needs --states estimated (the laws read true states now)")
    if args.estimator not in estimator_names():
        from dse_node.factory import plugin_estimators
        bad = [p for p in plugin_estimators(include_broken=True) if p.name == args.estimator]
        why = f" (a broken plugin of package {bad[0].package}: {bad[0].error})" if bad else ""
        raise UserError(f"--estimator: unknown estimator {args.estimator!r}{why}; known: {', '.join(estimator_names())}")
    return args.estimator


def run(args):
    from ..closed_loop import simulate_to_folder
    from ..progress import bar, write
    r = resolve_run(args)
    ctrl = r["controller"] if isinstance(r["controller"], str) else ",".join(r["controller"])
    if not args.json:
        case = "" if r["grid"] is None else f" on case {r['grid'].name} ({r['grid'].n_gen} machines)"
        print(f"simulating '{r['scenario'].name}'{case} for {r['duration']:g} s, controller {ctrl}, "
              f"states {r['states']}, TVE {r['tve_pct']:g} %")
    pb = bar(r["duration"], "simulate", seconds=True)
    printed = [0]

    def on_step(sim):                       # progress and the plant's events, in the order they happen
        pb.update(sim.t - pb.n)
        while printed[0] < len(sim.event_log):
            k, t, e = sim.event_log[printed[0]]
            printed[0] += 1
            if not args.json:
                write(f"  t = {t:7.3f} s  {e}")

    try:
        s = simulate_to_folder(r["scenario"], args.out, controller=r["controller"], states=r["states"],
                               config=r["config"], duration=r["duration"], exchange_dt=r["exchange_dt"],
                               tve_pct=r["tve_pct"], seed=r["seed"], stop_on_loss_of_sync=not args.continue_after_loss,
                               plots=not args.no_plots, on_step=on_step, warnings=r["warnings"],
                               estimator=_estimator(args, r), grid=r["grid"])
    finally:
        pb.close()
    if not args.json:
        print(f"in synchronism: {s['in_synchronism']}"
              + ("" if s["in_synchronism"] else f" (lost at t = {s['lost_sync_time_s']:.2f} s)"))
        print(f"exciter {s['exciter']}: Efd from {s['efd_min_pu']:.2f} to {s['efd_max_pu']:.2f} pu")
        print(f"max speed deviation {s['max_speed_deviation_pu']:.3e} pu, "
              f"max angle from COI {s['max_angle_from_coi_deg']:.1f} deg, "
              f"max terminal-voltage change {s['max_vt_deviation_pu']:.3e} pu")
        for e in s["plugin_errors"]:
            print(f"plugin failures on G{e['gen']:02d}: {e['n_errors']} steps fell back to the AVR; first: {e['first']}")
        print(f"wall {s['wall_s']:.2f} s ({s['wall_per_sim_s']:.4f} s per simulated s)")
        print(f"wrote {s['output']}" + (f" and {len(s['plots'])} plots in {args.out}" if "plots" in s else ""))
    return s
