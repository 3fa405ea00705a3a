"""Per-generator unscented Kalman filter (decentralized DSE, paper Sec. VI-B, NOTES 5): a bank of one.

One ``LocalUKF`` per generator.  It knows its own machine parameters and its own PMU frames
(terminal V and I phasors) and nothing of the network.  The filter cycle itself (hold of V and Efd,
predict, update, chi-square gate and its release, non-finite input, covariance repair, counters and
events) is written once, in :class:`dse_node.bank.UKFBank`; a ``LocalUKF`` is a ``UKFBank`` of one
member with the one-generator interface (``update(meas, efd, efd_start) -> LocalEstimate``, the
state, covariance and counters as attributes).  So a ROS DSE node's filter and the in-process
bank's member for the same generator are the same code, not two codes kept equal by a test.

Sigma points and weights are filterpy's (``JulierSigmaPoints`` or ``MerweScaledSigmaPoints``: their
``Wm``, ``Wc``, computed by ``dse_node.sigma`` and tested equal to filterpy's); the cycle draws the points with filterpy's scheme from the Cholesky factor of
(lambda + n) P (tests/test_ukf_cycle.py holds it against filterpy's ``UnscentedKalmanFilter``).

Cycle on receipt of frame k (time t_k, measured V_k, I_k, and the locally measured Efd), see
:meth:`dse_node.bank.UKFBank.update`:

1. predict from t_{k-1} to t_k: sigma points of (x, P), RK4 over the interval with ``substeps`` steps,
   V and Efd held at the value chosen by ``tuning.hold_v`` / ``tuning.hold_efd`` ([choice] defaults
   ``"end"`` for V: the value of frame k, which the filter has in hand when it predicts; ``"mean"`` for
   Efd), plus Q;
2. update with z = [Re I_k, Im I_k] through the same (propagated) sigma points, R from the TVE
   (NOTES 5: ``sigma_I^2 + (sigma_V/x'')^2`` per component);
3. chi-square gate on the normalized innovation squared; a rejected frame keeps the prediction.

Robustness counters (attributes): ``n_steps``, ``n_rejected`` (gate), ``n_nonfinite`` (non-finite V, I
or Efd), ``n_gate_released`` (a frame accepted although over the gate, after ``max_consecutive_rejects``
rejections in a row, so that a real, large transient cannot lock the filter out), ``n_cov_repairs``
(covariance not positive definite: reset), with ``events`` a list of (step, t, text).
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from machine_models import wrap_angle
from machine_models.signals import LocalEstimate, LocalMeasurement

from .bank import FilterIntrospection, MemberSeed, UKFBank
from .sigma import Julier, MerweScaled
from .tuning import DSETuning

__all__ = ["LocalUKF", "FilterIntrospection", "wrap_angle"]


def _member_property(name, doc, cast=None):
    """A LocalUKF attribute that lives in member 0 of its bank (``bank.<name>[0]``)."""
    def get(self):
        v = getattr(self._b, name)[0]
        return cast(v) if cast else v

    def set_(self, value):
        getattr(self._b, name)[0] = value

    return property(get, set_, doc=doc)


class LocalUKF(FilterIntrospection):
    """UKF for one generator; build it with :func:`dse_node.factory.make_estimator`.

    A :class:`dse_node.bank.UKFBank` of one member (``self.bank``); every attribute below reads and
    writes that member."""

    def __init__(self, model, tuning: DSETuning, x0, Ts: float, gen: int | None = None):
        self.model = model
        self.tuning = tuning
        self.gen = gen
        self.Ts = float(Ts)
        n = model.n
        self.n = n
        if tuning.sigma == "julier":
            self.points = Julier(n, kappa=tuning.kappa)
        elif tuning.sigma == "merwe":
            self.points = MerweScaled(n, alpha=tuning.alpha, beta=tuning.beta, kappa=tuning.kappa)
        else:
            raise ValueError(f"unknown sigma-point set {tuning.sigma!r} (julier, merwe)")
        self.Wm, self.Wc = self.points.Wm, self.points.Wc
        x = np.asarray(x0, dtype=float).copy()
        if x.shape != (n,):
            raise ValueError(f"initial state must have {n} entries ({', '.join(model.state_names)})")
        x[model.i_delta] = wrap_angle(x[model.i_delta])
        seed = MemberSeed(model=model, tuning=tuning, gen=gen, Ts=self.Ts, points=self.points, x=x,
                          Q=tuning.Q(model, self.Ts), P0=tuning.P0(model),
                          z_var=(tuning.tve_pct / 100.0 / 3.0) ** 2 * tuning.r_scale,
                          gate=float(tuning.gate) if tuning.gate else math.inf)
        self._b = UKFBank([seed])
        self._b.predict_hook = self._cycle_predict
        self._S0 = None

    @property
    def bank(self) -> UKFBank:
        """The bank of one that runs this filter's cycle."""
        return self._b

    def retune(self, tuning: DSETuning):
        """Measure with ``tuning``'s noise terms (TVE class, R scale, gate) from the next frame on; the
        state, covariance and input memory stay.  The fields that shape the filter (process model,
        sigma points, Q, P0, hold rules) cannot change on a running filter."""
        fixed = [k for k in ("sigma", "kappa", "alpha", "beta", "substeps", "hold_v", "hold_efd", "q_sixth", "q_third",
                             "p0_sixth", "p0_third", "update_first", "max_consecutive_rejects", "max_events")
                 if getattr(tuning, k) != getattr(self.tuning, k)]
        if fixed:
            raise ValueError(f"G{self.gen}: {', '.join(fixed)} cannot change on a running filter")
        self.tuning = tuning
        if isinstance(getattr(self._b, "tunings", None), list):
            self._b.tunings[0] = tuning
        self._b.z_var[0] = tuning.z_var
        self._b.gate[0] = float(tuning.gate) if tuning.gate else math.inf

    # ---------------------------------------------------------------- state of member 0
    x = _member_property("x", "state estimate (n,), in the model's state order")
    P = _member_property("P", "covariance (n, n)")
    _x_good = _member_property("_x_good", "last finite estimate (restored after a non-finite one)")
    n_steps = _member_property("n_steps", "frames processed", int)
    n_rejected = _member_property("n_rejected", "frames rejected by the innovation gate", int)
    n_nonfinite = _member_property("n_nonfinite", "non-finite PMU frames", int)
    n_gate_released = _member_property("n_gate_released", "frames accepted over the gate (release)", int)
    n_cov_repairs = _member_property("n_cov_repairs", "covariance resets to P0", int)
    consecutive_rejects = _member_property("consecutive_rejects", "gate rejections in a row", int)
    last_nis = _member_property("last_nis", "normalized innovation squared of the last update", float)
    Q = property(lambda s: s._b.Q[0], doc="process noise per frame interval (n, n)")
    P0 = property(lambda s: s._b.P0[0], doc="initial (and reset) covariance (n, n)")
    z_var = property(lambda s: float(s._b.z_var[0]), doc="(TVE/3)^2 r_scale: relative measurement variance")
    gate = property(lambda s: float(s._b.gate[0]), doc="chi-square threshold of the innovation gate")

    @property
    def events(self):
        return self._b.events[0]

    @events.setter
    def events(self, ev):
        self._b.events[0] = deque(ev, maxlen=self.tuning.max_events)

    @property
    def t_last(self):
        return self._b.t_last_of(0)

    @t_last.setter
    def t_last(self, t):
        self._b.set_memory(0, t_last=t)

    @property
    def V_last(self):
        return complex(self._b.V_last[0]) if self._b.V_known[0] else None

    @V_last.setter
    def V_last(self, V):
        self._b.set_memory(0, V_last=V)

    @property
    def efd_last(self):
        return float(self._b.efd_last[0]) if self._b.efd_known[0] else None

    @efd_last.setter
    def efd_last(self, e):
        self._b.set_memory(0, efd_last=e)

    # ---------------------------------------------------------------- filter
    def predict(self, dt, V, efd):
        """Propagate (x, P) over dt with V and Efd held: propagated sigma points (m, n), mean, covariance.

        The cycle's prediction step (``UKFBank`` calls it through ``predict_hook``): inside a cycle it
        propagates the sigma points the cycle drew, outside one it draws them from (x, P)."""
        S0 = self._S0 if self._S0 is not None else self._b._sigma()
        S, x, _, P = self._b._predict(S0, dt, np.array([complex(V)]), np.array([float(efd)]))
        return S[:, 0, :].T, x[0], P[0]

    def _cycle_predict(self, S0, dt, Vh, eh, members=None):
        self._S0 = S0
        try:
            S, x, P = self.predict(dt, complex(Vh[0]), float(eh[0]))
        finally:
            self._S0 = None
        S = np.ascontiguousarray(S.T)[:, None, :]        # (n, 1, m), the bank's layout
        x = x[None, :]
        return S, x, S - x.T[:, :, None], P[None]

    def update(self, meas: LocalMeasurement, efd: float = float("nan"), efd_start: float | None = None) -> LocalEstimate:
        """One filter cycle on the PMU frame ``meas`` with the locally measured field voltage ``efd``.

        ``efd_start`` (optional): the field voltage at the start of the interval that ends now, measured
        just after the previous excitation command took effect.  A supplementary (Vss) or direct-Efd
        command changes Efd by a step at the frame instant, so the previous frame's ``efd`` (taken just
        before that step) is then not the value the machine saw; with ``efd_start`` the hold uses the
        applied field voltage at both ends of the interval.  Without it (or if it is not finite) the
        previous frame's Efd is the start value, as before.
        """
        es = None if efd_start is None else np.array([float(efd_start)])
        x6, valid, tm = self._b.update(meas.step, meas.t, np.array([complex(meas.V)]), np.array([complex(meas.I)]),
                                       np.array([float(efd)]), es)
        return LocalEstimate(step=meas.step, t=float(meas.t), x=x6[0], valid=bool(valid[0]), Tm=float(tm[0]))
