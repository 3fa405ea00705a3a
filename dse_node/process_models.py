"""Process and measurement models of one generator for its local UKF, vectorized over sigma points.

Every function here works on a state *matrix* ``X`` of shape ``(n_states, m)``: one row per state,
one column per sigma point.  The equations are ``machine_models``' device functions (NOTES 1.1 and
1.3), called per sigma point from compiled kernels (``rates``, ``propagate``, ``measure``; numba, cached):
the Model 2.2 ``sixth_order`` with its stator ``stator``, or the flux-decay ``third_order`` with
``stator3``, plus a random-walk Tm.  No equation is written here (docs/equations.md).

Pseudo-input: the terminal-voltage phasor ``V`` measured by the generator's own PMU (network frame),
which decouples the machine from the network (NOTES 5).  ``Efd`` is the field voltage measured at
the generator.  Both are held constant over one integration interval (see ``dse_node.ukf`` for which
value is held).

Measurement: the stator current phasor ``[Re I, Im I]`` (network frame, system base):
``I = (E''_net - V)/(Ra + j x''d)`` for the sixth-order model, ``(E'q e^{j delta} - V)/(Ra + j x'd)``
for the third-order model (x'q := x'd, NOTES 1.3 [choice C3]): the current output of the same stator
functions.

State vectors (``n`` rows):
    sixth: delta, omega, Ed, Eq, psi1d, psi2q, Tm     (SIXTH_STATES + Tm random walk)
    third: delta, omega, Eq, Tm                       (THIRD_STATES + Tm random walk)
omega is the per-unit speed deviation, d(delta)/dt = OMEGA_S omega, 2H d(omega)/dt = Tm - Te - D omega.
"""
from __future__ import annotations

import numpy as np

from machine_models import SIXTH_STATES, THIRD_STATES, init_third_order
from machine_models._jit import njit, py
from machine_models.sixth_order import coefficients, damper_equilibrium, emf, rotor, sixth_order, stator
from machine_models.third_order import coefficients3, stator3, third_order

SIXTH, THIRD = 0, 1          # ``kind`` of the compiled kernels


# ------------------------------------------------------------------------------------------------ kernels
# One state vector travels as a 7-tuple of numbers (the third-order model uses its first four entries):
# the compiled code then keeps it in registers, not in an array.
@njit
def _load(X, g, j):
    """The state of sigma point j of generator g as a 7-tuple (zeros beyond the model's n states)."""
    n = X.shape[0]
    return (X[0, g, j], X[1, g, j], X[2, g, j], X[3, g, j], X[4, g, j] if n > 4 else 0.0,
            X[5, g, j] if n > 5 else 0.0, X[6, g, j] if n > 6 else 0.0)


@njit
def _f(kind, c, x, V, Efd):
    """dx/dt of one state x (7-tuple) of the process model ``kind`` with V and Efd held."""
    ejd = rotor(x[0])
    if kind == SIXTH:
        Id, Iq, _, Te = stator(c, ejd, emf(c, ejd, x[2], x[3], x[4], x[5], 0.0), V)
        d = sixth_order(c, x[1], x[2], x[3], x[4], x[5], 0.0, Id, Iq, Efd, x[6], Te)
        return (d[0], d[1], d[2], d[3], d[4], d[5], 0.0)     # Tm: random walk (its noise is in Q)
    Id, Iq, _, Te = stator3(c, ejd, x[2], V)
    d = third_order(c, x[1], x[2], Id, Efd, x[3], Te)
    return (d[0], d[1], d[2], 0.0, 0.0, 0.0, 0.0)


@njit
def _axpy(x, a, k):
    """x + a k for 7-tuples."""
    return (x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3], x[4] + a * k[4], x[5] + a * k[5],
            x[6] + a * k[6])


@njit
def _current(kind, c, x, V):
    """The stator current into the network (the measurement) of one state x (7-tuple)."""
    ejd = rotor(x[0])
    if kind == SIXTH:
        return stator(c, ejd, emf(c, ejd, x[2], x[3], x[4], x[5], 0.0), V)[2]
    return stator3(c, ejd, x[2], V)[2]


@njit
def rates(kind, X, V, Efd, C, out):
    """dX/dt for X (n, G, m): generator g's sigma points with its coefficients C[g] and inputs V[g], Efd[g]."""
    n, G, m = X.shape
    for g in range(G):
        for j in range(m):
            d = _f(kind, C[g], _load(X, g, j), V[g], Efd[g])
            for i in range(n):
                out[i, g, j] = d[i]


