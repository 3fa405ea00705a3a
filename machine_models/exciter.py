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

The only executable form of these equations (docs/equations.md): the compiled family function ``st1a``
(states Vr, VA; inputs Vt, Ifd, Vref + Vss, a direct command; the coefficient vector of
:func:`st1a_coefficients`) built on the cores ``clamp``, ``ceiling``, ``regulator``, ``va_rate``.  The plant
calls it per machine; the functions taking an ``ST1AParams`` (``st1a_efd``, ``st1a_direct_efd``, ...) are
the readable entry points for everyone else and call the same ``st1a``, element by element.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, py

EXCITER_MODELS = ("421.5", "ideal")
NATURAL = 2    # ``mode`` of ``st1a``: take the output clamp's branch from the state (else -1, 0, +1: frozen)

# index of each entry of ``st1a_coefficients(ex)``
(X_KA, X_ITR, X_VRMAX, X_VRMIN, X_KC, X_VIMAX, X_VIMIN, X_TA, X_VAMAX, X_VAMIN, X_LIMITED, X_LIMIT_DIRECT,
 X_LAG) = range(13)
N_COEF_X = 13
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


@njit
def st1a(c, Vr, Va, Vt, Ifd, u_ref, direct, efd_cmd, mode):
    """The ST1A of one machine: transducer (A15), regulator (A16) or its 421.5 form, output ceiling.

    States Vr (transducer) and Va (regulator lag, used when ``c[X_LAG]``); inputs Vt, Ifd (X_ad I_fd),
    ``u_ref`` = Vref + Vss, ``direct`` (a direct field-voltage command ``efd_cmd`` replaces the regulator:
    LYP1, LYP2, LYPF1).  ``mode``: NATURAL, or the output clamp's branch frozen for an integration step
    (-1 at Vt VRMIN, 0 inside, +1 at the upper ceiling; ``grid_sim_node.plant.Plant.integrate``).
    Returns (Efd, VA, dVr/dt, dVA/dt, natural branch, VA - upper, VA - lower); where no ceiling applies
    (ideal model, or a direct command with ``limit_direct`` off) the branch is 0 and the switching
    functions are +inf (never on a surface)."""
    dVr = (Vt - Vr) * c[X_ITR]                              # (A15) Tr dVr/dt = Vt - Vr
    limited = c[X_LIMITED] != 0.0
    dVa = 0.0
    if direct:
        va = efd_cmd
        clamped = limited and c[X_LIMIT_DIRECT] != 0.0
    else:
        u = u_ref - Vr                                      # Vref + Vss - Vr
        if c[X_LAG] != 0.0:                                 # TA dVA/dt = KA VI - VA (non-windup in 421.5)
            va = Va
            if limited:
                dVa = va_rate(u, Va, c[X_KA], c[X_VIMAX], c[X_VIMIN], c[X_VAMAX], c[X_VAMIN], c[X_TA])
            else:
                dVa = (c[X_KA] * u - Va) / c[X_TA]
        elif limited:                                       # VA = clip(KA clip(u, VI), VA limits)
            va = regulator(u, c[X_KA], c[X_VIMAX], c[X_VIMIN], c[X_VAMAX], c[X_VAMIN])
        else:
            va = c[X_KA] * u                                # (A16) Efd = KA (Vref + Vss - Vr)
        clamped = limited
    if not clamped:
        return va, va, dVr, dVa, 0, np.inf, np.inf
    lo, hi = ceiling(Vt, Ifd, c[X_VRMAX], c[X_VRMIN], c[X_KC])   # Vt VRMIN <= Efd <= Vt VRMAX - KC Ifd
    nat = 1 if va > hi else (-1 if va < lo else 0)
    m = nat if mode == NATURAL else mode
    efd = hi if m == 1 else (lo if m == -1 else va)
    return efd, va, dVr, dVa, nat, va - hi, va - lo


def st1a_coefficients(ex) -> np.ndarray:
    """The coefficient vector of ``st1a`` for an ``ST1AParams`` (N_COEF_X,), or (n, N_COEF_X) when its
    fields are arrays: KA, 1/TR, VRMAX, VRMIN, KC, VIMAX, VIMIN, TA, VAMAX, VAMIN and the flags limited
    (421.5 model; never for a held field voltage, TR = inf: ``grid_sim_node.data.held_exciter``), limit_direct,
    lag (TA > 0)."""
    f = lambda v: np.asarray(v, dtype=float)      # noqa: E731
    cols = [f(ex.KA), 1.0 / f(ex.TR), f(ex.VRMAX), f(ex.VRMIN), f(ex.KC), f(ex.VIMAX), f(ex.VIMIN), f(ex.TA),
            f(ex.VAMAX), f(ex.VAMIN), (ex.model != "ideal") * np.isfinite(f(ex.TR)).astype(float),
            f(float(bool(ex.limit_direct))),
            (f(ex.TA) > 0).astype(float)]
    return np.ascontiguousarray(np.stack(np.broadcast_arrays(*cols), axis=-1))


