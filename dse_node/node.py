"""ROS 2 node: one generator's state estimator.

Subscribes to its own ``/gNN/pmu`` only, runs the estimator core
(``dse_node.factory.make_estimator_for_context``, the same core the in-process loop uses) and
publishes ``/gNN/state_estimate``.  It never imports the simulator: its one piece of
configuration is its generator's context file (own machine data and pre-disturbance terminal
phasors, written by the launcher; see docs/ros_graph.md).

Parameters (each declared with a descriptor; read-only ones are refused by the parameter service):
``generator`` (1..n, the case's machine number, read-only), ``context_file`` (JSON, ``msgs_schema.context_record``, read-only),
``model`` (read-only: '' = the factory's default, 'sixth'; or 'third'; or a plugin estimator's name,
docs/plugins.md), passed to the factory; or
``model:=true``: no filter, the node subscribes to its own ``/gNN/true_state`` instead of
``/gNN/pmu`` and relays those plant states as its estimate (the true-state runs that must equal the
in-process loop, where controllers get the true states); ``tve_pct`` (0..100, the PMU's TVE class,
sets the filter's R; default 0.1; may be changed on a live node: the on-set callback validates it
and retunes the filter from the next frame, ``parameter_changed`` event); ``batch_group`` and
``batch_timeout_s`` (read-only, below); ``run_id`` (read-only).

Messages are taken and sent as serialized bytes (raw subscriptions, ``msgs_schema.decode_raw`` /
``encode_values_raw``): the same checks, without building Python message objects.

Lock-step protocol: a PMU frame for a step already processed is answered by re-publishing the
cached estimate (the simulator retransmits when an answer is missing), an older one is ignored.
Malformed frames are rejected, counted, reported on ``/grid/events``; the node keeps running.

Several DSE nodes in one process (grouped and compact layouts) share a :class:`BatchHost`: each
node keeps its own subscription, checks, counters, cache and publisher, and hands its valid
frames to the host, which steps all members' filters in one bank update once the step is
complete (``dse_node.group.DSEBatch``: same estimates as each node's own LocalUKF), or per
member when the step cannot complete (a newer step's frame arrived, or ``timeout_s`` passed).

Standalone: ``python -m dse_node.node --ros-args -p generator:=7 -p context_file:=g07.json``.
"""
from __future__ import annotations

import math
import sys
import time

import msgs_schema as ms

from .group import DSEBatch, Frame


def _make_estimator(ctx, model: str, tve_pct: float = 0.1):
    """(estimator, reason): the estimator core, or None and why there is none.

    ``tve_pct`` is the PMU's TVE class, which sets the filter's R (as the in-process closed loop does:
    the floor ``TVE_FLOOR_PCT`` keeps R positive for noise-free runs)."""
    try:
        from dse_node.factory import make_estimator_for_context
        from dse_node.tuning import TVE_FLOOR_PCT, DSETuning
    except ImportError as e:
        return None, f"no estimator core: dse_node.factory.make_estimator_for_context unavailable ({e})"
    tuning = DSETuning(tve_pct=max(float(tve_pct), TVE_FLOOR_PCT))
    try:
        return make_estimator_for_context(ctx, model=model or "sixth", tuning=tuning), ""
    except ValueError as e:         # a plugin estimator that cannot be built: no estimator, said so
        return None, str(e)


load_context = ms.load_context


def _process_batch(ctx, group: str, timeout_s: float) -> "BatchHost":
    """The BatchHost of ``group`` in this node's process (made by the first member; its summary is
    printed to the process log at shutdown)."""
    def make():
        b = BatchHost(timeout_s)
        if ctx.process is not None:
            ctx.process.on_shutdown(lambda: print(b.summary(), flush=True))
        return b
    if ctx.process is None:
        return make()
    return ctx.process.shared(("dse_batch", group), make)


