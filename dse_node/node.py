"""ROS 2 node: one generator's state estimator.

Subscribes to its own ``/gNN/pmu`` only, runs the estimator core
(``dse_node.factory.make_estimator_for_context``, the same core the in-process loop uses) and
publishes ``/gNN/state_estimate``.  It never imports the simulator: its one piece of
configuration is its generator's context file (own machine data and pre-disturbance terminal
phasors, written by the launcher; see docs/ros_graph.md).

Parameters: ``generator`` (1..16), ``context_file`` (JSON, ``msgs_schema.context_record``),
``tve_pct`` (the PMU's TVE class, sets the filter's R; default 0.1),
``model`` ('' = the factory's default, 'sixth'; or 'third'), passed to the factory; or
``model:=true``: no filter, the node subscribes to its own ``/gNN/true_state`` instead of
``/gNN/pmu`` and relays those plant states as its estimate (the ``states="true"`` runs that must
equal the in-process loop, where controllers get the true states).

Messages are taken and sent as serialized bytes (raw subscriptions, ``msgs_schema.decode_raw`` /
``encode_values_raw``): the same checks, without building Python message objects.

Lock-step protocol: a PMU frame for a step already processed is answered by re-publishing the
cached estimate (the simulator retransmits when an answer is missing), an older one is ignored.
Malformed frames are rejected, counted, reported on ``/grid/events``; the node keeps running.

Standalone: ``python -m dse_node.node --ros-args -p generator:=7 -p context_file:=g07.json``.
"""
from __future__ import annotations

import json
import sys

import msgs_schema as ms


def _make_estimator(ctx, model: str, tve_pct: float = 0.1):
    """(estimator, reason): the estimator core, or None and why there is none.

    ``tve_pct`` is the PMU's TVE class, which sets the filter's R (as the in-process closed loop does:
    the floor 1e-3 % keeps R positive for noise-free runs)."""
    try:
        from dse_node.factory import make_estimator_for_context
        from dse_node.tuning import DSETuning
    except ImportError as e:
        return None, f"no estimator core: dse_node.factory.make_estimator_for_context unavailable ({e})"
    tuning = DSETuning(tve_pct=max(float(tve_pct), 1e-3))
    return make_estimator_for_context(ctx, model=model or "sixth", tuning=tuning), ""


def load_context(path: str):
    from lyap_controller_node.base import LocalContext
    with open(path) as f:
        return LocalContext(**ms.context_kwargs(json.load(f)))


class DSENode:
    """Wraps an rclpy Node (built lazily so the module imports without a ROS context)."""

    def __init__(self, generator: int | None = None, context_file: str | None = None, model: str | None = None,
                 context=None, tve_pct: float | None = None):
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from std_msgs.msg import Float64MultiArray, String
        gen = int(generator) if generator is not None else 0
        ns, name = ms.dse_node_name(gen) if gen else ("/", "dse")
        self.node = node = Node(name, namespace=ns, context=context, parameter_overrides=[
            p for p in [Parameter("generator", value=gen) if gen else None,
                        Parameter("context_file", value=context_file) if context_file else None,
                        Parameter("model", value=str(model)) if model else None,
                        Parameter("tve_pct", value=float(tve_pct)) if tve_pct is not None else None] if p])
        node.declare_parameter("generator", 0)
        node.declare_parameter("context_file", "")
        node.declare_parameter("model", "")
        node.declare_parameter("tve_pct", 0.1)
        self.gen = int(node.get_parameter("generator").value)
        if not 1 <= self.gen <= ms.N_GEN:
            raise SystemExit(f"dse node: parameter generator must be 1..{ms.N_GEN}, got {self.gen}")
        self.ctx = load_context(node.get_parameter("context_file").value)
        if self.ctx.gen != self.gen:
            raise SystemExit(f"dse node G{self.gen}: context file is for G{self.ctx.gen}")
        self.model = node.get_parameter("model").value
        self.relay = self.model == "true"
        if self.relay:
            self.estimator, self.no_estimator_reason = None, ""
            self.in_topic, self.in_schema = ms.true_state_topic(self.gen), ms.TRUE_STATE
        else:
            self.estimator, self.no_estimator_reason = _make_estimator(
                self.ctx, self.model, float(node.get_parameter("tve_pct").value))
            self.in_topic, self.in_schema = ms.pmu_topic(self.gen), ms.PMU
        self.pub = node.create_publisher(Float64MultiArray, ms.estimate_topic(self.gen), ms.qos_stream())
        self.events = node.create_publisher(String, ms.EVENTS_TOPIC, ms.qos_events())
        self.sub = node.create_subscription(Float64MultiArray, self.in_topic, self._on_pmu, ms.qos_stream(), raw=True)
        self.last_step = -1
        self.last_msg = None
        self.n_rejected = 0
        self.n_stale = 0
        self.n_processed = 0
        self.t = 0.0
        if self.estimator is None and not self.relay:
            node.get_logger().error(f"G{self.gen}: {self.no_estimator_reason}; publishing valid=0 estimates")
        self._event("node_started", role="dse", gen=self.gen, estimator="true-state relay" if self.relay else type(self.estimator).__name__,
                    model=self.model or 'default', no_estimator=self.no_estimator_reason,
                    imports_simulator="grid_sim_node" in sys.modules)

    def _event(self, kind, **kw):
        self.events.publish(ms.encode_json(kind, max(self.last_step, 0), self.t,
                                           node=self.node.get_fully_qualified_name(), **kw))

    def _on_pmu(self, msg):
        try:
            d = ms.decode(self.in_schema, msg)
        except ms.SchemaError as e:
            self.n_rejected += 1
            self.node.get_logger().warning(f"rejected frame on {self.in_topic}: {e}")
            self._event("rejected", topic=self.in_topic, reason=str(e), count=self.n_rejected)
            return
        k = d["step"]
        if k <= self.last_step:
            if k == self.last_step and self.last_msg is not None:
                self.pub.publish(self.last_msg)   # answer a retransmission
            else:
                self.n_stale += 1
            return
        self.t = d["t"]
        if self.relay:
            vals = {f: d[f] for f in ms.ESTIMATE.field_names()}
        elif self.estimator is not None:
            meas = ms.measurement(d)
            est = self.estimator.update(meas, efd=d["efd"], efd_start=d["efd_start"] if k == self.last_step + 1 else None)
            vals = ms.estimate_values(est)
            vals["step"], vals["t"] = k, d["t"]
        else:
            vals = {"step": k, "t": d["t"], "x": [0.0] * len(ms.SIXTH_STATES), "valid": 0.0, "has_Tm": 0.0, "Tm": 0.0}
        try:
            out = ms.encode_values_raw(ms.ESTIMATE, vals)
        except ms.SchemaError as e:      # a diverged estimate (NaN): say so, never publish NaN
            self._event("estimate_invalid", gen=self.gen, reason=str(e))
            vals.update(x=[0.0] * len(ms.SIXTH_STATES), valid=0.0, has_Tm=0.0, Tm=0.0)
            out = ms.encode_values_raw(ms.ESTIMATE, vals)
        self.last_step, self.last_msg = k, out
        self.n_processed += 1
        self.pub.publish(out)


def main(argv=None):
    from lyapgrid.launcher import host_main
    return host_main(["dse"], argv)


if __name__ == "__main__":
    sys.exit(main())
