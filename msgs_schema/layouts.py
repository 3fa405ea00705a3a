"""Field order of every ``std_msgs/Float64MultiArray`` of the graph: one :class:`ArraySchema` per kind.

The message's layout has exactly one dimension whose label names the kind, the layout version and
the fields (``"pmu/v2:step,t,V_re,V_im,I_re,I_im,efd,efd_start"``); its size is the array length.
Every message starts with ``step`` (exchange step number) and ``t`` (simulated time, s).

:func:`pack` / :func:`unpack` validate kind, layout version, length and finiteness (and the
excitation mode and law codes) and raise :class:`SchemaError` with a one-line reason.  ``unpack`` is
duck-typed: it accepts rclpy messages and the message objects rosbags deserializes from a bag.
The serialized (CDR) form of the same arrays is in :mod:`msgs_schema.cdr`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from machine_models import SIXTH_STATES

from .errors import SchemaError
from .topics import (APPLIED_TOPIC, BUS_PHASORS_TOPIC, N_BUS, N_GEN, PLANT_STATE_TOPIC, STEP_STATS_TOPIC)

# Plant state rows recorded on /grid/plant_state (Plant.state_rows without the dummy coil).
PLANT_STATE_ROWS = ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q", "Vr", "Tm", "Psv", "ps1", "ps2", "ps3")

MODES = ("vss", "efd", "pss")          # excitation.mode code = index

_LAW_CODES: tuple | None = None


def law_codes() -> tuple:
    """excitation.law code = index: 0 = a law this code does not know, then the laws in the order
    of ``lyap_controller_node.registry.LAWS`` (the one list of laws; recorded in every bag's
    metadata as ``law_codes``)."""
    global _LAW_CODES
    if _LAW_CODES is None:
        from lyap_controller_node.registry import controller_names
        _LAW_CODES = ("?",) + tuple(controller_names())
    return _LAW_CODES


def law_code(name: str) -> int:
    codes = law_codes()
    return codes.index(name) if name in codes else 0


def __getattr__(name):                # msgs_schema.LAW_CODES, computed on first use
    if name == "LAW_CODES":
        return law_codes()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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


def grid_schemas(n_gen: int = N_GEN, n_bus: int = N_BUS, n_rows: int = len(PLANT_STATE_ROWS)) -> dict:
    """The grid-wide kinds sized for a case of ``n_gen`` machines and ``n_bus`` buses whose plant has
    ``n_rows`` state rows per machine (12 on the 68-bus system; a case with regulator lags adds ``Va``,
    one with x''d != x''q the dummy coil ``Edc``: the run metadata's ``plant_state_rows``): kind ->
    ArraySchema (the same label for every size; the dim size says how many values)."""
    key = (int(n_gen), int(n_bus), int(n_rows))
    s = _GRID.get(key)
    if s is None:
        g, b, r = key
        s = _GRID[key] = {
            "bus_phasors": ArraySchema("bus_phasors", 1, _hdr(("V_re", b), ("V_im", b))),
            "plant_state": ArraySchema("plant_state", 1, _hdr(("X", r * g))),
            "applied_excitation": ArraySchema("applied_excitation", 1, _hdr(
                ("vss", g), ("efd_direct", g), ("efd_cmd", g), ("pss_on", g), ("fallback", g), ("efd", g),
                ("cmd_law", g)))}
    return s


_GRID: dict = {}

_DEFAULT_GRID = grid_schemas()          # the 68-bus system's sizes (16 machines, 68 buses)
BUS_PHASORS = _DEFAULT_GRID["bus_phasors"]
PLANT_STATE = _DEFAULT_GRID["plant_state"]
APPLIED = _DEFAULT_GRID["applied_excitation"]
STEP_STATS = ArraySchema("step_stats", 1, _hdr(("wall", 1), ("roundtrip", 1), ("n_late", 1), ("n_missing", 1),
                                               ("n_fallback", 1), ("n_rejected", 1), ("n_retransmit", 1)))

SCHEMAS = {s.kind: s for s in (PMU, ESTIMATE, TRUE_STATE, EXCITATION, BUS_PHASORS, PLANT_STATE, APPLIED, STEP_STATS)}
LAYOUT_VERSIONS = {k: s.version for k, s in SCHEMAS.items()}


_GRID_TOPICS = {BUS_PHASORS_TOPIC: "bus_phasors", PLANT_STATE_TOPIC: "plant_state", APPLIED_TOPIC: "applied_excitation"}


def schema_for_topic(topic: str, size: int | None = None, n_gen: int | None = None,
                     n_bus: int | None = None, n_rows: int | None = None) -> ArraySchema | None:
    """The array schema a Float64MultiArray topic carries (None: not an array topic of ours).

    The grid-wide kinds depend on the case: sized by ``n_gen`` / ``n_bus`` / ``n_rows`` where given (a
    reader that knows the run), the rest from the message's ``size`` where it is one a case can have
    (plant state rows default to the 68-bus 12), else the 68-bus sizes (and a message of another size
    is then refused by ``validate`` with its reason)."""
    tail = topic.rsplit("/", 1)[-1]
    if topic.startswith("/g") and tail in ("pmu", "state_estimate", "excitation", "true_state"):
        return SCHEMAS[tail]
    kind = _GRID_TOPICS.get(topic)
    if kind is None:
        return STEP_STATS if topic == STEP_STATS_TOPIC else None
    g, b, r = n_gen or N_GEN, n_bus or N_BUS, n_rows or len(PLANT_STATE_ROWS)
    m = None if size is None or size <= 2 else size - 2
    if m is not None:
        if kind == "bus_phasors" and not n_bus and m % 2 == 0:
            b = m // 2
        elif kind == "applied_excitation" and not n_gen and m % 7 == 0:
            g = m // 7
        elif kind == "plant_state" and not (n_gen and n_rows):
            if n_gen and m % n_gen == 0:
                r = m // n_gen
            elif not n_gen and m % r == 0:
                g = m // r
    return grid_schemas(g, b, r)[kind]


# ---------------------------------------------------------------------------- pack / validate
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
    check_values(schema, out)
    return out


def check_values(schema: ArraySchema, arr: np.ndarray, n_law_codes: int | None = None):
    """Finiteness, a non-negative integer step, and (excitation) mode and law codes in range (of this
    process's ``law_codes()``, or of ``n_law_codes`` codes: a bag reader checks against the codes the bag
    recorded, which may include plugin laws this process does not have)."""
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
        n_codes = len(law_codes()) if n_law_codes is None else int(n_law_codes)
        if not (0 <= law < n_codes and law == int(law)):
            raise SchemaError(f"excitation: law code {law!r} not in 0..{n_codes - 1}")


def parse_label(label: str):
    """(kind, version, field names) from a layout label; SchemaError if it is not ours."""
    head, sep, names = label.partition(":")
    kind, sep2, ver = head.rpartition("/v")
    if not sep or not sep2 or not ver.isdigit():
        raise SchemaError(f"layout label {label[:60]!r} is not a msgs_schema label (kind/vN:fields)")
    return kind, int(ver), tuple(names.split(","))


def validate(schema: ArraySchema, dims, data_offset, arr, n_law_codes: int | None = None) -> np.ndarray:
    """Checks of a received array: ``dims`` [(label, size)], ``data_offset``, flat ``arr``."""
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
    check_values(schema, arr, n_law_codes)
    return arr


def unpack(schema: ArraySchema, msg, n_law_codes: int | None = None) -> np.ndarray:
    """Validated flat array of a Float64MultiArray-like message (rclpy or rosbags object)."""
    dims = [(d.label, d.size) for d in msg.layout.dim]
    arr = np.asarray(msg.data, dtype=float).reshape(-1)
    return validate(schema, dims, msg.layout.data_offset, arr, n_law_codes)


def as_dict(schema: ArraySchema, arr: np.ndarray) -> dict:
    """Field name -> float (length-1 fields; step as int) or numpy array."""
    out = {}
    for name, sl in schema.slices.items():
        v = arr[sl]
        out[name] = float(v[0]) if v.size == 1 and name not in ("x", "X") else v.copy()
    out["step"] = int(out["step"])
    return out


def encode(schema: ArraySchema, values: dict):
    """An rclpy std_msgs/Float64MultiArray carrying ``values`` (dict field -> number or array)."""
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension
    arr = pack(schema, values)
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=schema.label, size=schema.size, stride=schema.size)]
    msg.layout.data_offset = 0
    msg.data = arr.tolist()
    return msg
