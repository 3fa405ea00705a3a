"""Client side of a running graph: change a controller node's law through its parameter service
(``lyapgrid set-controller``; the node decides, see lyap_controller_node/node.py)."""
from __future__ import annotations

import os
import time


def set_controller(gens, law: str, domain_id: int, transport: str = "udp", timeout: float = 10.0,
                   context=None, run_id: str | None = None, node_names=None, dds_profile: str | None = None) -> list:
    """Call each controller node's set_parameters service; one result dict per generator.

    With ``run_id`` each node's read-only ``run_id`` parameter is read first and a node of another run
    is left alone (its result says whose it is).  ``node_names``: the controller nodes by generator
    (from the run's graph.json; default ``/gNN/controller``).  With ``context`` (an initialised rclpy
    Context in the right domain) no new ROS context is made.  ``dds_profile``: the Fast DDS profile of a
    run over several hosts (graph.json's ``dds_profile``: unicast peers, this host's interface)."""
    import rclpy
    from rcl_interfaces.msg import Parameter as ParamMsg, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    import msgs_schema as ms
    own = context is None
    if own:
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        if dds_profile:
            from lyapgrid.launch.dds import PROFILE_UNSET, profile_env
            for k in PROFILE_UNSET:
                os.environ.pop(k, None)
            os.environ.update(profile_env(dds_profile))
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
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
        clients, getters = {}, {}
        for g in gens:
            fq = (node_names.get(g) if isinstance(node_names, dict) else node_names[g - 1] if node_names else None) \
                or "/".join(ms.controller_node_name(g))
            srv = f"{fq}/set_parameters"
            clients[g] = (srv, node.create_client(SetParameters, srv))
            if run_id:
                getters[g] = node.create_client(GetParameters, f"{fq}/get_parameters")
        every = list(clients.values()) + [(None, c) for c in getters.values()]
        deadline = time.monotonic() + timeout          # one discovery wait for all of them
        while time.monotonic() < deadline and not all(c.service_is_ready() for _, c in every):
            ex.spin_once(timeout_sec=0.05)

        def call(cli, req):
            fut = cli.call_async(req)
            end = time.monotonic() + timeout
            while not fut.done() and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.05)
            return fut.result() if fut.done() else None

        for g in gens:
            srv, cli = clients[g]
            t0 = time.perf_counter()
            res = {"gen": g, "service": srv, "requested": law}
            if not cli.service_is_ready() or (run_id and not getters[g].service_is_ready()):
                res.update(successful=False, reason=f"no service {srv} in ROS domain {domain_id} after {timeout} s")
                results.append(res)
                continue
            if run_id:                                 # the node must belong to the run that was named
                ans = call(getters[g], GetParameters.Request(names=["run_id"]))
                theirs = ans.values[0].string_value if ans is not None and ans.values else None
                if theirs != run_id:
                    res.update(successful=False, reason=f"{srv.rsplit('/', 1)[0]} in ROS domain {domain_id} belongs to "
                               f"run {theirs or '?'}, not to run {run_id}: left alone")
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
        for cli in getters.values():
            node.destroy_client(cli)
    finally:
        ex.remove_node(node)
        node.destroy_node()
        ex.shutdown(timeout_sec=1.0)
        if own:
            rclpy.shutdown(context=context)
    return results
