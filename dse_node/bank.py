"""The UKF cycle of the decentralized DSE, written once: a bank of per-generator filters.

``UKFBank`` holds the states (n_gen, nx) and covariances (n_gen, nx, nx) of a set of per-generator
filters and runs the whole cycle for all of them in one vectorized numpy pass: the hold of V and Efd,
sigma points (filterpy's scheme and weights: ``JulierSigmaPoints`` / ``MerweScaledSigmaPoints``, batched
Cholesky), the prediction (the process model vectorized over generators x sigma points,
``dse_node.process_models.SixthOrderBatch`` / ``ThirdOrderBatch``), the update, the chi-square gate and
its release after ``max_consecutive_rejects``, non-finite inputs and states, covariance repair, the
counters and the event log.  This is the only implementation of the cycle: the per-generator filter
:class:`dse_node.ukf.LocalUKF` (one ROS DSE node's filter) is a bank of one member.
tests/test_ukf_cycle.py holds the cycle against filterpy's ``UnscentedKalmanFilter`` and against
estimates stored before LocalUKF and the bank were merged (they were two codes until then).

Still decentralized in substance.  Generator i's filter uses only generator i's machine data and
tuning, its own PMU phasors V_i, I_i and its own field voltage Efd_i.  Every array operation is either
elementwise along the generator axis or a product of generator i's matrices with generator i's
vectors (``np.matmul`` / ``np.linalg.cholesky`` on stacks treat each item separately); every decision
(gate, release, non-finite input, covariance repair) is a per-generator mask.  Nothing sums, sorts or
normalizes across generators, so generator i's estimate is bit-for-bit the same whatever the other
generators' inputs are (tested: tests/test_dse.py).  Between a bank of 16 and 16 banks of one the
stacked numpy kernels may round differently (measured 2e-13 over the stored bad-data run).
"""
from __future__ import annotations

import cmath
import logging
import math
from collections import deque

import numpy as np

from machine_models.signals import LocalEstimate

from . import kernels
from .sigma import Julier, MerweScaled
from .process_models import make_batch

log = logging.getLogger("dse_node")


class FilterIntrospection:
    """Counters and standard deviations of one filter, from its ``n_*`` counters and ``P``
    (shared by :class:`dse_node.ukf.LocalUKF` and the bank's per-generator view)."""
    __slots__ = ()

    @property
    def counters(self) -> dict:
        return dict(steps=self.n_steps, rejected=self.n_rejected, nonfinite=self.n_nonfinite,
                    gate_released=self.n_gate_released, cov_repairs=self.n_cov_repairs)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(np.diag(self.P))


class MemberSeed:
    """A configured filter before its first frame: what :class:`dse_node.ukf.LocalUKF` builds its bank of
    one from (model, tuning, sigma-point weights, x0, Q, P0, R scale, gate; P = P0, no input memory,
    counters at zero)."""

    def __init__(self, model, tuning, gen, Ts, points, x, Q, P0, z_var, gate):
        self.model, self.tuning, self.gen, self.Ts, self.points = model, tuning, gen, float(Ts), points
        self.x = np.asarray(x, dtype=float).copy()
        self._x_good = self.x.copy()
        self.Q, self.P0 = np.asarray(Q, dtype=float), np.asarray(P0, dtype=float)
        self.P = self.P0.copy()
        self.z_var, self.gate = float(z_var), float(gate)
        self.t_last = self.V_last = self.efd_last = None
        self.n_steps = self.n_rejected = self.n_nonfinite = self.n_gate_released = self.n_cov_repairs = 0
        self.consecutive_rejects = 0
        self.last_nis = float("nan")
        self.events = deque(maxlen=tuning.max_events)


def _members(filters, what):
    from .ukf import LocalUKF
    filters = list(filters)
    if not all(isinstance(f, (LocalUKF, MemberSeed)) for f in filters):
        raise TypeError(f"{what} LocalUKF objects (dse_node.factory.make_estimator)")
    return filters

# tuning fields that fix the structure of the filter: they must be the same for every member
_STRUCTURAL = ("sigma", "kappa", "alpha", "beta", "substeps", "hold_v", "hold_efd", "max_consecutive_rejects",
               "update_first", "max_events", "redraw")


