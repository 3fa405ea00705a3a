"""LYP1: third-order feedback linearization of the terminal voltage (paper eq. 1, from [6]).

Derivation and every sign/unit choice: docs/controllers.md, section "LYP1" (NOTES 4.1).

Design model: flux-decay model (A11)-(A13) in the paper frame (d leads q),
``Vd = -x'q Iq``, ``Vq = E'q + x'd Id``, ``T'd0 dE'q/dt = Efd - Eq``.  Then

    dVt/dt = C1 + C2 Efd,   C2 = Vq/(Vt T'd0),
    C1 = [-Vd x'q dIq/dt + Vq (x'd dId/dt - Eq/T'd0)]/Vt           ([fix]: -Eq/T'd0, not +E'q/T'd0)

and Efd = (v - C1)/C2 = Eq + T'd0 [(Vt v + Vd x'q dIq/dt)/Vq - x'd dId/dt] makes dVt/dt = v, with

    v = -k1 dPe - k2 dw - k3 dVt,   k = [17, -18, 65]   (i.e. -17 dPe + 18 dw - 65 dVt).

Signals: Vq + jVd and Iq + jId are the PMU phasors rotated by the estimated rotor angle;
dId/dt, dIq/dt come from the approximate derivative filter (filters.py, N = LYP1_DERIV_N =
20 rad/s for LYP1); dw = OMEGA_S * omega_hat in rad/s ([choice], ``omega_unit``); dPe in pu of the
unit's rating max(Pm0/0.9, mva/100) ([choice], ``pe_base='rating'``; 'machine' and 'system' are
variants); Eq by [choice R] ``|V + j xq I|`` (default, reproduces the paper's equilibrium shift)
or [choice P] ``E'q_hat - (xd - x'd) Id`` (``eq_choice='P'``).
"""
from __future__ import annotations

import numpy as np

from machine_models import OMEGA_S
from machine_models._jit import py
from machine_models.third_order import coefficients3, eq_internal

from .conditioning import LAW_SIGNALS
from .base import ExcitationLaw, power_scale, rotor_frame
from .filters import DERIV_N, deriv_step

LYP_GAINS = (17.0, -18.0, 65.0)
AW_RATE = 20.0
LYP1_DERIV_N = 20.0   # rad/s: N = 100 leaves a G11 8.4 Hz mode unstable at Ts = 10 ms (docs)


class LYP1Law(ExcitationLaw):
    name = "LYP1"
    output = "efd"
    # derivative-filter states of Id and Iq (system base); aw_dVt: the anti-windup model's Vt deficit
    state_names = ("xf_Id", "xf_Iq", "aw_dVt")

    def __init__(self, ctx, limits=None, gains=LYP_GAINS, eq_choice="R", omega_unit="rad/s",
                 pe_base="rating", N=LYP1_DERIV_N, vq_min=0.1, signals=LAW_SIGNALS, anti_windup=True,
                 aw_rate=AW_RATE):
        if eq_choice not in ("R", "P"):
            raise ValueError(f"eq_choice must be 'R' or 'P', got {eq_choice!r}")
        if omega_unit not in ("rad/s", "pu"):
            raise ValueError(f"omega_unit must be 'rad/s' or 'pu', got {omega_unit!r}")
        if pe_base not in ("machine", "system", "rating"):
            raise ValueError(f"pe_base must be 'machine', 'system' or 'rating', got {pe_base!r}")
        self.k1, self.k2, self.k3 = (float(g) for g in gains)
        self.eq_choice, self.omega_unit, self.pe_base = eq_choice, omega_unit, pe_base
        self.N, self.vq_min = float(N), float(vq_min)
        self.anti_windup, self.aw_rate = bool(anti_windup), float(aw_rate)
        super().__init__(ctx, limits, signals)
        self._wscale = OMEGA_S if omega_unit == "rad/s" else 1.0
        self._pscale = power_scale(ctx, pe_base)
        self._c3 = coefficients3(ctx.machine)        # the flux-decay model's coefficients (choice P)
        self.last = {}

    def initial_state(self):
        return np.array([self.ctx.eq["Id"], self.ctx.eq["Iq"], 0.0])

    def virtual_input(self, meas, est):
        """v = -k1 dPe - k2 dw - k3 dVt (the commanded dVt/dt, pu/s); dVt as the anti-windup model
        corrects it (exactly the measured dVt while the ceiling has not acted)."""
        ctx = self.ctx
        dP = ((meas.V * meas.I.conjugate()).real - ctx.Pe0) * self._pscale
        dw = float(est.x[1]) * self._wscale
        dV = abs(meas.V) - ctx.Vt0 - float(self._z[2])
        return -self.k1 * dP - self.k2 * dw - self.k3 * dV

    def anti_windup_step(self, meas, est, efd, gain, Id):
        """Model-recovery anti-windup (docs/controllers.md, "Under the ceiling"): the design model's
        voltage response to the part of the command the exciter could not deliver,
        d(dVt_aw)/dt = gain (Efd_applied - Efd_cmd) - aw_rate dVt_aw, gain = dVt/dt per pu Efd of the
        design model (C2 of LYP1, S2 of LYPF1); backward Euler at Ts.  The law then sees the voltage the
        machine would have had with an unlimited exciter, so its feedback stops pushing against the
        ceiling (no relay-like limit cycle) while the deficit lasts, and the state decays to 0 after."""
        if not self.anti_windup:
            return
        z, Ts = self._z, self.ctx.Ts
        ceil = self.direct_ceiling(meas, est, Id)
        excess = 0.0
        if ceil is not None:
            excess = min(max(efd, ceil[0]), ceil[1]) - efd
        if excess != 0.0 or z[2] != 0.0:
            z[2] = (float(z[2]) + Ts * gain * excess) / (1.0 + self.aw_rate * Ts)

    def third_order_eq(self, meas, est, Id):
        c = self.ctx.k
        if self.eq_choice == "R":
            return abs(meas.V + 1j * c["xq"] * meas.I)
        return float(py(eq_internal)(self._c3, float(est.x[3]), Id))

    def compute(self, meas, est):
        meas, est = self.condition(meas, est)
        c, z = self.ctx.k, self._z
        delta = float(est.x[0])
        Vq, Vd = rotor_frame(meas.V, delta)
        Iq, Id = rotor_frame(meas.I, delta)
        z[0], dId = deriv_step(float(z[0]), Id, self.N, self.ctx.Ts)
        z[1], dIq = deriv_step(float(z[1]), Iq, self.N, self.ctx.Ts)
        Vt = abs(meas.V)
        v = self.virtual_input(meas, est)
        Eq = self.third_order_eq(meas, est, Id)
        Vqg = max(Vq, self.vq_min)
        efd = Eq + c["Td10"] * ((Vt * v + Vd * c["xq1"] * dIq) / Vqg - c["xd1"] * dId)
        self.anti_windup_step(meas, est, efd, Vqg / (Vt * c["Td10"]), Id)          # C2 = Vq/(Vt T'd0)
        self.last = dict(v=v, Eq=Eq, dId=dId, dIq=dIq, Vq=Vq, Vd=Vd, efd=efd)
        return efd
