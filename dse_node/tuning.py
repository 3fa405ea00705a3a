"""Tuning of the local UKF: one frozen dataclass, so that no half-configured filter exists."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


TVE_FLOOR_PCT = 1e-3      # the filter's R stays positive in noise-free runs (tve 0): it assumes at least this TVE


@dataclass(frozen=True)
class DSETuning:
    """Every number the filter uses besides the machine data.  [choice] values, see docs/dse.md.

    Process noise ``q_*``: standard deviation per frame interval (Ts, 10 ms) of each state of the
    model, in state units (rad, pu speed, pu flux, pu torque on the system base).  Q = diag(q^2),
    scaled by dt/Ts when a frame is late.
    Initial covariance ``p0_*``: standard deviations.
    R: per component ``r_scale (TVE/3)^2 (|I|^2 + (|V|/x'')^2)`` with ``tve_pct`` the TVE the filter
    assumes, floor ``r_floor`` (std, pu).
    Gate: chi-square threshold on the 2-dof normalized innovation squared (``gate_alpha`` false-alarm
    probability: threshold = -2 ln(alpha)); 0 or None disables it.
    ``hold_v``, ``hold_efd``: which V and Efd are held over the interval t_{k-1}..t_k: "end" (frame
    k), "start" (frame k-1) or "mean" (their average).
    ``redraw``: the update uses fresh sigma points of the predicted (x, P), Q included (the additive-noise
    UKF, as filterpy's ``UnscentedKalmanFilter`` 2.0), instead of the propagated points (default, the
    filter as tuned and measured in docs/dse.md).
    """
    q_sixth: tuple = (1e-5, 3e-6, 1e-4, 1e-4, 1e-4, 1e-4, 1e-3)
    q_third: tuple = (1e-5, 3e-6, 1e-4, 1e-3)
    p0_sixth: tuple = (1e-2, 1e-4, 1e-2, 1e-2, 1e-2, 1e-2, 1e-2)
    p0_third: tuple = (1e-2, 1e-4, 1e-2, 1e-2)
    tve_pct: float = 0.1
    r_scale: float = 1.0
    r_floor: float = 1e-6
    sigma: str = "julier"           # "julier" (kappa) or "merwe" (alpha, beta, kappa)
    kappa: float = 0.0
    alpha: float = 1e-3
    beta: float = 2.0
    gate_alpha: float | None = 1e-4
    max_consecutive_rejects: int = 3
    substeps: int = 1              # RK4 steps per frame interval (docs/dse.md, Propagation: 1 is enough)
    hold_v: str = "end"
    hold_efd: str = "mean"
    max_events: int = 1000
    update_first: bool = True
    redraw: bool = False
    efd_default: float = float("nan")

    def __post_init__(self):
        if self.substeps < 1:
            raise ValueError("substeps must be >= 1")
        for h in (self.hold_v, self.hold_efd):
            if h not in ("end", "start", "mean"):
                raise ValueError(f"hold_v/hold_efd must be 'end', 'start' or 'mean', got {h!r}")
        if not (self.tve_pct >= 0 and self.r_scale > 0):
            raise ValueError("tve_pct must be >= 0 and r_scale > 0")
        if self.sigma not in ("julier", "merwe"):
            raise ValueError(f"sigma must be 'julier' or 'merwe', got {self.sigma!r}")

    @property
    def z_var(self) -> float:
        """Variance per unit |X|^2 of each measured component: (TVE/3)^2 r_scale (R, see ``LocalUKF._r_diag``)."""
        return (self.tve_pct / 100.0 / 3.0) ** 2 * self.r_scale

    @property
    def gate(self) -> float:
        if not self.gate_alpha:
            return math.inf
        return -2.0 * math.log(self.gate_alpha)

    def _vec(self, model, kind):
        v = getattr(self, f"{kind}_{model.name}")
        if len(v) != model.n:
            raise ValueError(f"{kind}_{model.name} needs {model.n} entries ({', '.join(model.state_names)})")
        return np.asarray(v, dtype=float)

    def Q(self, model, Ts):
        return np.diag(self._vec(model, "q") ** 2)

    def P0(self, model):
        return np.diag(self._vec(model, "p0") ** 2)
