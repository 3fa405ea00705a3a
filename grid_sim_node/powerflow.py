"""Newton-Raphson power flow (polar form) on the branch/bus data, any number of buses and swing buses.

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
    S_gen: np.ndarray      # complex generation per bus (pu, system base)
    S_load: np.ndarray     # complex load per bus
    iterations: int
    mismatch: float
    q_limited: tuple = ()  # buses whose generators ended at a reactive limit (bus, "max" | "min")

    @property
    def vm(self):
        return np.abs(self.V)

    @property
    def va_deg(self):
        return np.degrees(np.angle(self.V))


def solve_power_flow(grid: GridData, load_scale_p=None, load_add=None, tol=1e-11, max_iter=30,
                     q_limits=None) -> PowerFlowResult:
    """Solve from a flat start (the swing buses at their set point and stored angle).

    ``load_add``: (n_bus,) complex extra load (pu); ``load_scale_p`` unused placeholder kept out:
    operating-point changes pass the full load vector via load_add.  ``q_limits`` (default: the
    case's ``q_limits`` flag, on for PSS/E cases, off for the 68-bus file whose solution ignores
    them): a PV bus whose generation leaves [qmin, qmax] is held at the limit as a PQ bus, and
    returns to PV when its voltage comes back to the set point side (the PSS/E solution rule)."""
    buses = grid.raw["buses"]
    if q_limits is None:
        q_limits = bool(grid.raw.get("q_limits", False))
    types = [b["type"] for b in buses]
    pv0 = [k for k, t in enumerate(types) if t == "PV"]
    Sl = np.array([complex(b["pload"], b["qload"]) for b in buses])
    if load_add is not None:
        Sl = Sl + load_add
    qmax = np.array([b.get("qmax", np.inf) for b in buses], dtype=float)
    qmin = np.array([b.get("qmin", -np.inf) for b in buses], dtype=float)
    fixed_q = {}                       # bus index -> (Q generation held, "max" | "min")
    total_it = 0
    for _ in range(2 * len(pv0) + 2):
        res, it = _newton(grid, types, Sl, fixed_q, tol, max_iter)
        total_it += it
        if not q_limits:
            break
        Qg = res.S_gen.imag
        changed = False
        for k in pv0:
            if k in fixed_q:
                q, side = fixed_q[k]
                vset = buses[k]["vset"]
                # back to PV when the voltage has crossed to the side the limit no longer holds
                if (side == "max" and res.vm[k] > vset + 1e-9) or (side == "min" and res.vm[k] < vset - 1e-9):
                    del fixed_q[k]
                    changed = True
            elif Qg[k] > qmax[k] + 1e-9:
                fixed_q[k] = (qmax[k], "max")
                changed = True
            elif Qg[k] < qmin[k] - 1e-9:
                fixed_q[k] = (qmin[k], "min")
                changed = True
        if not changed:
            break
    else:
        raise RuntimeError("power flow: the reactive limits of the PV buses keep switching")
    res.iterations = total_it
    res.q_limited = tuple((int(grid.bus_numbers[k]), side) for k, (q, side) in sorted(fixed_q.items()))
    return res


def _newton(grid, types, Sl, fixed_q, tol, max_iter):
    buses = grid.raw["buses"]
    n = grid.n_bus
    Y = build_ybus(grid).toarray()
    pv = [k for k, t in enumerate(types) if t == "PV" and k not in fixed_q]
    pq = [k for k, t in enumerate(types) if t == "PQ" or k in fixed_q]
    slack = [k for k, t in enumerate(types) if t == "slack"]
    Pg = np.array([b["pgen"] for b in buses], dtype=float)
    Vm = np.ones(n)
    Va = np.zeros(n)
    for k in pv + slack:
        Vm[k] = buses[k]["vset"]
    for k in slack:
        Va[k] = np.radians(buses[k].get("angle_pf_deg", 0.0))
    Psp = Pg - Sl.real
    Qsp = -Sl.imag
    for k, (q, _) in fixed_q.items():
        Qsp[k] += q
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
        # Jacobian (polar), dense: a few hundred buses are small.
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
    return PowerFlowResult(V=V, S_gen=Sg, S_load=Sl, iterations=it, mismatch=float(np.max(np.abs(mis)))), it


def machine_injections(grid: GridData, pf: PowerFlowResult) -> np.ndarray:
    """Complex output of each machine (n_gen,): its bus's generation, shared between the machines of one
    bus in proportion to their stored outputs (PG, QG of the case; equal shares when those are zero).
    With one machine per bus (the 68-bus case) it is ``pf.S_gen`` at the generator buses."""
    gi = np.array([grid.bus_index(b) for b in grid.gen_bus])
    S = pf.S_gen[gi].astype(complex)
    counts = np.bincount(gi, minlength=grid.n_bus)
    if np.all(counts[gi] == 1):
        return S
    ms = grid.raw["machines"]
    stored = np.array([complex(m.get("pg", 0.0), m.get("qg", 0.0)) for m in ms])
    out = S.copy()
    for k in np.unique(gi[counts[gi] > 1]):
        idx = np.nonzero(gi == k)[0]
        share = []
        for part in (stored[idx].real, stored[idx].imag):
            tot = part.sum()
            share.append(part / tot if abs(tot) > 1e-12 else np.full(len(idx), 1.0 / len(idx)))
        out[idx] = pf.S_gen[k].real * share[0] + 1j * pf.S_gen[k].imag * share[1]
    return out
