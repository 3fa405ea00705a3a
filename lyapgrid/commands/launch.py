"""lyapgrid launch: run a scenario on the ROS 2 node graph and record it as a rosbag (docs/ros_graph.md)."""
from __future__ import annotations

NAME = "launch"
HELP = "start the simulator, 16 estimator and 16 controller nodes, run a scenario, record every topic into a bag"


def add_arguments(p):
    from ..launcher import add_launch_arguments
    add_launch_arguments(p)


def run(args):
    from ..errors import UserError
    from ..launcher import LaunchError, launch_from_args
    try:
        out = launch_from_args(args)
    except LaunchError as e:
        raise UserError(str(e)) from None
    if not args.json:
        sim = out.get("sim", {})
        print(f"status {out['status']}: {out['processes']} processes ({out['layout']}, {out['mode']}), "
              f"domain {out['domain_id']}")
        if "startup_s" in out:
            print(f"graph connected in {out['startup_s']:.1f} s")
        if sim:
            print(f"{sim['steps']} steps, {sim['simulated_s']:.2f} simulated s in {sim['wall_s']:.2f} s "
                  f"({sim['wall_per_sim_s']:.3f} s per simulated s); round trip median "
                  f"{sim['roundtrip_median_ms']:.2f} ms, p99 {sim['roundtrip_p99_ms']:.2f} ms; "
                  f"fallbacks {sim['n_fallback_events']}, rejected {sim['n_rejected']}, late {sim['n_late']}")
        print(f"bag: {out['bag']} ({out['messages_recorded']} messages)")
    if out["status"] != "ok":
        raise UserError(f"run ended with status: {out['status']} (see {out['run_dir']}/logs)")
    return out
