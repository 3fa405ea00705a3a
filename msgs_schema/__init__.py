"""The one contract between the nodes, the recorder and the analysis (see docs/ros_graph.md).

* Topic names: one namespace per generator (``/g07/pmu``, ``/g07/state_estimate``,
  ``/g07/excitation``, ``/g07/controller_type``), grid-wide monitoring (``/grid/...``), run
  control and metadata (``/run/...``) and ``/clock``.
* Field order of every ``std_msgs/Float64MultiArray``: an :class:`ArraySchema` per kind.  The
  message's layout has exactly one dimension whose label names the kind, the layout version and
  the fields (``"pmu/v2:step,t,V_re,V_im,I_re,I_im,efd,efd_start"``); its size is the array length.
  Every message starts with ``step`` (exchange step number) and ``t`` (simulated time, s).
* JSON ``std_msgs/String`` messages (events, controller type, run metadata) carry ``step`` and
  ``t`` too (see :func:`encode_json`).
* QoS profiles.
* encode / decode functions that validate kind, layout version, length and finiteness and raise
  :class:`SchemaError` with a one-line reason.  ``decode`` is duck-typed: it accepts rclpy
  messages and the message objects rosbags deserializes from a bag.

Nothing here imports the simulator.  This module imports rclpy message types lazily, so the
bag reader can use it without a ROS context.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, fields as dc_fields

import numpy as np

from machine_models import SIXTH_STATES

N_GEN = 16
N_BUS = 68
# Plant state rows recorded on /grid/plant_state (Plant.state_rows without the dummy coil).
PLANT_STATE_ROWS = ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q", "Vr", "Tm", "Psv", "ps1", "ps2", "ps3")

MODES = ("vss", "efd", "pss")          # excitation.mode code = index
# excitation.law code = index; 0 = a law this table does not know (name in the node's log/events)
LAW_CODES = ("?", "AVR", "PSS", "LYP1", "LYP2", "LYPF1", "LYPF2")


class SchemaError(ValueError):
    """A message does not follow msgs_schema; the text is a one-line reason."""


# ---------------------------------------------------------------------------- topic names
def gen_ns(gen: int) -> str:
    g = int(gen)
    if not 1 <= g <= N_GEN:
        raise SchemaError(f"no generator {gen}: generators are 1..{N_GEN}")
    return f"/g{g:02d}"


def pmu_topic(gen):
    return f"{gen_ns(gen)}/pmu"


def estimate_topic(gen):
    return f"{gen_ns(gen)}/state_estimate"


def excitation_topic(gen):
    return f"{gen_ns(gen)}/excitation"


def controller_type_topic(gen):
    return f"{gen_ns(gen)}/controller_type"


def true_state_topic(gen):
    """True plant states of one generator (published only in ``states="true"`` runs; its DSE node
    relays them as the estimate, so controllers see exactly what the in-process loop gives them)."""
    return f"{gen_ns(gen)}/true_state"


BUS_PHASORS_TOPIC = "/grid/bus_phasors"
PLANT_STATE_TOPIC = "/grid/plant_state"
APPLIED_TOPIC = "/grid/applied_excitation"
STEP_STATS_TOPIC = "/grid/step_stats"
EVENTS_TOPIC = "/grid/events"
CLOCK_TOPIC = "/clock"
RUN_CONTROL_TOPIC = "/run/control"
RUN_METADATA_TOPIC = "/run/metadata"

# node names (namespace, name)
SIM_NODE = ("/grid", "sim")
RECORDER_NODE = ("/run", "recorder")


def dse_node_name(gen):
    return (gen_ns(gen), "dse")


def controller_node_name(gen):
    return (gen_ns(gen), "controller")


def generator_topics(gen) -> dict:
    return {"pmu": pmu_topic(gen), "state_estimate": estimate_topic(gen),
            "excitation": excitation_topic(gen), "controller_type": controller_type_topic(gen),
            "true_state": true_state_topic(gen)}


# ---------------------------------------------------------------------------- array schemas
_SLICES: dict = {}


@dataclass(frozen=True)
class ArraySchema:
    kind: str
    version: int
    fields: tuple          # ((name, length), ...)

    @property
    def size(self) -> int:
        return sum(n for _, n in self.fields)

    @property
    def label(self) -> str:
        return f"{self.kind}/v{self.version}:" + ",".join(n for n, _ in self.fields)

    @property
    def slices(self) -> dict:
        c = _SLICES.get(self)
        if c is None:
            c, k = {}, 0
            for name, n in self.fields:
                c[name] = slice(k, k + n)
                k += n
            _SLICES[self] = c
        return c

    def field_names(self):
        return tuple(n for n, _ in self.fields)


def _hdr(*rest):
    return (("step", 1), ("t", 1)) + tuple(rest)


# v2 adds efd_start: the field voltage at the start of the interval that ends at this frame, just
# after the previous command took effect (a Vss or direct-Efd command steps Efd at the frame instant,
# so the previous frame's efd is not what the machine saw; dse_node LocalUKF.update(efd_start=)).
PMU = ArraySchema("pmu", 2, _hdr(("V_re", 1), ("V_im", 1), ("I_re", 1), ("I_im", 1), ("efd", 1), ("efd_start", 1)))
# v2 (estimate and true state) carries the PMU phasors of the frame the states belong to: a controller
# needs both its frame and its estimate, and one message per step instead of two saves a delivery
# per generator and step (the controller subscribes to its estimate only).
_PHASORS = (("V_re", 1), ("V_im", 1), ("I_re", 1), ("I_im", 1))
ESTIMATE = ArraySchema("state_estimate", 2, _hdr(("x", len(SIXTH_STATES)), ("valid", 1), ("has_Tm", 1), ("Tm", 1),
                                                 *_PHASORS))
TRUE_STATE = ArraySchema("true_state", 2, _hdr(("x", len(SIXTH_STATES)), ("valid", 1), ("has_Tm", 1), ("Tm", 1),
                                               *_PHASORS))
EXCITATION = ArraySchema("excitation", 1, _hdr(("mode", 1), ("value", 1), ("law", 1), ("fallback", 1)))
BUS_PHASORS = ArraySchema("bus_phasors", 1, _hdr(("V_re", N_BUS), ("V_im", N_BUS)))
PLANT_STATE = ArraySchema("plant_state", 1, _hdr(("X", len(PLANT_STATE_ROWS) * N_GEN)))
APPLIED = ArraySchema("applied_excitation", 1, _hdr(("vss", N_GEN), ("efd_direct", N_GEN), ("efd_cmd", N_GEN),
                                                   ("pss_on", N_GEN), ("fallback", N_GEN), ("efd", N_GEN),
                                                   ("cmd_law", N_GEN)))
STEP_STATS = ArraySchema("step_stats", 1, _hdr(("wall", 1), ("roundtrip", 1), ("n_late", 1), ("n_missing", 1),
                                               ("n_fallback", 1), ("n_rejected", 1), ("n_retransmit", 1)))

SCHEMAS = {s.kind: s for s in (PMU, ESTIMATE, TRUE_STATE, EXCITATION, BUS_PHASORS, PLANT_STATE, APPLIED, STEP_STATS)}
LAYOUT_VERSIONS = {k: s.version for k, s in SCHEMAS.items()}
JSON_VERSION = 1


def schema_for_topic(topic: str) -> ArraySchema | None:
    """The array schema a Float64MultiArray topic carries (None: not an array topic of ours)."""
    tail = topic.rsplit("/", 1)[-1]
    if topic.startswith("/g") and tail in ("pmu", "state_estimate", "excitation", "true_state"):
        return SCHEMAS[tail]
    return {BUS_PHASORS_TOPIC: BUS_PHASORS, PLANT_STATE_TOPIC: PLANT_STATE, APPLIED_TOPIC: APPLIED,
            STEP_STATS_TOPIC: STEP_STATS}.get(topic)


ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
STRING_TYPE = "std_msgs/msg/String"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"


def all_topics(n_gen: int = N_GEN) -> dict:
    """Every topic of the graph -> ROS type name (what the recorder records)."""
    out = {}
    for g in range(1, n_gen + 1):
        out[pmu_topic(g)] = ARRAY_TYPE
        out[estimate_topic(g)] = ARRAY_TYPE
        out[excitation_topic(g)] = ARRAY_TYPE
        out[controller_type_topic(g)] = STRING_TYPE
        out[true_state_topic(g)] = ARRAY_TYPE
    for t in (BUS_PHASORS_TOPIC, PLANT_STATE_TOPIC, APPLIED_TOPIC, STEP_STATS_TOPIC):
        out[t] = ARRAY_TYPE
    out[EVENTS_TOPIC] = STRING_TYPE
    out[RUN_CONTROL_TOPIC] = STRING_TYPE
    out[RUN_METADATA_TOPIC] = STRING_TYPE
    out[CLOCK_TOPIC] = CLOCK_TYPE
    return out


LATCHED_TOPICS = frozenset([RUN_CONTROL_TOPIC, RUN_METADATA_TOPIC] +
                           [controller_type_topic(g) for g in range(1, N_GEN + 1)])


# ---------------------------------------------------------------------------- encode / decode
def _float64_multiarray():
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    return Float64MultiArray, MultiArrayDimension


def pack(schema: ArraySchema, values: dict) -> np.ndarray:
    """Flat float64 array in the schema's field order; validates lengths and finiteness."""
    out = np.empty(schema.size)
    for name, sl in schema.slices.items():
        if name not in values:
            raise SchemaError(f"{schema.kind}: field '{name}' missing")
        v = np.asarray(values[name], dtype=float).reshape(-1)
        if v.size != sl.stop - sl.start:
            raise SchemaError(f"{schema.kind}: field '{name}' has {v.size} values, layout wants {sl.stop - sl.start}")
        out[sl] = v
    extra = set(values) - set(schema.field_names())
    if extra:
        raise SchemaError(f"{schema.kind}: unknown field(s) {', '.join(sorted(extra))}")
    _check_values(schema, out)
    return out