# ---------------------------------------------------------------- readable entry points
def _each(ex, Vr=0.0, Va=0.0, Vt=1.0, Ifd=0.0, u_ref=0.0, direct=0.0, efd_cmd=0.0, lag=None, limit_direct=None):
    """``st1a`` element by element over broadcast inputs (scalars or arrays); ``lag``, ``limit_direct``
    override those flags.  Returns the seven outputs as arrays (0-d for scalar inputs)."""
    C = st1a_coefficients(ex)
    if lag is not None:
        C[..., X_LAG] = float(lag)
    if limit_direct is not None:
        C[..., X_LIMIT_DIRECT] = float(limit_direct)
    ins = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (Vr, Va, Vt, Ifd, u_ref, direct, efd_cmd)),
                              C[..., 0])
    shape = ins[0].shape
    C = np.broadcast_to(C, shape + (N_COEF_X,))
    out = np.zeros((7,) + shape)
    for i in np.ndindex(shape):
        r = st1a(C[i], *(float(a[i]) for a in ins[:5]), bool(ins[5][i]), float(ins[6][i]), NATURAL)
        for k in range(7):
            out[(k,) + i] = r[k]
    return out if shape else out.reshape(7)


def _scalar(x):
    return float(x) if np.ndim(x) == 0 else x


def exciter_label(ex) -> str:
    """What a run reports as its exciter: 'ST1A 421.5' or 'ideal'."""
    return EXCITER_LABELS[ex.model]


_ceiling_py = py(ceiling)


def st1a_ceiling(ex, Vt, Ifd=0.0):
    """(lower, upper) bound of the field voltage: (Vt VRMIN, Vt VRMAX - KC Ifd).  The plain body of the
    compiled ``ceiling`` (the same source): a law asks once per machine and step, where a compiled call's
    dispatch would cost more than the two products."""
    return _ceiling_py(Vt, Ifd, ex.VRMAX, ex.VRMIN, ex.KC)


def st1a_regulator_input(ex, Vref, Vss, Vr):
    """VI = Vref + Vss - Vr, limited to [VIMIN, VIMAX] in the 421.5 model."""
    u = Vref + Vss - Vr
    return clamp(u, ex.VIMIN, ex.VIMAX) if ex.model != "ideal" else u


def st1a_regulator_output(ex, Vref, Vss, Vr, Va=None):
    """VA: KA VI (TA = 0, limited to [VAMAX, VAMIN]) or the lag state Va (TA > 0)."""
    return _scalar(_each(ex, Vr=Vr, Va=0.0 if Va is None else Va, u_ref=Vref + Vss, lag=Va is not None)[1])


def st1a_output_limit(ex, efd, Vt, Ifd=0.0):
    """The bridge's output ceiling applied to a field-voltage demand (identity for the ideal model)."""
    return _scalar(_each(ex, Vt=Vt, Ifd=Ifd, direct=1.0, efd_cmd=efd, limit_direct=True)[0])


def st1a_efd(ex, Vref, Vss, Vr, Vt=1.0, Ifd=0.0, Va=None):
    """Field voltage of the ST1A: ``KA (Vref + Vss - Vr)`` (ideal) or the 421.5 limited chain."""
    return _scalar(_each(ex, Vr=Vr, Va=0.0 if Va is None else Va, Vt=Vt, Ifd=Ifd, u_ref=Vref + Vss,
                         lag=Va is not None)[0])


def st1a_direct_efd(ex, efd_cmd, Vt, Ifd=0.0):
    """A direct field-voltage command (LYP1, LYP2, LYPF1) through the bridge's ceiling if ``limit_direct``."""
    return _scalar(_each(ex, Vt=Vt, Ifd=Ifd, direct=1.0, efd_cmd=efd_cmd)[0])


def st1a_rhs(ex, Vt, Vr):
    """Voltage-transducer state derivative (A15)."""
    return _scalar(_each(ex, Vr=Vr, Vt=Vt)[2])


def st1a_va_rhs(ex, Vref, Vss, Vr, Va):
    """dVA/dt of the regulator lag (TA > 0) with the non-windup limit (one machine)."""
    return _scalar(_each(ex, Vr=Vr, Va=Va, u_ref=Vref + Vss, lag=True)[3])
