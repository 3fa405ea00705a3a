"""The two 2n+1-point sigma-point sets of the UKF and their weights, as filterpy defines them.

The filter draws the points itself (``dse_node.kernels.sigma_points``: centre, x + L[:, k], x - L[:, k]
with L L' = c P); what it needs of a set is its weights and its scale c.  filterpy's own classes give the
same numbers, but importing ``filterpy.kalman`` imports scipy.stats (about a second, on every start of
``lyapgrid simulate`` with estimators), so filterpy is the tests' yardstick
(``tests/test_dse.py::test_sigma_point_weights_equal_filterpy``, ``tests/test_ukf_cycle.py``), not a
run-time import.
"""
from __future__ import annotations

import numpy as np


class MerweScaled:
    """Van der Merwe's scaled set: lambda = alpha^2 (n + kappa) - n, c = n + lambda."""

    def __init__(self, n: int, alpha: float, beta: float, kappa: float):
        self.n, self.alpha, self.beta, self.kappa = int(n), float(alpha), float(beta), float(kappa)
        lam = self.alpha ** 2 * (self.n + self.kappa) - self.n
        self.c = self.n + lam
        w = 0.5 / (self.n + lam)
        self.Wm = np.full(2 * self.n + 1, w)
        self.Wc = np.full(2 * self.n + 1, w)
        self.Wm[0] = lam / (self.n + lam)
        self.Wc[0] = lam / (self.n + lam) + (1.0 - self.alpha ** 2 + self.beta)


class Julier:
    """Julier's set: c = n + kappa, W0 = kappa / (n + kappa)."""

    def __init__(self, n: int, kappa: float):
        self.n, self.kappa = int(n), float(kappa)
        self.c = self.n + self.kappa
        self.Wm = np.full(2 * self.n + 1, 0.5 / (self.n + self.kappa))
        self.Wm[0] = self.kappa / (self.n + self.kappa)
        self.Wc = self.Wm.copy()
