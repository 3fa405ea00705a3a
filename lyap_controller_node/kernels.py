"""Compiled cores of the laws that use the machine's model equations (numba, cached; plain Python
without numba).  No equation of the machine is written here: each function calls the device functions
of ``machine_models`` (docs/equations.md) and adds only the law's own algebra.

* ``model_voltage``: the conditioning's V_hat = E''(x_hat) - (Ra + j x''d) I (``emf``,
  ``terminal_voltage``; docs/controllers.md "Noise").
* ``flux_rates``: LYPF1's dE'd, F_q (dE'q/dt without its Efd term), dpsi1d, dpsi2q at the estimate
  (``sixth_order`` with Efd = 0; NOTES 4.3).
* ``f_model``: LYPF2's design model f(x~), Model 2.2 + ST1A transducer with Vss = 0 and the terminal
  phasor as boundary (``emf``, ``stator``, ``st1a`` of the ideal exciter, ``sixth_order``; NOTES 4.4).
* ``critic_step``: one Euler step of LYPF2's critic update (B.1) around ``f_model``;
  ``lypf2_step``: one whole control step of LYPF2 (the law's own algebra around ``critic_step``).
"""
from __future__ import annotations

import cmath
import math

import numpy as np

from machine_models._jit import njit
from machine_models.exciter import NATURAL, X_KA, st1a
from machine_models.sixth_order import I_TD10, emf, rotor, sixth_order, stator, terminal_voltage

from .filters import lag_step, washout_step

NX = 7
IU, JU = np.triu_indices(NX)          # the 28 monomials x_i x_j, i <= j (row-major upper triangle)
NM = IU.shape[0]
# row 3 (dE'q) of P as gamma entries: P[3, j] = w_j gamma[k(3, j)], w = 1 on the diagonal, 1/2 off it
ROW3 = np.array([int(np.flatnonzero((IU == min(3, j)) & (JU == max(3, j)))[0]) for j in range(NX)])
ROW3_W = np.where(np.arange(NX) == 3, 1.0, 0.5)
# LYPF2's parameter vector (``LYPF2Law._kp``)
(K_LAG, K_THETA0, K_TERMINAL, K_WSCALE, K_G4, K_RHO, K_VT0, K_VREF, K_KA, K_TW, K_TS, K_FROZEN, K_AW, K_ALPHA1,
 K_ALPHA2, K_GMAX, K_TM0) = range(17)
AW_OFF, AW_MODEL, AW_FREEZE = 0, 1, 2


@njit
def model_voltage(c, delta, Ed, Eq, psi1d, psi2q, I):
    """Terminal phasor of the local Model 2.2 at the estimate for the measured current: (A9*)."""
    return terminal_voltage(c, emf(c, rotor(delta), Ed, Eq, psi1d, psi2q, 0.0), I)


@njit
def flux_rates(c, Ed, Eq, psi1d, psi2q, Id, Iq):
    """(dE'd/dt, F_q, dpsi1d/dt, dpsi2q/dt) of Model 2.2 at the estimate with the given currents, where
    F_q = dE'q/dt without its Efd term (Model 2.2 with Efd = 0)."""
    d = sixth_order(c, 0.0, Ed, Eq, psi1d, psi2q, 0.0, Id, Iq, 0.0, 0.0, 0.0)
    return d[2], d[3], d[4], d[5]


@njit
def f_model(c, cx, x0, xt, V, Tm, Vref, wscale, out):
    """LYPF2's f(x~) into ``out`` (7): x = x0 + x~ = (delta, w, E'd, E'q, psi1d, psi2q, Vr), the speed entry
    in units of ``wscale`` pu; the ST1A ``cx`` (ideal: Efd = KA (Vref - Vr)) with Vss = 0; boundary V."""
    delta = x0[0] + xt[0]
    Ed, Eq, psi1d, psi2q = x0[2] + xt[2], x0[3] + xt[3], x0[4] + xt[4], x0[5] + xt[5]
    Vr = x0[6] + xt[6]
    ejd = rotor(delta)
    Id, Iq, _, Te = stator(c, ejd, emf(c, ejd, Ed, Eq, psi1d, psi2q, 0.0), V)
    w = xt[1] / wscale
    efd, _, dVr, _, _, _, _ = st1a(cx, Vr, 0.0, abs(V), 0.0, Vref, False, 0.0, NATURAL)
    d = sixth_order(c, w, Ed, Eq, psi1d, psi2q, 0.0, Id, Iq, efd, Tm, Te)
    out[0], out[1], out[2], out[3], out[4], out[5], out[6] = d[0], wscale * d[1], d[2], d[3], d[4], d[5], dVr
    return efd