class BankMember(FilterIntrospection):
    """Read-only view of one generator's filter inside a :class:`UKFBank` (the LocalUKF attributes)."""

    __slots__ = ("bank", "i")

    def __init__(self, bank, i):
        self.bank, self.i = bank, i

    gen = property(lambda s: s.bank.gens[s.i])
    model = property(lambda s: s.bank.batch.models[s.i])
    tuning = property(lambda s: s.bank.tunings[s.i])
    n = property(lambda s: s.bank.n)
    Ts = property(lambda s: s.bank.Ts)
    x = property(lambda s: s.bank.x[s.i].copy())
    P = property(lambda s: s.bank.P[s.i].copy())
    Q = property(lambda s: s.bank.Q[s.i].copy())
    P0 = property(lambda s: s.bank.P0[s.i].copy())
    n_steps = property(lambda s: int(s.bank.n_steps[s.i]))
    n_rejected = property(lambda s: int(s.bank.n_rejected[s.i]))
    n_nonfinite = property(lambda s: int(s.bank.n_nonfinite[s.i]))
    n_gate_released = property(lambda s: int(s.bank.n_gate_released[s.i]))
    n_cov_repairs = property(lambda s: int(s.bank.n_cov_repairs[s.i]))
    consecutive_rejects = property(lambda s: int(s.bank.consecutive_rejects[s.i]))
    last_nis = property(lambda s: float(s.bank.last_nis[s.i]))
    events = property(lambda s: s.bank.events[s.i])
    t_last = property(lambda s: s.bank.t_last_of(s.i))
    V_last = property(lambda s: complex(s.bank.V_last[s.i]) if s.bank.V_known[s.i] else None)
    efd_last = property(lambda s: float(s.bank.efd_last[s.i]) if s.bank.efd_known[s.i] else None)

    def __repr__(self):
        return f"<BankMember G{self.gen} of {self.bank!r}>"


