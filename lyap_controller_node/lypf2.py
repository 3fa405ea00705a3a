"""LYPF2: nonlinear optimal (adaptive-critic) supplementary excitation control (eqs. 12-25, App. B).

Derivation and every sign/unit choice: docs/controllers.md, section "LYPF2" (NOTES 4.4).

Local state (n_x = 7; E'dc is absent because x''d = x''q):

    x~ = [delta - delta0, dw, E'd - E'd0, E'q - E'q0, psi1d - psi1d0, psi2q - psi2q0, Vr - Vr0]
    dw = omega_hat in pu slip ([choice], ``omega_unit='pu'``, default since issue 5; 'rad/s' =
    OMEGA_S * omega_hat is the NOTES 4.0 reading), angles in rad, the rest in pu.  The unit sets
    the weight of the speed in Q = I_7 and hence the LQR gamma0: with rad/s the law is a high-gain
    angle/flux controller (inter-area modes dragged to 0.01-0.06 Hz, CE 120x the PSS's), with pu a
    PSS-like damping controller (inter-area frequencies kept, damping above the PSS), which is what
    the paper reports for LYPF2 (Table I, III).  docs/controllers.md, "LYPF2".
    x~' = f(x~) + g mu~ + l dVt,   g = [0, 0, 0, KA/T'd0, 0, 0, 0]'   (12)

f: the local Model 2.2 + ST1A transducer with Vss = 0 and Tm = Tm_hat (or Tm0), evaluated at
the estimate, the local Vr replica and the **measured** terminal phasor ([choice C11]).

    V(x~) = gamma' M(x~),  M = [x_i x_j, i <= j] (28 terms, row-major upper triangle)    (22)
    mu'  = -R^-1 g' V_x / 2 = -(KA/(2 T'd0)) dV/dx~_4                                   (20)
    mu'' = -rho dVt,  rho = (g'g)^-1 g' l = (xd - x'd) Kd1 cos(delta - theta)/(x''d KA)  (15)
    (B.1) gamma' = -alpha1 varrho e/(varrho'varrho + alpha2)^2,
          varrho = (dM/dx~)(f + g mu'),  e = varrho'gamma + x~'x~ + mu'^2 (HJB residual),
          alpha1 = 7.6, alpha2 = 1, Q = I_7, R = 1, Euler step at the exchange interval.
    Vss = washout_{Tw = 10 s}(mu' + mu'')  into the ST1A: Efd = KA (Vref + Vss - Vr)    (23)-(25)

gamma(0) [choice C12]: LQR of the local linearization A = df/dx~ at the equilibrium with the
terminal phasor held (scipy.linalg.solve_continuous_are), gamma_ii = P_ii, gamma_ij = 2 P_ij.
``freeze()`` stops adaptation; frozen gamma is a parameter, not part of the state vector.
Vr is a local replica of the ST1A transducer filter of the measured Vt (state ``Vr_hat``).
"""
from __future__ import annotations

import cmath
import math

import numpy as np
from scipy.linalg import solve_continuous_are

from dataclasses import replace

from machine_models import OMEGA_S
from machine_models.exciter import st1a_coefficients
from machine_models.sixth_order import emf, rotor

from . import kernels
from .conditioning import LAW_SIGNALS
from .base import ExcitationLaw
from .filters import lag_coefficient

NX = 7
IU, JU = np.triu_indices(NX)
NM = len(IU)  # 28
X_NAMES = ("ddelta", "dw", "dEd", "dEq", "dpsi1d", "dpsi2q", "dVr")
GAMMA_NAMES = tuple(f"gamma_m{i + 1}{j + 1}" for i, j in zip(IU, JU))


def gamma_to_P(gamma):
    """Symmetric P with V = x'Px = gamma'M(x): P_ii = gamma_ii, P_ij = P_ji = gamma_ij/2."""
    P = np.zeros((NX, NX))
    P[IU, JU] = gamma
    return 0.5 * (P + P.T)          # diagonal: (g_ii + g_ii)/2 = g_ii; off-diagonal g_ij/2


