"""TGOV1 governor (A17)-(A18), NOTES 2.2 [choice]: data are typical values, not benchmark data.

T_CH dTm/dt = -Tm + P_SV ;  T_SV dP_SV/dt = -P_SV + P_C - omega / R   (omega in pu slip)

The only executable form (docs/equations.md): the compiled ``tgov1`` with the coefficient vector of
:func:`tgov1_coefficients`.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, py

G_IR, G_ITSV, G_ITCH = range(3)
N_COEF_G = 3


def tgov1_coefficients(gov) -> np.ndarray:
    """(1/R, 1/T_SV, 1/T_CH) of a ``TGOV1Params`` (3,), or (n, 3) when its fields are arrays."""
    f = lambda v: np.asarray(v, dtype=float)      # noqa: E731
    return np.ascontiguousarray(np.stack(np.broadcast_arrays(1.0 / f(gov.R), 1.0 / f(gov.TSV), 1.0 / f(gov.TCH)),
                                         axis=-1))


@njit
def tgov1(c, omega, Tm, Psv, Pc):
    """(dTm/dt, dPsv/dt) of TGOV1 for the speed deviation omega (pu) and the set point Pc."""
    dTm = (Psv - Tm) * c[G_ITCH]                          # (A17) T_CH dTm/dt = Psv - Tm
    dPsv = (Pc - omega * c[G_IR] - Psv) * c[G_ITSV]       # (A18) T_SV dPsv/dt = Pc - omega/R - Psv
    return dTm, dPsv


def tgov1_rhs(gov, omega, Tm, Psv, Pc):
    """(dTm/dt, dPsv/dt) (``tgov1``) for a ``TGOV1Params``; scalars or arrays."""
    return py(tgov1)(tgov1_coefficients(gov).T, omega, Tm, Psv, Pc)
