"""ROS 2 node: one generator's excitation controller.

Subscribes to its own ``/gNN/state_estimate`` only: the estimate message carries the PMU phasors
of the frame it was computed from (``state_estimate/v2``), so on estimate k the node runs
``law.step(meas, est)`` (the law from ``registry.make_law``, the same core the in-process loop
uses) and publishes ``/gNN/excitation`` for step k.  Never imports the simulator.

Parameters (declared with descriptors): ``generator`` (1..n, the case's machine number, read-only), ``context_file`` (own machine
data and V0/I0, see docs/ros_graph.md; read-only), ``run_id`` (read-only: ``lyapgrid set-controller``
checks it, so a swap reaches only the run it names) and ``controller_type`` (AVR, PSS, LYP1, ...
whatever ``registry.controller_names()`` lists).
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


load_context = ms.load_context


class ControllerNode:
    """Built by the process host from a :class:`ros_runtime.NodeContext`, or
    ``ControllerNode(generator=7, context_file=..., controller_type="PSS")`` outside a host."""

    def __init__(self, ctx=None, **parameters):
        from rcl_interfaces.msg import SetParametersResult
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray, String

        from ros_runtime import declare
        from ros_runtime.host import NodeContext

        from .registry import controller_names, make_law
        self._SetParametersResult = SetParametersResult
        self._make_law = make_law
        ctx = ctx or NodeContext("lyap_controller_node", "controller", parameters=parameters)
        gen = int(ctx.parameters.get("generator") or 0)
        dns, dname = ms.controller_node_name(gen) if 1 <= gen <= ms.MAX_GEN else ("/", "controller")
        self.node = node = Node(ctx.name or dname, namespace=ctx.namespace or dns, context=ctx.context,
                                parameter_overrides=ctx.overrides())
        self.gen = declare(node, "generator", 0, f"the generator this node controls (1..n of the case; its context file is that machine's)",
                           read_only=True, int_range=(0, ms.MAX_GEN))
        path = declare(node, "context_file", "", "this generator's context file (msgs_schema.context_record)",
                       read_only=True)
        self.law_name = declare(node, "controller_type", "AVR", "excitation law; may be changed on a live node "
                                "(the new law computes from the next step)",
                                constraints="one of " + ", ".join(controller_names()))
        self.run_id = declare(node, "run_id", "", "id of the run this node belongs to", read_only=True)
        stream_qos = declare(node, "stream_qos", "reliable", "QoS of its estimate and excitation streams: reliable "
                             "or best_effort (the run's setting)", read_only=True, constraints="reliable or best_effort")
        if not 1 <= self.gen <= ms.MAX_GEN:
            raise SystemExit(f"controller node: parameter generator must be a machine number 1..{ms.MAX_GEN}, got {self.gen}")
        if stream_qos not in ms.STREAM_QOS:
            raise SystemExit(f"controller node G{self.gen}: stream_qos must be reliable or best_effort, "
                             f"got {stream_qos!r}")
        self.ctx = load_context(path)
        self.law = self._contained(make_law(self.law_name, self.ctx))      # a bad start-up value is an error
        self.pub = ctx.publisher(node, Float64MultiArray, ms.excitation_topic(self.gen), ms.qos_generator_stream(stream_qos))
        self.type_pub = ctx.publisher(node, String, ms.controller_type_topic(self.gen), ms.qos_latched())
        self.events = ctx.publisher(node, String, ms.EVENTS_TOPIC, ms.qos_events())
        self.node_ctx, self._array_cls = ctx, Float64MultiArray
        # raw subscription: serialized bytes decoded by msgs_schema (same checks, no message objects)
        self.sub_est = node.create_subscription(Float64MultiArray, ms.estimate_topic(self.gen), self._on_est,
                                                ms.qos_generator_stream(stream_qos), raw=True)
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

    def _contained(self, law):
        """A plugin law (``contain.ContainedLaw``) reports its first failure through the node's logger and as a
        ``plugin_error`` event on /grid/events (recorded in the bag); the generator gets its AVR for that step."""
        if hasattr(law, "plugin") and hasattr(law, "error_summary"):
            def report(text, law=law):
                self.node.get_logger().error(text)
                first = law.errors[0] if law.errors else (self.last_step + 1, text)
                self._event("plugin_error", gen=self.gen, controller=law.name, package=law.plugin.package,
                            reason=first[1], first_step=first[0])
            law.report = report
        return law

    # ------------------------------------------------------------------ parameter service
    def _on_set_parameters(self, params):
        R = self._SetParametersResult
        for p in params:
            if p.name != "controller_type":     # the others are read-only (refused by rclpy before this)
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
            previous, self.law, self.law_name = self.law_name, self._contained(law), name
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
            est, meas = ms.decode_estimate(msg)
        except ms.SchemaError as e:
            self.node_ctx.record_received(ms.estimate_topic(self.gen), self._array_cls, msg)
            return self._reject("state_estimate", ms.estimate_topic(self.gen), e)
        k = est.step
        if k <= self.last_step:
            if k == self.last_step and self.last_msg is not None:
                self.pub.publish(self.last_msg)   # a re-sent estimate: answer the retransmission
            return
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


EXECUTABLES = {"controller": ControllerNode}


def main(argv=None):
    from ros_runtime import run_standalone
    return run_standalone("lyap_controller_node", "controller", argv)


if __name__ == "__main__":
    sys.exit(main())
