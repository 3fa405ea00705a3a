"""Read a run recorded by ``lyapgrid launch`` back into numpy arrays, by field name (msgs_schema).

    from lyapgrid.bag_reader import read_bag
    b = read_bag("bags/run1")              # the run folder or its bag/ folder
    b.metadata["scenario"], b.metadata["seed"], b.metadata["code_version"]
    p = b.pmu(7)                           # {"step": (n,), "t": (n,), "V_re": (n,), ...}
    s = b.plant_state()                    # {"step", "t", "X": (n, 12, 16)}, rows PLANT_STATE_ROWS
    b.excitation(7)["law"]                 # law code per step (msgs_schema.LAW_CODES)
    b.events                               # JSON events (fallbacks, switches, rejections, plant events)
    b.rejected                             # messages in the bag that fail the schema: (topic, reason)

Robustness: a bag whose recorder died (no metadata.yaml) is read straight from its sqlite3 file
(the recorder commits every second); a run cut short gives shorter arrays; repeated steps
(retransmissions) keep the first copy; messages that fail the schema are skipped and listed in
``rejected``.  A bag recorded with a layout version this code does not know is refused with a
one-line :class:`BagError`.
"""
from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np

import msgs_schema as ms


class BagError(ValueError):
    """The bag cannot be read by this code; one-line reason."""


def _typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def _bag_dir(path: Path) -> Path:
    """The bag folder of a run folder, a bag folder, or a file inside the bag (bag.db3, metadata.yaml)."""
    path = Path(path)
    if path.is_file() and path.suffix in (".db3", ".mcap", ".yaml"):
        return path.parent
    if (path / "bag").is_dir():
        return path / "bag"
    return path


def iter_raw(bag: Path):
    """(topic, msgtype, timestamp, raw CDR bytes) in timestamp order; tolerant of a missing metadata.yaml."""
    if (bag / "metadata.yaml").exists():
        from rosbags.rosbag2 import Reader
        with Reader(bag) as r:
            for conn, ts, raw in r.messages():
                yield conn.topic, conn.msgtype, ts, raw
        return
    dbs = sorted(bag.glob("*.db3"))
    if not dbs:
        raise BagError(f"{bag}: no metadata.yaml and no .db3 file: not a readable bag")
    for db in dbs:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            topics = {i: (n, t) for i, n, t in con.execute("SELECT id, name, type FROM topics")}
            for tid, ts, data in con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY timestamp"):
                n, t = topics[tid]
                yield n, t, ts, bytes(data)
        except sqlite3.DatabaseError as e:
            raise BagError(f"{db}: unreadable sqlite3 bag ({e})") from None
        finally:
            con.close()


