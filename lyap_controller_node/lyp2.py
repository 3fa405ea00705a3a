"""LYP2: adaptive backstepping on the third-order model (paper eq. 2, from [7]); [recon].

Derivation, what is printed and what is reconstructed: docs/controllers.md, section "LYP2"
(NOTES 4.2, checked step by step there).

    x1 = delta - delta0 (rad, GPS frame),  x2 = dw (rad/s),  x3 = Pe - Pm0 (pu, system base)
    x1' = x2,   x2' = a1 x2 + a2 x3,   a1 = -D/2H (= 0),  a2 = -OMEGA_S/(2H)
    x3' = (Iq/T'd0)(Efd - Eq) + Delta,  Delta = E'q dIq/dt (network interaction, unknown)
    z1 = x1, z2 = x2 + q1 z1,  u2 = -(q2 z2 + z1 + (a1 + q1) x2)/a2,  z3 = x3 - u2
    u  = -a2 z2 - q3 z3 - th'xi - S(b'eta z3) b'eta,   S(s) = rho1 atan(rho2 s)
    th' = xi z3,   b' = |eta z3| - alpha b,   xi = [x2, x3],  eta = [1, |x2|, |x3|]
    Efd = Eq + T'd0 u / Iq0         ([recon]: invert the input gain Iq/T'd0 of x3' at its design
                                     value Iq0, the pre-disturbance rotor-frame current)

Input gain ([choice], ``input_gain``): 'nominal' (default) divides by Iq0; 'measured' divides by
the present Iq (|Iq| >= iq_min, sign kept), the exact inverse of the design model.  During a
close-in fault Iq of G1-G9 passes through zero and reverses (Iq/Iq0 from -3 to +5 measured on the
bus-54 fault), so the exact inverse commands sign-flipping Efd of 1e3-1e6 pu and the simulation
explodes (speed ~1e4 pu at 1.2 s, even for a 100 ms fault); with the gain frozen at Iq0 the
mismatch Iq/Iq0 becomes part of the bounded uncertainty the robust term is designed for.
docs/controllers.md, "LYP2".

q1 = q2 = q3 = 5, rho1 = 1, rho2 = 156 [paper]; alpha = 0.1, th(0) = th*, b(0) = 0 [choice C10].
Eq by [choice R] |V + j xq I| (default) or [choice P] E'q_hat - (xd - x'd) Id.
``x3_source='pe'`` (default) uses the measured Pe; ``'wdot'`` instead forms
x3 = x2'/a2 from the approximate derivative of the estimated speed (adds filter state xf_w),
which is Pe - Pm with the true, governor-varying Pm.  |.| is smoothed as sqrt(x^2+eps^2)-eps
(eps = 1e-6) so that the one-step map is differentiable at the equilibrium.
"""
from __future__ import annotations

import math

import numpy as np

from machine_models import OMEGA_S, wrap_angle
from machine_models._jit import py
from machine_models.third_order import coefficients3, eq_internal

from .conditioning import LAW_SIGNALS
from .base import ExcitationLaw, rotor_frame
from .filters import DERIV_N, deriv_step

SMOOTH_EPS = 1e-6


def sabs(x, eps=SMOOTH_EPS):
    return math.sqrt(x * x + eps * eps) - eps


