"""The launcher's part of the recording, and what it watches.

Every node process records what it publishes into its own bag part (:mod:`ros_runtime.recording`);
the launcher merges the parts into the run's bag at the end (:mod:`lyapgrid.bag_parts`).  So the
launcher no longer subscribes to every topic (that doubled the deliveries).  It keeps:

* watch subscriptions, not written: ``/grid/step_stats`` (the last completed step and its
  simulated time: progress, hooks) and ``/grid/events`` (the simulator's ``finished``);
* its own messages (``/run/control``, ``/run/metadata``, its events), written into its part by
  :class:`RecordingPublisher` through :meth:`put`;
* raw subscriptions, written, on the topics no node of ours publishes (``/rosout``,
  ``/parameter_events``, and whatever else appears in the graph with a known type).
"""
from __future__ import annotations

import importlib
import json
import time

import msgs_schema as ms

# the topics our node processes record themselves
def recorded_by_nodes(topic: str) -> bool:
    return (ms.schema_for_topic(topic) is not None or topic in (ms.EVENTS_TOPIC, ms.CLOCK_TOPIC)
            or topic.endswith("/controller_type") or topic in (ms.RUN_CONTROL_TOPIC, ms.RUN_METADATA_TOPIC))


class Recorder:
    def __init__(self, node, sink, qos_for=ms.qos_recorder):
        self.node, self.sink, self.qos_for = node, sink, qos_for
        self.ts = sink.ts
        self.conns, self.subs, self.counts = {}, {}, {}
        self.recorded_here: set = set()        # topics whose subscription writes (the others are watched)
        self.last_step = -1
        self.last_t = 0.0
        self.finished = None
        self.metadata = None                   # a follower: the leading host's /run/metadata (dict)
        self.stop = None                       # a follower: the leading host's stop (the run_control dict)
        self.events = []
        self.closed = False

    def _cls(self, msgtype):
        pkg, _, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{pkg}.msg"), name)

    def add(self, topic: str, msgtype: str):
        """Record ``topic`` here (a topic no node of ours publishes)."""
        if topic in self.subs:
            return
        self._conn(topic, msgtype)
        self.recorded_here.add(topic)
        self.subs[topic] = self.node.create_subscription(self._cls(msgtype), topic, lambda raw, t=topic: self._on(t, raw),
                                                         self.qos_for(topic), raw=True)

    def watch(self, topic: str, msgtype: str):
        """Subscribe to ``topic`` to follow the run, without writing it (the node processes do)."""
        if topic in self.subs:
            return
        self.subs[topic] = self.node.create_subscription(self._cls(msgtype), topic, lambda raw, t=topic: self._on(t, raw),
                                                         self.qos_for(topic), raw=True)

    def _conn(self, topic, msgtype):
        if topic not in self.conns:
            self.conns[topic] = self.sink.add_connection(topic, msgtype)
            self.counts[topic] = 0
        return self.conns[topic]

    def put(self, topic: str, msgtype: str, raw):
        """Write a message the launcher itself published (``ros_runtime.recording.RecordingPublisher``)."""
        if self.closed:
            return
        self.sink.write(self._conn(topic, msgtype), time.time_ns(), bytes(raw))
        self.counts[topic] += 1
        if topic == ms.EVENTS_TOPIC:
            self._interpret(topic, raw)

    def write_now(self, topic: str, msgtype: str, msg):
        """Serialize a rosbags message object and write it (for messages the launcher itself makes)."""
        self.put(topic, msgtype, self.ts.serialize_cdr(msg, msgtype))

    def _on(self, topic, raw):
        if self.closed:
            return
        if topic in self.recorded_here:
            self.sink.write(self.conns[topic], time.time_ns(), raw)
            self.counts[topic] += 1
        self._interpret(topic, raw)

    def _interpret(self, topic, raw):
        try:
            if topic == ms.STEP_STATS_TOPIC:
                v = ms.unpack_raw(ms.STEP_STATS, raw)
                step = int(v[0])
                if step > self.last_step:
                    self.last_step, self.last_t = step, float(v[1])
            elif topic == ms.CLOCK_TOPIC:
                self.last_t = max(self.last_t, ms.clock_seconds(raw))
            elif topic == ms.EVENTS_TOPIC:
                d = json.loads(self.ts.deserialize_cdr(bytes(raw), ms.STRING_TYPE).data)
                self.events.append(d)
                if d.get("kind") == "finished":
                    self.finished = d
            elif topic == ms.RUN_METADATA_TOPIC:
                d = json.loads(self.ts.deserialize_cdr(bytes(raw), ms.STRING_TYPE).data)
                if d.get("kind") == "run_metadata" and d.get("run_id"):
                    self.metadata = d
            elif topic == ms.RUN_CONTROL_TOPIC:
                d = json.loads(self.ts.deserialize_cdr(bytes(raw), ms.STRING_TYPE).data)
                if d.get("command") == "stop" and self.metadata is not None and d.get("run_id") == self.metadata["run_id"]:
                    self.stop = d
        except Exception:                       # a malformed message is recorded as it is, not interpreted
            pass

    def discover(self):
        """Record topics that appeared in the graph, that no node of ours records, with a known type."""
        for topic, types in self.node.get_topic_names_and_types():
            if (topic not in self.subs and not recorded_by_nodes(topic) and len(types) == 1
                    and types[0] in self.ts.types):
                try:
                    self.add(topic, types[0])
                except Exception:
                    pass

    @property
    def n_messages(self) -> int:
        return sum(self.counts.values())

    def close(self, custom: dict):
        self.closed = True
        self.sink.close(custom)
