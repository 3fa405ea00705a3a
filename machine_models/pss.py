"""Speed-input PSS (B.2)-(B.6), NOTES 2.3: washout and two lead-lags, per-unit slip input.

Vss = K sTw/(1+sTw) (1+sT11)/(1+sT12) (1+sT21)/(1+sT22) s_in.  States (ps1, ps2, ps3).

The only executable form (docs/equations.md): the compiled ``pss`` takes one machine's coefficient
vector (:func:`pss_coefficients`) and plain numbers (or arrays, through the same source).
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, py
from .exciter import clamp

PSS_STATES = ("pss_washout", "pss_leadlag1", "pss_leadlag2")

# index of each entry of ``pss_coefficients(pp)``
P_K, P_ITW, P_IT12, P_A1, P_IT22, P_A2, P_VSMIN, P_VSMAX = range(8)
N_COEF_P = 8


def pss_coefficients(pp, limits=None) -> np.ndarray:
    """Coefficient vector of ``pss`` for a ``PSSParams`` (N_COEF_P,) or a stack (n, N_COEF_P): K, 1/Tw,
    1/T12, (T11 - T12)/T12, 1/T22, (T21 - T22)/T22 and the output limits (Vs_min, Vs_max) if ``limits``
    (default ``pp.limits``), else (-inf, +inf)."""
    f = lambda v: np.asarray(v, dtype=float)      # noqa: E731
    lim = pp.limits if limits is None else limits
    lo, hi = (f(pp.Vs_min), f(pp.Vs_max)) if lim else (f(-np.inf), f(np.inf))
    cols = [f(pp.K), 1.0 / f(pp.Tw), 1.0 / f(pp.T12), (f(pp.T11) - f(pp.T12)) / f(pp.T12), 1.0 / f(pp.T22),
            (f(pp.T21) - f(pp.T22)) / f(pp.T22), lo, hi]
    return np.ascontiguousarray(np.stack(np.broadcast_arrays(*cols), axis=-1))


@njit
def pss(c, s_in, ps1, ps2, ps3):
    """(d ps1/dt, d ps2/dt, d ps3/dt, Vss) of the PSS for the slip input s_in ((B.2)-(B.6), NOTES 2.3);
    Vss within [Vs_min, Vs_max] (infinite unless the TF limit variant is on)."""
    p1 = c[P_K] * s_in - ps1                 # washout K sTw/(1 + sTw): output p1, Tw dps1/dt = p1
    p2 = p1 - ps2
    y1 = p1 + c[P_A1] * p2                   # lead-lag (1 + sT11)/(1 + sT12): T12 dps2/dt = p2
    p3 = y1 - ps3
    vss = y1 + c[P_A2] * p3                  # lead-lag (1 + sT21)/(1 + sT22): T22 dps3/dt = p3
    return p1 * c[P_ITW], p2 * c[P_IT12], p3 * c[P_IT22], clamp(vss, c[P_VSMIN], c[P_VSMAX])


def pss_rhs(pp, s_in, ps1, ps2, ps3):
    """State derivatives of the PSS (``pss``) for a ``PSSParams``; scalars or arrays."""
    return py(pss)(pss_coefficients(pp).T, s_in, ps1, ps2, ps3)[:3]


def pss_output(pp, s_in, ps1, ps2, ps3):
    """Vss of the PSS (``pss``), limited if ``pp.limits``; scalars or arrays."""
    return py(pss)(pss_coefficients(pp).T, s_in, ps1, ps2, ps3)[3]