class LYP2Law(ExcitationLaw):
    name = "LYP2"
    output = "efd"
    state_names = ("theta1", "theta2", "beta1", "beta2", "beta3")

    def __init__(self, ctx, limits=None, q=(5.0, 5.0, 5.0), rho1=1.0, rho2=156.0, alpha=0.1,
                 eq_choice="R", x3_source="pe", iq_min=0.1, N=DERIV_N, adapt_gain=1.0,
                 input_gain="nominal", signals=LAW_SIGNALS, anti_windup=True):
        if eq_choice not in ("R", "P"):
            raise ValueError(f"eq_choice must be 'R' or 'P', got {eq_choice!r}")
        if x3_source not in ("pe", "wdot"):
            raise ValueError(f"x3_source must be 'pe' or 'wdot', got {x3_source!r}")
        if input_gain not in ("nominal", "measured"):
            raise ValueError(f"input_gain must be 'nominal' or 'measured', got {input_gain!r}")
        self.input_gain = input_gain
        self.anti_windup = bool(anti_windup)
        self.q1, self.q2, self.q3 = (float(v) for v in q)
        self.rho1, self.rho2, self.alpha = float(rho1), float(rho2), float(alpha)
        self.eq_choice, self.x3_source = eq_choice, x3_source
        self.iq_min, self.N, self.adapt_gain = float(iq_min), float(N), float(adapt_gain)
        p = ctx.machine
        self.a1 = -p.D / (2.0 * p.H)      # D per pu slip; x2 in rad/s: (D/w_s)*w_s/(2H) = D/2H
        self.a2 = -OMEGA_S / (2.0 * p.H)
        q1, q2, a1, a2 = self.q1, self.q2, self.a1, self.a2
        self.theta_star = np.array([(q1 * q2 + 1.0 + (q1 + q2 + a1) * a1) / a2, q1 + q2 + a1])
        if x3_source == "wdot":
            self._core_names = LYP2Law.state_names + ("xf_w",)
        super().__init__(ctx, limits, signals)
        self.delta0 = ctx.eq["delta"]
        self.Pm0 = ctx.Pe0 + p.ra * abs(ctx.I0) ** 2
        self.Iq0 = ctx.eq["Iq"]
        self._c3 = coefficients3(p)                  # the flux-decay model's coefficients (choice P)
        self.last = {}

    def initial_state(self):
        z = [*self.theta_star, 0.0, 0.0, 0.0]
        if self.x3_source == "wdot":
            z.append(0.0)
        return np.array(z)

    def errors(self, x1, x2, x3):
        """Backstepping errors (z1, z2, z3) and u2."""
        z1 = x1
        z2 = x2 + self.q1 * z1
        u2 = -(self.q2 * z2 + z1 + (self.a1 + self.q1) * x2) / self.a2
        return z1, z2, x3 - u2, u2

    def compute(self, meas, est):
        """One step of the law and its adaptive laws, in scalar arithmetic (it runs every 10 ms)."""
        meas, est = self.condition(meas, est)
        p, z, Ts = self.ctx.machine, self._z, self.ctx.Ts
        x = est.x.tolist()
        delta = x[0]
        x1 = wrap_angle(delta - self.delta0)   # estimates are wrapped, the plant's angle is not
        x2 = OMEGA_S * x[1]
        V, I = meas.V, meas.I
        if self.x3_source == "pe":
            x3 = (V * I.conjugate()).real - self.Pm0
        else:
            z[5], dw = deriv_step(float(z[5]), x2, self.N, Ts)
            x3 = (dw - self.a1 * x2) / self.a2
        z1, z2, z3, _ = self.errors(x1, x2, x3)
        th1, th2, b1, b2, b3 = z[0:5].tolist()
        e2, e3 = sabs(x2), sabs(x3)                 # eta = [1, |x2|, |x3|], xi = [x2, x3]
        beta_eta = b1 + b2 * e2 + b3 * e3
        s = beta_eta * z3
        u = -self.a2 * z2 - self.q3 * z3 - (th1 * x2 + th2 * x3) - self.rho1 * math.atan(self.rho2 * s) * beta_eta
        Iq, Id = rotor_frame(I, delta)
        Eq = abs(V + 1j * p.xq * I) if self.eq_choice == "R" else float(py(eq_internal)(self._c3, x[3], Id))
        if self.input_gain == "nominal":
            Iqg = self.Iq0
        else:
            Iqg = Iq if abs(Iq) >= self.iq_min else math.copysign(self.iq_min, Iq if Iq != 0 else 1.0)
        efd = Eq + p.Td10 * u / Iqg
        # adaptive laws (forward Euler for theta, implicit in the sigma-leakage for beta), halted while the
        # exciter cannot deliver the command (conditional adaptation, docs/controllers.md "Under the ceiling"):
        # z3 then measures the ceiling, not a parameter error, and adapting on it winds theta and beta up.
        ceil = self.direct_ceiling(meas, est, Id) if self.anti_windup else None
        saturated = ceil is not None and not (ceil[0] <= efd <= ceil[1])
        if not saturated:
            g = self.adapt_gain * Ts
            z[0] = th1 + g * x2 * z3
            z[1] = th2 + g * x3 * z3
            den = 1.0 + g * self.alpha
            z[2] = (b1 + g * sabs(z3)) / den
            z[3] = (b2 + g * sabs(e2 * z3)) / den
            z[4] = (b3 + g * sabs(e3 * z3)) / den
        self.last = dict(z1=z1, z2=z2, z3=z3, u=u, x1=x1, x2=x2, x3=x3, Eq=Eq, efd=efd, Iq=Iq, saturated=saturated)
        return efd
