"""Read a run recorded by ``lyapgrid launch`` back into numpy arrays, by field name (msgs_schema).

    from lyapgrid.bag_reader import read_bag
    b = read_bag("bags/run1")              # the run folder or its bag/ folder
    b.metadata["scenario"], b.metadata["seed"], b.metadata["code_version"]
    p = b.pmu(7)                           # {"step": (n,), "t": (n,), "V_re": (n,), ...}
    s = b.plant_state()                    # {"step", "t", "X": (K, rows, n_gen), "rows"}: the run's plant_state_rows
    b.excitation(7)["law"]                 # law code per step (msgs_schema.LAW_CODES)
    b.events                               # JSON events (fallbacks, switches, rejections, plant events)
    b.rejected                             # messages in the bag that fail the schema: (topic, reason)

Robustness: a bag whose recorder died is read as far as it goes: one the plain rosbags reader
opens (the recorder checkpoints every second, :mod:`lyapgrid.bag_writer`) through it, one it cannot
open (no ``metadata.yaml``, an MCAP file cut off inside a record) through the tolerant scan of
:mod:`lyapgrid.bag_repair` (``lyapgrid bag repair`` finishes such a bag for good); a run cut short
gives shorter arrays; repeated steps (retransmissions) keep the first copy; messages that fail the
schema are skipped and listed in ``rejected``.  A bag recorded with a layout version this code does
not know is refused with a one-line :class:`BagError`.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import msgs_schema as ms


_ANY_LAW_CODE = 2 ** 31       # unpack's range for law codes while the bag's own list is not known yet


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
    if (path / "parts").is_dir():             # a run whose parts were never merged (a killed launcher)
        return path / "parts"
    return path


def _plain_reader(bag: Path):
    """An open rosbags Reader of ``bag``, or None if the plain reader cannot open it."""
    if not (bag / "metadata.yaml").exists():
        return None
    from rosbags.rosbag2 import Reader
    try:
        r = Reader(bag)
        r.open()
        return r
    except Exception:
        return None


def iter_raw(bag: Path):
    """(topic, msgtype, timestamp, raw CDR bytes) in timestamp order: through the plain rosbags reader,
    or, for a bag it cannot open (see the module docstring), through the tolerant scan."""
    from lyapgrid.bag_parts import is_parts, iter_parts
    from lyapgrid.bag_repair import RepairError, iter_raw_tolerant
    if is_parts(bag):
        yield from iter_parts(bag)
        return
    r = _plain_reader(bag)
    if r is not None:
        try:
            for conn, ts, raw in r.messages():
                yield conn.topic, conn.msgtype, ts, raw
        finally:
            r.close()
        return
    if not any(bag.glob("*.db3")) and not any(bag.glob("*.mcap")):
        raise BagError(f"{bag}: no .mcap or .db3 file: not a readable bag")
    try:
        yield from iter_raw_tolerant(bag)
    except RepairError as e:
        raise BagError(str(e)) from None


class RunBag:
    def __init__(self, path):
        self.path = Path(path)
        self.bag = _bag_dir(self.path)
        if not self.bag.exists():
            raise BagError(f"{self.path}: no such bag")
        self.complete_metadata = (self.bag / "metadata.yaml").exists()
        from lyapgrid.bag_repair import RepairError, inspect
        try:
            self.state = inspect(self.bag)
        except RepairError as e:
            raise BagError(str(e)) from None
        self.closed = self.state.closed            # the writer (or bag repair) finished it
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
                sch = self._schema(topic, len(msg.data))
                if sch is None:
                    self.other.setdefault(topic, []).append((stamp, msg))
                    continue
                try:       # law codes: checked below against the codes the bag recorded (plugins)
                    arr = ms.unpack(sch, msg, n_law_codes=_ANY_LAW_CODE)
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
        self._check_law_codes()

    def _schema(self, topic, size=None):
        """The schema of ``topic``; the grid-wide kinds sized by the run's case (``n_gen`` / ``n_bus`` in the
        metadata; a bag without them, or a message before the metadata, by the message's own size)."""
        m = self.metadata
        rows = m.get("plant_state_rows")
        return ms.schema_for_topic(topic, size=size, n_gen=m.get("n_gen"), n_bus=m.get("n_bus"),
                                   n_rows=len(rows) if rows and m.get("n_gen") else None)

    def _check_law_codes(self):
        """Excitation law codes within the codes the bag recorded (``metadata['law_codes']``: a bag made with a
        plugin law reads anywhere; ``law_names`` maps them), or this process's codes for a bag without them."""
        codes = self.metadata.get("law_codes") or list(ms.law_codes())
        self.law_names = tuple(codes)
        i = ms.EXCITATION.slices["law"].start
        for topic, rows in self._rows.items():
            if ms.schema_for_topic(topic) is not ms.EXCITATION:
                continue
            for step in [k for k, a in rows.items() if not a[i] < len(codes)]:
                self.rejected.append((topic, f"excitation: law code {rows[step][i]!r} not in 0..{len(codes) - 1}"))
                del rows[step]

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
        rows = self._rows.get(topic, {})
        steps = sorted(rows)
        sch = self._schema(topic, rows[steps[0]].size if steps else None)
        if sch is None:
            raise BagError(f"{topic} is not an array topic of msgs_schema")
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
        rows = tuple(self.metadata.get("plant_state_rows") or ms.PLANT_STATE_ROWS)   # the run's plant (docs/ros_graph.md)
        if d["X"].shape[1] % len(rows):
            raise BagError(f"{self.bag}: plant_state has {d['X'].shape[1]} values per step, not a multiple of its "
                           f"{len(rows)} state rows")
        d["X"] = d["X"].reshape(len(d["step"]), len(rows), d["X"].shape[1] // len(rows))
        d["rows"] = rows
        return d

    @property
    def finished(self) -> bool:
        return any(e.get("kind") == "finished" for e in self.events)

    def events_of(self, kind):
        return [e for e in self.events if e.get("kind") == kind]

    def summary(self) -> dict:
        st = self._rows.get(ms.PLANT_STATE_TOPIC, {})
        return {"bag": str(self.bag), "metadata_yaml": self.complete_metadata, "closed": self.closed,
                "finished": self.finished,
                "steps": len(st), "messages": sum(self.counts.values()), "rejected": len(self.rejected),
                "events": len(self.events)}


def read_bag(path) -> RunBag:
    return RunBag(path)
