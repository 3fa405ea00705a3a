"""Third-order flux-decay model (A11)-(A14) in the paper frame (d leads q), NOTES 1.3.

[choice C3] x'q := x'd when used as a plant or inside the third-order estimator, so that
Pe = E'q Iq is exact and the network interface is the Norton source E'q e^{j delta}/(Ra + j x'd).
States: (delta, omega, Eq) with omega the per-unit speed deviation.

The only executable form of these equations (docs/equations.md): the compiled ``third_order`` and
``stator3`` (and ``eq_internal``) take one machine's coefficient vector (:func:`coefficients3`) and plain numbers (or, as in
``machine_models/sixth_order.py``, arrays through the same source).
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, py
from .params import OMEGA_S

THIRD_STATES = ("delta", "omega", "Eq")

# index of each entry of ``coefficients3(p)``
T_RA, T_XD, T_XD1, T_YR, T_YI, T_ITD10, T_I2H, T_D = range(8)
N_COEF3 = 8


def coefficients3(p) -> np.ndarray:
    """Coefficient vector of the third-order model of a machine (N_COEF3,) or of a stack (n, N_COEF3):
    Ra, xd, x'd, y = 1/(Ra + j x'd) (x'q := x'd, [choice C3]), 1/T'd0, 1/2H, D."""
    f = lambda v: np.asarray(v, dtype=float)      # noqa: E731
    y = 1.0 / (f(p.ra) + 1j * f(p.xd1))
    cols = [f(p.ra), f(p.xd), f(p.xd1), y.real, y.imag, 1.0 / f(p.Td10), 1.0 / (2.0 * f(p.H)), f(p.D)]
    return np.ascontiguousarray(np.stack(np.broadcast_arrays(*cols), axis=-1))


@njit
def stator3(c, ejd, Eq, V):
    """Stator of the flux-decay model with x'q := x'd (NOTES 1.3): I = (E'q e^{j delta} - V)/(Ra + j x'd),
    Iq + j Id = I e^{-j delta}, Te = E'q Iq + Ra |I|^2 (Pe = E'q Iq, exact with x'q = x'd).
    Returns (Id, Iq, I, Te)."""
    I = (Eq * ejd - V) * (c[T_YR] + 1j * c[T_YI])
    Ir = I * ejd.conjugate()
    Iq = Ir.real
    return Ir.imag, Iq, I, Eq * Iq + c[T_RA] * (I.real * I.real + I.imag * I.imag)


@njit
def eq_internal(c, Eq, Id):
    """The flux-decay model's internal EMF Eq = E'q - (xd - x'd) Id (A12*, NOTES 1.3; its Efd at rest)."""
    return Eq - (c[T_XD] - c[T_XD1]) * Id


@njit
def third_order(c, omega, Eq, Id, Efd, Tm, Te):
    """d/dt of (delta, omega, E'q) of the flux-decay model (A11)-(A14), NOTES 1.3: the swing equation of
    NOTES 1.1 and T'd0 dE'q/dt = Efd - Eq_int, Eq_int = E'q - (xd - x'd) Id (A12*, the d-leading sign)."""
    ddelta = OMEGA_S * omega                                            # NOTES 1.3: d delta/dt = w_s omega
    domega = (Tm - Te - c[T_D] * omega) * c[T_I2H]                      # 2H domega/dt = Tm - Te - D omega
    dEq = (Efd - eq_internal(c, Eq, Id)) * c[T_ITD10]                  # (A12*) T'd0 dE'q/dt = Efd - Eq_int
    return ddelta, domega, dEq


def third_order_currents(p, delta, Eq, V):
    """Stator current into the network and rotor-frame (Id, Iq) for terminal phasor V."""
    ejd = np.exp(1j * np.asarray(delta, dtype=float))
    Id, Iq, I, _ = py(stator3)(coefficients3(p).T, ejd, Eq, V)
    return Id, Iq, I


def third_order_rhs(p, omega, Eq, Id, Efd, Tm, Te):
    """d/dt of (delta, omega, E'q) (:func:`third_order`) for a :class:`MachineParams`."""
    return py(third_order)(coefficients3(p).T, omega, Eq, Id, Efd, Tm, Te)


def init_third_order(p, V, S):
    """Equilibrium of the third-order model (x'q := x'd) from V and S (NOTES 1.4)."""
    I = np.conj(S / V)
    E = V + (p.ra + 1j * p.xd1) * I
    delta = np.angle(E)
    Ir = I * np.exp(-1j * delta)
    Eq = np.abs(E)
    Efd = Eq - (p.xd - p.xd1) * Ir.imag
    Te = np.real(V * np.conj(I)) + p.ra * np.abs(I) ** 2
    return dict(delta=delta, omega=np.zeros_like(delta), Eq=Eq, Efd=Efd, Te=Te, Id=Ir.imag, Iq=Ir.real)
