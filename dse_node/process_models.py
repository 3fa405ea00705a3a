"""Process and measurement models of one generator for its local UKF, vectorized over sigma points.

Every function here works on a state *matrix* ``X`` of shape ``(n_states, m)``: one row per state,
one column per sigma point (rows are contiguous, so ``X[k]`` is a fast view).  No Python loop
runs over sigma points.  The equations are the shared ones of ``machine_models`` (NOTES 1.1 and
1.3), re-written with coefficients folded once at construction, because this is the hot path
(8 right-hand-side evaluations per frame with RK4 and 2 sub-steps).

Pseudo-input: the terminal-voltage phasor ``V`` measured by the generator's own PMU (network frame),
which decouples the machine from the network (NOTES 5).  ``Efd`` is the field voltage measured at
the generator.  Both are held constant over one integration interval (see ``dse_node.ukf`` for which
value is held).

Measurement: the stator current phasor ``[Re I, Im I]`` (network frame, system base):
``I = (E''_net - V)/(Ra + j x''d)`` for the sixth-order model, ``(E'q e^{j delta} - V)/(Ra + j x'd)``
for the third-order model (x'q := x'd, NOTES 1.3 [choice C3]).

State vectors (``n`` rows):
    sixth: delta, omega, Ed, Eq, psi1d, psi2q, Tm     (SIXTH_STATES + Tm random walk)
    third: delta, omega, Eq, Tm                       (THIRD_STATES + Tm random walk)
omega is the per-unit speed deviation, d(delta)/dt = OMEGA_S omega, 2H d(omega)/dt = Tm - Te - D omega.
"""
from __future__ import annotations

import numpy as np

from machine_models import OMEGA_S, SIXTH_STATES, THIRD_STATES, init_third_order


def rk4(f, X, inputs, dt, substeps):
    """Classical RK4 of dX/dt = f(X, *inputs) over ``dt`` in ``substeps`` equal steps, inputs held."""
    h = dt / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    for _ in range(substeps):
        k1 = f(X, *inputs)
        k2 = f(X + h2 * k1, *inputs)
        k3 = f(X + h2 * k2, *inputs)
        k4 = f(X + h * k3, *inputs)
        X = X + h6 * (k1 + 2.0 * (k2 + k3) + k4)
    return X


class _Model:
    name = "base"
    state_names: tuple = ()
    n = 0
    i_delta = 0
    i_omega = 1
    i_tm = -1
    x_meas = 1.0          # reactance between EMF and terminal (sets the 1/x V-noise amplification)

    # --- to be provided: rhs(X, Vr, Vi, Efd) -> dX ; h(X, Vr, Vi) -> (2, m) ; init(ctx) -> x0

    def propagate(self, X, Vr, Vi, Efd, dt, substeps):
        """Classical RK4 over ``dt`` in ``substeps`` equal steps, V and Efd held (all sigma points at once)."""
        return rk4(self.rhs, X, (Vr, Vi, Efd), dt, substeps)


