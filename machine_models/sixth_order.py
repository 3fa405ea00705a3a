"""Sixth-order IEEE Model 2.2 with the consistent signs of NOTES 1.1 [fix] (docs/reconstruction_notes.md).

Frame (A19)-(A20): q axis real, d axis imaginary (d leads q), ``Xq + jXd = X e^{-j delta}``.
Positive K2 coefficients (Kd1 + Kd2 = 1); (A3*) uses ``(psi2q + E'd)``, (A6*) ``-E'd``;
stator (A9*): ``Vd = E''d - x''q Iq``, ``Vq = E''q + x''d Id`` (Ra = 0 on this system, but
kept).  With x''d = x''q (all 16 machines) the dummy coil E'dc is identically zero; for
x''d != x''q it is modelled by the (A7) dummy coil, ``Tc dE'dc/dt = (x''d - x''q) Iq - E'dc``,
added to E''d so that the network interface keeps the single reactance x''d.
Te is the air-gap power ``Pe + Ra |I|^2`` (NOTES C2).

This file is the only executable form of these equations (docs/equations.md).  The compiled functions
below (``emf``, ``stator``, ``terminal_voltage``, ``norton``, ``ifd``, ``damper_equilibrium``,
``sixth_order``) take
one machine's coefficient vector ``c`` (:func:`coefficients`; indices ``KD1``, ``XD``, ...) and plain
numbers; the plant, both UKF process models, LYPF1, LYPF2 and the conditioning call them from their own
compiled or Python code.  They are written in numpy-compatible scalar form, so the same source also runs
on arrays (``machine_models._jit.py``; ``c`` of shape (N_COEF, n) then): the readable entry points
taking a :class:`MachineParams` (``sixth_order_rhs``, ``stator_currents_from_v``, ``field_current``, ...)
do that.
"""
from __future__ import annotations

import numpy as np

from ._jit import njit, py
from .params import OMEGA_S

SIXTH_STATES = ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q")

# ----------------------------------------------------------------------------- coefficient vector
# index of each entry of ``coefficients(p)`` (one machine, system base)
(KD1, KD2, KQ1, KQ2, RA, XD, XD1, XD2, XQ, XQ1, XQ2, XL, YR, YI, I_TD10, I_TQ10, I_TD20, I_TQ20, I_TC,
 I_2H, D, I_XD1L, I_XQ1L) = range(23)
N_COEF = 23


def coefficients(p) -> np.ndarray:
    """The Model 2.2 coefficient vector of a machine (shape (N_COEF,)), or of a stack of machines (shape
    (n, N_COEF), one row each): the data of :class:`MachineParams` and what is derived from them once
    (K coefficients of NOTES 1.1, y = 1/(Ra + j x''d), inverse time constants)."""
    f = lambda v: np.asarray(v, dtype=float)      # noqa: E731
    y = 1.0 / (f(p.ra) + 1j * f(p.xd2))
    cols = [None] * N_COEF
    cols[KD1], cols[KD2], cols[KQ1], cols[KQ2] = f(p.Kd1), f(p.Kd2), f(p.Kq1), f(p.Kq2)
    cols[RA], cols[XD], cols[XD1], cols[XD2] = f(p.ra), f(p.xd), f(p.xd1), f(p.xd2)
    cols[XQ], cols[XQ1], cols[XQ2], cols[XL] = f(p.xq), f(p.xq1), f(p.xq2), f(p.xl)
    cols[YR], cols[YI] = y.real, y.imag
    cols[I_TD10], cols[I_TQ10] = 1.0 / f(p.Td10), 1.0 / f(p.Tq10)
    cols[I_TD20], cols[I_TQ20], cols[I_TC] = 1.0 / f(p.Td20), 1.0 / f(p.Tq20), 1.0 / f(p.Tc)
    cols[I_2H], cols[D] = 1.0 / (2.0 * f(p.H)), f(p.D)
    cols[I_XD1L], cols[I_XQ1L] = 1.0 / (f(p.xd1) - f(p.xl)), 1.0 / (f(p.xq1) - f(p.xl))
    return np.ascontiguousarray(np.stack(np.broadcast_arrays(*cols), axis=-1))


# ----------------------------------------------------------------------------- compiled equations
@njit
def rotor(delta):
    """e^{j delta}: network frame = rotor frame e^{j delta} ((A19)-(A20): Xq + jXd = X e^{-j delta})."""
    return np.cos(delta) + 1j * np.sin(delta)


