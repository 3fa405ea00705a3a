"""Command switches shared by every law: Efd saturation, Efd rate limit, AVR fallback.

All are documented switches with the paper-case defaults (docs/controllers.md, "Switches"):

* ``efd_limits`` (default off; the paper prints none, NOTES 2.1 [choice C4]): clamp a direct
  Efd command to [efd_min, efd_max] = [-5, +5] pu (G9 TF ST1A limits).  For Vss laws (LYPF2)
  the field voltage is formed by the plant's ST1A, whose own clamp is the plant switch
  ``ST1AParams.limits``; ``vss_limits`` optionally clamps the supplementary signal itself.
* ``efd_rate`` (default None = off): maximum |dEfd/dt| in pu/s of a direct Efd command.  The
  limiter needs the previous command, which is then a controller state (``efd_prev``).
* AVR fallback: when the estimate is missing (None), flagged invalid, non-finite, or stale
  (older than ``stale_steps`` exchange steps or ``stale_s`` seconds relative to the PMU frame),
  the law commands mode 'vss' with value 0 and ``fallback=True``: the machine's own ST1A
  regulates alone until a good estimate returns.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CommandLimits:
    efd_limits: bool = False
    efd_max: float = 5.0
    efd_min: float = -5.0
    efd_rate: float | None = None      # pu/s; None = no rate limit
    vss_limits: bool = False
    vss_max: float = 0.2
    vss_min: float = -0.2
    stale_steps: int = 2               # estimate older than this many exchange steps -> fallback
    stale_s: float | None = None       # alternatively an age in seconds


def estimate_problem(meas, est, limits: CommandLimits) -> str | None:
    """Why the estimate cannot be used (a short reason), or None if it is usable."""
    if est is None:
        return "missing"
    if not getattr(est, "valid", True):
        return "invalid"
    x = est.x
    if not isinstance(x, np.ndarray):
        x = np.asarray(x, dtype=float)
    # a finite sum of the six entries means all six are finite (one scalar test, run every step)
    if x.shape != (6,) or not math.isfinite(sum(x.tolist())):
        return "non-finite"
    if meas is not None:
        if meas.step - est.step > limits.stale_steps:
            return "stale"
        if limits.stale_s is not None and meas.t - est.t > limits.stale_s:
            return "stale"
    return None


def measurement_problem(meas) -> str | None:
    if meas is None:
        return "missing measurement"
    V, I = complex(meas.V), complex(meas.I)
    if not math.isfinite(V.real + V.imag + I.real + I.imag) or abs(V) < 1e-3:
        return "bad measurement"
    return None


def saturate(value, lo, hi):
    return min(max(value, lo), hi)


def rate_limit(value, prev, rate, Ts):
    step = rate * Ts
    return saturate(value, prev - step, prev + step)