def encode(schema: ArraySchema, values: dict):
    """A std_msgs/Float64MultiArray carrying ``values`` (dict field -> number or array)."""
    arr = pack(schema, values)
    F, D = _float64_multiarray()
    msg = F()
    msg.layout.dim = [D(label=schema.label, size=schema.size, stride=schema.size)]
    msg.layout.data_offset = 0
    msg.data = arr.tolist()
    return msg


def _check_values(schema: ArraySchema, arr: np.ndarray):
    if not np.isfinite(arr).all():
        bad = [n for n, sl in schema.slices.items() if not np.all(np.isfinite(arr[sl]))]
        raise SchemaError(f"{schema.kind}: non-finite value in field(s) {', '.join(bad)}")
    step = arr[0]
    if step < 0 or step != math.floor(step) or step > 2 ** 53:
        raise SchemaError(f"{schema.kind}: step must be a non-negative integer, got {step!r}")
    if schema is EXCITATION:
        m, law = arr[schema.slices["mode"]][0], arr[schema.slices["law"]][0]
        if m not in (0.0, 1.0, 2.0):
            raise SchemaError(f"excitation: mode code {m!r} not in 0 (vss), 1 (efd), 2 (pss)")
        if not (0 <= law < len(LAW_CODES) and law == int(law)):
            raise SchemaError(f"excitation: law code {law!r} not in 0..{len(LAW_CODES) - 1}")