def P_to_gamma(P):
    P = 0.5 * (P + P.T)
    g = 2.0 * P[IU, JU]
    g[IU == JU] *= 0.5
    return g


def basis(x):
    """M(x): the 28 quadratic monomials x_i x_j, i <= j."""
    return x[IU] * x[JU]


def basis_rate(x, F):
    """varrho = (dM/dx) F: d(x_i x_j)/dt along x' = F."""
    return x[IU] * F[JU] + x[JU] * F[IU]


class LYPF2Law(ExcitationLaw):
    name = "LYPF2"
    output = "vss"
    state_names = ("Vr_hat", "w_wash") + GAMMA_NAMES

    def __init__(self, ctx, limits=None, alpha1=7.6, alpha2=1.0, Tw=10.0, omega_unit="pu",
                 gamma0=None, adapt=True, gamma_bound=10.0, use_tm_estimate=True, design_x_ext=None,
                 angle_ref="terminal", signals=LAW_SIGNALS, anti_windup=True):
        if omega_unit not in ("rad/s", "pu"):
            raise ValueError(f"omega_unit must be 'rad/s' or 'pu', got {omega_unit!r}")
        self.alpha1, self.alpha2, self.Tw = float(alpha1), float(alpha2), float(Tw)
        self.wscale = OMEGA_S if omega_unit == "rad/s" else 1.0
        self.use_tm_estimate = bool(use_tm_estimate)
        if anti_windup is True or anti_windup is False:
            anti_windup = "model" if anti_windup else "off"
        if anti_windup not in ("model", "freeze", "off"):
            raise ValueError(f"anti_windup must be 'model', 'freeze' or 'off', got {anti_windup!r}")
        self.anti_windup = anti_windup
        p, ex, eq = ctx.machine, ctx.exciter, ctx.eq
        self.KA = float(ex.KA)
        self.TR = float(ex.TR)
        self.g4 = self.KA / p.Td10
        self.x0 = np.array([eq["delta"], 0.0, eq["Ed"], eq["Eq"], eq["psi1d"], eq["psi2q"], ctx.Vt0])
        self._x0l = self.x0.tolist()
        self._Vt0, self._Vref, self._Ts = float(ctx.Vt0), float(ctx.Vref), float(ctx.Ts)
        self._c = ctx.c6                                            # Model 2.2 coefficients (machine_models)
        self._cx = st1a_coefficients(replace(ex, model="ideal", TA=0.0))   # f's exciter: KA (Vref + Vss - Vr)
        self._kp = None                              # parameters of kernels.lypf2_step (built on first use)
        self._ceil = np.zeros(3)
        self._out = np.zeros(5)
        self._rho_k = float((p.xd - p.xd1) * p.Kd1 / (p.xd2 * self.KA))
        self.Tm0 = ctx.Pe0 + p.ra * abs(ctx.I0) ** 2
        self._lag_a = lag_coefficient(self.TR, ctx.Ts)
        self.design_x_ext = None if design_x_ext is None else float(design_x_ext)
        if angle_ref not in ("absolute", "terminal"):
            raise ValueError(f"angle_ref must be 'absolute' or 'terminal', got {angle_ref!r}")
        self.angle_ref = angle_ref
        self.theta0 = float(np.angle(ctx.V0))
        self.ctx = ctx  # needed by f_model before the base initializer runs
        self.A_loc = self.local_jacobian(ctx)
        if gamma0 is None:
            B = np.zeros((NX, 1))
            B[3, 0] = self.g4
            self.P_lqr = solve_continuous_are(self.A_loc, B, np.eye(NX), np.eye(1))
            gamma0 = P_to_gamma(self.P_lqr)
        self.gamma0 = np.asarray(gamma0, dtype=float).copy()
        if self.gamma0.shape != (NM,):
            raise ValueError(f"gamma0 must have {NM} entries")
        self.gamma_max = float(gamma_bound) * float(np.linalg.norm(self.gamma0))
        self.frozen = not adapt
        self._gamma_fixed = self.gamma0.copy()
        if self.frozen:
            self._core_names = LYPF2Law.state_names[:2]
        super().__init__(ctx, limits, signals)
        self.last = {}

    # ------------------------------------------------------------------ model
    def f_model(self, xt, V, Tm=None):
        """f(x~): local Model 2.2 + ST1A transducer, Vss = 0, terminal phasor V as boundary
        (``kernels.f_model``: machine_models' equations at x0 + x~)."""
        F = np.empty(NX)
        kernels.f_model(self._c, self._cx, self.x0, np.asarray(xt, dtype=float), complex(V),
                        float(self.Tm0 if Tm is None else Tm), self._Vref, self.wscale, F)
        return F

    def design_voltage(self, xt):
        """Terminal phasor of the design model: held at V0, or behind x_ext from a fixed source."""
        ctx = self.ctx
        if self.design_x_ext is None:
            return ctx.V0
        p = ctx.machine
        xe = self.design_x_ext
        Eb = ctx.V0 - 1j * xe * ctx.I0
        x = self.x0 + xt
        Epp = emf(self._c, rotor(x[0]), x[2], x[3], x[4], x[5], 0.0)
        I = (Epp - Eb) / (p.ra + 1j * (p.xd2 + xe))     # E'' behind x''d + x_ext to the source Eb
        return Eb + 1j * xe * I

    def local_jacobian(self, ctx, h=1e-6):
        """A_loc = df/dx~ at the equilibrium of the design model (central differences).

        Default (NOTES C12): terminal phasor held at V0.  With ``design_x_ext`` the machine is
        connected to a fixed source through x_ext (chosen so that the operating point is V0, I0).
        """
        A = np.zeros((NX, NX))
        for k in range(NX):
            e = np.zeros(NX)
            e[k] = h
            A[:, k] = (self.f_model(e, self.design_voltage(e)) - self.f_model(-e, self.design_voltage(-e))) / (2 * h)
        return A

    def rho(self, delta, V):
        return self._rho_k * math.cos(delta - cmath.phase(V))

    # ------------------------------------------------------------------ critic
    @property
    def gamma(self):
        return self._gamma_fixed.copy() if self.frozen else self._z[2:2 + NM].copy()

    def initial_state(self):
        z = [self.ctx.Vt0, 0.0]
        if not self.frozen:
            z += list(self.gamma0)
        return np.array(z)

    def freeze(self, gamma=None):
        """Stop adaptation; keep the current gamma (or the one given) as a fixed parameter."""
        g = self.gamma if gamma is None else np.asarray(gamma, float)
        head, tail = self._z[:2].copy(), self._cond_slice().copy()
        self._gamma_fixed = g.copy()
        self.frozen = True
        self._n_law = 2
        self.state_names = LYPF2Law.state_names[:2] + self._cond.state_names
        self._n_core = len(self.state_names)
        self._z = np.concatenate([head, tail])

    def unfreeze(self):
        head, tail = self._z[:2].copy(), self._cond_slice().copy()
        self.frozen = False
        self._n_law = len(LYPF2Law.state_names)
        self.state_names = LYPF2Law.state_names + self._cond.state_names
        self._n_core = len(self.state_names)
        self._z = np.concatenate([head, self._gamma_fixed, tail])

    def mu_prime(self, xt, gamma):
        """-g4 P[3] x~ with P[3, j] read straight from gamma (P_33 = gamma_33, P_3j = gamma_3j / 2)."""
        return float(kernels.mu_prime(np.asarray(gamma, dtype=float), np.asarray(xt, dtype=float), self.g4))

    def hjb_residual(self, xt, V, gamma, Tm=None, mu=None, ceil=None):
        """e = varrho'gamma + Q + mu'R mu' at x~ (the residual of (18)/(21) with mu' of (20));
        ``mu``: mu'(x~, gamma) when the caller has it already.  ``ceil``: the exciter's (lower, upper)
        field-voltage bounds; the model's field voltage KA (Vref - Vr + mu') is then clamped as the
        plant's is (the saturation-consistent critic, docs/controllers.md "Under the ceiling").
        Returns (e, varrho, mu)."""
        xt = np.asarray(xt, dtype=float)
        gamma = np.asarray(gamma, dtype=float)
        if mu is None:
            mu = self.mu_prime(xt, gamma)
        r = np.empty(NM)
        lo, hi = (0.0, 0.0) if ceil is None else (float(ceil[0]), float(ceil[1]))
        e = kernels.critic_residual(self._c, self._cx, self.x0, xt, complex(V), float(self.Tm0 if Tm is None else Tm),
                                    self._Vref, self.wscale, gamma, float(mu), self.g4, lo, hi, ceil is not None, r)
        return float(e), r, mu

    def adapt_step(self, gamma, xt, V, Tm=None, dt=None, mu=None, ceil=None):
        """One Euler step of (B.1) with the norm projection [choice]; returns (new gamma, residual e)."""
        dt = self.ctx.Ts if dt is None else dt
        xt = np.asarray(xt, dtype=float)
        gamma = np.asarray(gamma, dtype=float)
        if mu is None:
            mu = self.mu_prime(xt, gamma)
        lo, hi = (0.0, 0.0) if ceil is None else (float(ceil[0]), float(ceil[1]))
        g = np.empty(NM)
        e = kernels.critic_step(self._c, self._cx, self.x0, xt, complex(V), float(self.Tm0 if Tm is None else Tm),
                                self._Vref, self.wscale, gamma, float(mu), self.g4, lo, hi, ceil is not None,
                                float(dt), self.alpha1, self.alpha2, self.gamma_max, g)
        return g, float(e)

    # ------------------------------------------------------------------ law
    def _law_parameters(self):
        """The parameter vector of ``kernels.lypf2_step`` (rebuilt when the law freezes or unfreezes)."""
        kp = np.zeros(17)
        kp[kernels.K_LAG], kp[kernels.K_THETA0] = self._lag_a, self.theta0
        kp[kernels.K_TERMINAL] = float(self.angle_ref == "terminal")
        kp[kernels.K_WSCALE], kp[kernels.K_G4], kp[kernels.K_RHO] = self.wscale, self.g4, self._rho_k
        kp[kernels.K_VT0], kp[kernels.K_VREF], kp[kernels.K_KA] = self._Vt0, self._Vref, self.KA
        kp[kernels.K_TW], kp[kernels.K_TS], kp[kernels.K_FROZEN] = self.Tw, self._Ts, float(self.frozen)
        kp[kernels.K_AW] = {"off": kernels.AW_OFF, "model": kernels.AW_MODEL, "freeze": kernels.AW_FREEZE}[self.anti_windup]
        kp[kernels.K_ALPHA1], kp[kernels.K_ALPHA2], kp[kernels.K_GMAX] = self.alpha1, self.alpha2, self.gamma_max
        kp[kernels.K_TM0] = self.Tm0
        return kp

    def compute(self, meas, est):
        meas, est = self.condition(meas, est)
        kp = self._kp
        if kp is None or kp[kernels.K_FROZEN] != float(self.frozen):
            kp = self._kp = self._law_parameters()
        ceil = self._ceil
        ceil[0] = 0.0
        # The critic learns from the HJB residual of a model whose field voltage is KA (Vref + Vss - Vr);
        # while the exciter sits at its ceiling that model is wrong and the residual says nothing about
        # gamma: adaptation is halted (docs/controllers.md, "Under the ceiling").
        if self.anti_windup != "off" and not self.frozen:
            c = self.field_ceiling(meas, est)
            if c is not None:
                ceil[0], ceil[1], ceil[2] = 1.0, c[0], c[1]
        Tm = est.Tm if (self.use_tm_estimate and est.Tm is not None) else self.Tm0
        xt, out = np.empty(NX), self._out
        vss = kernels.lypf2_step(self._c, self._cx, self.x0, est.x, complex(meas.V), float(Tm), self._z,
                                 self._gamma_fixed, kp, ceil, xt, out)
        e = out[3]
        self.last = dict(mu1=out[0], mu2=out[1], vss=vss, hjb=None if math.isnan(e) else e, xt=xt,
                         saturated=bool(out[4]))
        return vss
