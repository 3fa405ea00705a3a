"""Signal conditioning of the laws' inputs under PMU noise (docs/controllers.md, "Noise").

A law sees one PMU frame (V, I) and one estimate (x = [delta, omega, E'd, E'q, psi1d, psi2q]) per
step.  ``SignalConfig`` says which voltage phasor the law uses and which inputs are low-passed:

* ``voltage='pmu'``: the measured V (the laws as first implemented).
* ``voltage='estimate'``: the terminal voltage of the law's own machine model at the estimate,
  ``V_hat = E''(x_hat) - (Ra + j x''d) I`` (stator equation (A9*) with the network-frame subtransient
  EMF ``(E''q + j E''d) e^{j delta}``, ``machine_models.emf_network``).  The EMF is a slow state
  that the UKF has filtered; only the stator drop x''d I is taken from the frame, and x''d |I|
  is 0.1-0.3 pu, so the white PMU noise on V (TVE/3 per component of |V| ~ 1) is replaced by the
  noise of x''d I plus the estimation error of E''.  With true states and exact phasors V_hat = V
  identically (the plant's own stator equation), so the noise-free true-state behaviour, the
  compatibility, fault and modal results are unchanged.
* ``v_lp``, ``i_lp`` (rad/s or None): first-order low-pass ``1/(1 + s/w)`` on the complex phasor
  used by the law (after the voltage choice) and on I, exact for a held input:
  ``y_k = a y_{k-1} + (1 - a) u_k``, ``a = exp(-w Ts)``.  Phasors in the GPS frame are nearly
  constant (they turn at the frequency deviation), so filtering them is filtering the envelope.
* ``w_lp`` (rad/s or None): the same low-pass on the estimated speed omega_hat.
* ``speed='power'`` with ``w_c`` (rad/s): a complementary speed signal from the law's own swing
  equation, the "integral of accelerating power" of a PSS2B-type stabilizer:
  ``w_s' = w_c (omega_hat - w_s) + (Tm_hat - Pe - D w_s)/(2H)``, i.e.
  ``w_s = w_c/(s + w_c) omega_hat + 1/(s + w_c) (Tm_hat - Pe - D w_s)/(2H)``.  On the model
  ``(Tm - Pe - D w)/(2H) = s w``, so ``w_s = omega`` (true states, exact phasors; to the O(Ts)
  error of the held-input discretization, and exactly at any equilibrium); the UKF
  speed error, whose variance sits at 1-5 Hz (the filter's own band), enters only below w_c, and
  the PMU power noise only integrated (through ``1/(2H (s + w_c))``).  Pe = Re(V I*) with the law's
  voltage choice and the frame current; Tm_hat from the estimate (Tm0 if the estimator gives none).
  Exact for inputs held over Ts: ``w_k = a w_{k-1} + (1 - a) u_k``, ``a = exp(-(w_c + D/2H) Ts)``.

Each enabled filter adds explicit states (``cV_re, cV_im``, ``cI_re, cI_im``, ``c_w``) initialised
at V0, I0, 0 (the pre-disturbance equilibrium), so a law at its equilibrium is unchanged and the
step-map linearization perturbs them.  The conditioner is re-seeded with the present signals when a
law recovers from the AVR fallback.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from machine_models.signals import LocalEstimate, LocalMeasurement
from machine_models.sixth_order import coefficients

from . import kernels

VOLTAGE_SOURCES = ("pmu", "estimate")
SPEED_SOURCES = ("estimate", "power")


@dataclass(frozen=True)
class SignalConfig:
    voltage: str = "pmu"
    v_lp: float | None = None     # rad/s, first-order low-pass on the law's voltage phasor
    i_lp: float | None = None     # rad/s, on the current phasor
    w_lp: float | None = None     # rad/s, on the estimated speed
    speed: str = "estimate"       # 'estimate' (omega_hat) | 'power' (complementary swing-equation speed)
    w_c: float = 2.0              # rad/s, cross-over of the 'power' speed signal

    def __post_init__(self):
        if self.voltage not in VOLTAGE_SOURCES:
            raise ValueError(f"voltage must be one of {VOLTAGE_SOURCES}, got {self.voltage!r}")
        if self.speed not in SPEED_SOURCES:
            raise ValueError(f"speed must be one of {SPEED_SOURCES}, got {self.speed!r}")
        if not (math.isfinite(self.w_c) and self.w_c > 0):
            raise ValueError(f"w_c must be a positive bandwidth in rad/s, got {self.w_c!r}")
        for k in ("v_lp", "i_lp", "w_lp"):
            w = getattr(self, k)
            if w is not None and not (math.isfinite(w) and w > 0):
                raise ValueError(f"{k} must be a positive bandwidth in rad/s or None, got {w!r}")


RAW = SignalConfig()     # the laws as first implemented: PMU V, I and omega_hat as they come

# Defaults (docs/controllers.md, "Noise"): every law acts on the model voltage at the estimate,
# which is the PMU voltage itself with true states and exact phasors (noise-free results unchanged).
# The low-passes are options: omega_hat at 10 rad/s helps LYP1 at 0.1 % TVE but loses synchronism
# at 0.5-1 % (tm-step), and LYPF1 with it loses synchronism on fault54 with estimated states.
LAW_SIGNALS = SignalConfig(voltage="estimate")   # the default of LYP1, LYP2, LYPF1 and LYPF2


def as_signal_config(signals) -> SignalConfig:
    if signals is None:
        return RAW
    if isinstance(signals, SignalConfig):
        return signals
    if isinstance(signals, str):
        return SignalConfig(voltage=signals)
    if isinstance(signals, dict):
        return SignalConfig(**signals)
    raise TypeError(f"signals must be a SignalConfig, a dict, a voltage source name or None, got {signals!r}")


def model_voltage(p, x, I, c=None) -> complex:
    """V_hat = E''(x) - (Ra + j x''d) I: the terminal phasor of the local model at the estimate
    (``kernels.model_voltage``: machine_models' ``emf`` and ``terminal_voltage``).  ``c``: the machine's
    Model 2.2 coefficient vector, precomputed (a law calls this every step: ``ctx.c6``)."""
    c = coefficients(p) if c is None else c
    d, _, Ed, Eq, psi1d, psi2q = x.tolist() if isinstance(x, np.ndarray) else x
    return kernels.model_voltage(c, d, Ed, Eq, psi1d, psi2q, complex(I))


class Conditioner:
    """The conditioning of one law's inputs; its states live in the law's state vector."""

    def __init__(self, ctx, config: SignalConfig):
        self.ctx, self.cfg = ctx, config
        names, z0 = [], []
        self._a = {}
        if config.v_lp is not None:
            names += ["cV_re", "cV_im"]
            z0 += [ctx.V0.real, ctx.V0.imag]
            self._a["v"] = math.exp(-config.v_lp * ctx.Ts)
        if config.i_lp is not None:
            names += ["cI_re", "cI_im"]
            z0 += [ctx.I0.real, ctx.I0.imag]
            self._a["i"] = math.exp(-config.i_lp * ctx.Ts)
        if config.speed == "power":
            p = ctx.machine
            names += ["c_ws"]
            z0 += [0.0]
            self._2H, self._D = 2.0 * p.H, p.D
            self._wc = config.w_c
            self._a["ws"] = math.exp(-(config.w_c + p.D / (2.0 * p.H)) * ctx.Ts)
            self._Tm0 = ctx.Pe0 + p.ra * abs(ctx.I0) ** 2
        if config.w_lp is not None:
            names += ["c_w"]
            z0 += [0.0]
            self._a["w"] = math.exp(-config.w_lp * ctx.Ts)
        self.state_names = tuple(names)
        self.z0 = np.array(z0, dtype=float)
        self.identity = config == RAW
        self._plain = self.identity or (not self._a and config.voltage == "estimate")

    def voltage(self, meas, est, I):
        if self.cfg.voltage == "estimate":
            return model_voltage(self.ctx.machine, est.x, I, self.ctx.c6)
        return meas.V

    def apply(self, z, meas: LocalMeasurement, est: LocalEstimate):
        """Conditioned (meas, est); ``z`` is the conditioner's slice of the law state (updated in place)."""
        if self.identity:
            return meas, est
        I = meas.I
        V = self.voltage(meas, est, I)      # the model voltage uses the unfiltered frame current
        if self._plain:                     # the default: the model voltage, no filters
            return LocalMeasurement(meas.step, meas.t, V, I), est
        w = est.x[1]
        k = len(self.state_names) - ("ws" in self._a) - ("w" in self._a)
        if "ws" in self._a:
            a = self._a["ws"]
            Tm = self._Tm0 if est.Tm is None else est.Tm
            Pe = (V * I.conjugate()).real + self.ctx.machine.ra * abs(I) ** 2
            g = self._wc + self._D / self._2H
            u = (self._wc * w + (Tm - Pe) / self._2H) / g
            z[k] = a * z[k] + (1.0 - a) * u
            w = z[k]
            k += 1
        if "w" in self._a:
            a = self._a["w"]
            z[k] = a * z[k] + (1.0 - a) * w
            w = z[k]
        if "ws" in self._a or "w" in self._a:
            x = np.array(est.x, dtype=float)
            x[1] = w
            est = LocalEstimate(est.step, est.t, x, est.valid, est.Tm)
        k = 0
        if "v" in self._a:
            a = self._a["v"]
            z[0] = a * z[0] + (1.0 - a) * V.real
            z[1] = a * z[1] + (1.0 - a) * V.imag
            V = complex(z[0], z[1])
            k = 2
        if "i" in self._a:
            a = self._a["i"]
            z[k] = a * z[k] + (1.0 - a) * I.real
            z[k + 1] = a * z[k + 1] + (1.0 - a) * I.imag
            I = complex(z[k], z[k + 1])
            k += 2
        return LocalMeasurement(meas.step, meas.t, V, I), est

    def reseed(self, z, meas, est):
        """Filters restart at the present signals (after an AVR fallback)."""
        k = 0
        if "v" in self._a:
            V = self.voltage(meas, est, meas.I)
            z[0], z[1] = V.real, V.imag
            k = 2
        if "i" in self._a:
            z[k], z[k + 1] = meas.I.real, meas.I.imag
            k += 2
        if "ws" in self._a:
            z[k] = est.x[1]
            k += 1
        if "w" in self._a:
            z[k] = est.x[1]