def parse_label(label: str):
    """(kind, version, field names) from a layout label; SchemaError if it is not ours."""
    head, sep, names = label.partition(":")
    kind, sep2, ver = head.rpartition("/v")
    if not sep or not sep2 or not ver.isdigit():
        raise SchemaError(f"layout label {label[:60]!r} is not a msgs_schema label (kind/vN:fields)")
    return kind, int(ver), tuple(names.split(","))


def _validate(schema: ArraySchema, dims, data_offset, arr) -> np.ndarray:
    """Shared checks of a received array: ``dims`` [(label, size)], ``data_offset``, flat ``arr``."""
    if len(dims) != 1:
        raise SchemaError(f"{schema.kind}: layout must have exactly 1 labelled dim, got {len(dims)}")
    label, size = dims[0]
    if label != schema.label:
        kind, ver, names = parse_label(label)
        if kind != schema.kind:
            raise SchemaError(f"expected a '{schema.kind}' message, got layout '{kind}'")
        if ver != schema.version:
            raise SchemaError(f"{schema.kind}: layout version {ver} is unknown; this code reads version {schema.version}")
        raise SchemaError(f"{schema.kind} v{ver}: field list {','.join(names)[:80]!r} differs from the schema's")
    if int(data_offset) != 0:
        raise SchemaError(f"{schema.kind}: data_offset must be 0, got {data_offset}")
    if arr.size != schema.size or int(size) != schema.size:
        raise SchemaError(f"{schema.kind}: {arr.size} values (dim size {size}), layout v{schema.version} "
                          f"wants {schema.size}")
    _check_values(schema, arr)
    return arr


