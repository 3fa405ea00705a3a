"""JSON ``std_msgs/String`` messages: events, controller type, run control and run metadata.

One JSON object per message: ``{"kind", "v", "step", "t", ...payload}`` (``t``: simulated time, s).
"""
from __future__ import annotations

import json

import numpy as np

from .errors import SchemaError

JSON_VERSION = 1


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
