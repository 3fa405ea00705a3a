"""Per-generator unscented Kalman filter (decentralized DSE, paper Sec. VI-B, NOTES 5).

One ``LocalUKF`` per generator.  It knows its own machine parameters and its own PMU frames
(terminal V and I phasors) and nothing of the network.  Sigma points and weights come from filterpy
(``JulierSigmaPoints`` or ``MerweScaledSigmaPoints``), the means and covariances from filterpy's
``unscented_transform``; the process model is propagated for all sigma points at once
(``dse_node.process_models``).

Cycle on receipt of frame k (time t_k, measured V_k, I_k, and the locally measured Efd):

1. predict from t_{k-1} to t_k: sigma points of (x, P), RK4 over the interval with ``substeps`` steps,
   V and Efd held at the value chosen by ``tuning.hold`` ([choice] default ``"end"``: the values of
   frame k, which the filter has in hand when it predicts; an event at a frame instant then changes
   V for the whole interval that follows it, exactly as in the plant), plus Q;
2. update with z = [Re I_k, Im I_k] through the same (propagated) sigma points, R from the TVE
   (NOTES 5: ``sigma_I^2 + (sigma_V/x'')^2`` per component);
3. chi-square gate on the normalized innovation squared; a rejected frame keeps the prediction.

Robustness counters (attributes): ``n_steps``, ``n_rejected`` (gate), ``n_nonfinite`` (non-finite V, I
or Efd), ``n_gate_released`` (a frame accepted although over the gate, after ``max_consecutive_rejects``
rejections in a row, so that a real, large transient cannot lock the filter out), ``n_cov_repairs``
(covariance not positive definite: reset), with ``events`` a list of (step, t, text).
"""
from __future__ import annotations

import logging
import math
from collections import deque

import numpy as np
from filterpy.kalman import JulierSigmaPoints, MerweScaledSigmaPoints, unscented_transform
from scipy.linalg import cholesky

from machine_models import wrap_angle
from machine_models.signals import LocalEstimate, LocalMeasurement

from .tuning import DSETuning

log = logging.getLogger("dse_node")



class FilterIntrospection:
    """Counters and standard deviations of one filter, from its ``n_*`` counters and ``P``
    (shared by :class:`LocalUKF` and the bank's per-generator view)."""
    __slots__ = ()

    @property
    def counters(self) -> dict:
        return dict(steps=self.n_steps, rejected=self.n_rejected, nonfinite=self.n_nonfinite,
                    gate_released=self.n_gate_released, cov_repairs=self.n_cov_repairs)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P))