def unpack(schema: ArraySchema, msg) -> np.ndarray:
    """Validated flat array of a Float64MultiArray-like message (rclpy or rosbags object)."""
    dims = [(d.label, d.size) for d in msg.layout.dim]
    arr = np.asarray(msg.data, dtype=float).reshape(-1)
    return _validate(schema, dims, msg.layout.data_offset, arr)


# ---------------------------------------------------------------------------- raw CDR (fast path)
# The nodes publish and subscribe serialized bytes: a Float64MultiArray in CDR is a constant
# prefix per schema (encapsulation header, the one labelled dim, data_offset, sequence length)
# followed by the float64 values.  Encoding is prefix + bytes; decoding parses the layout with
# struct (so a message from any ROS publisher, padding bytes and all, is read correctly) and
# applies the same checks as :func:`unpack`.  The bytes are identical to what rclpy's and
# rosbags' serializers produce for the same message (tests/test_ros_graph.py checks this).
import struct as _struct  # noqa: E402

_PREFIX: dict = {}


def _prefix(schema: ArraySchema) -> bytes:
    p = _PREFIX.get(schema)
    if p is None:
        lab = schema.label.encode() + b"\0"
        b = bytearray(b"\x00\x01\x00\x00")                       # CDR little endian
        b += _struct.pack("<II", 1, len(lab)) + lab
        b += b"\0" * (-(len(b) - 4) % 4)
        b += _struct.pack("<IIII", schema.size, schema.size, 0, schema.size)
        b += b"\0" * (-(len(b) - 4) % 8)
        p = _PREFIX[schema] = bytes(b)
    return p


def encode_raw(schema: ArraySchema, arr) -> bytes:
    """Serialized Float64MultiArray of a flat array already in schema order (validated)."""
    a = np.ascontiguousarray(arr, dtype="<f8").reshape(-1)
    if a.size != schema.size:
        raise SchemaError(f"{schema.kind}: {a.size} values, layout wants {schema.size}")
    _check_values(schema, a)
    return _prefix(schema) + a.tobytes()


def encode_rows_raw(schema: ArraySchema, A) -> list:
    """One serialized message per row of ``A`` (rows in schema order), validated at once."""
    A = np.ascontiguousarray(A, dtype="<f8")
    if A.ndim != 2 or A.shape[1] != schema.size:
        raise SchemaError(f"{schema.kind}: rows of {A.shape[-1]} values, layout wants {schema.size}")
    for row in A:
        _check_values(schema, row)
    p = _prefix(schema)
    return [p + row.tobytes() for row in A]


def encode_values_raw(schema: ArraySchema, values: dict) -> bytes:
    """:func:`encode` as serialized bytes (a publisher's ``publish`` takes them as they are)."""
    return _prefix(schema) + pack(schema, values).astype("<f8").tobytes()


