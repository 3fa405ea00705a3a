"""Sixth-order IEEE Model 2.2 with the consistent signs of NOTES 1.1 [fix] (docs/reconstruction_notes.md).

Frame (A19)-(A20): q axis real, d axis imaginary (d leads q), ``Xq + jXd = X e^{-j delta}``.
Positive K2 coefficients (Kd1 + Kd2 = 1); (A3*) uses ``(psi2q + E'd)``, (A6*) ``-E'd``;
stator (A9*): ``Vd = E''d - x''q Iq``, ``Vq = E''q + x''d Id`` (Ra = 0 on this system, but
kept).  With x''d = x''q (all 16 machines) the dummy coil E'dc is identically zero; for
x''d != x''q it is modelled by the (A7) dummy coil, ``Tc dE'dc/dt = (x''d - x''q) Iq - E'dc``,
added to E''d so that the network interface keeps the single reactance x''d.
Te is the air-gap power ``Pe + Ra |I|^2`` (NOTES C2).
"""
from __future__ import annotations

import numpy as np

from .params import OMEGA_S

SIXTH_STATES = ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q")


def subtransient_emf(p, Ed, Eq, psi1d, psi2q, Edc=0.0):
    """E''q = Kd1 E'q + Kd2 psi1d ; E''d = Kq1 E'd - Kq2 psi2q (+ E'dc)."""
    Eqpp = p.Kd1 * Eq + p.Kd2 * psi1d
    Edpp = p.Kq1 * Ed - p.Kq2 * psi2q + Edc
    return Eqpp, Edpp


def emf_network(p, delta, Ed, Eq, psi1d, psi2q, Edc=0.0):
    """Subtransient EMF as a network-frame phasor (E''q + jE''d) e^{j delta}."""
    Eqpp, Edpp = subtransient_emf(p, Ed, Eq, psi1d, psi2q, Edc)
    return (Eqpp + 1j * Edpp) * np.exp(1j * delta)


def terminal_current(p, E_net, V):
    """Stator current into the network (what the PMU sees): (E'' - V)/(Ra + j x''d)."""
    return (E_net - V) / (p.ra + 1j * p.xd2)


def stator_currents_from_v(p, delta, Ed, Eq, psi1d, psi2q, V, Edc=0.0):
    """Rotor-frame currents (Id, Iq) and the network-frame current for a given terminal phasor V."""
    E_net = emf_network(p, delta, Ed, Eq, psi1d, psi2q, Edc)
    I = terminal_current(p, E_net, V)
    Ir = I * np.exp(-1j * delta)
    return Ir.imag, Ir.real, I


def sixth_order_rhs(p, omega, Ed, Eq, psi1d, psi2q, Id, Iq, Efd, Tm, Te, Edc=None):
    """Time derivatives of (delta, omega, E'd, E'q, psi1d, psi2q[, E'dc]).

    omega is the per-unit speed deviation: d(delta)/dt = w_s omega, 2H d(omega)/dt = Tm - Te - D omega
    (the rad/s form (A2) divided by w_s).
    """
    ddelta = OMEGA_S * omega
    domega = (Tm - Te - p.D * omega) / (2.0 * p.H)
    dEd = (-Ed - (p.xq - p.xq1) * (p.Kq1 * Iq + p.Kq2 * (psi2q + Ed) / (p.xq1 - p.xl))) / p.Tq10
    dEq = (Efd - field_current(p, Eq, psi1d, Id)) / p.Td10
    dpsi1d = (Eq + (p.xd1 - p.xl) * Id - psi1d) / p.Td20
    dpsi2q = (-Ed + (p.xq1 - p.xl) * Iq - psi2q) / p.Tq20
    if Edc is None:
        return ddelta, domega, dEd, dEq, dpsi1d, dpsi2q
    dEdc = ((p.xd2 - p.xq2) * Iq - Edc) / p.Tc
    return ddelta, domega, dEd, dEq, dpsi1d, dpsi2q, dEdc


def scalar_coefficients(p) -> dict:
    """Model 2.2 coefficients of ONE machine as Python floats, grouped as in :func:`sixth_order_rhs` and
    :func:`stator_currents_from_v`, for scalar code that runs every control step (the laws), where
    numpy scalars and the MachineParams properties (each K a division) cost more than the arithmetic."""
    f = float
    return dict(Kd1=f(p.Kd1), Kd2=f(p.Kd2), Kq1=f(p.Kq1), Kq2=f(p.Kq2), ra=f(p.ra), D=f(p.D),
                xd=f(p.xd), xd1=f(p.xd1), xd2=f(p.xd2), xq=f(p.xq), xq1=f(p.xq1), xq2=f(p.xq2), Td10=f(p.Td10),
                zs=complex(f(p.ra), f(p.xd2)), inv2H=1.0 / (2.0 * f(p.H)),
                aEd=f(p.xq - p.xq1), bEd=f(p.Kq2 / (p.xq1 - p.xl)), iTq10=1.0 / f(p.Tq10),
                aEq=f(p.xd - p.xd1), bEq=f(p.Kd2 / (p.xd1 - p.xl)), iTd10=1.0 / f(p.Td10),
                a1d=f(p.xd1 - p.xl), iTd20=1.0 / f(p.Td20), a2q=f(p.xq1 - p.xl), iTq20=1.0 / f(p.Tq20))


def field_current(p, Eq, psi1d, Id):
    """Field current X_ad I_fd (per unit where Ifd = Efd at steady state): (A4) reads
    T'd0 dE'q/dt = Efd - X_ad I_fd, X_ad I_fd = E'q - (xd - x'd) [Kd1 Id + Kd2 (psi1d - E'q)/(x'd - xl)].
    The ST1A's ceiling Vt VRMAX - KC Ifd uses it (machine_models/exciter.py)."""
    return Eq - (p.xd - p.xd1) * (p.Kd1 * Id + p.Kd2 * (psi1d - Eq) / (p.xd1 - p.xl))


def field_voltage_free_dEq(p, Eq, psi1d, Id):
    """dE'q/dt without its Efd term (F_q of LYPF1, NOTES 4.3): -X_ad I_fd / T'd0."""
    return -field_current(p, Eq, psi1d, Id) / p.Td10


def init_sixth_order(p, V, S):
    """Equilibrium states from a terminal phasor V and complex output S = P + jQ (NOTES 1.4).

    Returns a dict with delta, omega, Ed, Eq, psi1d, psi2q, Edc, Efd, Te, Id, Iq, I.
    """
    I = np.conj(S / V)
    EQ = V + (p.ra + 1j * p.xq) * I
    delta = np.angle(EQ)
    rot = np.exp(-1j * delta)
    Vr, Ir = V * rot, I * rot
    Vq, Vd, Iq, Id = Vr.real, Vr.imag, Ir.real, Ir.imag
    Ed = -(p.xq - p.xq1) * Iq
    psi2q = -Ed + (p.xq1 - p.xl) * Iq
    Eq = Vq + p.ra * Iq - p.xd1 * Id
    psi1d = Eq + (p.xd1 - p.xl) * Id
    Efd = Eq - (p.xd - p.xd1) * Id
    Edc = (p.xd2 - p.xq2) * Iq
    Te = np.real(V * np.conj(I)) + p.ra * np.abs(I) ** 2
    return dict(delta=delta, omega=np.zeros_like(delta), Ed=Ed, Eq=Eq, psi1d=psi1d, psi2q=psi2q,
                Edc=Edc, Efd=Efd, Te=Te, Id=Id, Iq=Iq, I=I, Vd=Vd, Vq=Vq)
