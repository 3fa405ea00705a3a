"""The serialized (CDR) form of the array messages: what ``raw=True`` subscriptions get and
``publish(bytes)`` sends, and what the recorder writes into the bag as it is.

A Float64MultiArray in CDR is a constant prefix per schema (encapsulation header, the one labelled
dim, data_offset, sequence length) followed by the float64 values.  Encoding is prefix + bytes;
decoding parses the layout with struct (so a message from any ROS publisher, padding bytes and all,
is read correctly) and applies the same checks as :func:`msgs_schema.layouts.unpack`.  The bytes are
identical to what rclpy's and rosbags' serializers produce for the same message
(tests/test_ros_graph.py checks this).
"""
from __future__ import annotations

import struct

import numpy as np

from .errors import SchemaError
from .layouts import ArraySchema, as_dict, check_values, pack, unpack, validate

_PREFIX: dict = {}


def _prefix(schema: ArraySchema) -> bytes:
    p = _PREFIX.get(schema)
    if p is None:
        lab = schema.label.encode() + b"\0"
        b = bytearray(b"\x00\x01\x00\x00")                       # CDR little endian
        b += struct.pack("<II", 1, len(lab)) + lab
        b += b"\0" * (-(len(b) - 4) % 4)
        b += struct.pack("<IIII", schema.size, schema.size, 0, schema.size)
        b += b"\0" * (-(len(b) - 4) % 8)
        p = _PREFIX[schema] = bytes(b)
    return p


def encode_raw(schema: ArraySchema, arr) -> bytes:
    """Serialized Float64MultiArray of a flat array already in schema order (validated)."""
    a = np.ascontiguousarray(arr, dtype="<f8").reshape(-1)
    if a.size != schema.size:
        raise SchemaError(f"{schema.kind}: {a.size} values, layout wants {schema.size}")
    check_values(schema, a)
    return _prefix(schema) + a.tobytes()


def encode_rows_raw(schema: ArraySchema, A) -> list:
    """One serialized message per row of ``A`` (rows in schema order), validated at once."""
    A = np.ascontiguousarray(A, dtype="<f8")
    if A.ndim != 2 or A.shape[1] != schema.size:
        raise SchemaError(f"{schema.kind}: rows of {A.shape[-1]} values, layout wants {schema.size}")
    for row in A:
        check_values(schema, row)
    p = _prefix(schema)
    return [p + row.tobytes() for row in A]


def encode_values_raw(schema: ArraySchema, values: dict) -> bytes:
    """:func:`msgs_schema.layouts.encode` as serialized bytes (``publish`` takes them as they are)."""
    return _prefix(schema) + pack(schema, values).astype("<f8").tobytes()


def parse_cdr_array(raw: bytes):
    """(dims [(label, size)], data_offset, float64 array) of a serialized Float64MultiArray."""
    try:
        if len(raw) < 16 or raw[0] != 0 or raw[1] not in (0, 1):
            raise SchemaError(f"not a CDR message (header {bytes(raw[:4]).hex()})")
        e = "<" if raw[1] == 1 else ">"
        u32 = struct.Struct(e + "I").unpack_from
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
            size, _stride = struct.unpack_from(e + "II", raw, pos)
            pos += 8
            dims.append((label, size))
        off, count = struct.unpack_from(e + "II", raw, pos)
        pos += 8
        if count:
            pos += -(pos - 4) % 8
        if pos + 8 * count > len(raw):
            raise SchemaError(f"data sequence of {count} values runs past the message")
        arr = np.frombuffer(raw, dtype=e + "f8", count=count, offset=pos).astype(float)
    except struct.error as err:
        raise SchemaError(f"truncated CDR message ({err})") from None
    return dims, off, arr


def unpack_raw(schema: ArraySchema, raw: bytes) -> np.ndarray:
    """Validated flat array of a serialized message (what a ``raw=True`` subscription gets)."""
    p = _prefix(schema)
    if len(raw) == len(p) + 8 * schema.size and raw[:len(p)] == p:     # our own encoding: one compare
        arr = np.frombuffer(raw, dtype="<f8", offset=len(p)).astype(float)
        check_values(schema, arr)
        return arr
    dims, off, arr = parse_cdr_array(raw)
    return validate(schema, dims, off, arr)


def decode_raw(schema: ArraySchema, raw: bytes) -> dict:
    return as_dict(schema, unpack_raw(schema, raw))


def decode(schema: ArraySchema, msg) -> dict:
    """Field name -> float (length-1 fields; step as int) or numpy array.  ``msg`` may be an rclpy or
    rosbags message object or the serialized bytes of a raw subscription.  (The typed form of the
    per-generator kinds: :mod:`msgs_schema.signals`.)"""
    if isinstance(msg, (bytes, bytearray, memoryview)):
        return decode_raw(schema, bytes(msg))
    return as_dict(schema, unpack(schema, msg))


_CLOCK = struct.Struct("<iI")


def clock_seconds(raw: bytes) -> float:
    """Simulated time of a serialized ``rosgraph_msgs/Clock`` (little-endian CDR, as rclpy publishes)."""
    if len(raw) < 12 or raw[:2] != b"\x00\x01":
        raise SchemaError(f"not a little-endian CDR Clock message (header {bytes(raw[:4]).hex()})")
    sec, nsec = _CLOCK.unpack_from(raw, 4)
    return sec + 1e-9 * nsec
