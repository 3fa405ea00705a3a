"""The controller interface shared by every law, and the per-machine context it is built from."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from machine_models import MachineParams, PSSParams, ST1AParams, init_sixth_order, st1a_ceiling
from machine_models.sixth_order import coefficients, ifd, scalar_coefficients
from machine_models.signals import LocalCommand, LocalEstimate, LocalMeasurement

from .conditioning import Conditioner, as_signal_config
from .limits import CommandLimits, estimate_problem, measurement_problem, rate_limit, saturate


@dataclass(frozen=True)
class LocalContext:
    """What one controller knows of its own machine, fixed at start-up.

    The operating point comes from the machine's own terminal phasors at the pre-disturbance
    equilibrium (V0, I0: the power flow, or the first PMU frames), never from the network.
    """
    gen: int
    machine: MachineParams      # scalar fields, system base
    exciter: ST1AParams
    Ts: float                   # exchange (sampling) interval, s
    V0: complex
    I0: complex
    pss: PSSParams | None = None

    @property
    def eq(self) -> dict:
        """Sixth-order equilibrium (delta0, E'd0, ..., Efd0, Id0, Iq0) from V0, I0 (NOTES 1.4)."""
        d = self.__dict__.get("_eq")
        if d is None:
            d = init_sixth_order(self.machine, self.V0, self.V0 * np.conj(self.I0))
            d = {k: (complex(v) if np.iscomplexobj(v) else float(v)) for k, v in d.items()}
            object.__setattr__(self, "_eq", d)
        return d

    def _cached(self, key, compute):
        """A derived constant computed once (the context is frozen; the laws read these every step)."""
        v = self.__dict__.get(key)
        if v is None:
            v = compute()
            object.__setattr__(self, key, v)
        return v

    @property
    def Vt0(self):
        return self._cached("_Vt0", lambda: float(abs(self.V0)))

    @property
    def Pe0(self):
        return self._cached("_Pe0", lambda: float((self.V0 * np.conj(self.I0)).real))

    @property
    def Efd0(self):
        return self.eq["Efd"]

    @property
    def Vref(self):
        """ST1A reference that holds Efd0 at Vt0 (Vr0 = Vt0)."""
        return self._cached("_Vref", lambda: float(self.Vt0 + self.Efd0 / self.exciter.KA))

    @property
    def k(self) -> dict:
        """The machine's data as Python floats (``machine_models.sixth_order.scalar_coefficients``)."""
        return self._cached("_k", lambda: scalar_coefficients(self.machine))

    @property
    def c6(self) -> np.ndarray:
        """The machine's Model 2.2 coefficient vector (``machine_models.sixth_order.coefficients``): what the
        laws pass to machine_models' compiled equations."""
        return self._cached("_c6", lambda: coefficients(self.machine))


def rotor_frame(X: complex, delta: float):
    """(Xq, Xd) of a network-frame phasor X in the rotor frame: Xq + jXd = X e^{-j delta} (NOTES 0)."""
    r = X * complex(math.cos(delta), -math.sin(delta))
    return r.real, r.imag


def unit_rating(ctx) -> float:
    """The unit's MW rating in pu of 100 MVA: max(Pm0/0.9, mva/100) (the plant's governor choice, NOTES 2.2)."""
    return max(ctx.Pe0 / 0.9, ctx.machine.mva_base / 100.0)


def power_scale(ctx, base: str) -> float:
    """Factor from system-base power to the base named by ``base``: 'system', 'machine', 'rating'."""
    if base == "system":
        return 1.0
    if base == "machine":
        return 100.0 / ctx.machine.mva_base
    if base == "rating":
        return 1.0 / unit_rating(ctx)
    raise ValueError(f"unknown power base {base!r}")


class ExcitationLaw:
    """Base class: one generator's control law with explicit state.

    Subclasses set ``name``, ``output`` ('vss' or 'efd'), ``state_names`` (their own dynamic
    states) and implement ``compute(meas, est) -> float``, which reads and updates the state
    vector ``self._z``.  ``get_state``/``set_state`` expose the dynamic state as a flat float
    vector (used by the linearization, which perturbs it): a law must be a deterministic
    function of (state, measurement, estimate) with every memory inside that vector.

    ``step`` wraps ``compute`` with the documented switches (``limits.CommandLimits``): the AVR
    fallback for a missing / invalid / stale estimate or a bad PMU frame (mode 'vss', value 0,
    ``fallback=True``), the optional Efd rate limit (adds the state ``efd_prev``) and the
    optional Efd (or Vss) saturation.  See docs/controllers.md.

    ``signals`` (``conditioning.SignalConfig``, a dict of its fields, a voltage-source name or None)
    selects the input conditioning of docs/controllers.md "Noise"; its filter states follow the
    law's own states in the state vector.  A law calls ``self.condition(meas, est)`` first in
    ``compute``.
    """
    name = "base"
    output = "vss"
    state_names: tuple = ()
    needs_estimate = True

    def __init__(self, ctx: LocalContext, limits: CommandLimits | None = None, signals=None):
        self.ctx = ctx
        self.limits = limits or CommandLimits()
        self.signals = as_signal_config(signals)
        self._cond = Conditioner(ctx, self.signals)
        law_core = tuple(getattr(self, "_core_names", type(self).state_names))
        self._n_law = len(law_core)
        core = law_core + self._cond.state_names
        self._n_core = len(core)
        self._rate = self.output == "efd" and self.limits.efd_rate is not None
        self.state_names = core + (("efd_prev",) if self._rate else ())
        z0 = np.asarray(self.initial_state(), dtype=float).reshape(-1)
        if len(z0) != self._n_law:
            raise ValueError(f"{self.name}: initial_state has {len(z0)} entries, expected {self._n_law}")
        z0 = np.concatenate([z0, self._cond.z0])
        self._z = np.concatenate([z0, [ctx.Efd0]]) if self._rate else z0
        self._recover = False
        self.last_fallback_reason: str | None = None

    def initial_state(self) -> np.ndarray:
        """Controller state at the pre-disturbance equilibrium (default zeros)."""
        return np.zeros(self._n_law)

    def get_state(self) -> np.ndarray:
        return self._z.copy()

    def set_state(self, z):
        z = np.asarray(z, dtype=float).reshape(-1)
        if len(z) != len(self.state_names):
            raise ValueError(f"{self.name}: state vector has {len(z)} entries, expected {len(self.state_names)}")
        self._z = z.copy()

    def compute(self, meas: LocalMeasurement, est: LocalEstimate) -> float:
        raise NotImplementedError

    # ------------------------------------------------------------------ the exciter's ceiling, seen locally
    def field_ceiling(self, meas, est=None, Id=None):
        """(lower, upper) field voltage this machine's exciter can deliver now, from its own PMU's Vt
        (and the field current at the estimate when KC > 0): the same ``st1a_ceiling`` the plant applies.
        None for the ideal exciter."""
        ex = self.ctx.exciter
        if not ex.limits:
            return None
        Ifd = 0.0
        if ex.KC and est is not None:
            x = est.x
            if Id is None:
                Id = rotor_frame(meas.I, float(x[0]))[1]
            Ifd = float(ifd(self.ctx.c6, float(x[3]), float(x[4]), float(Id)))
        lo, hi = st1a_ceiling(ex, abs(meas.V), Ifd)
        return float(lo), float(hi)

    def direct_ceiling(self, meas, est=None, Id=None):
        """The ceiling a direct Efd command passes through in the plant (None if it passes unlimited)."""
        return self.field_ceiling(meas, est, Id) if self.ctx.exciter.limit_direct else None

    def _cond_slice(self):
        n = len(self._cond.state_names)
        return self._z[self._n_law:self._n_law + n]      # a view: the filters update in place

    def condition(self, meas: LocalMeasurement, est: LocalEstimate):
        """The law's inputs after the configured conditioning (identity by default)."""
        if self._cond.identity:
            return meas, est
        return self._cond.apply(self._cond_slice(), meas, est)

    def on_recover(self, meas: LocalMeasurement, est: LocalEstimate):
        """Called on the first good frame after a fallback (re-seed memories).  Default: nothing."""

    def _fallback(self, meas, why):
        self.last_fallback_reason = why
        self._recover = True
        return LocalCommand(step=meas.step if meas is not None else -1, mode="vss", value=0.0,
                            law=self.name, fallback=True)

    def step(self, meas: LocalMeasurement, est: LocalEstimate) -> LocalCommand:
        why = measurement_problem(meas)
        if why is None and self.needs_estimate:
            why = estimate_problem(meas, est, self.limits)
        if why is not None:
            return self._fallback(meas, why)
        if self._recover:
            if not self._cond.identity:
                self._cond.reseed(self._cond_slice(), meas, est)
            self.on_recover(meas, est)
        value = float(self.compute(meas, est))
        if not math.isfinite(value):
            return self._fallback(meas, "non-finite command")
        lim = self.limits
        if self.output == "efd":
            if self._rate:
                if not self._recover:
                    value = rate_limit(value, self._z[-1], lim.efd_rate, self.ctx.Ts)
                self._z[-1] = value
            if lim.efd_limits:
                value = saturate(value, lim.efd_min, lim.efd_max)
            ceil = self.direct_ceiling(meas, est)
            if ceil is not None:         # the bridge delivers no more: the command says what it will get
                value = saturate(value, ceil[0], ceil[1])
        elif self.output == "vss" and lim.vss_limits:
            value = saturate(value, lim.vss_min, lim.vss_max)
        self._recover = False
        self.last_fallback_reason = None
        return LocalCommand(step=meas.step, mode=self.output, value=value, law=self.name)


class AVRLaw(ExcitationLaw):
    """ST1A alone: no supplementary signal (Vss = 0)."""
    name = "AVR"
    output = "vss"
    needs_estimate = False

    def compute(self, meas, est):
        return 0.0
