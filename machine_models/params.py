"""Parameter dataclasses for one generator and its controls.

Fields may be Python floats (one machine) or numpy arrays (a stack of machines).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

F_NOMINAL = 60.0
OMEGA_S = 2.0 * np.pi * F_NOMINAL  # synchronous speed, electrical rad/s
TWO_PI = 2.0 * np.pi


def wrap_angle(a):
    """Angle (or angle difference) to [-pi, pi); scalars or arrays.

    Rotor angles are only defined modulo 2 pi: the estimators wrap theirs, the plant does not, and
    after a disturbance the whole system turns in the GPS frame at its frequency deviation.  Every
    angle *difference* a law or a metric forms must be wrapped, or it jumps by 2 pi the moment one
    of its terms is wrapped."""
    return (a + np.pi) % TWO_PI - np.pi


@dataclass(frozen=True)
class MachineParams:
    """IEEE Model 2.2 (sixth-order, subtransient) data on the 100 MVA system base.

    ``H`` is in s on the system base (H_machine * mva/100); reactances are
    x_machine * 100/mva.  ``D`` is pu torque per pu slip.
    """
    gen: object
    bus: object
    mva_base: object
    xl: object
    ra: object
    xd: object
    xd1: object
    xd2: object
    Td10: object
    Td20: object
    xq: object
    xq1: object
    xq2: object
    Tq10: object
    Tq20: object
    H: object
    D: object
    Tc: object = 0.03  # dummy-coil time constant (used only when xd2 != xq2)

    @classmethod
    def from_machine_base(cls, rec: dict, base_mva: float = 100.0) -> "MachineParams":
        """Convert a machine record on its own MVA base to the system base (the one conversion)."""
        k = base_mva / rec["mva_base"]  # impedance scale
        imp = {n: rec[n] * k for n in ("xl", "ra", "xd", "xd1", "xd2", "xq", "xq1", "xq2")}
        return cls(gen=rec["gen"], bus=rec["bus"], mva_base=rec["mva_base"], **imp,
                   Td10=rec["Td10"], Td20=rec["Td20"], Tq10=rec["Tq10"], Tq20=rec["Tq20"],
                   H=rec["H"] / k, D=rec["D"] / k)

    # Model 2.2 coefficients, positive K2 (NOTES 1.1 [fix]): Kd1 + Kd2 = 1, Kq1 + Kq2 = 1.
    @property
    def Kd1(self):
        return (self.xd2 - self.xl) / (self.xd1 - self.xl)

    @property
    def Kd2(self):
        return (self.xd1 - self.xd2) / (self.xd1 - self.xl)

    @property
    def Kq1(self):
        return (self.xq2 - self.xl) / (self.xq1 - self.xl)

    @property
    def Kq2(self):
        return (self.xq1 - self.xq2) / (self.xq1 - self.xl)

    @property
    def M(self):
        """Inertia constant 2H on the system base (s)."""
        return 2.0 * self.H


@dataclass(frozen=True)
class ST1AParams:
    """ST1A static exciter (A15)-(A16) with the IEEE Std 421.5 limits (machine_models/exciter.py).

    Data (docs/models.md, "ST1A"): TR, KA, VRMAX, VRMIN from the G9 ST1A record of the TF v3.3 data
    (TA = 0 there), applied to all 16 machines [choice C4].  No source gives VIMAX/VIMIN, VAMAX/VAMIN
    or KC for this system: the input and regulator limits are open (+/-inf, as in 421.5's sample data
    for VI/VA: 999) and KC = 0 (a documented choice; 421.5's sample ST1A has 0.038).
    ``model``: '421.5' (default, limits on) or 'ideal' (the paper's unlimited exciter).
    ``limit_direct``: a direct Efd command (LYP1, LYP2, LYPF1) passes through the same output ceiling.
    """
    KA: object = 200.0
    TR: object = 0.01
    VRMAX: object = 5.0
    VRMIN: object = -5.0
    KC: object = 0.0
    VIMAX: object = np.inf
    VIMIN: object = -np.inf
    TA: object = 0.0
    VAMAX: object = np.inf
    VAMIN: object = -np.inf
    model: str = "421.5"
    limit_direct: bool = True

    def __post_init__(self):
        if self.model not in ("421.5", "ideal"):
            raise ValueError(f"exciter model must be '421.5' or 'ideal', got {self.model!r}")

    @property
    def limits(self) -> bool:
        """True when the exciter's ceilings act (the 421.5 model)."""
        return self.model != "ideal"


@dataclass(frozen=True)
class TGOV1Params:
    """TGOV1 (A17)-(A18), [choice] NOTES 2.2: T_SV = 0.2 s, T_CH = 0.3 s, R = 5 % on rating.

    ``R`` is the droop in pu speed per pu power on the system base.
    """
    R: object = 0.05
    TSV: object = 0.2
    TCH: object = 0.3


@dataclass(frozen=True)
class PSSParams:
    """Speed-input PSS (B.2)-(B.6): K sTw/(1+sTw) (1+sT11)/(1+sT12) (1+sT21)/(1+sT22), slip input."""
    K: object = 20.0
    Tw: object = 15.0
    T11: object = 0.15
    T12: object = 0.04
    T21: object = 0.15
    T22: object = 0.04
    Vs_max: object = 0.2
    Vs_min: object = -0.05
    limits: bool = False


def stack(items):
    """Stack a list of same-type parameter dataclasses into one with array fields."""
    cls = type(items[0])
    out = {}
    for f in fields(cls):
        vals = [getattr(it, f.name) for it in items]
        if isinstance(vals[0], (bool, str)):
            out[f.name] = vals[0]
        else:
            out[f.name] = np.asarray(vals, dtype=float)
    return cls(**out)


def pick(params, i: int):
    """The i-th machine's parameters out of a stacked dataclass (scalars)."""
    out = {}
    for f in fields(params):
        v = getattr(params, f.name)
        if isinstance(v, np.ndarray):
            v = v[i].item()
        out[f.name] = v
    return replace(params, **out)
