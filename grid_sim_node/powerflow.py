"""Newton-Raphson power flow (polar form) on the branch/bus data, G16 slack.

Loads are constant power in the power flow (as in the published S2 solution); the dynamic
model then turns them into constant impedances at the solved voltages.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .data import GridData


def build_ybus(grid: GridData, open_branches=(), extra_shunt=None) -> sp.csc_matrix:
    """Network admittance matrix (pi-model lines, off-nominal taps on ``tap_bus``, bus shunts).

    ``open_branches``: branch ids left out; ``extra_shunt``: (n_bus,) complex admittances added
    to the diagonal (loads, generator Norton admittances, fault shunts).
    """
    n = grid.n_bus
    rows, cols, vals = [], [], []
    opened = set(open_branches)
    for br in grid.raw["branches"]:
        if br["id"] in opened:
            continue
        i, j = grid.bus_index(br["from"]), grid.bus_index(br["to"])
        y = 1.0 / complex(br["r"], br["x"])
        bsh = 1j * br["b"] / 2.0
        t = br["tap"]
        if br["tap_bus"] == br["to"]:
            i, j = j, i  # i is the tap side
        rows += [i, j, i, j]
        cols += [i, j, j, i]
        vals += [y / t**2 + bsh, y + bsh, -y / t, -y / t]
    for k, b in enumerate(grid.raw["buses"]):
        if b["gshunt"] or b["bshunt"]:
            rows.append(k); cols.append(k); vals.append(complex(b["gshunt"], b["bshunt"]))
    Y = sp.coo_matrix((vals, (rows, cols)), shape=(n, n)).tocsc()
    if extra_shunt is not None:
        Y = Y + sp.diags(extra_shunt)
    return Y.tocsc()


@dataclass
class PowerFlowResult:
    V: np.ndarray          # complex bus voltages (file order)
    S_gen: np.ndarray      # complex generation per bus (pu, 100 MVA)
    S_load: np.ndarray     # complex load per bus
    iterations: int
    mismatch: float

    @property
    def vm(self):
        return np.abs(self.V)

    @property
    def va_deg(self):
        return np.degrees(np.angle(self.V))


def solve_power_flow(grid: GridData, load_scale_p=None, load_add=None, tol=1e-11, max_iter=30) -> PowerFlowResult:
    """Solve from a flat start.  ``load_add``: (n_bus,) complex extra load (pu); ``load_scale_p``
    unused placeholder kept out: operating-point changes pass the full load vector via load_add."""
    buses = grid.raw["buses"]
    n = grid.n_bus
    Y = build_ybus(grid).toarray()
    types = [b["type"] for b in buses]
    pv = [k for k, t in enumerate(types) if t == "PV"]
    pq = [k for k, t in enumerate(types) if t == "PQ"]
    slack = [k for k, t in enumerate(types) if t == "slack"]
    Sl = np.array([complex(b["pload"], b["qload"]) for b in buses])
    if load_add is not None:
        Sl = Sl + load_add
    Pg = np.array([b["pgen"] for b in buses], dtype=float)
    Vm = np.ones(n)
    Va = np.zeros(n)
    for k in pv + slack:
        Vm[k] = buses[k]["vset"]
    Psp = Pg - Sl.real
    Qsp = -Sl.imag
    nonslack = pv + pq
    it = 0
    for it in range(1, max_iter + 1):
        V = Vm * np.exp(1j * Va)
        I = Y @ V
        S = V * np.conj(I)
        dP = Psp[nonslack] - S.real[nonslack]
        dQ = Qsp[pq] - S.imag[pq]
        mis = np.concatenate([dP, dQ])
        if np.max(np.abs(mis)) < tol:
            break
        # Jacobian (polar), dense: 68 buses is small.
        diagV = np.diag(V)
        diagI = np.diag(I)
        diagVn = np.diag(V / np.abs(V))
        dS_dVa = 1j * diagV @ np.conj(diagI - Y @ diagV)
        dS_dVm = diagV @ np.conj(Y @ diagVn) + np.conj(diagI) @ diagVn
        J = np.block([[dS_dVa.real[np.ix_(nonslack, nonslack)], dS_dVm.real[np.ix_(nonslack, pq)]],
                      [dS_dVa.imag[np.ix_(pq, nonslack)], dS_dVm.imag[np.ix_(pq, pq)]]])
        dx = np.linalg.solve(J, mis)
        Va[nonslack] += dx[:len(nonslack)]
        Vm[pq] += dx[len(nonslack):]
    else:
        raise RuntimeError(f"power flow did not converge in {max_iter} iterations (mismatch {np.max(np.abs(mis)):.3e})")
    V = Vm * np.exp(1j * Va)
    S = V * np.conj(Y @ V)
    Sg = S + Sl
    return PowerFlowResult(V=V, S_gen=Sg, S_load=Sl, iterations=it, mismatch=float(np.max(np.abs(mis))))
