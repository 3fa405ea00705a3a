"""lyapgrid set-controller: change the excitation law of one or all generators on a running graph.

    lyapgrid set-controller --gen 7 --type LYPF1               (the run now live on this host)
    lyapgrid set-controller --generator all LYPF2 --run bags/run1
    lyapgrid set-controller --gen 3 --type PSS --domain-id 42

It calls the ``rcl_interfaces/srv/SetParameters`` service of ``/gNN/controller`` (parameter
``controller_type``) from a node of its own in the run's ROS domain.  The controller node decides:
an unknown law is rejected with the node's reason (printed, exit status 2) and the node keeps
its law; an accepted switch takes effect from the node's next step and is recorded in the bag
(``/gNN/controller_type``, ``/grid/events``, the law code of every ``/gNN/excitation``).

Which graph: ``--domain-id`` if given, else the ``graph.json`` of ``--run DIR``, else the run that
``lyapgrid launch`` marked as current (``~/.lyapgrid/current_run``).
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

NAME = "set-controller"
HELP = "swap the controller_type of one or all generators' controller nodes on a running graph"


def add_arguments(p):
    p.add_argument("law", nargs="?", default=None, help="law name (same as --type)")
    p.add_argument("--gen", "--generator", dest="gen", default=None, help="generator number 1..16, or 'all'")
    p.add_argument("--type", dest="type", default=None, help="AVR, PSS, LYP1, LYP2, LYPF1, LYPF2")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID of the running graph")
    p.add_argument("--run", default=None, help="run folder of the running graph (reads its graph.json)")
    p.add_argument("--timeout", type=float, default=10.0, help="s to wait for each node's parameter service")


def _generators(spec) -> list:
    from ..errors import UserError
    import msgs_schema as ms
    if spec is None:
        raise UserError("say which generator: --gen N (1..16) or --gen all")
    if str(spec).lower() == "all":
        return list(range(1, ms.N_GEN + 1))
    out = []
    for part in str(spec).split(","):
        try:
            g = int(part)
        except ValueError:
            raise UserError(f"--gen {spec!r}: not a generator number or 'all'") from None
        if not 1 <= g <= ms.N_GEN:
            raise UserError(f"--gen {g}: generators are 1..{ms.N_GEN}")
        out.append(g)
    return out


def _graph(args) -> dict:
    """domain id and transport of the target graph."""
    from ..errors import UserError
    from ..launcher import state_dir
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            raise UserError(f"--domain-id {args.domain_id}: ROS domain ids are 0..232")
        return {"domain_id": args.domain_id, "transport": "udp"}
    if args.run:
        gj = Path(args.run) / "graph.json"
    else:
        cur = state_dir() / "current_run"
        if not cur.exists():
            raise UserError("no running graph known: give --domain-id N or --run DIR")
        gj = Path(cur.read_text().strip())
    if not gj.exists():
        raise UserError(f"{gj}: no graph.json (is the run started?)")
    try:
        g = json.loads(gj.read_text())
        return {"domain_id": int(g["domain_id"]), "transport": g.get("transport", "udp")}
    except (ValueError, KeyError) as e:
        raise UserError(f"{gj}: unreadable graph.json ({e})") from None


def set_controller(gens, law: str, domain_id: int, transport: str = "udp", timeout: float = 10.0,
                   context=None) -> list:
    """Call each controller node's set_parameters service; one result dict per generator.

    With ``context`` (an initialised rclpy Context in the right domain) no new ROS context is made."""
    import rclpy
    from rcl_interfaces.msg import Parameter as ParamMsg, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    import msgs_schema as ms
    own = context is None
    if own:
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        if transport == "udp":
            os.environ["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
        from rclpy.signals import SignalHandlerOptions
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=int(domain_id), signal_handler_options=SignalHandlerOptions.NO)
    node = Node(f"set_controller_{os.getpid()}", namespace="/run", context=context)
    ex = SingleThreadedExecutor(context=context)
    ex.add_node(node)
    results = []
    try:
        clients = {}
        for g in gens:
            ns, name = ms.controller_node_name(g)
            srv = f"{ns}/{name}/set_parameters"
            clients[g] = (srv, node.create_client(SetParameters, srv))
        deadline = time.monotonic() + timeout          # one discovery wait for all of them
        while time.monotonic() < deadline and not all(c.service_is_ready() for _, c in clients.values()):
            ex.spin_once(timeout_sec=0.05)
        for g in gens:
            srv, cli = clients[g]
            t0 = time.perf_counter()
            res = {"gen": g, "service": srv, "requested": law}
            if not cli.service_is_ready():
                res.update(successful=False, reason=f"no service {srv} in ROS domain {domain_id} after {timeout} s")
                results.append(res)
                continue
            req = SetParameters.Request()
            req.parameters = [ParamMsg(name="controller_type",
                                       value=ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=law))]
            fut = cli.call_async(req)
            end = time.monotonic() + timeout
            while not fut.done() and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
            if not fut.done():
                res.update(successful=False, reason=f"{srv}: no answer within {timeout} s")
            else:
                r = fut.result().results[0]
                res.update(successful=bool(r.successful), reason=r.reason, answered=True)
            res["took_ms"] = 1e3 * (time.perf_counter() - t0)
            results.append(res)
        for _, cli in clients.values():
            node.destroy_client(cli)
    finally:
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown(timeout_sec=1.0)
        if own:
            rclpy.shutdown(context=context)
    return results


def run(args):
    from ..errors import UserError
    law = args.type or args.law
    if args.type and args.law and args.type != args.law:
        raise UserError(f"two laws given ({args.law!r} and --type {args.type!r})")
    if not law:
        raise UserError("say which law: --type NAME (AVR, PSS, LYP1, LYP2, LYPF1, LYPF2)")
    gens = _generators(args.gen)
    g = _graph(args)
    results = set_controller(gens, law, g["domain_id"], g.get("transport", "udp"), args.timeout)
    out = {"domain_id": g["domain_id"], "law": law, "results": results,
           "ok": all(r["successful"] for r in results)}
    if not args.json:
        for r in results:
            state = ("accepted" if r["successful"] else
                     f"REJECTED by the node: {r['reason']}" if r.get("answered") else f"FAILED: {r['reason']}")
            print(f"G{r['gen']:02d} controller_type := {law}: {state}"
                  + (f" ({r['took_ms']:.1f} ms)" if "took_ms" in r else ""))
    if not out["ok"]:
        bad = [r for r in results if not r["successful"]]
        verb = "rejected" if bad[0].get("answered") else "not set"
        raise UserError(f"G{bad[0]['gen']:02d}: {law!r} {verb}: {bad[0]['reason']}"
                        + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
    return out
