"""The per-generator messages as the typed local signals of ``machine_models.signals``.

* ``/gNN/pmu``                 <-> :class:`LocalMeasurement` (with ``efd`` and ``efd_start``)
* ``/gNN/state_estimate`` and ``/gNN/true_state`` <-> (:class:`LocalEstimate`, the frame's
  :class:`LocalMeasurement`): the message carries the PMU phasors the states belong to
* ``/gNN/excitation``          <-> :class:`LocalCommand` (law by name, through :func:`law_code`)

``decode_*`` accept an rclpy or rosbags message object or its serialized bytes, and apply every
check of the layout (:class:`SchemaError` with a one-line reason); ``*_values`` give the field
dicts the encoders take.
"""
from __future__ import annotations

import numpy as np

from machine_models.signals import LocalCommand, LocalEstimate, LocalMeasurement

from .cdr import decode
from .errors import SchemaError
from .layouts import ESTIMATE, EXCITATION, MODES, PMU, TRUE_STATE, law_code, law_codes


def pmu_values(step, t, V: complex, I: complex, efd: float, efd_start: float | None = None) -> dict:
    """One PMU frame; ``efd_start`` defaults to ``efd`` (no command step over the interval)."""
    return {"step": step, "t": t, "V_re": V.real, "V_im": V.imag, "I_re": I.real, "I_im": I.imag, "efd": efd,
            "efd_start": efd if efd_start is None else efd_start}


def measurement(d: dict) -> LocalMeasurement:
    """The LocalMeasurement of a decoded PMU (or estimate) field dict."""
    return LocalMeasurement(step=d["step"], t=d["t"], V=complex(d["V_re"], d["V_im"]),
                            I=complex(d["I_re"], d["I_im"]), efd=d.get("efd"), efd_start=d.get("efd_start"))


def estimate_values(est, V: complex, I: complex) -> dict:
    """An estimate message's fields: the estimate ``est`` and the phasors V, I of the frame it is computed from."""
    x = np.asarray(est.x, dtype=float).reshape(-1)
    return {"step": est.step, "t": est.t, "x": x, "valid": 1.0 if est.valid else 0.0,
            "has_Tm": 0.0 if est.Tm is None else 1.0, "Tm": 0.0 if est.Tm is None else float(est.Tm),
            "V_re": V.real, "V_im": V.imag, "I_re": I.real, "I_im": I.imag}


def estimate(d: dict) -> LocalEstimate:
    return LocalEstimate(step=d["step"], t=d["t"], x=np.asarray(d["x"], dtype=float), valid=bool(d["valid"]),
                         Tm=d["Tm"] if d["has_Tm"] else None)


def command_values(cmd, t: float) -> dict:
    if cmd.mode not in MODES:
        raise SchemaError(f"excitation: mode {cmd.mode!r} not in {MODES}")
    return {"step": cmd.step, "t": t, "mode": MODES.index(cmd.mode), "value": cmd.value,
            "law": law_code(cmd.law), "fallback": 1.0 if cmd.fallback else 0.0}


def command(d: dict) -> LocalCommand:
    return LocalCommand(step=d["step"], mode=MODES[int(d["mode"])], value=d["value"],
                        law=law_codes()[int(d["law"])], fallback=bool(d["fallback"]))


# ---------------------------------------------------------------------------- typed decoders
def decode_pmu(msg) -> LocalMeasurement:
    """A ``/gNN/pmu`` message as the generator's LocalMeasurement (``efd``, ``efd_start`` filled)."""
    return measurement(decode(PMU, msg))


def decode_estimate(msg, schema=ESTIMATE) -> tuple[LocalEstimate, LocalMeasurement]:
    """A ``/gNN/state_estimate`` (or, with ``schema=TRUE_STATE``, ``/gNN/true_state``) message as
    (the estimate, the measurement of the frame it answers)."""
    if schema not in (ESTIMATE, TRUE_STATE):
        raise SchemaError(f"decode_estimate reads state_estimate or true_state, not {schema.kind}")
    d = decode(schema, msg)
    return estimate(d), measurement(d)


def decode_command(msg) -> LocalCommand:
    """A ``/gNN/excitation`` message as the LocalCommand it carries (law name from its code)."""
    return command(decode(EXCITATION, msg))