class RunBag:
    def __init__(self, path):
        self.path = Path(path)
        self.bag = _bag_dir(self.path)
        if not self.bag.exists():
            raise BagError(f"{self.path}: no such bag")
        self.complete_metadata = (self.bag / "metadata.yaml").exists()
        ts = _typestore()
        self.metadata: dict = {}
        self.events: list = []
        self.controller_types: list = []
        self.rejected: list = []
        self.counts: dict = {}
        self._rows: dict = {}          # topic -> {step: array}
        self.other: dict = {}          # topic -> list of (timestamp, message)
        bad_version: dict = {}
        for topic, msgtype, stamp, raw in iter_raw(self.bag):
            self.counts[topic] = self.counts.get(topic, 0) + 1
            try:
                msg = ts.deserialize_cdr(raw, msgtype)
            except Exception as e:
                self.rejected.append((topic, f"cannot deserialize {msgtype}: {e}"))
                continue
            if msgtype == ms.ARRAY_TYPE:
                sch = ms.schema_for_topic(topic)
                if sch is None:
                    self.other.setdefault(topic, []).append((stamp, msg))
                    continue
                try:
                    arr = ms.unpack(sch, msg)
                except ms.SchemaError as e:
                    self.rejected.append((topic, str(e)))
                    if "layout version" in str(e):
                        bad_version[topic] = str(e)
                    continue
                self._rows.setdefault(topic, {}).setdefault(int(arr[0]), arr)   # first copy of a step
            elif msgtype == ms.STRING_TYPE:
                try:
                    d = json.loads(msg.data)
                except ValueError:
                    self.rejected.append((topic, "string message is not JSON"))
                    continue
                if topic == ms.RUN_METADATA_TOPIC:
                    self.metadata = d
                elif topic == ms.EVENTS_TOPIC:
                    self.events.append(d)
                elif topic.endswith("/controller_type"):
                    self.controller_types.append(d)
                else:
                    self.other.setdefault(topic, []).append((stamp, d))
            else:
                self.other.setdefault(topic, []).append((stamp, msg))
        self._check_versions(bad_version)

    def _check_versions(self, bad_version):
        lv = self.metadata.get("layout_versions")
        if lv is None and not self.metadata:
            lv = {}
        for kind, v in (lv or {}).items():
            if kind in ms.LAYOUT_VERSIONS and v != ms.LAYOUT_VERSIONS[kind]:
                raise BagError(f"{self.bag}: recorded with {kind} layout v{v}; this reader knows "
                               f"v{ms.LAYOUT_VERSIONS[kind]} (use the code version {self.metadata.get('code_version', '?')})")
            if kind not in ms.LAYOUT_VERSIONS:
                raise BagError(f"{self.bag}: recorded with unknown layout kind {kind!r} (v{v})")
        if self.metadata.get("json_version", ms.JSON_VERSION) != ms.JSON_VERSION:
            raise BagError(f"{self.bag}: JSON message version {self.metadata['json_version']} unknown; "
                           f"this reader knows {ms.JSON_VERSION}")
        for topic, why in bad_version.items():
            if topic not in self._rows:          # nothing readable on it at all: the whole topic is foreign
                raise BagError(f"{self.bag}: {topic}: {why}")

    # ---------------------------------------------------------------- arrays
    def topic_arrays(self, topic: str) -> dict:
        """Field name -> array over the recorded steps (sorted by step; one row per step)."""
        sch = ms.schema_for_topic(topic)
        if sch is None:
            raise BagError(f"{topic} is not an array topic of msgs_schema")
        rows = self._rows.get(topic, {})
        steps = sorted(rows)
        A = np.array([rows[s] for s in steps]).reshape(len(steps), sch.size)
        out = {}
        for name, sl in sch.slices.items():
            v = A[:, sl]
            out[name] = v[:, 0] if sl.stop - sl.start == 1 and name not in ("x", "X") else v
        out["step"] = out["step"].astype(int)
        return out

    def pmu(self, gen):
        return self.topic_arrays(ms.pmu_topic(gen))

    def estimate(self, gen):
        return self.topic_arrays(ms.estimate_topic(gen))

    def excitation(self, gen):
        return self.topic_arrays(ms.excitation_topic(gen))

    def bus_phasors(self):
        return self.topic_arrays(ms.BUS_PHASORS_TOPIC)

    def applied(self):
        return self.topic_arrays(ms.APPLIED_TOPIC)

    def step_stats(self):
        return self.topic_arrays(ms.STEP_STATS_TOPIC)

    def plant_state(self):
        d = self.topic_arrays(ms.PLANT_STATE_TOPIC)
        d["X"] = d["X"].reshape(len(d["step"]), len(ms.PLANT_STATE_ROWS), ms.N_GEN)
        d["rows"] = ms.PLANT_STATE_ROWS
        return d

    @property
    def finished(self) -> bool:
        return any(e.get("kind") == "finished" for e in self.events)

    def events_of(self, kind):
        return [e for e in self.events if e.get("kind") == kind]

    def summary(self) -> dict:
        st = self._rows.get(ms.PLANT_STATE_TOPIC, {})
        return {"bag": str(self.bag), "metadata_yaml": self.complete_metadata, "finished": self.finished,
                "steps": len(st), "messages": sum(self.counts.values()), "rejected": len(self.rejected),
                "events": len(self.events)}


def read_bag(path) -> RunBag:
    return RunBag(path)