class SixthOrderModel(_Model):
    """IEEE Model 2.2 (NOTES 1.1, positive K2, (A3*), (A6*), (A9*)) with a Tm random-walk state.

    Requires x''d = x''q (true for all 16 machines of the 68-bus system): the dummy coil E'dc is then
    identically zero and the machine is the EMF E'' behind the single reactance x''d.
    """
    name = "sixth"
    state_names = SIXTH_STATES + ("Tm",)
    n = 7
    i_tm = 6

    def __init__(self, p):
        if abs(p.xd2 - p.xq2) > 1e-12:
            raise ValueError(f"G{p.gen}: the sixth-order DSE model needs x''d = x''q "
                             f"(got {p.xd2} and {p.xq2}); the dummy coil E'dc is not modelled")
        self.p = p
        self.x_meas = float(abs(p.ra + 1j * p.xd2))
        ra, x2 = float(p.ra), float(p.xd2)
        self.ra, self.x2 = ra, x2
        self.inv2H = 1.0 / (2.0 * p.H)
        self.D = float(p.D)
        Kd1, Kd2, Kq1, Kq2 = float(p.Kd1), float(p.Kd2), float(p.Kq1), float(p.Kq2)
        # E''q = Kd1 E'q + Kd2 psi1d ; E''d = Kq1 E'd - Kq2 psi2q   (rows of K act on [Ed, Eq, psi1d, psi2q])
        self.K = np.array([[0.0, Kd1, Kd2, 0.0], [Kq1, 0.0, 0.0, -Kq2]])
        # Stator (A9*) solved for the currents: [Ra x''; -x'' Ra][Id; Iq] = [E''d - Vd; E''q - Vq]
        det = ra * ra + x2 * x2
        self.cI = (ra / det, x2 / det)
        # Flux derivatives are linear in W = [Ed, Eq, psi1d, psi2q, Id, Iq]: dF = A W + bE Efd.
        aEd, bEd, cEd = (p.xq - p.xq1) / p.Tq10, Kq2 / (p.xq1 - p.xl), 1.0 / p.Tq10
        aEq, bEq, cEq = (p.xd - p.xd1) / p.Td10, Kd2 / (p.xd1 - p.xl), 1.0 / p.Td10
        a1d, c1d, a2q, c2q = p.xd1 - p.xl, 1.0 / p.Td20, p.xq1 - p.xl, 1.0 / p.Tq20
        A = np.zeros((4, 6))
        A[0, 0] = -cEd - aEd * bEd; A[0, 3] = -aEd * bEd; A[0, 5] = -aEd * Kq1
        A[1, 1] = -cEq - aEq * bEq; A[1, 2] = aEq * bEq; A[1, 4] = aEq * Kd1
        A[2, 1] = c1d; A[2, 2] = -c1d; A[2, 4] = a1d * c1d
        A[3, 0] = -c2q; A[3, 3] = -c2q; A[3, 5] = a2q * c2q
        self.A = A
        self.bE = cEq
        self._build_fast()

    def _currents(self, X, Vr, Vi):
        c, s = np.cos(X[0]), np.sin(X[0])
        Vq = Vr * c + Vi * s                  # V e^{-j delta} = Vq + j Vd
        Vd = Vi * c - Vr * s
        Epp = self.K @ X[2:6]                 # (2, m): E''q, E''d
        a, b = self.cI
        eD = Epp[1] - Vd
        eQ = Epp[0] - Vq
        if self.ra == 0.0:
            Id, Iq = -b * eQ, b * eD
        else:
            Id, Iq = a * eD - b * eQ, b * eD + a * eQ
        return c, s, Epp, Id, Iq

    def _build_fast(self):
        """One matrix for the whole right-hand side except the air-gap torque (Ra = 0 case).

        With Ra = 0, Id = (Vq - E''q)/x'' and Iq = (E''d - Vd)/x'' are linear in the states and in the
        rotor-frame voltage (Vq, Vd), so d/dt [X] = M [X; Vq; Vd; Efd] - e_omega Te/2H, and
        Te = E''q Iq + E''d Id = (E''d Vq - E''q Vd)/x''.  Two extra rows of M give E''q and E''d.
        """
        n = self.n
        M = np.zeros((n + 2, n + 3))
        # currents as linear maps of [X; Vq; Vd]
        Lid = np.zeros(n + 2)
        Liq = np.zeros(n + 2)
        Lid[2:6] = -self.K[0] / self.x2
        Lid[n] = 1.0 / self.x2
        Liq[2:6] = self.K[1] / self.x2
        Liq[n + 1] = -1.0 / self.x2
        M[0, 1] = OMEGA_S
        M[1, 1] = -self.D * self.inv2H
        M[1, 6] = self.inv2H
        A = self.A
        M[2:6, 2:6] = A[:, :4]
        M[2:6, :n + 2] += np.outer(A[:, 4], Lid) + np.outer(A[:, 5], Liq)
        M[3, n + 2] = self.bE
        M[n, 2:6] = self.K[0]
        M[n + 1, 2:6] = self.K[1]
        self.M = M
        self.cTe = self.inv2H / self.x2

    def rhs(self, X, Vr, Vi, Efd):
        if self.ra == 0.0:
            n = self.n
            c, s = np.cos(X[0]), np.sin(X[0])
            Y = np.empty((n + 3, X.shape[1]))
            Y[:n] = X
            Vq = Y[n]
            Vd = Y[n + 1]
            np.multiply(Vr, c, out=Vq); Vq += Vi * s
            np.multiply(Vi, c, out=Vd); Vd -= Vr * s
            Y[n + 2] = Efd
            out = self.M @ Y
            dX = out[:n]
            dX[1] -= (out[n + 1] * Vq - out[n] * Vd) * self.cTe
            return dX
        c, s, Epp, Id, Iq = self._currents(X, Vr, Vi)
        Te = Epp[0] * Iq + Epp[1] * Id + self.ra * (Id * Id + Iq * Iq)
        dX = np.empty_like(X)
        dX[0] = OMEGA_S * X[1]
        dX[1] = (X[6] - Te - self.D * X[1]) * self.inv2H
        A = self.A
        dX[2:6] = A[:, :4] @ X[2:6] + np.outer(A[:, 4], Id) + np.outer(A[:, 5], Iq)
        dX[3] += self.bE * Efd
        dX[6] = 0.0
        return dX

    def h(self, X, Vr, Vi):
        """[Re I, Im I] of the stator current into the network for each column of X."""
        c, s = np.cos(X[0]), np.sin(X[0])
        Epp = self.K @ X[2:6]
        Er = Epp[0] * c - Epp[1] * s - Vr     # E''_net - V
        Ei = Epp[0] * s + Epp[1] * c - Vi
        if self.ra == 0.0:                    # (Er + j Ei)/(j x'') = (Ei - j Er)/x''
            return np.stack((Ei / self.x2, -Er / self.x2))
        z = 1.0 / (self.ra + 1j * self.x2)
        I = (Er + 1j * Ei) * z
        return np.stack((I.real, I.imag))

    def init(self, ctx):
        """Power-flow initialization (NOTES 1.4) from the context's own pre-disturbance V0, I0."""
        eq = ctx.eq
        return np.array([eq["delta"], 0.0, eq["Ed"], eq["Eq"], eq["psi1d"], eq["psi2q"], eq["Te"]])

    def to_sixth(self, x, V=None):
        return np.asarray(x[:6], dtype=float).copy()


