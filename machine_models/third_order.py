"""Third-order flux-decay model (A11)-(A14) in the paper frame (d leads q), NOTES 1.3.

[choice C3] x'q := x'd when used as a plant or inside the third-order estimator, so that
Pe = E'q Iq is exact and the network interface is the Norton source E'q e^{j delta}/(Ra + j x'd).
States: (delta, omega, Eq) with omega the per-unit speed deviation.
"""
from __future__ import annotations

import numpy as np

from .params import OMEGA_S

THIRD_STATES = ("delta", "omega", "Eq")


def third_order_currents(p, delta, Eq, V):
    """Stator current into the network and rotor-frame (Id, Iq) for terminal phasor V."""
    I = (Eq * np.exp(1j * delta) - V) / (p.ra + 1j * p.xd1)
    Ir = I * np.exp(-1j * delta)
    return Ir.imag, Ir.real, I


def third_order_rhs(p, omega, Eq, Id, Efd, Tm, Te):
    """d/dt of (delta, omega, E'q): T'd0 dE'q/dt = Efd - Eq_int, Eq_int = E'q - (xd - x'd) Id (A12*)."""
    ddelta = OMEGA_S * omega
    domega = (Tm - Te - p.D * omega) / (2.0 * p.H)
    dEq = (Efd - (Eq - (p.xd - p.xd1) * Id)) / p.Td10
    return ddelta, domega, dEq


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
