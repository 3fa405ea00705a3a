"""Recording where the messages already are: one bag part per process, written by a writer thread.

A central recorder that subscribes to every topic doubles the DDS deliveries (about half of them
went to it) and wakes its process for each one.  Instead each process records what it publishes:
the nodes create their publishers through :meth:`ros_runtime.host.NodeContext.publisher`, which,
when the process manifest has a ``record`` entry, returns a :class:`RecordingPublisher`: it
publishes as usual and hands the serialized bytes it already holds (the nodes publish bytes) to the
process's :class:`PartRecorder`, whose thread writes them into the process's own bag part
(``RUN/parts/NAME``, a :class:`ros_runtime.bag_writer.BagWriter`: durable, checkpointed every second).
A node that rejects a received message records that message too (it is the only process that holds
it: a foreign publisher's bad message reaches the bag as before).  The launcher merges the parts
into the run's one bag at the end (:mod:`lyapgrid.bag_parts`).

No extra subscription, no extra wake-up of the executor: the writer thread blocks on its queue.
"""
from __future__ import annotations

import queue
import threading
import time

BATCH_S = 0.02       # the writer thread's pause between batches


def msgtype_of(cls) -> str:
    """'std_msgs/msg/Float64MultiArray' of a generated rclpy message class."""
    return f"{cls.__module__.split('.')[0]}/msg/{cls.__name__}"


class PartRecorder:
    """``put(topic, msgtype, raw)`` from any thread; the writer thread adds connections and writes;
    ``close(custom)`` drains the queue and closes the part."""

    def __init__(self, path, storage: str = "mcap", checkpoint_s: float = 1.0):
        from .bag_writer import BagWriter
        self.writer = BagWriter(path, storage=storage, checkpoint_s=checkpoint_s)
        self.checkpoint_s = checkpoint_s
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.conns: dict = {}
        self.n_messages = 0
        self.error: str | None = None
        self._closed = False
        self.thread = threading.Thread(target=self._loop, name="bag-part-writer", daemon=True)
        self.thread.start()

    def put(self, topic: str, msgtype: str, raw: bytes, stamp_ns: int | None = None):
        if not self._closed:
            self.q.put((topic, msgtype, time.time_ns() if stamp_ns is None else stamp_ns, bytes(raw)))

    def _loop(self):
        """Writes in batches: after a batch the thread sleeps ``BATCH_S`` and then takes everything
        queued meanwhile, so a busy process wakes its writer about 50 times a second instead of once
        per message (each wake-up also wants the GIL the executor's thread is using)."""
        w = self.writer
        dirty = False
        while True:
            try:
                batch = [self.q.get(timeout=self.checkpoint_s)]
            except queue.Empty:                 # idle: make what was written readable
                if dirty:
                    w.checkpoint()
                    dirty = False
                continue
            while True:
                try:
                    batch.append(self.q.get_nowait())
                except queue.Empty:
                    break
            for item in batch:
                if item is None:                # close(): everything before it is written
                    return
                self._write(w, item)
                dirty = True
            time.sleep(BATCH_S)

    def _write(self, w, item):
        topic, msgtype, stamp, raw = item
        try:
            key = (topic, msgtype)
            c = self.conns.get(key)
            if c is None:
                c = self.conns[key] = w.add_connection(topic, msgtype)
            w.write(c, stamp, raw)
            self.n_messages += 1
        except Exception as e:              # a part that cannot be written must not stop the node
            if self.error is None:
                self.error = f"{topic}: {e}"
                print(f"ros_runtime: bag part: {self.error}", flush=True)

    def close(self, custom: dict | None = None):
        if self._closed:
            return
        self._closed = True
        self.q.put(None)
        self.thread.join(timeout=30)
        self.writer.close(dict(custom or {}))


class RecordingPublisher:
    """A publisher that also hands what it publishes to a :class:`PartRecorder` (same interface as
    the rclpy publisher it wraps)."""

    def __init__(self, pub, recorder: PartRecorder, topic: str, msgtype: str):
        self._pub, self._rec, self._topic, self._type = pub, recorder, topic, msgtype

    def publish(self, msg):
        self._pub.publish(msg)
        if isinstance(msg, (bytes, bytearray, memoryview)):
            raw = msg
        else:
            from rclpy.serialization import serialize_message
            raw = serialize_message(msg)
        self._rec.put(self._topic, self._type, raw)

    def __getattr__(self, name):
        return getattr(self._pub, name)
