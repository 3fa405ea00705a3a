"""A law scaled between the machine's own AVR (s = 0) and a control law (s = 1), for mode tracking.

Not a controller of the paper and not in the registry: the continuation of NOTES 6.1 follows the
open-loop inter-area eigenvalues while the law is blended in, ``lyapgrid.linearize.track_modes``.

* Efd laws (LYP1, LYP2, LYPF1): direct Efd ``(1 - s) KA (Vref - Vr_hat) + s Efd_law``, where Vr_hat
  is the exact held-input replica of the ST1A transducer lag of the measured Vt.  At s = 0 this is
  a *sampled* AVR (the plant's AVR is continuous); its four inter-area modes agree with the
  continuous AVR's to < 1 mHz and 0.01 % damping (Tm constant: 1.15/0.406, 1.39/0.543, 0.17/0.656,
  3.43/0.782 %/Hz); the fast exciter modes differ but are not tracked.
  At s = 1 the command is exactly the law's (Vr_hat then only adds one decoupled real eigenvalue).
* Vss laws (LYPF2): ``s Vss_law`` into the plant's own ST1A, exact at both ends.

The inner law's own memory is part of this wrapper's state vector, so the step-map linearization
perturbs it; a law with ``freeze()`` should be frozen before wrapping.
"""
from __future__ import annotations

import numpy as np

from .base import ExcitationLaw
from .filters import lag_coefficient, lag_step


class BlendedLaw(ExcitationLaw):
    needs_estimate = True

    def __init__(self, inner: ExcitationLaw, s: float):
        self.inner = inner
        self.s = float(s)
        self.name = f"{inner.name}x{self.s:g}"
        self.output = inner.output
        extra = ("Vr_hat",) if inner.output == "efd" else ()
        self._extra = len(extra)
        self._core_names = extra + tuple(f"{n}" for n in inner.state_names)
        self._lag_a = lag_coefficient(inner.ctx.exciter.TR, inner.ctx.Ts)
        super().__init__(inner.ctx)

    def initial_state(self):
        head = [self.ctx.Vt0] if self._extra else []
        return np.concatenate([head, self.inner.get_state()])

    def compute(self, meas, est):
        z = self._z
        k = self._extra
        self.inner.set_state(z[k:])
        u = float(self.inner.compute(meas, est))
        z[k:] = self.inner.get_state()
        if self.output == "vss":
            return self.s * u
        z[0] = lag_step(z[0], abs(meas.V), self._lag_a)
        avr = self.ctx.exciter.KA * (self.ctx.Vref - z[0])
        return (1.0 - self.s) * avr + self.s * u
