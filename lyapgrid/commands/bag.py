"""lyapgrid bag: inspect or finish a recorded bag (lyapgrid/bag_repair.py).

    lyapgrid bag info bags/run1       is it closed, or does it need a repair (and why)
    lyapgrid bag repair bags/run1     finish a bag whose recorder was killed (no-op on a closed bag)
    lyapgrid bag merge sim/ dse/ ctrl/ --out bags/run1   one bag of a run whose parts ran on several hosts
"""
from __future__ import annotations

NAME = "bag"
HELP = ("inspect a recorded bag, repair one whose recorder was killed (lyapgrid analyse repairs too), or merge "
        "the hosts' run folders of a run over several hosts into one bag")


def add_arguments(p):
    p.add_argument("action", choices=["info", "repair", "merge"],
                   help="info: state of the bag; repair: finish it; merge: one bag of several hosts' run folders")
    p.add_argument("bag", nargs="+", help="run folder (bags/<run>) or its bag/ folder; merge: every host's run folder")
    p.add_argument("--force", action="store_true", help="repair: rewrite even a bag that is closed")
    p.add_argument("--out", default=None, help="merge: the run folder to write (its bag/ must not exist)")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap", help="merge: storage of the bag")


def run(args):
    from ..bag_repair import RepairError, inspect, repair
    from ..errors import UserError
    if args.action == "merge":
        return _merge(args)
    if len(args.bag) != 1:
        raise UserError(f"bag {args.action}: one bag at a time ({len(args.bag)} given)")
    args.bag = args.bag[0]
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


def _merge(args):
    from ..bag_parts import MergeError, merge_hosts
    from ..errors import UserError
    if not args.out:
        raise UserError("bag merge: say where with --out DIR (a new run folder)")
    try:
        out = merge_hosts(args.bag, args.out, storage=args.storage)
    except MergeError as e:
        raise UserError(f"bag merge: {e}") from None
    if not args.json:
        print(f"{out['bag']}: {out['messages']} messages from {out['parts']} parts ({out['topics']} topics), "
              f"run {out['run_id']}, status {out['status']}")
    return out
