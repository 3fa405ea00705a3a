"""ST1A static exciter: the paper's (A15)-(A16) and IEEE Std 421.5's limits, in one place.

The paper (A15)-(A16), docs/reconstruction_notes.md 2.1:

    Tr dVr/dt = Vt - Vr                         transducer (state Vr)
    Efd = KA (Vref + Vss - Vr)                  no TA, no limits printed   -> ``model='ideal'``

IEEE Std 421.5 type ST1A (potential-source, controlled-rectifier exciter) with the data of this
system (TC = TB = TC1 = TB1 = 0, KF = 0, KLR = 0, no UEL/OEL: none given by any source):

    VI  = clip(Vref + Vss - Vr, VIMIN, VIMAX)          regulator input limit (algebraic)
    VA  = clip(KA VI, VAMIN, VAMAX)                     TA = 0 (the G9 record): algebraic
        or TA dVA/dt = KA VI - VA, VAMIN <= VA <= VAMAX   non-windup limit on the lag (TA > 0)
    Efd = clip(VA, Vt VRMIN, Vt VRMAX - KC Ifd)         output limits of a static exciter: the bridge
                                                         is fed from the terminals, so its ceiling is
                                                         proportional to Vt (a close-in fault that
                                                         depresses Vt also lowers the ceiling)
                                                         -> ``model='421.5'`` (the default)

Ifd is the field current in the per unit where Ifd = Efd at steady state (X_ad I_fd,
``sixth_order.field_current``).  A direct field-voltage command (LYP1, LYP2, LYPF1 replace the
regulator) passes through the same output ceiling: the bridge cannot deliver more than
``Vt VRMAX - KC Ifd`` whoever computes the firing angle (``limit_direct``, default on).

The compiled cores (``clamp``, ``ceiling``, ``regulator``, ``va_rate``) take plain numbers or arrays and
are what the plant's kernel calls per machine; the functions taking an ``ST1AParams`` are the
readable entry points for everyone else.  Both are the same code.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit

EXCITER_MODELS = ("421.5", "ideal")
EXCITER_LABELS = {"421.5": "ST1A 421.5", "ideal": "ideal"}


# ---------------------------------------------------------------- compiled cores (numbers or arrays)
@njit
def clamp(x, lo, hi):
    return np.minimum(np.maximum(x, lo), hi)


@njit
def ceiling(Vt, Ifd, VRMAX, VRMIN, KC):
    """(lower, upper) field voltage the bridge can deliver: (Vt VRMIN, Vt VRMAX - KC Ifd)."""
    return Vt * VRMIN, Vt * VRMAX - KC * Ifd


@njit
def regulator(u, KA, VIMAX, VIMIN, VAMAX, VAMIN):
    """VA of the static (TA = 0) regulator for the error u = Vref + Vss - Vr."""
    return clamp(KA * clamp(u, VIMIN, VIMAX), VAMIN, VAMAX)


@njit
def va_rate(u, Va, KA, VIMAX, VIMIN, VAMAX, VAMIN, TA):
    """dVA/dt of the lag KA/(1 + s TA) with the non-windup limit of 421.5: at VAMAX the state may
    only decrease, at VAMIN only increase."""
    d = (KA * clamp(u, VIMIN, VIMAX) - Va) / TA
    if (Va >= VAMAX and d > 0.0) or (Va <= VAMIN and d < 0.0):
        return 0.0
    return d


# ---------------------------------------------------------------- readable entry points
def exciter_label(ex) -> str:
    """What a run reports as its exciter: 'ST1A 421.5' or 'ideal'."""
    return EXCITER_LABELS[ex.model]


def st1a_ceiling(ex, Vt, Ifd=0.0):
    """(lower, upper) bound of the field voltage: (Vt VRMIN, Vt VRMAX - KC Ifd)."""
    return ceiling(Vt, Ifd, ex.VRMAX, ex.VRMIN, ex.KC)


def st1a_regulator_input(ex, Vref, Vss, Vr):
    """VI = Vref + Vss - Vr, limited to [VIMIN, VIMAX] in the 421.5 model."""
    u = Vref + Vss - Vr
    return clamp(u, ex.VIMIN, ex.VIMAX) if ex.model != "ideal" else u


def st1a_regulator_output(ex, Vref, Vss, Vr, Va=None):
    """VA: KA VI (TA = 0, limited to [VAMIN, VAMAX]) or the lag state Va (TA > 0)."""
    if Va is not None:
        return Va
    u = Vref + Vss - Vr
    if ex.model == "ideal":
        return ex.KA * u
    return regulator(u, ex.KA, ex.VIMAX, ex.VIMIN, ex.VAMAX, ex.VAMIN)


def st1a_output_limit(ex, efd, Vt, Ifd=0.0):
    """The bridge's output ceiling applied to a field-voltage demand (identity for the ideal model)."""
    if ex.model == "ideal":
        return efd
    lo, hi = ceiling(Vt, Ifd, ex.VRMAX, ex.VRMIN, ex.KC)
    return clamp(efd, lo, hi)


def st1a_efd(ex, Vref, Vss, Vr, Vt=1.0, Ifd=0.0, Va=None):
    """Field voltage of the ST1A: ``KA (Vref + Vss - Vr)`` (ideal) or the 421.5 limited chain."""
    return st1a_output_limit(ex, st1a_regulator_output(ex, Vref, Vss, Vr, Va), Vt, Ifd)


def st1a_direct_efd(ex, efd_cmd, Vt, Ifd=0.0):
    """A direct field-voltage command (LYP1, LYP2, LYPF1) through the bridge's ceiling if ``limit_direct``."""
    return st1a_output_limit(ex, efd_cmd, Vt, Ifd) if ex.limit_direct else efd_cmd


def st1a_rhs(ex, Vt, Vr):
    """Voltage-transducer state derivative (A15)."""
    return (Vt - Vr) / ex.TR


def st1a_va_rhs(ex, Vref, Vss, Vr, Va):
    """dVA/dt of the regulator lag (TA > 0) with the non-windup limit (one machine)."""
    return va_rate(Vref + Vss - Vr, Va, ex.KA, ex.VIMAX, ex.VIMIN, ex.VAMAX, ex.VAMIN, ex.TA)