class ThirdOrderModel(_Model):
    """Flux-decay model (A11)-(A14), NOTES 1.3, with x'q := x'd [choice C3] and a Tm random walk."""
    name = "third"
    state_names = THIRD_STATES + ("Tm",)
    n = 4
    i_tm = 3

    def __init__(self, p):
        self.p = p
        ra, x1 = float(p.ra), float(p.xd1)
        self.ra, self.x1 = ra, x1
        self.x_meas = float(abs(ra + 1j * x1))
        det = ra * ra + x1 * x1
        self.cI = (ra / det, x1 / det)
        self.inv2H = 1.0 / (2.0 * p.H)
        self.D = float(p.D)
        self.cEq = 1.0 / p.Td10
        self.aEq = (p.xd - p.xd1) / p.Td10
        self.delta_offset = 0.0   # sixth-order delta0 minus third-order delta0 (set by init)

    def _currents(self, X, Vr, Vi):
        c, s = np.cos(X[0]), np.sin(X[0])
        Vq = Vr * c + Vi * s
        Vd = Vi * c - Vr * s
        a, b = self.cI
        eD = -Vd                      # E''d -> 0 (no d-axis EMF in the flux-decay model)
        eQ = X[2] - Vq
        if self.ra == 0.0:
            return -b * eQ, b * eD
        return a * eD - b * eQ, b * eD + a * eQ

    def rhs(self, X, Vr, Vi, Efd):
        if self.ra == 0.0:
            c, s = np.cos(X[0]), np.sin(X[0])
            b = self.cI[1]
            dX = np.empty_like(X)
            dX[0] = OMEGA_S * X[1]
            Vd = Vi * c - Vr * s
            dX[1] = (X[3] + b * X[2] * Vd - self.D * X[1]) * self.inv2H     # Te = E'q Iq = -E'q Vd/x'd
            Vq = Vr * c + Vi * s
            dX[2] = (Efd - X[2]) * self.cEq + (self.aEq * b) * (Vq - X[2])  # Id = (Vq - E'q)/x'd
            dX[3] = 0.0
            return dX
        Id, Iq = self._currents(X, Vr, Vi)
        Te = X[2] * Iq
        if self.ra != 0.0:
            Te = Te + self.ra * (Id * Id + Iq * Iq)
        dX = np.empty_like(X)
        dX[0] = OMEGA_S * X[1]
        dX[1] = (X[3] - Te - self.D * X[1]) * self.inv2H
        dX[2] = (Efd - X[2]) * self.cEq + self.aEq * Id     # T'd0 dE'q = Efd - (E'q - (xd - x'd) Id)
        dX[3] = 0.0
        return dX

    def h(self, X, Vr, Vi):
        c, s = np.cos(X[0]), np.sin(X[0])
        Er = X[2] * c - Vr
        Ei = X[2] * s - Vi
        if self.ra == 0.0:
            return np.stack((Ei / self.x1, -Er / self.x1))
        I = (Er + 1j * Ei) / (self.ra + 1j * self.x1)
        return np.stack((I.real, I.imag))

    def init(self, ctx):
        """Third-order equilibrium (NOTES 1.4, x'q := x'd) from V0, I0; also fixes the delta offset."""
        S = ctx.V0 * np.conj(ctx.I0)
        st = init_third_order(self.p, ctx.V0, S)
        self.delta_offset = float(ctx.eq["delta"] - st["delta"])
        return np.array([float(st["delta"]), 0.0, float(st["Eq"]), float(st["Te"])])

    def to_sixth(self, x, V=None):
        """Best sixth-order equivalent of a third-order state [choice], see docs/dse.md:

        * delta6 = delta3 + (delta0_6 - delta0_3): the q axis of Model 2.2 (angle of V + j xq I) and the
          angle of E' (V + j x'd I) differ by a load-dependent constant; the power-flow offset maps one
          rotor angle onto the other (both move with the same speed).
        * E'd, E'q: the third-order EMF phasor E'q e^{j delta3} expressed in the delta6 frame (at the
          equilibrium this is exact when x'q = x'd).
        * psi1d, psi2q: the damper fluxes at their quasi-steady values (A5), (A6) with dpsi/dt = 0,
          using the currents the model predicts for the measured V (if V is given; else Id = Iq = 0 terms
          from the EMF alone are not meaningful, so the equilibrium relation with the last V is used).
        """
        p = self.p
        d3, w, Eq3 = float(x[0]), float(x[1]), float(x[2])
        d6 = d3 + self.delta_offset
        E = Eq3 * np.exp(1j * d3)
        Er = E * np.exp(-1j * d6)
        Eq6, Ed6 = Er.real, Er.imag
        out = np.array([d6, w, Ed6, Eq6, Eq6, -Ed6])
        if V is not None and np.isfinite(V):
            I = (E - V) / (p.ra + 1j * p.xd1)
            Ir = I * np.exp(-1j * d6)
            Iq, Id = Ir.real, Ir.imag
            out[4] = Eq6 + (p.xd1 - p.xl) * Id
            out[5] = -Ed6 + (p.xq1 - p.xl) * Iq
        return out