class UKFBank:
    """Per-generator UKFs (all of one process model) stepped as stacked arrays; see module docstring.

    Build it from configured filters: ``UKFBank(list_of_LocalUKF)`` (``dse_node.factory.make_bank``
    does this for a list of contexts).  The bank copies each filter's state, covariance, Q, P0, input
    memory and counters; the LocalUKF objects are not used afterwards.
    """

    def __init__(self, filters):
        filters = _members(filters, "UKFBank is built from")
        if not filters:
            raise ValueError("UKFBank needs at least one filter")
        f0 = filters[0]
        t0 = f0.tuning
        for f in filters[1:]:
            if f.model.name != f0.model.name:
                raise ValueError("all filters of a bank must use the same process model")
            for k in _STRUCTURAL:
                if getattr(f.tuning, k) != getattr(t0, k):
                    raise ValueError(f"all filters of a bank must share the tuning field {k!r}")
            if f.Ts != f0.Ts:
                raise ValueError("all filters of a bank must share the frame interval Ts")
        self.G = G = len(filters)
        self.batch = make_batch([f.model for f in filters])
        self.n = n = self.batch.n
        self.tunings = [f.tuning for f in filters]
        self.tuning = t0
        self.gens = [f.gen for f in filters]
        self.Ts = float(f0.Ts)
        self.points = f0.points                   # dse_node.sigma set: weights and scale (same for every member)
        self.Wm = np.array(self.points.Wm, dtype=float)
        self.Wc = np.array(self.points.Wc, dtype=float)
        if self.Wc.shape != (2 * n + 1,):
            raise ValueError("the bank supports the 2n+1-point sigma sets (Julier, Merwe)")
        if not isinstance(self.points, (MerweScaled, Julier)):
            raise TypeError(f"unsupported sigma-point set {type(self.points).__name__}")
        self.c = self.points.c                    # U = sqrt(c P), as filterpy
        self.m = 2 * n + 1
        self.x = np.array([f.x for f in filters], dtype=float)
        self.P = np.array([f.P for f in filters], dtype=float)
        self.Q = np.array([f.Q for f in filters], dtype=float)
        self.P0 = np.array([f.P0 for f in filters], dtype=float)
        self._x_good = np.array([f._x_good for f in filters], dtype=float)
        self.z_var = np.array([f.z_var for f in filters])
        self.r_floor2 = np.array([f.tuning.r_floor ** 2 for f in filters])
        self.x_meas = np.array([f.model.x_meas for f in filters])
        self.gate = np.array([f.gate for f in filters])
        self.efd_default = np.array([f.tuning.efd_default for f in filters])
        self.maxc = int(t0.max_consecutive_rejects)
        self.t_last = np.array([np.nan if f.t_last is None else f.t_last for f in filters])
        self.t_known = np.array([f.t_last is not None for f in filters])
        self.V_last = np.array([0j if f.V_last is None else f.V_last for f in filters], dtype=complex)
        self.V_known = np.array([f.V_last is not None for f in filters])
        self.efd_last = np.array([np.nan if f.efd_last is None else f.efd_last for f in filters])
        self.efd_known = np.array([f.efd_last is not None for f in filters])
        self.n_steps = np.array([f.n_steps for f in filters], dtype=np.int64)
        self.n_rejected = np.array([f.n_rejected for f in filters], dtype=np.int64)
        self.n_nonfinite = np.array([f.n_nonfinite for f in filters], dtype=np.int64)
        self.n_gate_released = np.array([f.n_gate_released for f in filters], dtype=np.int64)
        self.n_cov_repairs = np.array([f.n_cov_repairs for f in filters], dtype=np.int64)
        self.consecutive_rejects = np.array([f.consecutive_rejects for f in filters], dtype=np.int64)
        self.last_nis = np.array([f.last_nis for f in filters], dtype=float)
        self.events = [deque(f.events, maxlen=t0.max_events) for f in filters]
        self.filters = [BankMember(self, i) for i in range(G)]
        self.i_delta, self.i_tm = self.batch.i_delta, self.batch.i_tm
        self._V_all_known = bool(self.V_known.all())
        self._efd_all_known = bool(self.efd_known.all())
        self._t_all_known = bool(self.t_known.all())
        t_set = {f.t_last for f in filters}
        self._t_common = t_set.pop() if len(t_set) == 1 and None not in t_set else None
        self._true = np.ones(G, dtype=bool)
        self._true.setflags(write=False)
        self._ones = np.ones(G, dtype=np.bool_)
        # the cycle's prediction step: ``_predict`` unless a one-member owner routes it through its own
        # ``predict`` (LocalUKF); same signature (S0, dt, Vh, eh, members mask) and result
        self.predict_hook = None

    def __len__(self):
        return self.G

    def write_back(self, filters):
        """The inverse of ``UKFBank(filters)``: each member's state, covariance, input memory, counters
        and events written into the LocalUKF it was built from, so that filter can go on alone (the
        DSE nodes of one process fall back to their own filters on an incomplete step, dse_node/group.py)."""
        filters = _members(filters, f"write_back needs the {self.G}")
        if len(filters) != self.G:
            raise TypeError(f"write_back needs the {self.G} LocalUKF objects the bank was built from")
        for i, f in enumerate(filters):
            if f.gen != self.gens[i]:
                raise ValueError(f"write_back: member {i} is G{self.gens[i]}, the filter given is G{f.gen}")
            m = self.filters[i]
            f.x = self.x[i].copy()
            f.P = self.P[i].copy()
            f._x_good = self._x_good[i].copy()
            f.t_last, f.V_last, f.efd_last = m.t_last, m.V_last, m.efd_last
            f.n_steps, f.n_rejected, f.n_nonfinite = m.n_steps, m.n_rejected, m.n_nonfinite
            f.n_gate_released, f.n_cov_repairs = m.n_gate_released, m.n_cov_repairs
            f.consecutive_rejects, f.last_nis = m.consecutive_rejects, m.last_nis
            f.events = deque(self.events[i], maxlen=f.events.maxlen)

    def __repr__(self):
        return f"UKFBank({self.G} x {self.batch.name}, G{self.gens[0]}..G{self.gens[-1]})"

    def t_last_of(self, i):
        return float(self.t_last[i]) if self.t_known[i] else None

    _UNSET = object()

    def set_memory(self, i, t_last=_UNSET, V_last=_UNSET, efd_last=_UNSET):
        """Set member ``i``'s input memory (None = not known), keeping the bank's shortcuts consistent."""
        if t_last is not self._UNSET:
            self.t_known[i] = t_last is not None
            self.t_last[i] = np.nan if t_last is None else float(t_last)
        if V_last is not self._UNSET:
            self.V_known[i] = V_last is not None
            self.V_last[i] = 0j if V_last is None else complex(V_last)
        if efd_last is not self._UNSET:
            self.efd_known[i] = efd_last is not None
            self.efd_last[i] = np.nan if efd_last is None else float(efd_last)
        self._V_all_known = bool(self.V_known.all())
        self._efd_all_known = bool(self.efd_known.all())
        self._t_all_known = bool(self.t_known.all())
        t_set = set(self.t_last.tolist()) if self._t_all_known else {None}
        self._t_common = t_set.pop() if len(t_set) == 1 and None not in t_set else None

    # ---------------------------------------------------------------- helpers
    def _log(self, i, step, t, text, level=logging.INFO):
        self.events[i].append((step, t, text))
        log.log(level, "G%s step %s t=%.3f: %s", self.gens[i], step, t, text)

    def _repair(self, i, step, t, why):
        self.n_cov_repairs[i] += 1
        self.P[i] = self.P0[i]
        self._log(i, step, t, f"covariance reset to P0 ({why})", logging.WARNING)

    def _sigma(self):
        """Sigma points, state-major (n, G, m), of (x, P) for every member (filterpy's scheme: centre,
        then x + U[k], then x - U[k], U the upper Cholesky factor of c P; ``kernels.sigma_points``); a
        member whose c P has no Cholesky factor gets its covariance reset to P0 (counted and logged)."""
        S = np.empty((self.n, self.G, self.m))
        ok = np.empty(self.G, dtype=np.bool_)
        kernels.sigma_points(self.x, self.P, self.c, S, ok)
        if not ok.all():
            for i in np.flatnonzero(~ok):
                t = self.t_last[i] if self.t_known[i] else 0.0
                self._repair(i, int(self.n_steps[i]), t or 0.0, "Cholesky failed in sigma-point generation")
            kernels.sigma_points(self.x, self.P, self.c, S, ok)
        return S

    def _redraw(self, S, x_pred, dx, P_pred):
        """``tuning.redraw``: fresh sigma points of the predicted (x, P) (Q included) for the update, as the
        additive-noise UKF (and filterpy's ``UnscentedKalmanFilter`` 2.0) does, instead of the propagated
        ones.  A member whose predicted c P has no Cholesky factor keeps its propagated points."""
        Sn, ok = S.copy(), np.empty(self.G, dtype=np.bool_)
        kernels.sigma_points(x_pred, P_pred, self.c, Sn, ok)
        dn = Sn - x_pred.T[:, :, None]
        return Sn, np.where(ok[None, :, None], dn, dx)

    def _predict(self, S0, dt, Vh, eh, members=None):
        """Propagated sigma points (n, G, m), x (G, n), residuals, P (G, n, n) over dt (``kernels.predict``:
        RK4 of the process model and the unscented transform, + Q dt/Ts), of every member or of those
        in the mask ``members`` (the other rows are then undefined).  Each member's numbers come from its
        own rows only, whichever others are computed with it."""
        S, dx = np.empty_like(S0), np.empty_like(S0)
        x, P = np.empty((self.G, self.n)), np.empty((self.G, self.n, self.n))
        nsub = max(self.tuning.substeps, int(math.ceil(self.tuning.substeps * dt / self.Ts - 1e-9))) if dt > 0 else 1
        kernels.predict(self.batch.kind, self.batch.C, S0, np.ascontiguousarray(Vh, dtype=complex),
                        np.ascontiguousarray(eh, dtype=float), float(dt), nsub, self.Wm, self.Wc, self.Q,
                        float(dt / self.Ts) if dt > 0 else 0.0, self._ones if members is None else members, S, x, dx, P)
        return S, x, dx, P

    # ---------------------------------------------------------------- filter
    def update(self, step, t, V, I, efd, efd_start=None):
        """One filter cycle for every member on its own frame: ``V``, ``I`` (G,) complex phasors of each
        generator's PMU, ``efd`` (G,) each generator's measured field voltage, all at time ``t``;
        ``efd_start`` (G,) optional, each generator's field voltage at the start of the interval just
        after the previous command took effect (see :meth:`LocalUKF.update`).

        Returns ``(x6, valid, Tm)``: (G, 6) estimates in SIXTH_STATES order, (G,) validity flags and
        (G,) Tm estimates.  Same semantics, per member, as :meth:`LocalUKF.update`.
        """
        tun = self.tuning
        G, n = self.G, self.n
        t = float(t)
        V = np.asarray(V, dtype=complex).reshape(G)
        I = np.asarray(I, dtype=complex).reshape(G)
        efd = np.array(efd, dtype=float).reshape(G)
        # a finite sum means every entry is finite (one reduction instead of per-entry tests)
        if cmath.isfinite(V.sum() + I.sum()):
            finite, all_finite = self._true, True
        else:
            finite = np.isfinite(V) & np.isfinite(I)
            all_finite = bool(finite.all())
        if not math.isfinite(efd.sum()) and not np.isfinite(efd).all():
            bad = ~np.isfinite(efd)
            efd[bad] = np.where(self.efd_known, self.efd_last, self.efd_default)[bad]
        if not all_finite:
            nonfin = ~finite
            self.n_nonfinite += nonfin
            for i in np.flatnonzero(nonfin):
                self._log(i, step, t, "non-finite PMU frame rejected (prediction held)", logging.DEBUG)
        # inputs held over the interval that ends now (tuning.hold_v, tuning.hold_efd)
        vk_all = self._V_all_known
        if all_finite:
            Vh = V
        else:
            Vh = np.where(finite, V, np.where(self.V_known, self.V_last, 0j))
        if tun.hold_v == "start":
            Vh = self.V_last if vk_all else np.where(self.V_known, self.V_last, Vh)
        elif tun.hold_v == "mean":
            Vh = 0.5 * (Vh + self.V_last) if vk_all else np.where(self.V_known, 0.5 * (Vh + self.V_last), Vh)
        eh = efd
        ek_all = self._efd_all_known
        e0, e0_known = self.efd_last, self.efd_known
        if efd_start is not None:
            es = np.asarray(efd_start, dtype=float).reshape(G)
            ok = np.isfinite(es)
            if ok.all():
                e0, ek_all = es, True
            else:
                e0, e0_known = np.where(ok, es, e0), e0_known | ok
                ek_all = bool(e0_known.all())
        if tun.hold_efd == "start":
            eh = e0 if ek_all else np.where(e0_known, e0, efd)
        elif tun.hold_efd == "mean":
            eh = 0.5 * (efd + e0) if ek_all else np.where(e0_known, 0.5 * (efd + e0), efd)
        if self._t_common is not None:
            dt = t - self._t_common
        elif self._t_all_known:
            dt = t - self.t_last
        else:
            dt = np.where(self.t_known, t - self.t_last, 0.0)
        # predict (members grouped by interval length; in a closed loop they all share one)
        predict = self.predict_hook or self._predict
        S0 = self._sigma()
        if np.ndim(dt) == 0 or (dt == dt[0]).all():
            d0 = float(dt if np.ndim(dt) == 0 else dt[0])
            dt = np.full(G, d0)
            S, x_pred, dx, P_pred = predict(S0, d0, Vh, eh)
        else:
            S = np.empty_like(S0)
            dx = np.empty_like(S0)
            x_pred = np.empty((G, n))
            P_pred = np.empty((G, n, n))
            for d in np.unique(dt):
                sel = dt == d
                idx = np.flatnonzero(sel)
                Sd, xd, dxd, Pd = predict(S0, float(d), Vh, eh, sel)
                S[:, idx], x_pred[idx], dx[:, idx], P_pred[idx] = Sd[:, idx], xd[idx], dxd[:, idx], Pd[idx]
        # update through the propagated sigma points (or, tuning.redraw, fresh ones of the prediction)
        upd = finite if (tun.update_first or vk_all) else finite & self.V_known
        if upd is self._true or upd.any():
            if tun.redraw:
                S, dx = self._redraw(S, x_pred, dx, P_pred)
            if all_finite:
                Vm, Im = V, I
            else:
                Vm, Im = np.where(finite, V, 0j), np.where(finite, I, 0j)
            xu, Pu, nis = np.empty_like(x_pred), np.empty_like(P_pred), np.zeros(G)
            okinv = np.empty(G, dtype=np.bool_)
            updm = self._ones if upd is self._true else np.asarray(upd, dtype=np.bool_)
            all_ok = kernels.innovate(self.batch.kind, self.batch.C, S, dx, x_pred, P_pred, self.Wm, self.Wc,
                                      np.ascontiguousarray(Vm), np.ascontiguousarray(Im), self.z_var, self.x_meas,
                                      self.r_floor2, updm, xu, Pu, nis, okinv)
            if all_ok:
                okinv = self._true
            else:
                okinv = okinv | ~updm
            self.last_nis = nis if upd is finite and all_finite else np.where(upd, nis, self.last_nis)
            over = nis > self.gate
            if all_ok and not over.any():
                accepted = upd
            else:
                over &= okinv
                reject = upd & over & (self.consecutive_rejects < self.maxc)
                accepted = upd & okinv & ~reject
                if reject.any():
                    self.n_rejected += reject
                    self.consecutive_rejects += reject
                    finite = finite & ~reject   # the frame's V is not trusted either: not held, not kept
                    all_finite = False
                    # the rejected V must not drive the prediction: redo it with the last good V
                    redo = reject & self.V_known & (Vh != self.V_last)
                    if redo.any():
                        Vr_ = np.where(redo, self.V_last, Vh)
                        for dd in np.unique(dt[redo]):
                            sel = redo & (dt == dd)         # only the members concerned
                            idx = np.flatnonzero(sel)
                            _, xr_, _, Pr_ = predict(S0, float(dd), Vr_, eh, sel)
                            x_pred[idx], P_pred[idx] = xr_[idx], Pr_[idx]
                    for i in np.flatnonzero(reject):
                        self._log(i, step, t, f"frame rejected by the innovation gate (NIS {nis[i]:.1f} > "
                                              f"{self.gate[i]:.1f})", logging.DEBUG)
                rel = accepted & over
                if rel.any():
                    self.n_gate_released += rel
                    for i in np.flatnonzero(rel):
                        self._log(i, step, t, f"gate released after {int(self.consecutive_rejects[i])} rejections "
                                              f"(NIS {nis[i]:.1f})", logging.DEBUG)
            all_acc = accepted is self._true
            if all_acc or accepted.any():
                if all_acc:
                    self.consecutive_rejects.fill(0)
                else:
                    self.consecutive_rejects[accepted] = 0
                if all_acc or accepted.all():
                    x_pred, P_pred = xu, Pu
                else:
                    x_pred = np.where(accepted[:, None], xu, x_pred)
                    P_pred = np.where(accepted[:, None, None], Pu, P_pred)
        # wrap, non-finite state, covariance health
        x = x_pred
        P = np.empty_like(P_pred)
        x_ok, P_ok = kernels.finalize(x, P_pred, self.i_delta, P)
        if not x_ok:
            badx = ~np.isfinite(x.sum(axis=1))
            for i in np.flatnonzero(badx):
                self._log(i, step, t, "non-finite state: reset to the last good estimate", logging.WARNING)
            x[badx] = self._x_good[badx]
            P[badx] = self.P0[badx]
            self.n_cov_repairs += badx
            P_ok = math.isfinite(P.sum()) and np.minimum(P[:, 0, 0], P[:, 1, 1]).min() > 0.0
        self.x = x
        self._x_good = x.copy()
        if not P_ok:
            badP = ~np.isfinite(P.sum(axis=(1, 2))) | (P[:, 0, 0] <= 0.0) | (P[:, 1, 1] <= 0.0)
            for i in np.flatnonzero(badP):
                self.n_cov_repairs[i] += 1
                self._log(i, step, t, "covariance reset to P0 (non-finite or non-positive variance)",
                          logging.WARNING)
            P[badP] = self.P0[badP]
        self.P = P
        if all_finite:
            self.V_last = V
            if not vk_all:
                self.V_known[:] = True
                self._V_all_known = True
        else:
            self.V_last = np.where(finite, V, self.V_last)
            self.V_known = self.V_known | finite
            self._V_all_known = bool(self.V_known.all())
        self.efd_last = efd
        if not self._efd_all_known:
            self.efd_known[:] = True
            self._efd_all_known = True
        self.t_last.fill(t)
        self._t_common = t
        if not self._t_all_known:
            self.t_known[:] = True
            self._t_all_known = True
        self.n_steps += 1
        valid = self.consecutive_rejects < self.maxc
        Vs = None
        if self.batch.name != "sixth":
            Vs = self.V_last if self._V_all_known else np.where(self.V_known, self.V_last, np.nan)
        x6 = self.batch.to_sixth(x, Vs)
        return x6, valid, x[:, self.i_tm].copy()

    def estimates(self, step, t, V, I, efd, efd_start=None) -> list:
        """:meth:`update`, returned as one :class:`LocalEstimate` per member (as ``LocalUKF.update``)."""
        x6, valid, tm = self.update(step, t, V, I, efd, efd_start)
        t = float(t)
        return [LocalEstimate(step, t, xi, bool(v), tmi) for xi, v, tmi in zip(x6, valid.tolist(), tm.tolist())]

    # ---------------------------------------------------------------- introspection
    @property
    def counters(self) -> dict:
        """Sum over members (per member: ``bank.filters[i].counters``)."""
        return dict(steps=int(self.n_steps.sum()), rejected=int(self.n_rejected.sum()),
                    nonfinite=int(self.n_nonfinite.sum()), gate_released=int(self.n_gate_released.sum()),
                    cov_repairs=int(self.n_cov_repairs.sum()))