@njit
def critic_residual(c, cx, x0, xt, V, Tm, Vref, wscale, gamma, mu, g4, lo, hi, clamped, r):
    """The HJB residual e = varrho'gamma + x~'x~ + mu'^2 at x~ (NOTES 4.4) with varrho = dM/dx~ (f + g mu')
    into ``r`` (28); ``clamped``: the model's field voltage KA (Vref - Vr + mu') is clamped to [lo, hi]
    (docs/controllers.md, "Under the ceiling")."""
    F = np.empty(NX)
    free = f_model(c, cx, x0, xt, V, Tm, Vref, wscale, F)
    if clamped:
        F[3] += (min(max(free + cx[X_KA] * mu, lo), hi) - free) * c[I_TD10]
    else:
        F[3] += g4 * mu
    e = 0.0
    for k in range(IU.shape[0]):
        i, j = IU[k], JU[k]
        r[k] = xt[i] * F[j] + xt[j] * F[i]
        e += r[k] * gamma[k]
    for i in range(NX):
        e += xt[i] * xt[i]
    return e + mu * mu


@njit
def critic_step(c, cx, x0, xt, V, Tm, Vref, wscale, gamma, mu, g4, lo, hi, clamped, dt, alpha1, alpha2,
                gamma_max, out):
    """One Euler step of (B.1), gamma' = -alpha1 varrho e/(varrho'varrho + alpha2)^2, into ``out``, then the
    projection onto ||gamma|| <= gamma_max; returns e."""
    r = np.empty(IU.shape[0])
    e = critic_residual(c, cx, x0, xt, V, Tm, Vref, wscale, gamma, mu, g4, lo, hi, clamped, r)
    rr = 0.0
    for k in range(r.shape[0]):
        rr += r[k] * r[k]
    den = (rr + alpha2) ** 2
    s = dt * alpha1 * e / den
    nrm = 0.0
    for k in range(r.shape[0]):
        out[k] = gamma[k] - s * r[k]
        nrm += out[k] * out[k]
    nrm = math.sqrt(nrm)
    if nrm > gamma_max:
        for k in range(r.shape[0]):
            out[k] *= gamma_max / nrm
    return e


@njit
def mu_prime(gamma, xt, g4):
    """LYPF2's mu' = -g4 P[3] x~ with P[3, j] read straight from gamma (P_33 = gamma_33, P_3j = gamma_3j/2)."""
    s = 0.0
    for j in range(NX):
        s += gamma[ROW3[j]] * ROW3_W[j] * xt[j]
    return -g4 * s


@njit
def lypf2_step(c, cx, x0, x, V, Tm, z, gamma_fixed, kp, ceil, xt, out):
    """One control step of LYPF2 (docs/controllers.md "LYPF2", NOTES 4.4) on the law state z = [Vr_hat,
    washout, gamma (28, unless frozen)]: the local Vr replica, x~ (load-angle reference if ``kp[K_TERMINAL]``),
    mu' and mu'', Vss = washout(mu' + mu''), the saturation test against ``ceil`` = (has, lo, hi) and
    one step of the critic (``critic_step``) unless frozen or halted.  x~ into ``xt``; ``out`` = (mu',
    mu'', Vss, e (nan: no adaptation), saturated).  Returns Vss."""
    Vt = abs(V)
    vr = lag_step(z[0], Vt, kp[K_LAG])                    # transducer replica 1/(1 + s Tr), held input
    z[0] = vr
    d1 = x[0] - x0[0]
    Vm = V
    if kp[K_TERMINAL] != 0.0:                             # load angle: (delta - theta) - (delta0 - theta0)
        d1 -= cmath.phase(V) - kp[K_THETA0]
        Vm = Vt * (math.cos(kp[K_THETA0]) + 1j * math.sin(kp[K_THETA0]))   # same delta - theta
    xt[0] = (d1 + np.pi) % (2.0 * np.pi) - np.pi          # an angle difference (the estimate is wrapped)
    xt[1] = kp[K_WSCALE] * x[1]
    for k in range(2, 6):
        xt[k] = x[k] - x0[k]
    xt[6] = vr - x0[6]
    frozen = kp[K_FROZEN] != 0.0
    gamma = gamma_fixed if frozen else z[2:2 + NM]
    mu1 = mu_prime(gamma, xt, kp[K_G4])
    mu2 = -kp[K_RHO] * math.cos(x[0] - cmath.phase(V)) * (Vt - kp[K_VT0])
    z[1], vss = washout_step(z[1], mu1 + mu2, kp[K_TW], kp[K_TS])    # washout sTw/(1 + sTw)
    aw = int(kp[K_AW])
    saturated = False
    if aw != AW_OFF and not frozen and ceil[0] != 0.0:
        demand = kp[K_KA] * (kp[K_VREF] + vss - vr)
        saturated = not (ceil[1] <= demand <= ceil[2])
    e = np.nan
    if not frozen and not (saturated and aw == AW_FREEZE):
        g = np.empty(NM)
        e = critic_step(c, cx, x0, xt, Vm, Tm, kp[K_VREF], kp[K_WSCALE], gamma, mu1, kp[K_G4], ceil[1], ceil[2],
                        saturated and aw == AW_MODEL, kp[K_TS], kp[K_ALPHA1], kp[K_ALPHA2], kp[K_GMAX], g)
        for k in range(NM):
            z[2 + k] = g[k]
    out[0], out[1], out[2], out[3], out[4] = mu1, mu2, vss, e, 1.0 if saturated else 0.0
    return vss
