"""lyapgrid bag: inspect or finish a recorded bag (lyapgrid/bag_repair.py).

    lyapgrid bag info bags/run1       is it closed, or does it need a repair (and why)
    lyapgrid bag repair bags/run1     finish a bag whose recorder was killed (no-op on a closed bag)
"""
from __future__ import annotations

NAME = "bag"
HELP = "inspect a recorded bag, or repair one whose recorder was killed (lyapgrid analyse repairs too)"


def add_arguments(p):
    p.add_argument("action", choices=["info", "repair"], help="info: state of the bag; repair: finish it")
    p.add_argument("bag", help="run folder (bags/<run>) or its bag/ folder")
    p.add_argument("--force", action="store_true", help="repair: rewrite even a bag that is closed")


def run(args):
    from ..bag_repair import RepairError, inspect, repair
    from ..errors import UserError
    try:
        if args.action == "info":
            out = inspect(args.bag).as_dict()
            if not args.json:
                state = f"needs repair: {out['problem']}" if out["needs_repair"] else "closed"
                print(f"{out['bag']}: {out['storage']} bag, {state}; status {out['status'] or '-'}")
            return out
        out = repair(args.bag, force=args.force)
    except RepairError as e:
        raise UserError(str(e)) from None
    if not args.json:
        if out["repaired"]:
            print(f"{out['bag']}: repaired ({out['was']}): {out['messages']} messages kept, "
                  f"{out['dropped_bytes']} bytes of cut-off tail dropped; status: {out['status']}")
        else:
            print(f"{out['bag']}: closed, nothing to repair")
    return out