def parse_cdr_array(raw: bytes):
    """(dims [(label, size)], data_offset, float64 array) of a serialized Float64MultiArray."""
    try:
        if len(raw) < 16 or raw[0] != 0 or raw[1] not in (0, 1):
            raise SchemaError(f"not a CDR message (header {bytes(raw[:4]).hex()})")
        e = "<" if raw[1] == 1 else ">"
        u32 = _struct.Struct(e + "I").unpack_from
        pos = 4
        (nd,) = u32(raw, pos)
        pos += 4
        if nd > 16:
            raise SchemaError(f"layout claims {nd} dims")
        dims = []
        for _ in range(nd):
            (n,) = u32(raw, pos)
            pos += 4
            if n > 4096 or pos + n > len(raw):
                raise SchemaError("layout label runs past the message")
            label = bytes(raw[pos:pos + n]).rstrip(b"\0").decode("utf-8", "replace")
            pos += n
            pos += -(pos - 4) % 4
            size, _stride = _struct.unpack_from(e + "II", raw, pos)
            pos += 8
            dims.append((label, size))
        off, count = _struct.unpack_from(e + "II", raw, pos)
        pos += 8
        if count:
            pos += -(pos - 4) % 8
        if pos + 8 * count > len(raw):
            raise SchemaError(f"data sequence of {count} values runs past the message")
        arr = np.frombuffer(raw, dtype=e + "f8", count=count, offset=pos).astype(float)
    except _struct.error as err:
        raise SchemaError(f"truncated CDR message ({err})") from None
    return dims, off, arr


def unpack_raw(schema: ArraySchema, raw: bytes) -> np.ndarray:
    """Validated flat array of a serialized message (what a ``raw=True`` subscription gets)."""
    p = _prefix(schema)
    if len(raw) == len(p) + 8 * schema.size and raw[:len(p)] == p:     # our own encoding: one compare
        arr = np.frombuffer(raw, dtype="<f8", offset=len(p)).astype(float)
        _check_values(schema, arr)
        return arr
    dims, off, arr = parse_cdr_array(raw)
    return _validate(schema, dims, off, arr)


def as_dict(schema: ArraySchema, arr: np.ndarray) -> dict:
    out = {}
    for name, sl in schema.slices.items():
        v = arr[sl]
        out[name] = float(v[0]) if v.size == 1 and name not in ("x", "X") else v.copy()
    out["step"] = int(out["step"])
    return out


def decode_raw(schema: ArraySchema, raw: bytes) -> dict:
    return as_dict(schema, unpack_raw(schema, raw))


def decode(schema: ArraySchema, msg) -> dict:
    """Dict field -> float (length-1 fields; step as int) or numpy array.  ``msg`` may also be
    the serialized bytes of a raw subscription."""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        return decode_raw(schema, bytes(msg))
    return as_dict(schema, unpack(schema, msg))


# ---------------------------------------------------------------------------- JSON strings
def encode_json(kind: str, step: int, t: float, **payload):
    """A std_msgs/String with one JSON object: {"kind", "v", "step", "t", ...payload}."""
    from std_msgs.msg import String
    d = {"kind": kind, "v": JSON_VERSION, "step": int(step), "t": float(t), **payload}
    return String(data=json.dumps(d, default=jsonable))


def decode_json(msg, kind: str | None = None) -> dict:
    try:
        d = json.loads(msg.data)
    except (ValueError, TypeError) as e:
        raise SchemaError(f"string message is not JSON: {e}") from None
    if not isinstance(d, dict) or "step" not in d or "t" not in d or "kind" not in d:
        raise SchemaError("string message lacks kind/step/t")
    if d.get("v") != JSON_VERSION:
        raise SchemaError(f"JSON message version {d.get('v')!r} is unknown; this code reads {JSON_VERSION}")
    if kind is not None and d["kind"] != kind:
        raise SchemaError(f"expected a '{kind}' message, got '{d['kind']}'")
    return d