MODELS = {"sixth": SixthOrderModel, "third": ThirdOrderModel}


def make_model(name: str, params):
    try:
        cls = MODELS[name]
    except KeyError:
        raise ValueError(f"unknown DSE process model {name!r}; choose one of {sorted(MODELS)}") from None
    return cls(params)


# ------------------------------------------------------------------------------------------------
# Batched forms for the estimator bank (dse_node.bank): an extra generator axis.
#
# State tensor X of shape (n_states, n_gen, m), state-major so that one state of every generator and
# sigma point, X[k] (n_gen, m), is contiguous (the elementwise kernels are then fast): generator g's
# sigma points are X[:, g, :], one column per sigma point as above.  Inputs Vr, Vi, Efd have shape
# (n_gen, 1) and every coefficient is a per-generator array of shape (n_gen, 1) (or (n_gen, a, b) for
# matrices) taken from that generator's own model object.  Every operation is elementwise along the
# generator axis or a product of generator g's coefficient matrix with generator g's states
# (np.matmul on stacks): no number of one generator ever enters another generator's result.  The
# batching is a computational device only.
# ------------------------------------------------------------------------------------------------


class _BatchModel:
    """Stack of one per-generator model (all of the same class) with a generator axis."""
    cls = _Model

    def __init__(self, models):
        models = list(models)
        if not models:
            raise ValueError("a model batch needs at least one generator")
        if any(type(m) is not self.cls for m in models):
            raise TypeError(f"{type(self).__name__} needs {self.cls.__name__} objects only")
        self.models = models
        m0 = models[0]
        self.G = len(models)
        self.name, self.state_names, self.n = m0.name, m0.state_names, m0.n
        self.i_delta, self.i_omega, self.i_tm = m0.i_delta, m0.i_omega, m0.i_tm
        self._bufs = {}                                 # work buffers of _rk4_folded
        # coefficients both models have, as (G, 1) columns
        self.ra = self._col("ra")
        self.inv2H = self._col("inv2H")
        self.D = self._col("D")
        self.cIa = np.array([m.cI[0] for m in models]).reshape(-1, 1)
        self.cIb = np.array([m.cI[1] for m in models]).reshape(-1, 1)
        self.fast = bool(np.all(self.ra == 0.0))

    def _col(self, attr):
        return np.array([float(getattr(m, attr)) for m in self.models]).reshape(-1, 1)

    def propagate(self, X, Vr, Vi, Efd, dt, substeps):
        """RK4 over ``dt`` in ``substeps`` steps for every generator and sigma point (:func:`rk4`, as
        :meth:`_Model.propagate`); X (n, G, m), inputs (G, 1)."""
        return rk4(self.rhs, X, (Vr, Vi, Efd), dt, substeps)

    def _rk4_folded(self, X, Mp, npairs, dt, substeps):
        """RK4 of dX = L [X; cos delta; sin delta; 1] + e_omega sum_k a_k b_k, where Mp (G, n + 2 npairs, n + 3)
        holds L (rows 0..n-1), the a_k (rows n..n+npairs-1) and the b_k (next npairs rows): the Ra = 0
        right-hand sides of both models with V and Efd held (built by ``_input_matrix``).  One stacked
        matmul, cos, sin and the products per stage; persistent work buffers (no result aliases them)."""
        n, G, m = X.shape
        key = (m, npairs)
        bufs = self._bufs.get(key)
        if bufs is None:
            Y = np.empty((n + 3, G, m))
            Y[n + 2] = 1.0
            O = np.empty((4, n + 2 * npairs, G, m))
            bufs = self._bufs[key] = (Y, O, np.empty((n, G, m)))
            assert np.shares_memory(O[:, :n].reshape(4, n * G * m), O)   # a view, not a copy
        Y, O, tmp = bufs
        Yt = Y.transpose(1, 0, 2)
        Xs, d0, c_, s_ = Y[:n], Y[0], Y[n], Y[n + 1]
        K4 = O[:, :n].reshape(4, n * G * m)         # the four stage derivatives (a view)
        h = dt / substeps
        h2 = 0.5 * h
        h6 = h / 6.0
        w = np.array([h6, 2.0 * h6, 2.0 * h6, h6])
        a, b = slice(n, n + npairs), slice(n + npairs, n + 2 * npairs)

        def f(j):
            np.cos(d0, out=c_)
            np.sin(d0, out=s_)
            out = O[j]
            np.matmul(Mp, Yt, out=out.transpose(1, 0, 2))
            p = out[a] * out[b]
            for q in range(npairs):
                out[1] += p[q]
            return out[:n]

        for _ in range(substeps):
            Xs[...] = X
            k1 = f(0)
            np.multiply(k1, h2, out=tmp); np.add(X, tmp, out=Xs)
            k2 = f(1)
            np.multiply(k2, h2, out=tmp); np.add(X, tmp, out=Xs)
            k3 = f(2)
            np.multiply(k3, h, out=tmp); np.add(X, tmp, out=Xs)
            f(3)
            X = X + np.matmul(w, K4).reshape(n, G, m)     # X + h/6 (k1 + 2 k2 + 2 k3 + k4)
        return X


