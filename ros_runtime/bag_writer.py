"""A rosbag2 bag, written with rosbags, that stays readable when its writer is killed.

rosbags writes ``metadata.yaml`` (and, for MCAP, the file's summary and footer) only when the bag
is closed, and its MCAP writer keeps the current chunk (up to 1 MiB) in memory: a recorder killed
by SIGKILL left a bag no reader opens.  :class:`BagWriter` adds a checkpoint, every
``checkpoint_s`` (1 s) of writing:

* sqlite3: the open transaction is committed (the writer's connection never spills uncommitted
  pages into the file, ``PRAGMA cache_spill=OFF``, so the file always holds the last commit);
* MCAP: the pending chunk is written out with its message indexes, followed by a provisional
  DataEnd + Footer (no summary: readers scan the data section, which the MCAP format allows); the
  next write truncates that footer away and goes on;
* both: ``metadata.yaml`` is rewritten (atomically) with the connections and counts so far and
  ``custom_data`` ``lyapgrid.status: recording``.

So whatever kills the writer, the plain ``rosbags.rosbag2.Reader`` opens the bag with everything up
to the last checkpoint (at most ``checkpoint_s`` of messages lost, none after a normal close),
unless the kill lands inside a checkpoint's few writes; ``lyapgrid bag repair``
(:mod:`lyapgrid.bag_repair`) then recovers every complete record and finishes the bag.
Message timestamps are kept non-decreasing (a summary-less MCAP is read in file order).
"""
from __future__ import annotations

import json
import os
import struct
import time
from pathlib import Path

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter

STORAGES = ("mcap", "sqlite3")
STATUS_KEY = "lyapgrid.status"
RECORDING = "recording"
MCAP_MAGIC = b"\x89MCAP0\r\n"


class _DurableMcapWriter(McapWriter):
    """rosbags' MCAP storage whose file always ends in a footer: after every chunk written out (a
    checkpoint, or the chunk reaching rosbags' 1 MiB) a provisional DataEnd + Footer follows it, and
    the next chunk (or the final summary) overwrites them."""

    _footer_at: int | None = None
    _closing = False

    def _drop_footer(self):
        if self._footer_at is not None:
            self.bio.seek(self._footer_at)
            self.bio.truncate()
            self._footer_at = None

    def _write_footer(self):
        self._footer_at = self.bio.tell()
        # DataEnd (crc 0: not computed), Footer (summary_start 0: no summary section), magic
        self.bio.write(b"\x0f" + struct.pack("<QI", 4, 0))
        self.bio.write(b"\x02" + struct.pack("<QQQI", 20, 0, 0, 0) + MCAP_MAGIC)
        self.bio.flush()

    def close_chunk(self):
        self._drop_footer()
        super().close_chunk()
        if not self._closing:
            self._write_footer()

    def close(self, version, metadata):
        self._closing = True
        self._drop_footer()
        super().close(version, metadata)

    def checkpoint(self):
        if self.chunk.bio.tell():
            self.close_chunk()
        elif self._footer_at is None:
            self._write_footer()


class _Writer(Writer):
    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: _DurableMcapWriter}


class BagWriter:
    """One bag: ``add_connection``, ``write``, ``checkpoint`` (also called by ``write`` every
    ``checkpoint_s``), ``close``.  ``custom`` is written into ``custom_data`` at every checkpoint and
    at the close."""

    def __init__(self, path, storage: str = "mcap", checkpoint_s: float = 1.0):
        from rosbags.typesys import Stores, get_typestore
        if storage not in STORAGES:
            raise ValueError(f"unknown bag storage {storage!r}; choose {' or '.join(STORAGES)}")
        self.path = Path(path)
        self.storage = storage
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        self.writer = _Writer(self.path, version=9,
                              storage_plugin={"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage])
        self.writer.open()
        conn = getattr(self.writer.storage, "conn", None)
        if conn is not None:                         # sqlite3: the file holds exactly the last commit
            conn.execute("PRAGMA cache_spill=OFF")
        self.custom: dict = {}
        self.checkpoint_s = float(checkpoint_s)
        self._last_checkpoint = time.monotonic()
        self._last_stamp = 0
        self.n_checkpoints = 0
        self._meta_dirty = False
        self.closed = False
        self.checkpoint()                            # a readable (empty) bag from the first moment

    def add_connection(self, topic: str, msgtype: str):
        c = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        self._meta_dirty = True                       # metadata.yaml must list it before its messages reach the file
        return c

    def write(self, conn, stamp_ns: int, raw: bytes):
        if self._meta_dirty:
            self._write_metadata({**self.custom, STATUS_KEY: RECORDING})
        stamp = max(int(stamp_ns), self._last_stamp)
        self._last_stamp = stamp
        self.writer.write(conn, stamp, raw)
        now = time.monotonic()
        if now - self._last_checkpoint >= self.checkpoint_s:
            self.checkpoint()

    def checkpoint(self):
        """Make everything written so far readable by a plain rosbag2 reader (see module docstring)."""
        st = self.writer.storage
        conn = getattr(st, "conn", None)
        if conn is not None:
            conn.commit()
        if hasattr(st, "checkpoint"):
            st.checkpoint()
        self._write_metadata({**self.custom, STATUS_KEY: RECORDING})
        self._last_checkpoint = time.monotonic()
        self.n_checkpoints += 1

    def _write_metadata(self, custom: dict):
        """metadata.yaml as rosbag2 (version 9) lays it out, with the counts so far.  Written as JSON,
        which is YAML: fast enough to rewrite every second."""
        from rosbags.rosbag2.metadata import dump_qos_v9
        w = self.writer
        count = sum(w.counts.values())
        start = w.min_timestamp if count else 0
        duration = max(0, w.max_timestamp - w.min_timestamp) if count else 0
        name = w.storage.path.name
        info = {"version": w.version, "storage_identifier": self.storage, "relative_file_paths": [name],
                "duration": {"nanoseconds": duration}, "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": count,
                "topics_with_message_count": [
                    {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                        "serialization_format": c.ext.serialization_format,
                                        "offered_qos_profiles": dump_qos_v9(c.ext.offered_qos_profiles),
                                        "type_description_hash": c.digest},
                     "message_count": w.counts[c.id]} for c in w.connections],
                "compression_format": "", "compression_mode": "",
                "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": start},
                           "duration": {"nanoseconds": duration}, "message_count": count}],
                "custom_data": {k: str(v) for k, v in custom.items()} or None, "ros_distro": "rosbags"}
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(json.dumps({"rosbag2_bagfile_information": info}, indent=1))
        os.replace(tmp, self.path / "metadata.yaml")
        self._meta_dirty = False

    def close(self, custom: dict | None = None):
        """Close the bag: rosbags writes the final metadata.yaml (and the MCAP summary and footer)."""
        if self.closed:
            return
        self.closed = True
        for k, v in {**self.custom, **(custom or {})}.items():
            self.writer.set_custom_data(k, str(v))
        self.writer.close()
