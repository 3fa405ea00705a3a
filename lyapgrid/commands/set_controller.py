"""lyapgrid set-controller: change the excitation law of one or all generators on a running graph.

    lyapgrid set-controller --gen 7 --type LYPF1               (the run now live on this host)
    lyapgrid set-controller --generator all LYPF2 --run bags/run1
    lyapgrid set-controller --gen 3 --type PSS --domain-id 42

It calls the ``rcl_interfaces/srv/SetParameters`` service of ``/gNN/controller`` (parameter
``controller_type``) from a node of its own in the run's ROS domain (``lyapgrid.graph_client``).  The controller node decides:
an unknown law is rejected with the node's reason (printed, exit status 2) and the node keeps
its law; an accepted switch takes effect from the node's next step and is recorded in the bag
(``/gNN/controller_type``, ``/grid/events``, the law code of every ``/gNN/excitation``).

Which graph: the run of ``--run DIR`` (its ``graph.json``), else the lyapgrid run holding
``--domain-id``, else the run that ``lyapgrid launch`` marked as current (``~/.lyapgrid/current_run``).
A run that has finished is reported at once (no ROS involved); every node is asked its ``run_id``
first, so a swap never reaches another run that now uses the same domain.
"""
from __future__ import annotations


NAME = "set-controller"
HELP = "swap the controller_type of one or all generators' controller nodes on a running graph"


def add_arguments(p):
    p.add_argument("law", nargs="?", default=None, help="law name (same as --type)")
    p.add_argument("--gen", "--generator", dest="gen", default=None, help="generator number (1..16 on the 68-bus system; a controllable machine of the run's case), "
                        "comma list, or 'all'")
    p.add_argument("--type", dest="type", default=None, help="AVR, PSS, LYP1, LYP2, LYPF1, LYPF2 or an installed plugin law (lyapgrid plugins)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the running graph")
    p.add_argument("--run", default=None, help="run folder of the running graph (reads its graph.json)")
    p.add_argument("--timeout", type=float, default=10.0,
                   help="seconds to wait for each node's parameter service (default 10)")


def _generators(spec, have=None, case: str = "ieee68") -> list:
    """The generators ``spec`` names, checked against the run's generators with controller nodes
    (``have``; None: a graph that did not say, the 68-bus system's 1..16)."""
    from grid_sim_node.data import machine_span as _span
    from ..errors import UserError
    import msgs_schema as ms
    have = list(have) if have else list(range(1, ms.N_GEN + 1))
    if spec is None:
        raise UserError(f"say which generator: --gen N ({_span(have)}) or --gen all")
    if str(spec).lower() == "all":
        return have
    out = []
    for part in str(spec).split(","):
        try:
            g = int(part)
        except ValueError:
            raise UserError(f"--gen {spec!r}: not a generator number or 'all'") from None
        if g not in have:
            raise UserError(f"--gen {g}: the run's generators with a controller node are {_span(have)} (case {case})")
        out.append(g)
    return out


def _graph(args) -> dict:
    """The live run to reach: run id, domain id, transport, controller node names (lyapgrid.launch.runs);
    a finished or unknown run is a one-line error at once, before any ROS call."""
    from ..errors import UserError
    from ..launch.domain import DomainError
    from ..launch.runs import RunNotLive, live_run
    try:
        return live_run(run_dir=args.run, domain_id=args.domain_id)
    except (RunNotLive, DomainError) as e:
        raise UserError(str(e)) from None


def run(args):
    from ..errors import UserError
    law = args.type or args.law
    if args.type and args.law and args.type != args.law:
        raise UserError(f"two laws given ({args.law!r} and --type {args.type!r})")
    if not law:
        raise UserError("say which law: --type NAME (AVR, PSS, LYP1, LYP2, LYPF1, LYPF2)")
    if args.gen is None:
        _generators(None)
    g = _graph(args)
    gens = _generators(args.gen, g.get("generators"), g.get("case") or "ieee68")
    names = g.get("controller_nodes")
    if names and g.get("generators"):
        names = dict(zip(g["generators"], names))
    from ..graph_client import set_controller
    results = set_controller(gens, law, g["domain_id"], g.get("transport", "udp"), args.timeout,
                             run_id=g.get("run_id"), node_names=names,
                             dds_profile=g.get("dds_profile"))
    out = {"domain_id": g["domain_id"], "run_id": g.get("run_id"), "law": law, "results": results,
           "ok": all(r["successful"] for r in results)}
    if not args.json:
        for r in results:
            state = ("accepted" if r["successful"] else
                     f"REJECTED by the node: {r['reason']}" if r.get("answered") else f"FAILED: {r['reason']}")
            print(f"G{r['gen']:02d} controller_type := {law}: {state}"
                  + (f" ({r['took_ms']:.1f} ms)" if "took_ms" in r else ""))
    if not out["ok"]:
        bad = [r for r in results if not r["successful"]]
        names = ", ".join(f"G{r['gen']:02d}" for r in bad)
        if args.json:       # nothing printed yet: the error line carries the first reason
            verb = "rejected" if bad[0].get("answered") else "not set"
            raise UserError(f"G{bad[0]['gen']:02d}: {law!r} {verb}: {bad[0]['reason']}"
                            + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
        # the reasons are printed above, one line per generator; the error line only sums up
        raise UserError(f"{law!r} not set on {len(bad)} of {len(results)} generator(s) ({names}); reasons above")
    return out