class SixthOrderBatch(_BatchModel):
    """``SixthOrderModel`` for a set of generators; coefficient arrays stacked from each one's model."""
    cls = SixthOrderModel

    def __init__(self, models):
        super().__init__(models)
        ms = self.models
        self.x2 = self._col("x2")
        self.bE = self._col("bE")
        self.cTe = self._col("cTe")
        K = np.stack([m.K for m in ms])                 # (G, 2, 4)
        self.Kd1, self.Kd2 = K[:, 0, 1:2].copy(), K[:, 0, 2:3].copy()
        self.Kq1, self.Kq2 = K[:, 1, 0:1].copy(), -K[:, 1, 3:4]
        A = np.stack([m.A for m in ms])                 # (G, 4, 6)
        self.A4 = np.ascontiguousarray(A[:, :, :4])
        self.A_id = A[:, :, 4].T[:, :, None].copy()     # (4, G, 1)
        self.A_iq = A[:, :, 5].T[:, :, None].copy()
        self.M = M = np.stack([m.M for m in ms])        # (G, n+2, n+3)
        self.z = np.array([1.0 / (m.ra + 1j * m.x2) for m in ms]).reshape(-1, 1)
        self.mjx = -1j / self.x2                        # 1/(j x''): I = (E''_net - V)/(j x'') when Ra = 0
        self.KT = np.ascontiguousarray(K.transpose(0, 2, 1))   # (G, 4, 2): [Ed, Eq, psi1d, psi2q] -> [E''q, E''d]
        # fixed part of the fast-path input matrix (see _input_matrix); rows n, n+1 of M act on X only
        n = self.n
        Mp0 = np.zeros((self.G, n + 4, n + 3))
        Mp0[:, :n + 2, :n] = M[:, :, :n]
        Mp0[:, n] *= self.cTe
        Mp0[:, n + 1] *= -self.cTe
        self.Mp0 = Mp0
        self._Mp = Mp0.copy()                           # work buffer of _input_matrix
        self.Mv = np.ascontiguousarray(M[:, :n, n:n + 2])    # (G, n, 2): columns of Vq, Vd
        self.Me = np.ascontiguousarray(M[:, :n, n + 2])      # (G, n): column of Efd

    def _epp(self, X):
        """E''q, E''d (G, m) from X (n, G, m)."""
        return (self.Kd1 * X[3] + self.Kd2 * X[4], self.Kq1 * X[2] - self.Kq2 * X[5])

    def rhs(self, X, Vr, Vi, Efd):
        """Right-hand side for X (n, G, m) (the general form, any Ra; ``propagate`` has the Ra = 0 path)."""
        c, s = np.cos(X[0]), np.sin(X[0])
        Vq = Vr * c + Vi * s
        Vd = Vi * c - Vr * s
        Eq2, Ed2 = self._epp(X)
        a, b = self.cIa, self.cIb
        eD = Ed2 - Vd
        eQ = Eq2 - Vq
        Id, Iq = a * eD - b * eQ, b * eD + a * eQ
        Te = Eq2 * Iq + Ed2 * Id + self.ra * (Id * Id + Iq * Iq)
        dX = np.empty_like(X)
        dX[0] = OMEGA_S * X[1]
        dX[1] = (X[6] - Te - self.D * X[1]) * self.inv2H
        lin = np.matmul(self.A4, X[2:6].transpose(1, 0, 2)).transpose(1, 0, 2)
        dX[2:6] = lin + self.A_id * Id + self.A_iq * Iq
        dX[3] += self.bE * Efd
        dX[6] = 0.0
        return dX

    def _input_matrix(self, Vr, Vi, Efd):
        """Ra = 0 fast path: the right-hand side with the held inputs folded into one matrix per generator.

        With [Vq; Vd] = R(V) [cos delta; sin delta], R = [[Vr, Vi], [Vi, -Vr]], the linear part
        M [X; Vq; Vd; Efd] of ``SixthOrderModel.rhs`` (``SixthOrderModel._build_fast``) is
        Mp [X; cos delta; sin delta; 1].  Four more rows give cTe E''q, -cTe E''d, Vd, Vq, so that the
        air-gap torque term -cTe (E''d Vq - E''q Vd) = row(n) row(n+2) + row(n+1) row(n+3).  Built once
        per prediction (V, Efd are held over the interval), from generator g's own coefficients and inputs.
        """
        G, n = self.G, self.n
        Mp = self._Mp           # the fixed part (Mp0) is never overwritten; only the input columns are
        R = np.concatenate((Vr, Vi, Vi, -Vr), axis=1).reshape(G, 2, 2)
        np.matmul(self.Mv, R, out=Mp[:, :n, n:n + 2])
        np.multiply(self.Me, Efd, out=Mp[:, :n, n + 2])
        Mp[:, n + 2:n + 4, n:n + 2] = R[:, ::-1]     # rows Vd = Vi c - Vr s, Vq = Vr c + Vi s
        return Mp

    def propagate(self, X, Vr, Vi, Efd, dt, substeps):
        """RK4 as :meth:`_BatchModel.propagate`; for Ra = 0 one stacked matmul per stage with the inputs
        folded in (``_input_matrix``, ``_rk4_folded``): the same right-hand side, summed in another order."""
        if not self.fast:
            return super().propagate(X, Vr, Vi, Efd, dt, substeps)
        return self._rk4_folded(X, self._input_matrix(Vr, Vi, Efd), 2, dt, substeps)

    def h(self, X, Vr, Vi):
        """[Re I, Im I] per generator and sigma point, shape (G, m, 2).

        I = (E''_net - V) / (Ra + j x''), E''_net = (E''q + j E''d) e^{j delta}, in complex arithmetic
        (interleaved [re, im] pairs: the result viewed as floats is already the (G, m, 2) array)."""
        G, m = X.shape[1], X.shape[2]
        E2 = np.matmul(X[2:6].transpose(1, 2, 0), self.KT)              # (G, m, 2): E''q, E''d
        Ec = E2.view(complex).reshape(G, m)
        I = Ec * np.exp(1j * X[0])
        I -= (Vr + 1j * Vi)
        I *= self.mjx if self.fast else self.z
        return I.view(float).reshape(G, m, 2)

    def to_sixth(self, x, V=None):
        """(G, n) state -> (G, 6) in SIXTH_STATES order."""
        return np.array(x[:, :6], dtype=float)


