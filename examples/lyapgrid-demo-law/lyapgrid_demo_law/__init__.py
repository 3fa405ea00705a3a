"""DEMO: a digital speed-input stabilizer (washout + one lead-lag) into the ST1A's Vss input.

    Vss(s) = K * (Tw s / (1 + Tw s)) * ((1 + T1 s) / (1 + T2 s)) * omega_hat(s),   |Vss| <= VSS_MAX

omega_hat is the generator's own speed deviation (pu) from its local estimate; each first-order
section is discretized with the bilinear (Tustin) map at the exchange interval Ts.  Derivation and
the choice of constants: README.md of this package.
"""
from __future__ import annotations

import numpy as np

from lyap_controller_node.base import ExcitationLaw

K, TW, T1, T2 = 10.0, 10.0, 0.3, 0.1       # pu Vss per pu speed, s, s, s
VSS_MAX = 0.1                              # pu


def tustin(b1, b0, a1, a0, Ts):
    """(B0, B1, A1) of H(z) = (B0 + B1 z^-1) / (1 + A1 z^-1) for H(s) = (b1 s + b0) / (a1 s + a0)."""
    c = 2.0 / Ts
    d = a1 * c + a0
    return (b1 * c + b0) / d, (b0 - b1 * c) / d, (a0 - a1 * c) / d


class DemoLaw(ExcitationLaw):
    name = "DEMO"
    output = "vss"
    state_names = ("washout", "leadlag")     # the two sections' delay states (transposed direct form II)
    needs_estimate = True
    modes_note = "speed-input lead-lag stabilizer (plugin example)"

    def __init__(self, ctx, limits=None, signals=None, K=K, Tw=TW, T1=T1, T2=T2, vss_max=VSS_MAX):
        self.sections = (tustin(Tw, 0.0, Tw, 1.0, ctx.Ts), tustin(T1, 1.0, T2, 1.0, ctx.Ts))
        self.K, self.vss_max = float(K), float(vss_max)
        super().__init__(ctx, limits=limits, signals=signals)

    def compute(self, meas, est):
        meas, est = self.condition(meas, est)
        u = float(est.x[1])                  # speed deviation, pu
        z = self._z
        for i, (b0, b1, a1) in enumerate(self.sections):
            y = b0 * u + z[i]
            z[i] = b1 * u - a1 * y
            u = y
        return float(np.clip(self.K * u, -self.vss_max, self.vss_max))
