"""Compiled numerical steps of the UKF cycle (numba, cached; plain Python without numba).

The cycle itself (hold of V and Efd, gate and release, non-finite inputs, covariance repair, counters)
is ``dse_node.bank.UKFBank.update``; these are its arithmetic, member by member (each generator's
numbers come from its own arrays only):

* ``sigma_points``: filterpy's scheme, centre then x + L[:, k] then x - L[:, k] with L L' = c P (the
  Cholesky factor; a member without one is flagged, not computed);
* ``predict``: the process model's RK4 over every sigma point (``process_models.propagate``, which runs
  machine_models' equations) and the unscented transform (mean, residuals, covariance + Q);
* ``innovate``: the measurement through the same points (``process_models._current``: the stator
  current), the innovation covariance with R, the normalized innovation squared and the gain update.
"""
from __future__ import annotations

import math

import numpy as np

from machine_models._jit import njit

from .process_models import _current, _load, propagate


@njit
def _cholesky(A, L):
    """Lower Cholesky factor of the symmetric A (its lower triangle, as LAPACK's potrf 'L') into L;
    False when A is not positive definite (or not finite)."""
    n = A.shape[0]
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j):
            L[i, j] = 0.0
        for i in range(j + 1, n):
            t = A[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / d
    return True


@njit
def sigma_points(x, P, c, S, ok):
    """Sigma points (n, G, 2n+1) into S of every member's (x[g], P[g]); ok[g] False where c P[g] has no
    Cholesky factor (S[:, g] then untouched)."""
    G, n = x.shape
    A = np.empty((n, n))
    L = np.empty((n, n))
    for g in range(G):
        for i in range(n):
            for j in range(n):
                A[i, j] = c * P[g, i, j]
        ok[g] = _cholesky(A, L)
        if not ok[g]:
            continue
        for i in range(n):
            S[i, g, 0] = x[g, i]
            for k in range(n):
                S[i, g, 1 + k] = x[g, i] + L[i, k]
                S[i, g, 1 + n + k] = x[g, i] - L[i, k]


@njit
def unscented(S, Wm, Wc, Q, q, active, x, dx, P):
    """Mean x (G, n), residuals dx (n, G, m) and covariance P (G, n, n) of the points S, plus q Q.
    Every sum runs over the points in their order; the point loop is outermost so that the n(n+1)/2
    sums of a member advance together (independent additions, not one long chain)."""
    n, G, m = S.shape
    acc = np.empty((n, n))
    for g in range(G):
        if not active[g]:
            continue
        for i in range(n):
            x[g, i] = 0.0
        for j in range(m):
            for i in range(n):
                x[g, i] += Wm[j] * S[i, g, j]
        for j in range(m):
            for i in range(n):
                dx[i, g, j] = S[i, g, j] - x[g, i]
        for a in range(n):
            for b in range(a, n):
                acc[a, b] = 0.0
        for j in range(m):
            w = Wc[j]
            for a in range(n):
                da = dx[a, g, j]
                for b in range(a, n):
                    acc[a, b] += da * (dx[b, g, j] * w)
        for a in range(n):
            for b in range(a, n):
                P[g, a, b] = acc[a, b] + q * Q[g, a, b]
                P[g, b, a] = acc[a, b] + q * Q[g, b, a]


@njit
def predict(kind, C, S0, V, Efd, dt, substeps, Wm, Wc, Q, q, active, S, x, dx, P):
    """For the members with ``active``: propagated points S (RK4 over dt with V, Efd held; S0 itself if
    dt <= 0), their mean x, residuals dx and covariance P + q Q (q = dt/Ts, 0 if dt <= 0)."""
    if dt > 0:
        propagate(kind, S0, V, Efd, C, dt, substeps, active, S)
    else:
        S[...] = S0
    unscented(S, Wm, Wc, Q, q, active, x, dx, P)


@njit
def innovate(kind, C, S, dx, x_pred, P_pred, Wm, Wc, V, I, z_var, x_meas, r_floor2, upd, xu, Pu, nis, okinv):
    """For every member with ``upd``: the measurement [Re I, Im I] of each point S (the stator current
    for the terminal phasor V), the innovation y and its covariance Pz + R, R = r I with
    r = max(z_var (|I|^2 + (|V|/x_meas)^2), r_floor2) per component (NOTES 5), the normalized innovation
    squared y' Pz^-1 y (inf where Pz is not invertible, okinv False) and the update xu = x_pred + K y,
    Pu = P_pred - K Pz K', K = Pxz Pz^-1.  Returns True when every updated member's Pz is invertible."""
    n, G, m = S.shape
    all_ok = True
    Z = np.empty((m, 2))
    K = np.empty((n, 2))
    for g in range(G):
        if not upd[g]:
            continue
        z0 = 0.0
        z1 = 0.0
        for j in range(m):
            Ij = _current(kind, C[g], _load(S, g, j), V[g])
            Z[j, 0], Z[j, 1] = Ij.real, Ij.imag
            z0 += Wm[j] * Ij.real
            z1 += Wm[j] * Ij.imag
        a = d = b01 = b10 = 0.0
        for j in range(m):
            e0, e1 = Z[j, 0] - z0, Z[j, 1] - z1
            Z[j, 0], Z[j, 1] = e0, e1
            a += e0 * (Wc[j] * e0)
            b01 += e0 * (Wc[j] * e1)
            b10 += e1 * (Wc[j] * e0)
            d += e1 * (Wc[j] * e1)
        aI, aV = abs(I[g]), abs(V[g]) / x_meas[g]
        r = max(z_var[g] * (aI * aI + aV * aV), r_floor2[g])
        a += r
        d += r
        y0, y1 = I[g].real - z0, I[g].imag - z1
        b = 0.5 * (b01 + b10)
        det = a * d - b * b
        okinv[g] = det > 0 and a > 0
        if not okinv[g]:
            nis[g] = np.inf
            all_ok = False
            continue
        i00, i01, i11 = d / det, -b / det, a / det
        nis[g] = y0 * (i00 * y0 + i01 * y1) + y1 * (i01 * y0 + i11 * y1)
        for i in range(n):
            p0 = 0.0
            p1 = 0.0
            for j in range(m):
                w = dx[i, g, j] * Wc[j]
                p0 += w * Z[j, 0]
                p1 += w * Z[j, 1]
            K[i, 0] = p0 * i00 + p1 * i01
            K[i, 1] = p0 * i01 + p1 * i11
            xu[g, i] = x_pred[g, i] + (K[i, 0] * y0 + K[i, 1] * y1)
        for i in range(n):
            k0 = K[i, 0] * a + K[i, 1] * b10
            k1 = K[i, 0] * b01 + K[i, 1] * d
            for j in range(n):
                Pu[g, i, j] = P_pred[g, i, j] - (k0 * K[j, 0] + k1 * K[j, 1])
    return all_ok


@njit
def finalize(x, P, i_delta, Ps):
    """The end of a cycle: every member's rotor angle wrapped to [-pi, pi) (in place), its covariance
    symmetrized into Ps; returns (every state finite, every covariance finite with positive angle and
    speed variances)."""
    G, n = x.shape
    x_ok = True
    P_ok = True
    for g in range(G):
        x[g, i_delta] = (x[g, i_delta] + np.pi) % (2.0 * np.pi) - np.pi
        for i in range(n):
            if not math.isfinite(x[g, i]):
                x_ok = False
        for i in range(n):
            for j in range(n):
                v = (P[g, i, j] + P[g, j, i]) * 0.5
                Ps[g, i, j] = v
                if not math.isfinite(v):
                    P_ok = False
        if not (Ps[g, 0, 0] > 0.0 and Ps[g, 1, 1] > 0.0):
            P_ok = False
    return x_ok, P_ok
