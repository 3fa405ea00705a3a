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

Several DSE nodes in one process (grouped and compact layouts) share a :class:`BatchHost`: each
node keeps its own subscription, checks, counters, cache and publisher, and hands its valid
frames to the host, which steps all members' filters in one bank update once the step is
complete (``dse_node.group.DSEBatch``: same estimates as each node's own LocalUKF), or per
member when the step cannot complete (a newer step's frame arrived, or ``timeout_s`` passed).

Standalone: ``python -m dse_node.node --ros-args -p generator:=7 -p context_file:=g07.json``.
"""
from __future__ import annotations

import json
import sys
import time

import msgs_schema as ms

from .group import DSEBatch, Frame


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

    ``batch``: a :class:`BatchHost` shared with the other DSE nodes of this process (estimating
    nodes only; a true-state relay has nothing to batch)."""

    def __init__(self, generator: int | None = None, context_file: str | None = None, model: str | None = None,
                 context=None, tve_pct: float | None = None, batch: BatchHost | None = None):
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
        self.batch, self.member = None, None
        if batch is not None and self.estimator is not None:
            self.batch, self.member = batch, batch.join(self)
        if self.estimator is None and not self.relay:
            node.get_logger().error(f"G{self.gen}: {self.no_estimator_reason}; publishing valid=0 estimates")
        self._event("node_started", role="dse", gen=self.gen, estimator="true-state relay" if self.relay else type(self.estimator).__name__,
                    model=self.model or 'default', no_estimator=self.no_estimator_reason,
                    batched=self.batch is not None,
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
        if self.batch is not None:
            self.batch.offer(self.member, Frame(k, d["t"], complex(d["V_re"], d["V_im"]), complex(d["I_re"], d["I_im"]),
                                                d["efd"], d["efd_start"]))
            return
        if self.relay:
            vals = {f: d[f] for f in ms.ESTIMATE.field_names()}
        elif self.estimator is not None:
            meas = ms.measurement(d)
            est = self.estimator.update(meas, efd=d["efd"], efd_start=d["efd_start"] if k == self.last_step + 1 else None)
            return self.publish_estimate(est, meas.V, meas.I)
        else:
            vals = {"step": k, "t": d["t"], "x": [0.0] * len(ms.SIXTH_STATES), "valid": 0.0, "has_Tm": 0.0, "Tm": 0.0,
                    **{f: d[f] for f in ("V_re", "V_im", "I_re", "I_im")}}
        self._publish_values(vals)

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


def main(argv=None):
    from lyapgrid.launcher import host_main
    return host_main(["dse"], argv)


if __name__ == "__main__":
    sys.exit(main())