class BatchHost:
    """The filters of the DSE nodes of one process, stepped together (``dse_node.group.DSEBatch``).

    A one-shot timer flushes a pending step when no frame of it has come for ``timeout_s`` (an
    inactivity timeout, restarted by each frame: the simulator's 16 publishes of one step take
    several ms under load), so no member waits for a lost or late frame of another for long."""

    def __init__(self, timeout_s: float):
        if not timeout_s > 0:
            raise ValueError(f"BatchHost: timeout_s must be > 0, got {timeout_s!r}")
        self.timeout_s = float(timeout_s)
        self.batch = DSEBatch()
        self.members = []
        self.timer = None
        self.n_timeouts = 0
        self.spread = []                    # per step: first frame in -> step flushed (s)
        self._t_first = None

    def join(self, dse) -> int:
        """Add a DSE node (its estimator becomes a member of the batch); returns its member index."""
        i = self.batch.add(dse.estimator)
        self.members.append(dse)
        if self.timer is None:
            self.timer = dse.node.create_timer(self.timeout_s, self._on_timeout, autostart=False)
        return i

    def offer(self, i, fr):
        now = time.perf_counter()
        before = self.batch.pending_step
        results = self.batch.offer(i, fr)
        if before is not None and self.batch.pending_step != before:
            self.spread.append(now - self._t_first)       # the step `before` was flushed
        if self.batch.pending_step is not None and self.batch.pending_step != before:
            self._t_first = now
        self._publish(results)
        if self.batch.waiting:
            self.timer.reset()              # (re)start the inactivity timeout
        elif not self.timer.is_canceled():
            self.timer.cancel()

    def _on_timeout(self):
        self.timer.cancel()
        if self.batch.waiting:
            self.n_timeouts += 1
            self.spread.append(time.perf_counter() - self._t_first)
            self._publish(self.batch.flush())

    def _publish(self, results):
        for j, est, fr in results:
            self.members[j].publish_estimate(est, fr.V, fr.I)

    def summary(self) -> str:
        b = self.batch
        sp = sorted(self.spread) or [float("nan")]
        return (f"DSE batch of {len(b)}: {b.n_batched} steps as one bank update, {b.n_single} member updates "
                f"alone, {b.n_incomplete} steps incomplete ({self.n_timeouts} by the {1e3 * self.timeout_s:g} ms "
                f"timeout), bank built {b.n_rebuilds}x; first frame to flush median "
                f"{1e3 * sp[len(sp) // 2]:.2f} ms, p99 {1e3 * sp[int(0.99 * (len(sp) - 1))]:.2f} ms")