@njit
def propagate(kind, X, V, Efd, C, dt, substeps, active, out):
    """Classical RK4 over ``dt`` in ``substeps`` equal steps, V and Efd held, for every generator with
    ``active[g]`` and every sigma point of X (n, G, m) into ``out``.  Generator g uses only its own C[g],
    V[g], Efd[g]."""
    n, G, m = X.shape
    h = dt / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    for g in range(G):
        if not active[g]:
            continue
        c, V_, E_ = C[g], V[g], Efd[g]
        for j in range(m):
            x = _load(X, g, j)
            for _ in range(substeps):
                k1 = _f(kind, c, x, V_, E_)
                k2 = _f(kind, c, _axpy(x, h2, k1), V_, E_)
                k3 = _f(kind, c, _axpy(x, h2, k2), V_, E_)
                k4 = _f(kind, c, _axpy(x, h, k3), V_, E_)
                x = (x[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
                     x[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
                     x[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
                     x[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
                     x[4] + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
                     x[5] + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
                     x[6] + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]))
            for i in range(n):
                out[i, g, j] = x[i]


@njit
def measure(kind, X, V, C, Z):
    """[Re I, Im I] of every sigma point of X (n, G, m) into Z (G, m, 2)."""
    n, G, m = X.shape
    for g in range(G):
        for j in range(m):
            I = _current(kind, C[g], _load(X, g, j), V[g])
            Z[g, j, 0], Z[g, j, 1] = I.real, I.imag


def rk4(f, X, inputs, dt, substeps):
    """Classical RK4 of dX/dt = f(X, *inputs) over ``dt`` in ``substeps`` equal steps, inputs held (a
    generic helper for models given as Python functions)."""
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


_ALL = np.ones(1, dtype=np.bool_)


def _inputs(G, Vr, Vi, Efd):
    V = (np.asarray(Vr, dtype=float) + 1j * np.asarray(Vi, dtype=float)).reshape(-1)
    E = np.asarray(Efd, dtype=float).reshape(-1)
    return np.ascontiguousarray(np.broadcast_to(V, (G,))), np.ascontiguousarray(np.broadcast_to(E, (G,)))


# ------------------------------------------------------------------------------------------------ models
class _Model:
    """One generator's process model; the kernels run it as a batch of one (``kind``, ``c``)."""
    name = "base"
    kind = -1
    state_names: tuple = ()
    n = 0
    i_delta = 0
    i_omega = 1
    i_tm = -1
    x_meas = 1.0          # reactance between EMF and terminal (sets the 1/x V-noise amplification)

    def _one(self, X):
        return np.ascontiguousarray(np.asarray(X, dtype=float).reshape(self.n, 1, -1))

    def rhs(self, X, Vr, Vi, Efd):
        """dX/dt for the sigma points X (n, m), V = Vr + j Vi and Efd held."""
        X3 = self._one(X)
        out = np.empty_like(X3)
        rates(self.kind, X3, *_inputs(1, Vr, Vi, Efd), self.C, out)
        return out[:, 0, :]

    def propagate(self, X, Vr, Vi, Efd, dt, substeps):
        """Classical RK4 over ``dt`` in ``substeps`` equal steps, V and Efd held (all sigma points at once)."""
        X3 = self._one(X)
        out = np.empty_like(X3)
        propagate(self.kind, X3, *_inputs(1, Vr, Vi, Efd), self.C, float(dt), int(substeps), _ALL[:1], out)
        return out[:, 0, :]

    def h(self, X, Vr, Vi):
        """[Re I, Im I] of the stator current into the network for each column of X: (2, m)."""
        X3 = self._one(X)
        Z = np.empty((1, X3.shape[2], 2))
        measure(self.kind, X3, _inputs(1, Vr, Vi, 0.0)[0], self.C, Z)
        return Z[0].T.copy()


class SixthOrderModel(_Model):
    """IEEE Model 2.2 (NOTES 1.1, positive K2, (A3*), (A6*), (A9*)) with a Tm random-walk state.

    Requires x''d = x''q (true for all 16 machines of the 68-bus system): the dummy coil E'dc is then
    identically zero and the machine is the EMF E'' behind the single reactance x''d.
    """
    name = "sixth"
    kind = SIXTH
    state_names = SIXTH_STATES + ("Tm",)
    n = 7
    i_tm = 6

    def __init__(self, p):
        if abs(p.xd2 - p.xq2) > 1e-12:
            raise ValueError(f"G{p.gen}: the sixth-order DSE model needs x''d = x''q "
                             f"(got {p.xd2} and {p.xq2}); the dummy coil E'dc is not modelled")
        self.p = p
        self.x_meas = float(abs(p.ra + 1j * p.xd2))
        self.ra, self.x2 = float(p.ra), float(p.xd2)
        self.c = coefficients(p)
        self.C = self.c[None, :]

    def init(self, ctx):
        """Power-flow initialization (NOTES 1.4) from the context's own pre-disturbance V0, I0."""
        eq = ctx.eq
        return np.array([eq["delta"], 0.0, eq["Ed"], eq["Eq"], eq["psi1d"], eq["psi2q"], eq["Te"]])

    def to_sixth(self, x, V=None):
        return np.asarray(x[:6], dtype=float).copy()


class ThirdOrderModel(_Model):
    """Flux-decay model (A11)-(A14), NOTES 1.3, with x'q := x'd [choice C3] and a Tm random walk."""
    name = "third"
    kind = THIRD
    state_names = THIRD_STATES + ("Tm",)
    n = 4
    i_tm = 3

    def __init__(self, p):
        self.p = p
        self.ra, self.x1 = float(p.ra), float(p.xd1)
        self.x_meas = float(abs(p.ra + 1j * p.xd1))
        self.c = coefficients3(p)
        self.C = self.c[None, :]
        self.c6 = coefficients(p)            # for the sixth-order equivalent of an estimate (to_sixth)
        self.delta_offset = 0.0   # sixth-order delta0 minus third-order delta0 (set by init)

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
        V = None if V is None else np.array([complex(V) if np.isfinite(V) else complex(np.nan, np.nan)])
        return make_batch([self]).to_sixth(np.asarray(x, dtype=float).reshape(1, -1), V)[0]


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
# (n_gen, 1) and the coefficients are one row per generator (``C``) taken from that generator's own
# model object.  The kernels loop over generators and use generator g's row and inputs only: no number
# of one generator ever enters another generator's result.  The batching is a computational device only.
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
        self.name, self.state_names, self.n, self.kind = m0.name, m0.state_names, m0.n, m0.kind
        self.i_delta, self.i_omega, self.i_tm = m0.i_delta, m0.i_omega, m0.i_tm
        self.C = np.ascontiguousarray(np.stack([m.c for m in models]))

    def propagate(self, X, Vr, Vi, Efd, dt, substeps):
        """RK4 over ``dt`` in ``substeps`` steps for every generator and sigma point; X (n, G, m), inputs (G, 1)."""
        X = np.ascontiguousarray(X, dtype=float)
        out = np.empty_like(X)
        propagate(self.kind, X, *_inputs(self.G, Vr, Vi, Efd), self.C, float(dt), int(substeps),
                  np.ones(self.G, dtype=np.bool_), out)
        return out

    def rhs(self, X, Vr, Vi, Efd):
        """Right-hand side for X (n, G, m)."""
        X = np.ascontiguousarray(X, dtype=float)
        out = np.empty_like(X)
        rates(self.kind, X, *_inputs(self.G, Vr, Vi, Efd), self.C, out)
        return out

    def h(self, X, Vr, Vi):
        """[Re I, Im I] per generator and sigma point, shape (G, m, 2)."""
        X = np.ascontiguousarray(X, dtype=float)
        Z = np.empty((self.G, X.shape[2], 2))
        measure(self.kind, X, _inputs(self.G, Vr, Vi, 0.0)[0], self.C, Z)
        return Z


class SixthOrderBatch(_BatchModel):
    """``SixthOrderModel`` for a set of generators; coefficient rows stacked from each one's model."""
    cls = SixthOrderModel

    def to_sixth(self, x, V=None):
        """(G, n) state -> (G, 6) in SIXTH_STATES order."""
        return np.array(x[:, :6], dtype=float)


class ThirdOrderBatch(_BatchModel):
    """``ThirdOrderModel`` for a set of generators; coefficient rows stacked from each one's model."""
    cls = ThirdOrderModel

    def __init__(self, models):
        super().__init__(models)
        self.delta_offset = np.array([m.delta_offset for m in self.models])
        self.C6 = np.stack([m.c6 for m in self.models])
        self.C3 = self.C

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
                # the flux-decay stator current for the measured V (stator3), in the delta6 frame
                I = py(stator3)(self.C3.T, 1.0 + 0j, E, np.where(ok, V, 0.0))[2]
                Ir = I * rot
                psi1d, psi2q = py(damper_equilibrium)(self.C6.T, Ed6, Eq6, Ir.imag, Ir.real)
                out[:, 4] = np.where(ok, psi1d, out[:, 4])
                out[:, 5] = np.where(ok, psi2q, out[:, 5])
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
