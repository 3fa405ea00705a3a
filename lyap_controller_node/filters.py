"""Discrete filters shared by the control laws (pure functions on explicit state).

Approximate derivative (NOTES 4.0, [choice C8]).  Remark 1 of the paper prints ``Ns/(Ns+1)``;
for large N that is a unity gain, not a derivative.  The intended block is the standard
approximate differentiator ``D(s) = N s/(s + N)`` (N = 100 rad/s), realized with one state x_f:

    x_f' = N (u - x_f),      d = N (u - x_f)

and discretized by backward Euler at the exchange interval Ts (stable for any N Ts):

    x_f[k] = (x_f[k-1] + N Ts u[k]) / (1 + N Ts),   d[k] = N (u[k] - x_f[k])
           = N (u[k] - x_f[k-1]) / (1 + N Ts)

which is algebraically the same as NOTES' two-memory form
``d[k] = (N (u[k] - u[k-1]) + d[k-1])/(1 + N Ts)``, with one state instead of two.  At a steady
input x_f = u and d = 0.  This is never a raw difference (u[k]-u[k-1])/Ts of noisy data: the
high-frequency gain is N/(1 + N Ts) = 50 1/s at N = 100, Ts = 10 ms, not 1/Ts = 100 1/s.

Washout ``s Tw/(1 + s Tw)`` (LYPF2 Vss, [choice C13]), backward Euler:

    w[k] = (w[k-1] + (Ts/Tw) u[k]) / (1 + Ts/Tw),   y[k] = u[k] - w[k]

First-order lag ``1/(1 + s T)`` (ST1A transducer replica), exact for a held input:

    y[k] = a y[k-1] + (1 - a) u[k],   a = exp(-Ts/T)

``washout_step`` and ``lag_step`` are compiled (numba): LYPF2's compiled step calls them.
"""
from __future__ import annotations

import math

from machine_models._jit import njit

DERIV_N = 100.0  # rad/s [choice C8]


def deriv_step(xf, u, N, Ts):
    """One backward-Euler step of N s/(s+N): returns (new filter state, derivative estimate)."""
    xf_new = (xf + N * Ts * u) / (1.0 + N * Ts)
    return xf_new, N * (u - xf_new)


@njit
def washout_step(w, u, Tw, Ts):
    """One backward-Euler step of sTw/(1+sTw): returns (new state, output)."""
    r = Ts / Tw
    w_new = (w + r * u) / (1.0 + r)
    return w_new, u - w_new


def lag_coefficient(T, Ts):
    return math.exp(-Ts / T)


@njit
def lag_step(y, u, a):
    """One exact (held-input) step of 1/(1+sT) with a = exp(-Ts/T)."""
    return a * y + (1.0 - a) * u