class LocalUKF(FilterIntrospection):
    """UKF for one generator; build it with :func:`dse_node.factory.make_estimator`."""

    def __init__(self, model, tuning: DSETuning, x0, Ts: float, gen: int | None = None):
        self.model = model
        self.tuning = tuning
        self.gen = gen
        self.Ts = float(Ts)
        n = model.n
        self.n = n
        if tuning.sigma == "julier":
            self.points = JulierSigmaPoints(n, kappa=tuning.kappa, sqrt_method=self._sqrt)
        elif tuning.sigma == "merwe":
            self.points = MerweScaledSigmaPoints(n, alpha=tuning.alpha, beta=tuning.beta, kappa=tuning.kappa,
                                                 sqrt_method=self._sqrt)
        else:
            raise ValueError(f"unknown sigma-point set {tuning.sigma!r} (julier, merwe)")
        self.Wm, self.Wc = self.points.Wm, self.points.Wc
        self.Q = tuning.Q(model, self.Ts)
        self.P0 = tuning.P0(model)
        self.x = np.asarray(x0, dtype=float).copy()
        if self.x.shape != (n,):
            raise ValueError(f"initial state must have {n} entries ({', '.join(model.state_names)})")
        self.x[model.i_delta] = wrap_angle(self.x[model.i_delta])
        self.P = self.P0.copy()
        self._x_good = self.x.copy()
        self.t_last: float | None = None
        self.V_last: complex | None = None
        self.efd_last: float | None = None
        self.z_var = tuning.z_var
        self.gate = float(tuning.gate) if tuning.gate else math.inf
        # counters and log
        self.n_steps = 0
        self.n_rejected = 0
        self.n_nonfinite = 0
        self.n_gate_released = 0
        self.n_cov_repairs = 0
        self.consecutive_rejects = 0
        self.events = deque(maxlen=tuning.max_events)
        self.last_nis = float("nan")
        self._sqrt_failed = False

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
        self.z_var = tuning.z_var
        self.gate = float(tuning.gate) if tuning.gate else math.inf

    # ---------------------------------------------------------------- helpers
    def _sqrt(self, A):
        """Upper Cholesky factor for filterpy; on failure repair P (reset) and retry once."""
        try:
            return cholesky(A, lower=False, check_finite=False)
        except np.linalg.LinAlgError:
            self._sqrt_failed = True
            scale = A[0, 0] / self.P[0, 0] if self.P[0, 0] > 0 else 1.0
            return cholesky(scale * self.P0, lower=False, check_finite=False)

    def _log(self, step, t, text, level=logging.INFO):
        self.events.append((step, t, text))    # bounded: deque(maxlen=tuning.max_events)
        log.log(level, "G%s step %s t=%.3f: %s", self.gen, step, t, text)

    def _repair(self, step, t, why):
        self.n_cov_repairs += 1
        self.P = self.P0.copy()
        self._log(step, t, f"covariance reset to P0 ({why})", logging.WARNING)

    def _check_cov(self, P, step, t):
        """Symmetrize; a non-finite P is reset here, a non-positive-definite one when the next
        sigma points are drawn (the Cholesky factorization there is the test, see ``_sqrt``)."""
        P = 0.5 * (P + P.T)
        if not math.isfinite(P.sum()) or P[0, 0] <= 0.0 or P[1, 1] <= 0.0:
            self._repair(step, t, "non-finite or non-positive variance")
            return self.P0.copy()
        return P

    def _r_diag(self, V, I):
        """R per component: sigma_I^2 + (sigma_V/|Ra + j x''|)^2 with sigma_X = TVE/3 |X| (NOTES 5)."""
        v = self.z_var * (abs(I) ** 2 + (abs(V) / self.model.x_meas) ** 2)
        return max(v, self.tuning.r_floor ** 2)

    # ---------------------------------------------------------------- filter
    def predict(self, dt, V, efd):
        """Propagate (x, P) over dt with V and Efd held; returns the propagated sigma points (m, n)."""
        m = self.model
        S = self.points.sigma_points(self.x, self.P)
        if self._sqrt_failed:
            self._sqrt_failed = False
            self._repair(self.n_steps, self.t_last or 0.0, "Cholesky failed in sigma-point generation")
            S = self.points.sigma_points(self.x, self.P)
        if dt > 0:
            nsub = max(self.tuning.substeps, int(math.ceil(self.tuning.substeps * dt / self.Ts - 1e-9)))
            Xp = m.propagate(np.ascontiguousarray(S.T), V.real, V.imag, efd, dt, nsub)
            S = Xp.T
            Q = self.Q * (dt / self.Ts)
        else:
            Q = None
        x, P = unscented_transform(S, self.Wm, self.Wc, Q)
        return S, x, P

    def update(self, meas: LocalMeasurement, efd: float = float("nan"), efd_start: float | None = None) -> LocalEstimate:
        """One filter cycle on the PMU frame ``meas`` with the locally measured field voltage ``efd``.

        ``efd_start`` (optional): the field voltage at the start of the interval that ends now, measured
        just after the previous excitation command took effect.  A supplementary (Vss) or direct-Efd
        command changes Efd by a step at the frame instant, so the previous frame's ``efd`` (taken just
        before that step) is then not the value the machine saw; with ``efd_start`` the hold uses the
        applied field voltage at both ends of the interval.  Without it (or if it is not finite) the
        previous frame's Efd is the start value, as before.
        """
        m = self.model
        step, t = meas.step, float(meas.t)
        V, I = complex(meas.V), complex(meas.I)
        finite = math.isfinite(V.real) and math.isfinite(V.imag) and math.isfinite(I.real) and math.isfinite(I.imag)
        efd = float(efd)
        if not math.isfinite(efd):
            efd = self.efd_last if self.efd_last is not None else self.tuning.efd_default
        if not finite:
            self.n_nonfinite += 1
            self._log(step, t, "non-finite PMU frame rejected (prediction held)", logging.DEBUG)
        # inputs held over the interval that ends now (tuning.hold_v, tuning.hold_efd)
        Vh = V if finite else self.V_last
        if Vh is None:
            Vh = complex(0.0)
        if self.V_last is not None:
            if self.tuning.hold_v == "start":
                Vh = self.V_last
            elif self.tuning.hold_v == "mean":
                Vh = 0.5 * (Vh + self.V_last)
        eh = efd
        e0 = self.efd_last
        if efd_start is not None and math.isfinite(efd_start):
            e0 = float(efd_start)
        if e0 is not None:
            if self.tuning.hold_efd == "start":
                eh = e0
            elif self.tuning.hold_efd == "mean":
                eh = 0.5 * (efd + e0)
        dt = 0.0 if self.t_last is None else t - self.t_last
        S, x_pred, P_pred = self.predict(dt, Vh, eh)
        accepted = False
        if finite and (self.V_last is not None or self.tuning.update_first):
            Z = m.h(np.ascontiguousarray(S.T), V.real, V.imag).T       # (n_sigma, 2)
            r = self._r_diag(V, I)
            z_pred, Pz = unscented_transform(Z, self.Wm, self.Wc, np.diag([r, r]))
            y = np.array([I.real, I.imag]) - z_pred
            a, b, d = Pz[0, 0], 0.5 * (Pz[0, 1] + Pz[1, 0]), Pz[1, 1]
            det = a * d - b * b
            if det > 0 and a > 0:
                Pz_inv = np.array([[d, -b], [-b, a]]) / det
                nis = float(y @ Pz_inv @ y)
            else:
                Pz_inv, nis = None, math.inf
            self.last_nis = nis
            if Pz_inv is not None and nis > self.gate and self.consecutive_rejects < self.tuning.max_consecutive_rejects:
                self.n_rejected += 1
                self.consecutive_rejects += 1
                finite = False          # the frame's V is not trusted either: not held, not kept
                if self.V_last is not None and Vh != self.V_last:
                    # the rejected V must not drive the prediction: redo it with the last good V
                    S, x_pred, P_pred = self.predict(dt, self.V_last, eh)
                self._log(step, t, f"frame rejected by the innovation gate (NIS {nis:.1f} > {self.gate:.1f})", logging.DEBUG)
            elif Pz_inv is not None:
                if nis > self.gate:
                    self.n_gate_released += 1
                    self._log(step, t, f"gate released after {self.consecutive_rejects} rejections "
                                       f"(NIS {nis:.1f})", logging.DEBUG)
                self.consecutive_rejects = 0
                dx = S - x_pred
                dz = Z - z_pred
                Pxz = (dx * self.Wc[:, None]).T @ dz
                K = Pxz @ Pz_inv
                x_pred = x_pred + K @ y
                P_pred = P_pred - K @ Pz @ K.T
                accepted = True
        self.x = x_pred
        self.x[m.i_delta] = wrap_angle(self.x[m.i_delta])
        if not math.isfinite(self.x.sum()):
            self._log(step, t, "non-finite state: reset to the last good estimate", logging.WARNING)
            self.x = self._x_good.copy()
            P_pred = self.P0.copy()
            self.n_cov_repairs += 1
        self._x_good = self.x.copy()
        self.P = self._check_cov(P_pred, step, t)
        if finite:
            self.V_last = V
        self.efd_last = efd
        self.t_last = t
        self.n_steps += 1
        valid = self.consecutive_rejects < self.tuning.max_consecutive_rejects and self.n_steps > 0
        return LocalEstimate(step=step, t=t, x=m.to_sixth(self.x, self.V_last), valid=bool(valid),
                             Tm=float(self.x[m.i_tm]))

