"""LYPF1: sixth-order feedback linearization of the terminal voltage (paper eqs. 3-11).

Derivation and every sign/unit choice: docs/controllers.md, section "LYPF1" (NOTES 4.3).

Design model: IEEE Model 2.2 (machine_models.sixth_order, NOTES 1.1) with the stator equations
``Vd = Kq1 E'd - Kq2 psi2q - x''q Iq`` and ``Vq = Kd1 E'q + Kd2 psi1d + x''d Id`` (A9*), so

    dVt/dt = S1 + S2 Efd,     S2 = Kd1 Vq/(Vt T'd0)
    S1 = [Vd (Kq1 dE'd - Kq2 dpsi2q - x''q dIq) + Vq (Kd2 dpsi1d + x''d dId + Kd1 F_q)]/Vt
    F_q = dE'q/dt without its Efd term   (Model 2.2 with Efd = 0)
    Efd = (v - S1)/S2,   v = -17 dPe + 18 dw - 65 dVt   (same v as LYP1)

dE'd, dpsi1d, dpsi2q and F_q are analytic (A3*), (A5), (A6*), (A4) at the estimate with Id, Iq
from the measured current rotated by delta_hat (``kernels.flux_rates``: machine_models' ``sixth_order``
with Efd = 0); dId, dIq from the approximate derivative filter.
At the equilibrium Efd = -T'd0 F_q = E'q - (xd - x'd) Id = Efd0 exactly: no base-case shift.
"""
from __future__ import annotations

from machine_models import OMEGA_S
from machine_models.sixth_order import KD1, KD2, KQ1, KQ2, XD2, XQ2

from . import kernels
from .conditioning import LAW_SIGNALS
from .base import ExcitationLaw, power_scale, rotor_frame
from .filters import DERIV_N, deriv_step
from .lyp1 import AW_RATE, LYP_GAINS, LYP1Law


class LYPF1Law(ExcitationLaw):
    name = "LYPF1"
    output = "efd"
    state_names = LYP1Law.state_names   # derivative filters of Id, Iq; the anti-windup model's Vt deficit

    def __init__(self, ctx, limits=None, gains=LYP_GAINS, omega_unit="rad/s", pe_base="rating",
                 N=DERIV_N, vq_min=0.1, signals=LAW_SIGNALS, anti_windup=True, aw_rate=AW_RATE):
        if omega_unit not in ("rad/s", "pu"):
            raise ValueError(f"omega_unit must be 'rad/s' or 'pu', got {omega_unit!r}")
        if pe_base not in ("machine", "system", "rating"):
            raise ValueError(f"pe_base must be 'machine', 'system' or 'rating', got {pe_base!r}")
        self.k1, self.k2, self.k3 = (float(g) for g in gains)
        self.N, self.vq_min = float(N), float(vq_min)
        self.anti_windup, self.aw_rate = bool(anti_windup), float(aw_rate)
        super().__init__(ctx, limits, signals)
        self._wscale = OMEGA_S if omega_unit == "rad/s" else 1.0
        self._pscale = power_scale(ctx, pe_base)
        c = self._c = ctx.c6
        self._K = (float(c[KQ1]), float(c[KQ2]), float(c[KD1]), float(c[KD2]))
        self._xq2, self._xd2, self._Td10 = float(c[XQ2]), float(c[XD2]), ctx.k["Td10"]
        self.last = {}

    # the same derivative-filter initial state and the same virtual input v as LYP1 (paper eqs. 1 and 11)
    initial_state = LYP1Law.initial_state
    virtual_input = LYP1Law.virtual_input
    anti_windup_step = LYP1Law.anti_windup_step

    def compute(self, meas, est):
        meas, est = self.condition(meas, est)
        c, z, Ts = self._c, self._z, self.ctx.Ts
        delta, _, Ed, Eq, psi1d, psi2q = est.x.tolist()
        V, I = meas.V, meas.I
        Vq, Vd = rotor_frame(V, delta)
        Iq, Id = rotor_frame(I, delta)
        z[0], dId = deriv_step(float(z[0]), Id, self.N, Ts)
        z[1], dIq = deriv_step(float(z[1]), Iq, self.N, Ts)
        # analytic state derivatives (A3*), (A5), (A6*) and F_q of (A4) at the estimate
        dEd, Fq, dpsi1d, dpsi2q = kernels.flux_rates(c, Ed, Eq, psi1d, psi2q, Id, Iq)
        Kq1, Kq2, Kd1, Kd2 = self._K
        Vt = abs(V)
        v = self.virtual_input(meas, est)
        dVd = Kq1 * dEd - Kq2 * dpsi2q - self._xq2 * dIq
        Vqg = max(Vq, self.vq_min)
        Td10 = self._Td10
        efd = (Td10 / Kd1) * ((Vt * v - Vd * dVd) / Vqg - Kd2 * dpsi1d - self._xd2 * dId) - Td10 * Fq
        self.anti_windup_step(meas, est, efd, Kd1 * Vqg / (Vt * Td10), Id)           # S2 = Kd1 Vq/(Vt T'd0)
        self.last = dict(v=v, dId=dId, dIq=dIq, Vq=Vq, Vd=Vd, efd=efd, Fq=Fq)
        return efd
