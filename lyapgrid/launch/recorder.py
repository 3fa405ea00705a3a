"""The recorder: raw subscriptions on the graph's topics, written as they arrive into a bag sink.

The sink is a :class:`lyapgrid.bag_writer.BagWriter` (``add_connection``, ``write``, ``close``):
the serialized bytes a ``raw=True`` subscription delivers are exactly what rosbags would serialize,
so they go into the bag untouched.  The recorder also watches what it records: the last completed
step (``/grid/step_stats``), the simulated time (``/clock``), the events, and the simulator's
``finished`` event.  (One recorder per launcher today; the subscription side and the sink are
separate so a process can record what it already holds.)
"""
from __future__ import annotations

import importlib
import json
import time

import msgs_schema as ms


class Recorder:
    def __init__(self, node, sink, qos_for=ms.qos_recorder):
        self.node, self.sink, self.qos_for = node, sink, qos_for
        self.ts = sink.ts
        self.conns, self.subs, self.counts = {}, {}, {}
        self.last_step = -1
        self.last_t = 0.0
        self.finished = None
        self.events = []
        self.closed = False

    def add(self, topic: str, msgtype: str):
        if topic in self.subs:
            return
        pkg, _, name = msgtype.split("/")
        cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
        self.conns[topic] = self.sink.add_connection(topic, msgtype)
        self.counts[topic] = 0
        self.subs[topic] = self.node.create_subscription(cls, topic, lambda raw, t=topic: self._on(t, raw),
                                                         self.qos_for(topic), raw=True)

    def write_now(self, topic: str, msgtype: str, msg):
        """Serialize a rosbags message object and write it (for messages the launcher itself makes)."""
        if topic not in self.conns:
            self.add(topic, msgtype)
        self.sink.write(self.conns[topic], time.time_ns(), self.ts.serialize_cdr(msg, msgtype))

    def _on(self, topic, raw):
        if self.closed:
            return
        self.sink.write(self.conns[topic], time.time_ns(), raw)
        self.counts[topic] += 1
        try:
            if topic == ms.STEP_STATS_TOPIC:
                self.last_step = max(self.last_step, int(ms.unpack_raw(ms.STEP_STATS, raw)[0]))
            elif topic == ms.CLOCK_TOPIC:
                self.last_t = max(self.last_t, ms.clock_seconds(raw))
            elif topic == ms.EVENTS_TOPIC:
                d = json.loads(self.ts.deserialize_cdr(raw, ms.STRING_TYPE).data)
                self.events.append(d)
                if d.get("kind") == "finished":
                    self.finished = d
        except Exception:                       # a malformed message is recorded as it is, not interpreted
            pass

    def discover(self):
        """Subscribe to topics that appeared in the graph and have a type the typestore knows."""
        for topic, types in self.node.get_topic_names_and_types():
            if topic not in self.subs and len(types) == 1 and types[0] in self.ts.types:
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