@njit
def emf(c, ejd, Ed, Eq, psi1d, psi2q, Edc):
    """Subtransient EMF in the network frame, (E''q + j E''d) e^{j delta} (NOTES 1.1):
    E''q = Kd1 E'q + Kd2 psi1d, E''d = Kq1 E'd - Kq2 psi2q (+ E'dc, (A7))."""
    return ((c[KD1] * Eq + c[KD2] * psi1d) + 1j * (c[KQ1] * Ed - c[KQ2] * psi2q + Edc)) * ejd


@njit
def norton(c, E):
    """Norton source current of the network interface, y E'' with y = 1/(Ra + j x''d) (NOTES 3.1, (A21))."""
    return E * (c[YR] + 1j * c[YI])


@njit
def stator(c, ejd, E, V):
    """Stator (A9*) for the terminal phasor V: I = (E'' - V)/(Ra + j x''d) into the network (NOTES 3.1;
    x''q = x''d, else E'dc carries the difference), its rotor-frame parts Iq + j Id = I e^{-j delta}, and
    the air-gap torque Te = Re(V I*) + Ra |I|^2 (NOTES C2).  Returns (Id, Iq, I, Te)."""
    I = (E - V) * (c[YR] + 1j * c[YI])
    Ir = I * ejd.conjugate()
    Te = (V * I.conjugate()).real + c[RA] * (I.real * I.real + I.imag * I.imag)
    return Ir.imag, Ir.real, I, Te


@njit
def terminal_voltage(c, E, I):
    """Stator (A9*) solved for the terminal phasor: V = E'' - (Ra + j x''d) I."""
    return E - (c[RA] + 1j * c[XD2]) * I


@njit
def ifd(c, Eq, psi1d, Id):
    """X_ad I_fd, the field current in the per unit where Ifd = Efd at steady state, as (A4) has it:
    T'd0 dE'q/dt = Efd - X_ad I_fd, X_ad I_fd = E'q - (xd - x'd) [Kd1 Id + Kd2 (psi1d - E'q)/(x'd - xl)].
    The ST1A's ceiling Vt VRMAX - KC Ifd uses it (machine_models/exciter.py)."""
    return Eq - (c[XD] - c[XD1]) * (c[KD1] * Id + c[KD2] * (psi1d - Eq) * c[I_XD1L])


@njit
def damper_equilibrium(c, Ed, Eq, Id, Iq):
    """The damper fluxes at rest for given E'd, E'q, Id, Iq: (A5) and (A6*) with dpsi/dt = 0,
    psi1d = E'q + (x'd - xl) Id, psi2q = -E'd + (x'q - xl) Iq (NOTES 1.4)."""
    return Eq + (c[XD1] - c[XL]) * Id, -Ed + (c[XQ1] - c[XL]) * Iq


@njit
def sixth_order(c, omega, Ed, Eq, psi1d, psi2q, Edc, Id, Iq, Efd, Tm, Te):
    """Time derivatives of (delta, omega, E'd, E'q, psi1d, psi2q, E'dc) of Model 2.2 (NOTES 1.1).

    omega is the per-unit speed deviation: the rad/s swing equation (A2) divided by w_s."""
    ddelta = OMEGA_S * omega                                                   # (A2) d delta/dt = w_s omega
    domega = (Tm - Te - c[D] * omega) * c[I_2H]                                # (A2) 2H domega/dt = Tm - Te - D omega
    dEd = (-Ed - (c[XQ] - c[XQ1]) * (c[KQ1] * Iq + c[KQ2] * (psi2q + Ed) * c[I_XQ1L])) * c[I_TQ10]      # (A3*)
    dEq = (Efd - ifd(c, Eq, psi1d, Id)) * c[I_TD10]                           # (A4)
    dpsi1d = (Eq + (c[XD1] - c[XL]) * Id - psi1d) * c[I_TD20]                  # (A5)
    dpsi2q = (-Ed + (c[XQ1] - c[XL]) * Iq - psi2q) * c[I_TQ20]                 # (A6*)
    dEdc = ((c[XD2] - c[XQ2]) * Iq - Edc) * c[I_TC]                            # (A7) dummy coil
    return ddelta, domega, dEd, dEq, dpsi1d, dpsi2q, dEdc


