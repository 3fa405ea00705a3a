"""Network algebra: Y_AUG = Y_N + Y_L + Y_G and its generator-port impedances, cached per topology.

With x''d = x''q the stator equations are the Norton source I_N = y_G E'' behind y_G = 1/(Ra + j x''d)
(A21), so the network solution is linear: V = Z_AUG I_N.  Only generator nodes inject current,
so what the integrator needs is the n_gen x n_gen block Z_gg = Z_AUG[gen, gen]; all bus voltages are
Z_AUG[:, gen] I_N.  Both are obtained by one sparse LU of Y_AUG per topology and n_gen solves, and
cached under the topology key: no 68x68 inverse is ever formed, and nothing is refactored within
a topology.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse.linalg as spla

from .data import GridData
from .powerflow import build_ybus


@dataclass(frozen=True)
class Topology:
    """Everything that changes the network matrices: open circuits, fault shunts, load admittances."""
    open_branches: frozenset = frozenset()
    faults: tuple = ()                 # ((bus, admittance), ...) sorted
    load_key: bytes = b""              # digest of the load admittance vector

    def with_fault(self, bus, y):
        d = dict(self.faults); d[bus] = y
        return Topology(self.open_branches, tuple(sorted(d.items())), self.load_key)

    def without_fault(self, bus):
        d = dict(self.faults); d.pop(bus, None)
        return Topology(self.open_branches, tuple(sorted(d.items())), self.load_key)

    def with_open(self, branch_id):
        return Topology(self.open_branches | {branch_id}, self.faults, self.load_key)


@dataclass
class NetworkSolution:
    Zgg: np.ndarray       # (n_gen, n_gen) complex
    Zbg: np.ndarray       # (n_bus, n_gen) complex


class Network:
    """Builds and caches Z_AUG generator columns per topology."""

    def __init__(self, grid: GridData, y_load: np.ndarray, y_gen: np.ndarray):
        self.grid = grid
        self.gen_idx = np.array([grid.bus_index(b) for b in grid.gen_bus])
        self.y_gen = np.asarray(y_gen, dtype=complex)
        self._cache: dict = {}
        self.factorizations = 0
        self.set_loads(y_load)
        self.topology = Topology(load_key=self._load_key)

    def set_loads(self, y_load):
        self.y_load = np.asarray(y_load, dtype=complex).copy()
        self._load_key = self.y_load.tobytes()

    def topology_with_loads(self, topo: Topology) -> Topology:
        return Topology(topo.open_branches, topo.faults, self._load_key)

    def solution(self, topo: Topology) -> NetworkSolution:
        sol = self._cache.get(topo)
        if sol is None:
            sol = self._factorize(topo)
            self._cache[topo] = sol
        return sol

    def y_aug(self, topo: Topology):
        shunt = self.y_load.copy()
        np.add.at(shunt, self.gen_idx, self.y_gen)     # several machines may share a bus
        for bus, y in topo.faults:
            shunt[self.grid.bus_index(bus)] += y
        return build_ybus(self.grid, open_branches=topo.open_branches, extra_shunt=shunt)

    def _factorize(self, topo: Topology) -> NetworkSolution:
        Y = self.y_aug(topo)
        lu = spla.splu(Y.tocsc())
        self.factorizations += 1
        rhs = np.zeros((self.grid.n_bus, len(self.gen_idx)), dtype=complex)
        rhs[self.gen_idx, np.arange(len(self.gen_idx))] = 1.0
        Zbg = lu.solve(rhs)
        return NetworkSolution(Zgg=np.ascontiguousarray(Zbg[self.gen_idx, :]), Zbg=Zbg)


def branch_flow(grid: GridData, V: np.ndarray, branch: dict) -> np.ndarray:
    """Complex power leaving the ``from`` bus of a branch (pu, 100 MVA); V may be (..., n_bus)."""
    i, j = grid.bus_index(branch["from"]), grid.bus_index(branch["to"])
    y = 1.0 / complex(branch["r"], branch["x"])
    t = branch["tap"]
    Vi, Vj = V[..., i], V[..., j]
    if branch["tap_bus"] == branch["from"]:
        I = (Vi / t - Vj) * y / t + Vi * 1j * branch["b"] / 2
    else:
        I = (Vi - Vj / t) * y + Vi * 1j * branch["b"] / 2
    return Vi * np.conj(I)
