"""PMU model at each generator terminal bus: V and I phasors with IEEE C37.118.1 TVE noise.

TVE = |X_meas - X_true|/|X_true|.  A TVE level of x % is modelled as complex multiplicative
noise X_meas = X_true (1 + n_r + j n_i), with n_r, n_i ~ N(0, (x/100/3)^2) independent
(NOTES 3.3 [choice C15]): |eps| exceeds x % with probability exp(-4.5) = 1.1 %.  V and I get
independent draws at every reporting instant.  Seeded: the same seed gives the same noise.

Phasors are in the network (GPS-synchronous 60 Hz) frame; V in pu, I (stator current into the
network) in pu on the 100 MVA system base.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from machine_models._jit import njit


@njit
def _apply_tve(V, I, z, Vm, Im):
    """Vm = V (1 + z0 + j z1), Im = I (1 + z2 + j z3): the multiplicative TVE noise, element by element
    (one compiled pass: the simulator takes a frame every exchange instant)."""
    for g in range(V.shape[0]):
        Vm[g] = V[g] * complex(1.0 + z[0, g], z[1, g])
        Im[g] = I[g] * complex(1.0 + z[2, g], z[3, g])


@dataclass
class PMUFrame:
    step: int
    t: float
    V: np.ndarray      # (n_gen,) complex, measured
    I: np.ndarray      # (n_gen,) complex, measured
    V_true: np.ndarray
    I_true: np.ndarray


class PMU:
    def __init__(self, tve_pct: float = 0.1, seed: int = 0):
        if not np.isfinite(tve_pct) or tve_pct < 0:
            raise ValueError(f"TVE must be a non-negative percentage, got {tve_pct}")
        self.tve_pct = float(tve_pct)
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)

    def noise(self, n: int) -> np.ndarray:
        s = self.tve_pct / 100.0 / 3.0
        if s == 0.0:
            return np.zeros(n, dtype=complex)
        z = self.rng.normal(0.0, s, size=(2, n))
        return z[0] + 1j * z[1]

    def measure(self, step, t, V, I) -> PMUFrame:
        n = len(V)
        s = self.tve_pct / 100.0 / 3.0
        if s == 0.0:
            Vm, Im = V.copy(), I.copy()
        else:   # the V draw then the I draw of ``noise``, in one call (the same numbers in the same order)
            z = self.rng.normal(0.0, s, size=(4, n))
            Vm, Im = np.empty(n, dtype=np.complex128), np.empty(n, dtype=np.complex128)
            _apply_tve(np.asarray(V, dtype=np.complex128), np.asarray(I, dtype=np.complex128), z, Vm, Im)
        return PMUFrame(step=step, t=t, V=Vm, I=Im, V_true=V.copy(), I_true=I.copy())
