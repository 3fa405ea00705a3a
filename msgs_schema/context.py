"""A generator's context file: its own machine data and pre-disturbance terminal phasors."""
from __future__ import annotations

from dataclasses import fields as dc_fields

from .errors import SchemaError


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


def load_context(path: str):
    """The LocalContext a node's context file describes."""
    import json
    from lyap_controller_node.base import LocalContext
    with open(path) as f:
        return LocalContext(**context_kwargs(json.load(f)))
