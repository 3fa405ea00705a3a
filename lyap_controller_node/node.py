"""ROS 2 node: one generator's excitation controller.

Subscribes to its own ``/gNN/state_estimate`` only: the estimate message carries the PMU phasors
of the frame it was computed from (``state_estimate/v2``), so on estimate k the node runs
``law.step(meas, est)`` (the law from ``registry.make_law``, the same core the in-process loop
uses) and publishes ``/gNN/excitation`` for step k.  Never imports the simulator.

Parameters: ``generator``, ``context_file`` (own machine data and V0/I0, see docs/ros_graph.md),
``controller_type`` (AVR, PSS, LYP1, ... whatever ``registry.controller_names()`` lists).
``controller_type`` can be changed on the running node through its parameter service
(``lyapgrid set-controller``): an unknown name, or a law that fails to build, is rejected with a
reason and the node keeps its law; an accepted switch builds a fresh law that computes from the
next step on, is logged, published on ``/gNN/controller_type`` (latched JSON with the step it
takes effect) and on ``/grid/events``, and every excitation message carries its law's code.

Standalone: ``python -m lyap_controller_node.node --ros-args -p generator:=7 -p context_file:=g07.json
-p controller_type:=PSS``.
"""
from __future__ import annotations

import sys

import msgs_schema as ms


def load_context(path: str):
    """This generator's LocalContext from its context file (msgs_schema.context_record)."""
    import json
    from .base import LocalContext
    with open(path) as f:
        return LocalContext(**ms.context_kwargs(json.load(f)))


class ControllerNode:
    def __init__(self, generator: int | None = None, context_file: str | None = None,
                 controller_type: str | None = None, context=None):
        from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from std_msgs.msg import Float64MultiArray, String

        from .registry import controller_names, make_law
        self._SetParametersResult = SetParametersResult
        self._make_law = make_law
        gen = int(generator) if generator is not None else 0
        ns, name = ms.controller_node_name(gen) if gen else ("/", "controller")
        over = [p for p in [Parameter("generator", value=gen) if gen else None,
                            Parameter("context_file", value=context_file) if context_file else None,
                            Parameter("controller_type", value=controller_type) if controller_type else None] if p]
        self.node = node = Node(name, namespace=ns, context=context, parameter_overrides=over)
        node.declare_parameter("generator", 0)
        node.declare_parameter("context_file", "")
        node.declare_parameter("controller_type", "AVR", ParameterDescriptor(
            description="excitation law: " + ", ".join(controller_names())))
        self.gen = int(node.get_parameter("generator").value)
        if not 1 <= self.gen <= ms.N_GEN:
            raise SystemExit(f"controller node: parameter generator must be 1..{ms.N_GEN}, got {self.gen}")
        self.ctx = load_context(node.get_parameter("context_file").value)
        self.law_name = node.get_parameter("controller_type").value
        self.law = make_law(self.law_name, self.ctx)      # a bad start-up value is an error
        self.pub = node.create_publisher(Float64MultiArray, ms.excitation_topic(self.gen), ms.qos_stream())
        self.type_pub = node.create_publisher(String, ms.controller_type_topic(self.gen), ms.qos_latched())
        self.events = node.create_publisher(String, ms.EVENTS_TOPIC, ms.qos_events())
        # raw subscription: serialized bytes decoded by msgs_schema (same checks, no message objects)
        self.sub_est = node.create_subscription(Float64MultiArray, ms.estimate_topic(self.gen), self._on_est,
                                                ms.qos_stream(), raw=True)
        self.last_step = -1
        self.last_msg = None
        self.t = 0.0
        self.n_rejected = {"state_estimate": 0}
        self.n_switches = 0
        node.add_on_set_parameters_callback(self._on_set_parameters)
        self._publish_type(previous=None, reason="start")
        self._event("node_started", role="controller", gen=self.gen, controller=self.law_name,
                    imports_simulator="grid_sim_node" in sys.modules)

    # ------------------------------------------------------------------ reporting
    def _event(self, kind, **kw):
        self.events.publish(ms.encode_json(kind, max(self.last_step, 0), self.t,
                                           node=self.node.get_fully_qualified_name(), **kw))

    def _publish_type(self, previous, reason):
        self.type_pub.publish(ms.encode_json("controller_type", self.last_step + 1, self.t, gen=self.gen,
                                             controller=self.law_name, previous=previous, reason=reason,
                                             effective_step=self.last_step + 1))

    # ------------------------------------------------------------------ parameter service
    def _on_set_parameters(self, params):
        R = self._SetParametersResult
        for p in params:
            if p.name in ("generator", "context_file"):
                return R(successful=False, reason=f"{p.name} is fixed at start-up")
            if p.name != "controller_type":
                continue
            name = p.value
            if not isinstance(name, str):
                return R(successful=False, reason=f"controller_type must be a string, got {name!r}")
            if name == self.law_name:
                continue
            try:
                law = self._make_law(name, self.ctx)
            except Exception as e:          # UnknownControllerError or a law that cannot build
                reason = e.args[0] if e.args else repr(e)
                self.node.get_logger().warning(f"G{self.gen}: controller_type {name!r} rejected: {reason}")
                self._event("controller_rejected", gen=self.gen, requested=name, kept=self.law_name, reason=str(reason))
                return R(successful=False, reason=str(reason))
            previous, self.law, self.law_name = self.law_name, law, name
            self.n_switches += 1
            self.node.get_logger().info(f"G{self.gen}: controller {previous} -> {name} from step {self.last_step + 1}")
            self._publish_type(previous=previous, reason="parameter")
            self._event("controller_switch", gen=self.gen, controller=name, previous=previous,
                        effective_step=self.last_step + 1)
        return R(successful=True)

    # ------------------------------------------------------------------ data
    def _reject(self, which, topic, e):
        self.n_rejected[which] += 1
        self.node.get_logger().warning(f"rejected message on {topic}: {e}")
        self._event("rejected", topic=topic, reason=str(e), count=self.n_rejected[which])

    def _on_est(self, msg):
        try:
            d = ms.decode(ms.ESTIMATE, msg)
        except ms.SchemaError as e:
            return self._reject("state_estimate", ms.estimate_topic(self.gen), e)
        k = d["step"]
        if k <= self.last_step:
            if k == self.last_step and self.last_msg is not None:
                self.pub.publish(self.last_msg)   # a re-sent estimate: answer the retransmission
            return
        meas, est = ms.measurement(d), ms.estimate(d)
        self.t = meas.t
        cmd = self.law.step(meas, est)
        try:
            out = ms.encode_values_raw(ms.EXCITATION, ms.command_values(cmd, meas.t))
        except ms.SchemaError as e:      # the law produced NaN/inf: AVR for this step, say so
            self._event("command_invalid", gen=self.gen, controller=self.law_name, reason=str(e))
            from machine_models.signals import LocalCommand
            cmd = LocalCommand(step=k, mode="vss", value=0.0, law=self.law_name, fallback=True)
            out = ms.encode_values_raw(ms.EXCITATION, ms.command_values(cmd, meas.t))
        self.last_step, self.last_msg = k, out
        self.pub.publish(out)


def main(argv=None):
    from lyapgrid.launcher import host_main
    return host_main(["ctrl"], argv)


if __name__ == "__main__":
    sys.exit(main())