class ThirdOrderBatch(_BatchModel):
    """``ThirdOrderModel`` for a set of generators; coefficient arrays stacked from each one's model."""
    cls = ThirdOrderModel

    def __init__(self, models):
        super().__init__(models)
        ms = self.models
        self.x1 = self._col("x1")
        self.cEq = self._col("cEq")
        self.aEq = self._col("aEq")
        self.aEqb = np.array([m.aEq * m.cI[1] for m in ms]).reshape(-1, 1)
        self.z = np.array([1.0 / (m.ra + 1j * m.x1) for m in ms]).reshape(-1, 1)
        self.delta_offset = np.array([m.delta_offset for m in ms])
        self.xd1 = np.array([m.p.xd1 for m in ms])
        self.xq1 = np.array([m.p.xq1 for m in ms])
        self.xl = np.array([m.p.xl for m in ms])
        self.ra_c = np.array([m.p.ra + 1j * m.p.xd1 for m in ms])
        # fixed part of the Ra = 0 input matrix (rows: d delta, d omega, d E'q, d Tm, b/2H E'q, Vd;
        # columns: delta, omega, E'q, Tm, cos, sin, 1); the input columns are set per prediction
        Mp = np.zeros((self.G, 6, 7))
        Mp[:, 0, 1] = OMEGA_S
        Mp[:, 1, 1] = -(self.D * self.inv2H)[:, 0]
        Mp[:, 1, 3] = self.inv2H[:, 0]
        Mp[:, 2, 2] = -(self.cEq + self.aEqb)[:, 0]
        Mp[:, 4, 2] = (self.cIb * self.inv2H)[:, 0]
        self._Mp = Mp
        self.mjx = -1j / self.x1

    def _input_matrix(self, Vr, Vi, Efd):
        """Ra = 0: ``rhs`` as Mp [X; cos delta; sin delta; 1] plus (b/2H E'q) Vd on the omega row, with
        Vq = Vr c + Vi s, Vd = Vi c - Vr s (see ``_BatchModel._rk4_folded``); rows 4, 5 are b/2H E'q, Vd."""
        G = self.G
        Vr, Vi, Efd = Vr.reshape(G), Vi.reshape(G), Efd.reshape(G)
        Mp = self._Mp
        Mp[:, 2, 4] = self.aEqb[:, 0] * Vr
        Mp[:, 2, 5] = self.aEqb[:, 0] * Vi
        Mp[:, 2, 6] = self.cEq[:, 0] * Efd
        Mp[:, 5, 4] = Vi
        Mp[:, 5, 5] = -Vr
        return Mp

    def propagate(self, X, Vr, Vi, Efd, dt, substeps):
        """RK4 as :meth:`_BatchModel.propagate`; Ra = 0 through ``_rk4_folded`` (one matmul per stage)."""
        if not self.fast:
            return super().propagate(X, Vr, Vi, Efd, dt, substeps)
        return self._rk4_folded(X, self._input_matrix(Vr, Vi, Efd), 1, dt, substeps)

    def rhs(self, X, Vr, Vi, Efd):
        c, s = np.cos(X[0]), np.sin(X[0])
        dX = np.empty_like(X)
        dX[0] = OMEGA_S * X[1]
        if self.fast:
            b = self.cIb
            Vd = Vi * c - Vr * s
            dX[1] = (X[3] + b * X[2] * Vd - self.D * X[1]) * self.inv2H
            Vq = Vr * c + Vi * s
            dX[2] = (Efd - X[2]) * self.cEq + self.aEqb * (Vq - X[2])
            dX[3] = 0.0
            return dX
        Vq = Vr * c + Vi * s
        Vd = Vi * c - Vr * s
        a, b = self.cIa, self.cIb
        eD = -Vd
        eQ = X[2] - Vq
        Id, Iq = a * eD - b * eQ, b * eD + a * eQ
        Te = X[2] * Iq + self.ra * (Id * Id + Iq * Iq)
        dX[1] = (X[3] - Te - self.D * X[1]) * self.inv2H
        dX[2] = (Efd - X[2]) * self.cEq + self.aEq * Id
        dX[3] = 0.0
        return dX

    def h(self, X, Vr, Vi):
        """[Re I, Im I] (G, m, 2): I = (E'q e^{j delta} - V)/(Ra + j x'd), in complex arithmetic."""
        G, m = X.shape[1], X.shape[2]
        I = X[2] * np.exp(1j * X[0])
        I -= (Vr + 1j * Vi)
        I *= self.mjx if self.fast else self.z
        return I.view(float).reshape(G, m, 2)

    def to_sixth(self, x, V=None):
        """Batched :meth:`ThirdOrderModel.to_sixth`; ``V`` (G,) complex, NaN where no voltage is known."""
        d3, w, Eq3 = x[:, 0], x[:, 1], x[:, 2]
        d6 = d3 + self.delta_offset
        E = Eq3 * np.exp(1j * d3)
        rot = np.exp(-1j * d6)
        Er = E * rot
        Eq6, Ed6 = Er.real, Er.imag
        out = np.stack((d6, w, Ed6, Eq6, Eq6, -Ed6), axis=1)
        if V is not None:
            V = np.asarray(V, dtype=complex)
            ok = np.isfinite(V)
            if ok.any():
                I = (E - np.where(ok, V, 0.0)) / self.ra_c
                Ir = I * rot
                Iq, Id = Ir.real, Ir.imag
                out[:, 4] = np.where(ok, Eq6 + (self.xd1 - self.xl) * Id, out[:, 4])
                out[:, 5] = np.where(ok, -Ed6 + (self.xq1 - self.xl) * Iq, out[:, 5])
        return out


BATCH_MODELS = {"sixth": SixthOrderBatch, "third": ThirdOrderBatch}


def make_batch(models):
    """Batched model of a list of per-generator models of one class (see ``BATCH_MODELS``)."""
    models = list(models)
    if not models:
        raise ValueError("empty model list")
    try:
        cls = BATCH_MODELS[models[0].name]
    except KeyError:
        raise ValueError(f"no batched form of the DSE model {models[0].name!r}") from None
    return cls(models)