def jsonable(o):
    """``json.dumps(..., default=jsonable)``: numpy arrays and scalars, complex as [re, im].  The one
    converter of the project (messages, the command line's --json, the studies' JSON files)."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, complex):
        return [o.real, o.imag]
    raise TypeError(f"not JSON serializable: {type(o)}")


# ---------------------------------------------------------------------------- typed helpers
def pmu_values(step, t, V: complex, I: complex, efd: float, efd_start: float | None = None) -> dict:
    """One PMU frame; ``efd_start`` defaults to ``efd`` (no command step over the interval)."""
    return {"step": step, "t": t, "V_re": V.real, "V_im": V.imag, "I_re": I.real, "I_im": I.imag, "efd": efd,
            "efd_start": efd if efd_start is None else efd_start}


def measurement(d: dict):
    from machine_models.signals import LocalMeasurement
    return LocalMeasurement(step=d["step"], t=d["t"], V=complex(d["V_re"], d["V_im"]), I=complex(d["I_re"], d["I_im"]))


def estimate_values(est, V: complex, I: complex) -> dict:
    """An estimate message's fields: the estimate ``est`` and the phasors V, I of the frame it is computed from."""
    x = np.asarray(est.x, dtype=float).reshape(-1)
    return {"step": est.step, "t": est.t, "x": x, "valid": 1.0 if est.valid else 0.0,
            "has_Tm": 0.0 if est.Tm is None else 1.0, "Tm": 0.0 if est.Tm is None else float(est.Tm),
            "V_re": V.real, "V_im": V.imag, "I_re": I.real, "I_im": I.imag}


def estimate(d: dict):
    from machine_models.signals import LocalEstimate
    return LocalEstimate(step=d["step"], t=d["t"], x=np.asarray(d["x"], dtype=float), valid=bool(d["valid"]),
                         Tm=d["Tm"] if d["has_Tm"] else None)


def law_code(name: str) -> int:
    return LAW_CODES.index(name) if name in LAW_CODES else 0


def command_values(cmd, t: float) -> dict:
    if cmd.mode not in MODES:
        raise SchemaError(f"excitation: mode {cmd.mode!r} not in {MODES}")
    return {"step": cmd.step, "t": t, "mode": MODES.index(cmd.mode), "value": cmd.value,
            "law": law_code(cmd.law), "fallback": 1.0 if cmd.fallback else 0.0}


def command(d: dict):
    from machine_models.signals import LocalCommand
    return LocalCommand(step=d["step"], mode=MODES[int(d["mode"])], value=d["value"],
                        law=LAW_CODES[int(d["law"])], fallback=bool(d["fallback"]))


# ---------------------------------------------------------------------------- QoS
def qos_stream(depth: int = 100):
    """Lock-step data streams: reliable, volatile, keep-last ``depth``."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def qos_latched(depth: int = 10):
    """Run control, metadata and controller type: reliable, transient-local (late joiners get it)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def qos_events():
    """/grid/events: reliable, transient-local, keep-last 1000 (a node's start-up events reach the
    recorder even when they are published before the recorder's subscription is matched)."""
    return qos_latched(depth=1000)


def qos_recorder(topic: str):
    """What the recorder subscribes with (compatible with every publisher of the graph)."""
    if topic == EVENTS_TOPIC:
        return qos_events()
    return qos_latched(depth=100) if topic in LATCHED_TOPICS else qos_stream(depth=1000)


# ---------------------------------------------------------------------------- local context files
def context_record(ctx) -> dict:
    """JSON-able record of a LocalContext (one generator's own data) for a node's context file.

    Floats round-trip exactly through JSON (repr), so a node rebuilds the very same context the
    in-process loop uses.
    """
    def dc(o):
        return None if o is None else {f.name: getattr(o, f.name) for f in dc_fields(o)}
    return {"version": 1, "gen": int(ctx.gen), "Ts": float(ctx.Ts), "V0": [ctx.V0.real, ctx.V0.imag],
            "I0": [ctx.I0.real, ctx.I0.imag], "machine": dc(ctx.machine), "exciter": dc(ctx.exciter),
            "pss": dc(ctx.pss)}


def context_kwargs(rec: dict) -> dict:
    """LocalContext keyword arguments from :func:`context_record` output."""
    from machine_models import MachineParams, PSSParams, ST1AParams
    if rec.get("version") != 1:
        raise SchemaError(f"context file version {rec.get('version')!r} is unknown; this code reads 1")
    return dict(gen=int(rec["gen"]), machine=MachineParams(**rec["machine"]), exciter=ST1AParams(**rec["exciter"]),
                Ts=float(rec["Ts"]), V0=complex(*rec["V0"]), I0=complex(*rec["I0"]),
                pss=None if rec["pss"] is None else PSSParams(**rec["pss"]))


__all__ = [n for n in dir() if not n.startswith("_")]