# ----------------------------------------------------------------------------- readable entry points
def _c(p):
    """Coefficients shaped for the numpy form: (N_COEF,) for one machine, (N_COEF, n) for a stack."""
    return coefficients(p).T


def subtransient_emf(p, Ed, Eq, psi1d, psi2q, Edc=0.0):
    """(E''q, E''d) in the rotor frame (NOTES 1.1)."""
    E = py(emf)(_c(p), 1.0, Ed, Eq, psi1d, psi2q, Edc)
    return np.real(E), np.imag(E)


def emf_network(p, delta, Ed, Eq, psi1d, psi2q, Edc=0.0):
    """Subtransient EMF as a network-frame phasor (E''q + jE''d) e^{j delta}."""
    return py(emf)(_c(p), py(rotor)(np.asarray(delta, dtype=float)), Ed, Eq, psi1d, psi2q, Edc)


def terminal_current(p, E_net, V):
    """Stator current into the network (what the PMU sees): (E'' - V)/(Ra + j x''d)."""
    return py(stator)(_c(p), 1.0 + 0j, E_net, V)[2]


def stator_currents_from_v(p, delta, Ed, Eq, psi1d, psi2q, V, Edc=0.0):
    """Rotor-frame currents (Id, Iq) and the network-frame current for a given terminal phasor V."""
    c = _c(p)
    ejd = py(rotor)(np.asarray(delta, dtype=float))
    Id, Iq, I, _ = py(stator)(c, ejd, py(emf)(c, ejd, Ed, Eq, psi1d, psi2q, Edc), V)
    return Id, Iq, I


def sixth_order_rhs(p, omega, Ed, Eq, psi1d, psi2q, Id, Iq, Efd, Tm, Te, Edc=None):
    """Time derivatives of (delta, omega, E'd, E'q, psi1d, psi2q[, E'dc]) (:func:`sixth_order`)."""
    d = py(sixth_order)(_c(p), omega, Ed, Eq, psi1d, psi2q, 0.0 if Edc is None else Edc, Id, Iq, Efd, Tm, Te)
    return d[:6] if Edc is None else d


def field_current(p, Eq, psi1d, Id):
    """X_ad I_fd (:func:`ifd`) of a :class:`MachineParams` (scalars or arrays)."""
    return py(ifd)(_c(p), Eq, psi1d, Id)


def scalar_coefficients(p) -> dict:
    """One machine's data as Python floats, for the scalar code of the laws that run every control step
    (LYP1, LYP2: their own design-model formulas, docs/controllers.md): no equation of this file."""
    f = float
    return dict(ra=f(p.ra), D=f(p.D), xd=f(p.xd), xd1=f(p.xd1), xd2=f(p.xd2), xq=f(p.xq), xq1=f(p.xq1),
                xq2=f(p.xq2), xl=f(p.xl), Td10=f(p.Td10))


def init_sixth_order(p, V, S):
    """Equilibrium states from a terminal phasor V and complex output S = P + jQ (NOTES 1.4).

    Returns a dict with delta, omega, Ed, Eq, psi1d, psi2q, Edc, Efd, Te, Id, Iq, I.  The inverse problem
    of the equations above (every derivative zero), solved in closed form; tests/test_simulator.py holds
    the plant's derivatives at this state below 1e-8."""
    I = np.conj(S / V)
    EQ = V + (p.ra + 1j * p.xq) * I
    delta = np.angle(EQ)
    rot = np.exp(-1j * delta)
    Vr, Ir = V * rot, I * rot
    Vq, Vd, Iq, Id = Vr.real, Vr.imag, Ir.real, Ir.imag
    Ed = -(p.xq - p.xq1) * Iq
    Eq = Vq + p.ra * Iq - p.xd1 * Id
    psi1d, psi2q = py(damper_equilibrium)(_c(p), Ed, Eq, Id, Iq)
    Efd = Eq - (p.xd - p.xd1) * Id
    Edc = (p.xd2 - p.xq2) * Iq
    Te = np.real(V * np.conj(I)) + p.ra * np.abs(I) ** 2
    return dict(delta=delta, omega=np.zeros_like(delta), Ed=Ed, Eq=Eq, psi1d=psi1d, psi2q=psi2q,
                Edc=Edc, Efd=Efd, Te=Te, Id=Id, Iq=Iq, I=I, Vd=Vd, Vq=Vq)