class DSENode:
    """Wraps an rclpy Node (built lazily so the module imports without a ROS context).

    Built by the process host from a :class:`ros_runtime.NodeContext` (name, namespace, parameter
    values, the process); ``DSENode(generator=7, context_file=...)`` builds one outside a host.
    A non-empty ``batch_group`` parameter makes the estimating DSE nodes of one process that name
    the same group share one :class:`BatchHost` (a true-state relay has nothing to batch)."""

    def __init__(self, ctx=None, **parameters):
        from rcl_interfaces.msg import SetParametersResult
        from rclpy.node import Node
        from std_msgs.msg import Float64MultiArray, String

        from ros_runtime import declare
        from ros_runtime.host import NodeContext
        self._SetParametersResult = SetParametersResult
        ctx = ctx or NodeContext("dse_node", "dse", parameters=parameters)
        gen = int(ctx.parameters.get("generator") or 0)
        dns, dname = ms.dse_node_name(gen) if 1 <= gen <= ms.MAX_GEN else ("/", "dse")
        self.node = node = Node(ctx.name or dname, namespace=ctx.namespace or dns, context=ctx.context,
                                parameter_overrides=ctx.overrides())
        self.gen = declare(node, "generator", 0, f"the generator this node estimates (1..n of the case; its context file is that machine's)",
                           read_only=True, int_range=(0, ms.MAX_GEN))
        path = declare(node, "context_file", "", "this generator's context file (msgs_schema.context_record)",
                       read_only=True)
        self.model = declare(node, "model", "", "process model of the filter: sixth (default), third, or true "
                             "(no filter: relay /gNN/true_state)", read_only=True, constraints="'', sixth, third or true")
        tve = declare(node, "tve_pct", 0.1, "TVE class of the PMU (percent): sets the filter's measurement noise R; "
                      "a change applies from the next frame", float_range=(0.0, 100.0))
        group = declare(node, "batch_group", "", "DSE nodes of one process naming the same group share one "
                        "batched filter bank ('' = no batch)", read_only=True)
        timeout = declare(node, "batch_timeout_s", 0.05, "a batched step that is not complete is flushed when no "
                          "frame of it came for this long (s)", read_only=True, float_range=(1e-4, 10.0))
        self.run_id = declare(node, "run_id", "", "id of the run this node belongs to", read_only=True)
        stream_qos = declare(node, "stream_qos", "reliable", "QoS of its input and estimate streams: reliable or "
                             "best_effort (the run's setting)", read_only=True, constraints="reliable or best_effort")
        if not 1 <= self.gen <= ms.MAX_GEN:
            raise SystemExit(f"dse node: parameter generator must be a machine number 1..{ms.MAX_GEN}, got {self.gen}")
        if stream_qos not in ms.STREAM_QOS:
            raise SystemExit(f"dse node G{self.gen}: stream_qos must be reliable or best_effort, got {stream_qos!r}")
        from dse_node.factory import estimator_names
        if self.model not in ("", "true") + estimator_names():
            raise SystemExit(f"dse node G{self.gen}: model must be one of sixth, third, true or a plugin estimator "
                             f"({', '.join(estimator_names())}), got {self.model!r}")
        self.ctx = ms.load_context(path)
        if self.ctx.gen != self.gen:
            raise SystemExit(f"dse node G{self.gen}: context file is for G{self.ctx.gen}")
        self.relay = self.model == "true"
        if self.relay:
            self.estimator, self.no_estimator_reason = None, ""
            self.in_topic, self.in_schema = ms.true_state_topic(self.gen), ms.TRUE_STATE
        else:
            self.estimator, self.no_estimator_reason = _make_estimator(self.ctx, self.model, float(tve))
            self.in_topic, self.in_schema = ms.pmu_topic(self.gen), ms.PMU
        self.pub = ctx.publisher(node, Float64MultiArray, ms.estimate_topic(self.gen), ms.qos_generator_stream(stream_qos))
        self.events = ctx.publisher(node, String, ms.EVENTS_TOPIC, ms.qos_events())
        self.node_ctx, self._array_cls = ctx, Float64MultiArray
        self.sub = node.create_subscription(Float64MultiArray, self.in_topic, self._on_pmu,
                                            ms.qos_generator_stream(stream_qos), raw=True)
        self.last_step = -1
        self.last_msg = None
        self.n_rejected = 0
        self.n_stale = 0
        self.n_processed = 0
        self.t = 0.0
        self.batch, self.member = None, None
        from dse_node.ukf import LocalUKF
        if group and isinstance(self.estimator, LocalUKF):      # a plugin estimator runs on its own
            batch = _process_batch(ctx, group, timeout)
            self.batch, self.member = batch, batch.join(self)
        node.add_on_set_parameters_callback(self._on_set_parameters)
        if self.estimator is None and not self.relay:
            node.get_logger().error(f"G{self.gen}: {self.no_estimator_reason}; publishing valid=0 estimates")
        self._event("node_started", role="dse", gen=self.gen, estimator="true-state relay" if self.relay else type(self.estimator).__name__,
                    model=self.model or 'default', no_estimator=self.no_estimator_reason,
                    batched=self.batch is not None,
                    imports_simulator="grid_sim_node" in sys.modules)

    # ------------------------------------------------------------------ parameter service
    def _on_set_parameters(self, params):
        """Live changes: ``tve_pct`` retunes the filter's R from the next frame (validated, logged, an
        event); the other parameters are read-only (rclpy refuses them before this is called)."""
        R = self._SetParametersResult
        for p in params:
            if p.name != "tve_pct":
                continue
            v = p.value
            if self.relay:
                return R(successful=False, reason=f"G{self.gen} relays true states (model true): there is no filter "
                                                  "whose R tve_pct could set")
            if self.estimator is None:
                return R(successful=False, reason=f"G{self.gen} has no estimator ({self.no_estimator_reason})")
            if not callable(getattr(self.estimator, "retune", None)) or not hasattr(self.estimator, "tuning"):
                return R(successful=False, reason=f"G{self.gen}: estimator {self.model} has no retune(tuning)")
            if not (isinstance(v, float) and math.isfinite(v) and v >= 0):
                return R(successful=False, reason=f"tve_pct must be a finite number >= 0, got {v!r}")
            from dataclasses import replace
            from dse_node.tuning import TVE_FLOOR_PCT
            old = self.estimator.tuning.tve_pct
            tuning = replace(self.estimator.tuning, tve_pct=max(v, TVE_FLOOR_PCT))
            try:
                if self.batch is not None:
                    self.batch.batch.retune(self.member, tuning)
                else:
                    self.estimator.retune(tuning)
            except ValueError as e:
                return R(successful=False, reason=str(e))
            self.node.get_logger().info(f"G{self.gen}: tve_pct {old:g} -> {v:g} % from step {self.last_step + 1}")
            self._event("parameter_changed", gen=self.gen, name="tve_pct", value=v, previous=old,
                        effective_step=self.last_step + 1)
        return R(successful=True)

    def _event(self, kind, **kw):
        self.events.publish(ms.encode_json(kind, max(self.last_step, 0), self.t,
                                           node=self.node.get_fully_qualified_name(), **kw))

    def _on_pmu(self, msg):
        try:
            if self.relay:       # the true states and the frame's phasors, relayed as the estimate
                est, meas = ms.decode_estimate(msg, ms.TRUE_STATE)
            else:
                meas = ms.decode_pmu(msg)
        except ms.SchemaError as e:
            self.n_rejected += 1
            self.node_ctx.record_received(self.in_topic, self._array_cls, msg)
            self.node.get_logger().warning(f"rejected frame on {self.in_topic}: {e}")
            self._event("rejected", topic=self.in_topic, reason=str(e), count=self.n_rejected)
            return
        k = meas.step
        if k <= self.last_step:
            if k == self.last_step and self.last_msg is not None:
                self.pub.publish(self.last_msg)   # answer a retransmission
            else:
                self.n_stale += 1
            return
        if self.relay:
            return self.publish_estimate(est, meas.V, meas.I)
        if self.batch is not None:
            self.batch.offer(self.member, Frame(k, meas.t, meas.V, meas.I, meas.efd, meas.efd_start))
            return
        if self.estimator is not None:
            est = self.estimator.update(meas, efd=meas.efd, efd_start=meas.efd_start if k == self.last_step + 1 else None)
            return self.publish_estimate(est, meas.V, meas.I)
        self._publish_values({"step": k, "t": meas.t, "x": [0.0] * len(ms.SIXTH_STATES), "valid": 0.0, "has_Tm": 0.0,
                              "Tm": 0.0, "V_re": meas.V.real, "V_im": meas.V.imag, "I_re": meas.I.real,
                              "I_im": meas.I.imag})

    def publish_estimate(self, est, V: complex, I: complex):
        """Publish the estimator's answer to this node's frame ``est.step`` (phasors V, I) and cache it."""
        self._publish_values(ms.estimate_values(est, V, I))

    def _publish_values(self, vals):
        k = vals["step"]
        self.t = vals["t"]
        try:
            out = ms.encode_values_raw(ms.ESTIMATE, vals)
        except ms.SchemaError as e:      # a diverged estimate (NaN): say so, never publish NaN
            self._event("estimate_invalid", gen=self.gen, reason=str(e))
            vals.update(x=[0.0] * len(ms.SIXTH_STATES), valid=0.0, has_Tm=0.0, Tm=0.0)
            out = ms.encode_values_raw(ms.ESTIMATE, vals)
        self.last_step, self.last_msg = k, out
        self.n_processed += 1
        self.pub.publish(out)


EXECUTABLES = {"dse": DSENode}


def main(argv=None):
    from ros_runtime import run_standalone
    return run_standalone("dse_node", "dse", argv)


if __name__ == "__main__":
    sys.exit(main())
