"""The 16-machine plant: Model 2.2 machines + ST1A + TGOV1 on the network, as one explicit ODE.

State matrix ``X`` has one row per state kind and one column per generator (rows in
``Plant.state_rows``); flattened row-major it is the plant state vector whose names are
``Plant.state_names`` (``"delta_G01"`` ...).

Inputs held constant over an exchange interval (zero-order hold, set by the controllers):
  * ``vss``        supplementary signal into the ST1A summing junction (PSS, LYPF2);
  * ``efd_direct`` boolean mask: machine takes ``efd_cmd`` as its field voltage (LYP1, LYP2,
    LYPF1 replace the AVR); its ST1A transducer state keeps running so the AVR can take over;
  * ``tm_dist``    additive mechanical-torque disturbance (scenario Tm step, NOTES 2.2 [choice C6]).

Integration: classical fixed-step RK4 (see ``integrate``).  The fastest plant eigenvalues are
about -100 1/s (ST1A transducer, Tr = 0.01 s) and the subtransient modes (-20 ... -60 1/s), so
RK4's real-axis limit |lambda h| < 2.78 allows h = 10 ms; the default h = 5 ms keeps |lambda h| <= 0.5
for accuracy (step-halving results in docs/simulator.md and tests/test_simulator.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from machine_models import OMEGA_S, ST1AParams, TGOV1Params, field_current, init_sixth_order, stack
from machine_models._jit import njit
from machine_models.exciter import (ceiling, clamp, regulator, st1a_ceiling, st1a_direct_efd, st1a_efd, st1a_va_rhs,
                                    va_rate)
from machine_models.params import MachineParams, pick

from .data import GridData
from .network import Network, Topology
from .powerflow import PowerFlowResult


@dataclass(frozen=True)
class PlantConfig:
    """Named modelling choices of the plant (defaults = the paper case, DESIGN.md)."""
    exciter: ST1AParams = ST1AParams()          # KA 200, TR 0.01, IEEE 421.5 ceilings +/-5 Vt (model '421.5');
                                                # ST1AParams(model='ideal') is the paper's unlimited exciter
    governor_tsv: float = 0.2                   # [choice C5]
    governor_tch: float = 0.3
    governor_droop: float = 0.05                # on the unit rating, rating = max(Pm0/0.9, mva/100)
    governors: bool = True
    pss_limits: bool = False                    # TF Vss limits +0.2/-0.05 as a variant [NOTES 2.3]
    fault_admittance: float = 1e6               # y_f, pu conductance [NOTES C16]
    dt: float = 0.005                           # RK4 step (s)


EXCITERS = {
    "st1a": "IEEE 421.5 ST1A ceilings Vt*VRMIN <= Efd <= Vt*VRMAX - KC*Ifd on every path (the default)",
    "st1a-path": "the same ceilings through the regulator only (PSS, LYPF2, AVR); direct Efd commands unlimited",
    "ideal": "the paper's exciter: Efd = KA (Vref + Vss - Vr), no limits on any path",
}


def exciter_params(name: str = "st1a", base: ST1AParams | None = None) -> ST1AParams:
    """The exciter variant named ``name`` (``EXCITERS``) on top of ``base`` (default data)."""
    base = base or ST1AParams()
    if name == "st1a":
        return replace(base, model="421.5", limit_direct=True)
    if name == "st1a-path":
        return replace(base, model="421.5", limit_direct=False)
    if name == "ideal":
        return replace(base, model="ideal")
    raise ValueError(f"unknown exciter {name!r}; choose one of {', '.join(EXCITERS)}")


def exciter_name(ex: ST1AParams) -> str:
    """Inverse of ``exciter_params``: the variant name of an exciter parameter set."""
    if ex.model == "ideal":
        return "ideal"
    return "st1a" if ex.limit_direct else "st1a-path"


class Plant:
    """Sixteen generators on the 68-bus network; see module docstring."""
    _end_eval = None          # (state, dependencies, held inputs, dX, clamp state) at the last step's end
    SECANT_ITERATIONS = 6     # refinements of a limit crossing's instant after the first secant estimate
    ON_CEILING = 1e-12        # pu: a switching function this close to 0 at a step's start is on its surface

    def __init__(self, grid: GridData, pf: PowerFlowResult, config: PlantConfig = PlantConfig()):
        self.grid = grid
        self.cfg = config
        self.p: MachineParams = grid.machine_stack
        p = self.p
        self.n = grid.n_gen
        self.dummy_coil = bool(np.any(np.abs(p.xd2 - p.xq2) > 1e-12))
        rows = ["delta", "omega", "Ed", "Eq", "psi1d", "psi2q"]
        if self.dummy_coil:
            rows.append("Edc")
        rows += ["Vr"]
        ex = config.exciter
        self.regulator_lag = bool(np.any(np.asarray(ex.TA, float) > 0))
        if self.regulator_lag:                   # ST1A with TA > 0: the regulator output VA is a state
            if not np.all(np.asarray(ex.TA, float) > 0):
                raise ValueError("ST1A TA must be > 0 on every machine or on none")
            rows.append("Va")
        rows += ["Tm", "Psv", "ps1", "ps2", "ps3"]
        self.state_rows = tuple(rows)
        self.row = {r: k for k, r in enumerate(rows)}
        self.state_names = tuple(f"{r}_G{g:02d}" for r in rows for g in range(1, self.n + 1))
        # every numeric exciter field as a per-machine array (a scalar applies to all 16)
        self.ex = replace(ex, **{f: np.broadcast_to(np.asarray(getattr(ex, f), float), (self.n,)).copy()
                                 for f in ("KA", "TR", "VRMAX", "VRMIN", "KC", "VIMAX", "VIMIN", "TA", "VAMAX", "VAMIN")})
        # the exciter kernel runs whenever Efd is not affine in the state (limits, PSS output limits, VA lag)
        self._exciter_kernel = ex.model != "ideal" or config.pss_limits or self.regulator_lag
        self._has_kc = bool(np.any(self.ex.KC != 0))
        # Conventional PSS (B.2)-(B.6): an analog device in each excitation system, continuous and
        # fed by the rotor slip.  Data: TF set on G1..G12; G13..G16 (no TF data) get the G1-G8 set
        # so that they can be switched on as a variant.  On/off per machine via ``pss_on``.
        default_pss = grid.pss[1]
        self.pss = stack([grid.pss.get(g, default_pss) for g in range(1, self.n + 1)])
        self.pss_has_data = np.array([g in grid.pss for g in range(1, self.n + 1)])
        self._pss_lead = ((self.pss.T11 - self.pss.T12) / self.pss.T12, (self.pss.T21 - self.pss.T22) / self.pss.T22)
        self.z_gen = p.ra + 1j * p.xd2          # system base
        self.y_gen = 1.0 / self.z_gen
        # Coefficients precomputed once (the RHS is the hot path).
        self._c = dict(
            Kd1=np.asarray(p.Kd1), Kd2=np.asarray(p.Kd2), Kq1=np.asarray(p.Kq1), Kq2=np.asarray(p.Kq2),
            inv2H=1.0 / (2.0 * p.H), D=np.asarray(p.D),
            aEd=(p.xq - p.xq1) / p.Tq10, bEd=p.Kq2 / (p.xq1 - p.xl), cEd=1.0 / p.Tq10,
            aEq=(p.xd - p.xd1) / p.Td10, bEq=p.Kd2 / (p.xd1 - p.xl), cEq=1.0 / p.Td10,
            a1d=(p.xd1 - p.xl), c1d=1.0 / p.Td20, a2q=(p.xq1 - p.xl), c2q=1.0 / p.Tq20,
            ra=np.asarray(p.ra, float), invTR=1.0 / np.asarray(self.ex.TR, float))
        self._has_ra = bool(np.any(self._c["ra"] != 0))
        self._zeros, self._ones = np.zeros(self.n), np.ones(self.n)
        self._nocmd = np.zeros((3, self.n))
        # per-machine coefficients of the compiled RHS: Kd1, Kd2, Kq1, Kq2, ra, Re/Im y_gen, and the field
        # current's xd - x'd, x'd - xl (the ceiling's KC Ifd term), row of E'dc (-1: none)
        yg = np.asarray(self.y_gen, complex)
        self._mc = np.ascontiguousarray(np.vstack((
            self._c["Kd1"], self._c["Kd2"], self._c["Kq1"], self._c["Kq2"], self._c["ra"], yg.real, yg.imag,
            p.xd - p.xd1, p.xd1 - p.xl, np.full(self.n, float(self.row.get("Edc", -1))))), dtype=float)
        self._natural = np.full(self.n, NATURAL, dtype=np.int64)
        self._mode = self._natural                 # clamp branches frozen during a step (integrate)
        self._kout = np.zeros((3, self.n))         # kernel side outputs: natural branch, VA - upper, VA - lower
        self.initialize(pf)

    # ------------------------------------------------------------------ initialization
    def initialize(self, pf: PowerFlowResult):
        """Every state from the power flow: an exact equilibrium (NOTES 1.4)."""
        grid, p = self.grid, self.p
        self.pf = pf
        gi = np.array([grid.bus_index(b) for b in grid.gen_bus])
        V = pf.V[gi]
        S = pf.S_gen[gi]
        st = init_sixth_order(p, V, S)
        Vload = np.abs(pf.V) ** 2
        self.y_load0 = np.conj(pf.S_load) / Vload   # constant impedance: (P - jQ)/|V|^2
        self.net = Network(grid, self.y_load0, self.y_gen)
        self.topology = self.net.topology
        X = np.zeros((len(self.state_rows), self.n))
        for r in ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q"):
            X[self.row[r]] = st[r]
        if self.dummy_coil:
            X[self.row["Edc"]] = st["Edc"]
        Vt0 = np.abs(V)
        X[self.row["Vr"]] = Vt0
        if self.regulator_lag:
            X[self.row["Va"]] = st["Efd"]
        X[self.row["Tm"]] = st["Te"]
        X[self.row["Psv"]] = st["Te"]
        self.X = X
        self.t = 0.0
        self.Vt0 = Vt0
        self.Efd0 = st["Efd"]
        self.Te0 = st["Te"]
        self.Vref = Vt0 + self.Efd0 / self.ex.KA
        self.Pc = st["Te"].copy()
        rating = np.maximum(self.Te0 / 0.9, p.mva_base / 100.0)
        self.gov = TGOV1Params(R=self.cfg.governor_droop / rating, TSV=self.cfg.governor_tsv,
                               TCH=self.cfg.governor_tch)
        self.vss = np.zeros(self.n)
        self.pss_on = np.zeros(self.n, dtype=bool)
        self._pss_gain = np.zeros(self.n)
        self.efd_direct = np.zeros(self.n, dtype=bool)
        self._any_pss = False
        self.efd_cmd = self.Efd0.copy()
        self.tm_dist = np.zeros(self.n)
        self.X0 = X.copy()
        self._sol = self.net.solution(self.topology)
        self._build_linear()

    # ------------------------------------------------------------------ topology
    def set_topology(self, topo: Topology):
        self.topology = self.net.topology_with_loads(topo)
        self._sol = self.net.solution(self.topology)

    def set_load_admittance(self, y_load):
        self.net.set_loads(y_load)
        self.set_topology(self.topology)

    # ------------------------------------------------------------------ algebra
    def algebraic(self, X):
        """Network solution at state X: terminal V and I (network frame), Id, Iq, Te, E''."""
        c = self._c
        ejd = np.exp(1j * X[0])
        Eqpp = c["Kd1"] * X[3] + c["Kd2"] * X[4]
        Edpp = c["Kq1"] * X[2] - c["Kq2"] * X[5]
        if self.dummy_coil:
            Edpp = Edpp + X[self.row["Edc"]]
        E = (Eqpp + 1j * Edpp) * ejd
        IN = self.y_gen * E
        V = self._sol.Zgg @ IN
        I = IN - V * self.y_gen
        Ir = I * ejd.conj()
        Te = (V * I.conj()).real
        if self._has_ra:
            Te = Te + c["ra"] * (I.real**2 + I.imag**2)
        return V, I, Ir.imag, Ir.real, Te, E

    def pss_signals(self, X):
        """PSS internal signals (p1, p2, p3) and output Vss for slip input (zero where off)."""
        pp, r = self.pss, self.row
        a1, a2 = self._pss_lead
        p1 = self._pss_gain * X[1] - X[r["ps1"]]
        p2 = p1 - X[r["ps2"]]
        y1 = p1 + a1 * p2
        p3 = y1 - X[r["ps3"]]
        out = y1 + a2 * p3
        if self.cfg.pss_limits:
            out = np.clip(out, pp.Vs_min, pp.Vs_max)
        out = np.where(self.pss_on, out, 0.0)
        return p1, p2, p3, out

    def pss_output(self, X):
        """Vss of the analog PSS at state X (zero where off): the closed form of pss_signals' output."""
        r, k = self.row, self._pss_out
        out = k[0] * X[1] - k[1] * X[r["ps1"]] - k[2] * X[r["ps2"]] - k[3] * X[r["ps3"]]
        if self.cfg.pss_limits:
            out = np.clip(out, self.pss.Vs_min, self.pss.Vs_max)
        return out

    def efd(self, X, V=None, Id=None):
        """Field voltage at state X: the ST1A (with Vss and the PSS) or the direct command, through the
        exciter's limits (machine_models/exciter.py).  ``V``, ``Id``: the network solution at X if known."""
        if not self._exciter_kernel:
            return self._field_voltage(X, None, None)[0]
        if V is None:
            V, _, Id = self.algebraic(X)[:3]
        return self._field_voltage(X, np.abs(V), Id)[0]

    def efd_ceiling(self, X, V=None, Id=None):
        """(lower, upper) field voltage each exciter can deliver at state X (+/-inf for the ideal model)."""
        if self.ex.model == "ideal":
            return np.full(self.n, -np.inf), np.full(self.n, np.inf)
        if V is None:
            V, _, Id = self.algebraic(X)[:3]
        Ifd = field_current(self.p, X[3], X[4], Id) if self._has_kc else self._zeros
        return st1a_ceiling(self.ex, np.abs(V), Ifd)

    def _field_voltage(self, X, Vt, Id, cmd=None):
        """(Efd, Efd as the folded matrix assumes it, dVA/dt) per machine: the exciter kernel.
        ``cmd``: the held commands as packed by ``_commands`` (once per RK4 step)."""
        if Vt is None:
            Vt = self._ones
        Ifd = field_current(self.p, X[3], X[4], Id) if (self._has_kc and Id is not None) else self._zeros
        return _excitation_kernel(X, Vt, Ifd, self._exc_par, self._commands() if cmd is None else cmd, self._exc_idx,
                                  None, self._natural, self._kout)

    def _commands(self):
        """The held excitation commands packed for the kernel: rows (direct mask, efd_cmd, vss)."""
        return np.stack((self._efd_direct.astype(float), self.efd_cmd, self.vss))

    def _build_exciter_kernel(self):
        """Pack the exciter parameters and the PSS output coefficients for ``_excitation_kernel``
        (rebuilt with the PSS switches): one float matrix and one index vector instead of 30 arguments,
        because numba's call cost grows with the number of arguments."""
        ex, k, pp, r = self.ex, self._pss_out, self.pss, self.row
        self._exc_par = np.ascontiguousarray(np.vstack((
            self.Vref, k[0], k[1], k[2], k[3], pp.Vs_min, pp.Vs_max, ex.KA, ex.VIMAX, ex.VIMIN, ex.VAMAX,
            ex.VAMIN, ex.VRMAX, ex.VRMIN, ex.KC, ex.TA, self._c["cEq"])), dtype=float)
        self._exc_idx = np.array([r["Vr"], r.get("Va", -1), r["ps1"], r["ps2"], r["ps3"], int(self.cfg.pss_limits),
                                  int(ex.model != "ideal"), int(bool(ex.limit_direct))], dtype=np.int64)

    # Input channels of the linear part: U = [Id, Iq, Te, Vt, Efd] (see _build_linear).
    _U = ("Id", "Iq", "Te", "Vt", "efd")

    def _build_linear(self):
        """Per-machine matrices A_g with dx_g/dt = A_g [x_g; u_g] (+ Tm step, + Pc/T_SV).

        Everything in the plant ODE except the network solution and Efd is linear in the states
        and in u = (Id, Iq, Te, Vt, Efd): (A2)-(A6*), (A7), the ST1A transducer, TGOV1 and the PSS.
        Evaluating it as one batched matrix product is what makes the RHS cheap; the matrices
        are rebuilt when the PSS is switched.  ``rhs_reference`` keeps the term-by-term form."""
        c, r, n = self._c, self.row, self.n
        R = len(self.state_rows)
        u = {k: R + j for j, k in enumerate(self._U)}
        A = np.zeros((n, R, R + len(self._U)))
        A[:, 0, 1] = OMEGA_S
        A[:, 1, 1] = -c["D"] * c["inv2H"]
        A[:, 1, r["Tm"]] = c["inv2H"]
        A[:, 1, u["Te"]] = -c["inv2H"]
        A[:, 2, 2] = -c["cEd"] - c["aEd"] * c["bEd"]
        A[:, 2, 5] = -c["aEd"] * c["bEd"]
        A[:, 2, u["Iq"]] = -c["aEd"] * c["Kq1"]
        A[:, 3, 3] = -c["cEq"] - c["aEq"] * c["bEq"]
        A[:, 3, 4] = c["aEq"] * c["bEq"]
        A[:, 3, u["Id"]] = c["aEq"] * c["Kd1"]
        A[:, 3, u["efd"]] = c["cEq"]
        A[:, 4, 3] = c["c1d"]
        A[:, 4, 4] = -c["c1d"]
        A[:, 4, u["Id"]] = c["a1d"] * c["c1d"]
        A[:, 5, 2] = -c["c2q"]
        A[:, 5, 5] = -c["c2q"]
        A[:, 5, u["Iq"]] = c["a2q"] * c["c2q"]
        if self.dummy_coil:
            p = self.p
            A[:, r["Edc"], r["Edc"]] = -1.0 / p.Tc
            A[:, r["Edc"], u["Iq"]] = (p.xd2 - p.xq2) / p.Tc
        A[:, r["Vr"], r["Vr"]] = -c["invTR"]
        A[:, r["Vr"], u["Vt"]] = c["invTR"]
        if self.cfg.governors:
            A[:, r["Tm"], r["Tm"]] = -1.0 / self.gov.TCH
            A[:, r["Tm"], r["Psv"]] = 1.0 / self.gov.TCH
            A[:, r["Psv"], r["Psv"]] = -1.0 / self.gov.TSV
            A[:, r["Psv"], 1] = -1.0 / (self.gov.R * self.gov.TSV)
        # PSS (B.2)-(B.6); rows are zero (states frozen) where the PSS is off.
        pp = self.pss
        a1 = self._pss_lead[0]
        on = self.pss_on.astype(float)
        K = pp.K * on
        i1, i2, i3 = r["ps1"], r["ps2"], r["ps3"]
        A[:, i1, 1] = K / pp.Tw
        A[:, i1, i1] = -on / pp.Tw
        A[:, i2, 1] = K / pp.T12
        A[:, i2, i1] = -on / pp.T12
        A[:, i2, i2] = -on / pp.T12
        A[:, i3, 1] = (1 + a1) * K / pp.T22
        A[:, i3, i1] = -(1 + a1) * on / pp.T22
        A[:, i3, i2] = -a1 * on / pp.T22
        A[:, i3, i3] = -on / pp.T22
        self._A = A
        a2 = self._pss_lead[1]
        self._pss_out = ((1 + a2) * (1 + a1) * K, (1 + a2) * (1 + a1) * on, (1 + a2) * a1 * on, a2 * on)
        self._build_exciter_kernel()
        self._build_folded()

    def _build_folded(self):
        """A with the field voltage folded in as if it were affine in the state:
        Efd = where(efd_direct, efd_cmd, KA (Vref + vss + pss_out(X) - Vr)), its state part in the E'q
        row's columns and its held part in ``_held``.  Where the exciter's limits (or the PSS output limit,
        or a regulator lag) make Efd differ, ``rhs`` adds cEq (Efd - Efd_affine) from the exciter kernel,
        so the result is exact either way; rebuilt when the PSS or the direct-Efd mask switch."""
        A, r, R = self._A, self.row, len(self.state_rows)
        Af = A[:, :, :R + 4].copy()                      # drop the efd input column
        ce = A[:, r["Eq"], R + 4]                        # cEq: Efd enters the E'q row only
        KA = self.ex.KA * (~self._efd_direct)
        k = self._pss_out
        Af[:, r["Eq"], r["Vr"]] -= ce * KA
        Af[:, r["Eq"], r["omega"]] += ce * KA * k[0]
        Af[:, r["Eq"], r["ps1"]] -= ce * KA * k[1]
        Af[:, r["Eq"], r["ps2"]] -= ce * KA * k[2]
        Af[:, r["Eq"], r["ps3"]] -= ce * KA * k[3]
        self._Af, self._ce = Af, ce

    def _held(self):
        """The held inputs' part of dX/dt for the folded A (rows x machines): cEq times the constant part
        of Efd, the Tm disturbance and the governor set point; and the commands packed for the exciter
        kernel (None when it does not run)."""
        b = np.zeros((len(self.state_rows), self.n))
        b[self.row["Eq"]] = self._ce * np.where(self.efd_direct, self.efd_cmd, self.ex.KA * (self.Vref + self.vss))
        b[1] = self.tm_dist * self._c["inv2H"]
        if self.cfg.governors:
            b[self.row["Psv"]] = self.Pc / self.gov.TSV
        return b, (self._commands() if self._exciter_kernel else None)

    def rhs(self, X, held=None):
        """dX/dt at state X with the held inputs (same equations as machine_models.sixth_order_rhs).

        ``held``: ``_held()`` computed once for the RK4 step (the inputs are constant over it).
        One compiled pass (``_plant_rhs``): the network solution, the folded linear part and the exciter
        kernel; ``rhs_reference`` is the term-by-term numpy form it is tested against."""
        if held is None:
            held = self._held()
        b, cmd = held
        dX = np.empty_like(X)
        _plant_rhs(X, self._sol.Zgg, self._mc, self._Af, b, self._exc_par, cmd if cmd is not None else self._nocmd,
                   self._exc_idx, self._mode, self._kout, self._exciter_kernel, dX)
        return dX

    def rhs_reference(self, X):
        """Term-by-term RHS (slow); kept to test the batched form against."""
        c = self._c
        r = self.row
        V, I, Id, Iq, Te, _ = self.algebraic(X)
        omega, Ed, Eq, psi1d, psi2q = X[1], X[2], X[3], X[4], X[5]
        Vr, Tm, Psv = X[r["Vr"]], X[r["Tm"]], X[r["Psv"]]
        pss = self.pss_signals(X) if self._any_pss else None
        # Efd from machine_models' readable ST1A functions (not the plant's kernel): an independent path
        Vt = np.abs(V)
        Ifd = field_current(self.p, Eq, psi1d, Id)
        vss = self.vss + (pss[3] if pss is not None else 0.0)
        Va = X[r["Va"]] if self.regulator_lag else None
        efd = np.where(self.efd_direct, st1a_direct_efd(self.ex, self.efd_cmd, Vt, Ifd),
                       st1a_efd(self.ex, self.Vref, vss, Vr, Vt, Ifd, Va))
        dX = np.zeros_like(X)
        dX[0] = OMEGA_S * omega
        dX[1] = (Tm + self.tm_dist - Te - c["D"] * omega) * c["inv2H"]
        dX[2] = -Ed * c["cEd"] - c["aEd"] * (c["Kq1"] * Iq + c["bEd"] * (psi2q + Ed))
        dX[3] = (efd - Eq) * c["cEq"] + c["aEq"] * (c["Kd1"] * Id + c["bEq"] * (psi1d - Eq))
        dX[4] = (Eq + c["a1d"] * Id - psi1d) * c["c1d"]
        dX[5] = (-Ed + c["a2q"] * Iq - psi2q) * c["c2q"]
        if self.dummy_coil:
            p = self.p
            dX[r["Edc"]] = ((p.xd2 - p.xq2) * Iq - X[r["Edc"]]) / p.Tc
        dX[r["Vr"]] = (np.abs(V) - Vr) * c["invTR"]
        if self.regulator_lag:
            dX[r["Va"]] = [0.0 if self.efd_direct[i] else
                           st1a_va_rhs(pick(self.ex, i), self.Vref[i], vss[i] if np.ndim(vss) else vss, Vr[i], Va[i])
                           for i in range(self.n)]
        if self.cfg.governors:
            dX[r["Tm"]] = (Psv - Tm) / self.gov.TCH
            dX[r["Psv"]] = (self.Pc - omega / self.gov.R - Psv) / self.gov.TSV
        if pss is not None:
            p1, p2, p3, _ = pss
            on = self.pss_on
            dX[r["ps1"]] = np.where(on, p1 / self.pss.Tw, 0.0)
            dX[r["ps2"]] = np.where(on, p2 / self.pss.T12, 0.0)
            dX[r["ps3"]] = np.where(on, p3 / self.pss.T22, 0.0)
        return dX

    def _rk4(self, X, h, held, k1=None):
        k1 = self.rhs(X, held) if k1 is None else k1
        k2 = self.rhs(X + 0.5 * h * k1, held)
        k3 = self.rhs(X + 0.5 * h * k2, held)
        k4 = self.rhs(X + h * k3, held)
        return X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def _clamp_state(self, X, held):
        """Natural clamp branch per machine and the switching functions (VA - upper, VA - lower) at X."""
        self._mode = self._natural
        self._last_dX = self.rhs(X, held)
        k = self._kout
        return k[0].astype(np.int64), k[1].copy(), k[2].copy()

    def _step_key(self, held):
        """What the RHS at the current state depends on besides the state: the network solution, the
        folded matrices, the exciter's data and the held inputs (compared by identity, inputs by value)."""
        b, cmd = held
        return (self._sol, self._Af, self._mc, self._exc_par, self._exc_idx), b, cmd

    def _reusable_start(self, X, held):
        """The end-of-step evaluation of the previous step (natural branches) when it is this step's k1:
        same state object, same network and data, same held inputs (within an exchange interval)."""
        c = self._end_eval
        if c is None or c[0] is not X:
            return None
        objs, b, cmd = self._step_key(held)
        if any(x is not y for x, y in zip(objs, c[1])) or not np.array_equal(b, c[2]) or \
                (cmd is not None and not np.array_equal(cmd, c[3])):
            return None
        return c[4], c[5]

    def integrate(self, h: float):
        """One classical RK4 step of length h with the inputs held.

        With the exciter's limits (421.5 model) Efd is continuous but its slope jumps where a ceiling
        starts or stops acting, which costs RK4 its order (docs/simulator.md, "Limit crossings").  So the
        clamp branches are frozen for the step; if the step ends with a machine on another branch, the
        crossing instant is located on that machine's switching function (secant), the step is taken to
        it, the branch switched, and the rest of the step integrated: every RK4 stage then sees a smooth
        right-hand side, and the result converges at fourth order through the crossings."""
        X = self.X
        held = self._held()
        if not self._exciter_kernel or self.ex.model == "ideal":
            self.X = self._rk4(X, h, held)
            self.t += h
            return
        try:
            reuse = self._reusable_start(X, held)
            self._end_eval = None
            if reuse is not None:                   # the previous step ended here with the same inputs
                k1, (mode, g_hi, g_lo) = reuse
            else:
                self._mode = self._natural
                k1 = self.rhs(X, held)             # at the start the frozen branches are the natural ones
                k = self._kout
                mode, g_hi, g_lo = k[0].astype(np.int64), k[1].copy(), k[2].copy()
            on = (np.abs(g_hi) <= self.ON_CEILING) | (np.abs(g_lo) <= self.ON_CEILING)
            if on.any():
                # a law that clamps its own direct command to the ceiling starts the step exactly on the
                # switching surface: its branch is the one the flow enters, read off a probe a millionth of
                # the step ahead (k1 holds on both branches there: Efd is continuous at the surface)
                probe = self._clamp_state(X + (1e-6 * h) * k1, held)[0]
                mode = np.where(on, probe, mode)
            left = h
            for _ in range(4 * self.n + 4):          # at most a few crossings per step
                self._mode = mode
                if k1 is None:
                    k1 = self.rhs(X, held)
                Xn = self._rk4(X, left, held, k1)
                nat, n_hi, n_lo = self._clamp_state(Xn, held)
                changed = np.nonzero(nat != mode)[0]
                if len(changed) == 0:
                    X = Xn
                    objs, b, cmd = self._step_key(held)
                    self._end_eval = (Xn, objs, b.copy(), None if cmd is None else cmd.copy(), self._last_dX,
                                      (nat, n_hi, n_lo))
                    break
                theta, i, new = self._first_crossing(X, Xn, k1, left, held, mode, changed, g_hi, g_lo, n_hi, n_lo,
                                                     nat)
                self._mode = mode
                X = self._rk4(X, theta * left, held, k1)
                left -= theta * left
                mode = mode.copy()
                mode[i] = new
                _, g_hi, g_lo = self._clamp_state(X, held)
                k1 = None                             # the next piece starts on the switched branch
                if left <= 1e-12:
                    break
        finally:
            self._mode = self._natural
        self.X = X
        self.t += h

    def _first_crossing(self, X, Xn, k1, left, held, mode, changed, g_hi, g_lo, n_hi, n_lo, nat):
        """Earliest crossing among ``changed`` machines: (fraction of ``left``, machine, new branch).

        The crossing is searched on the cubic Hermite interpolant of the frozen-branch RK4 step (its end
        points X, Xn and their slopes k1, f(Xn)): fourth-order accurate like the step itself, so the located
        instant is as good as re-integrating to every secant iterate, at one RHS evaluation per iterate (the
        switching function at the interpolated state) instead of five."""
        self._mode = mode
        fn = self.rhs(Xn, held)                     # slope at the step's end on the frozen branches
        dXh, s0, s1 = Xn - X, left * k1, left * fn

        def dense(th):
            # X(th) = X + th s0 + th^2 (3 dX - 2 s0 - s1) + th^3 (s0 + s1 - 2 dX)   (cubic Hermite)
            return X + th * (s0 + th * ((3.0 * dXh - 2.0 * s0 - s1) + th * (s0 + s1 - 2.0 * dXh)))

        best = (1.0, int(changed[0]), int(nat[changed[0]]))
        for i in changed:
            m, nm = int(mode[i]), int(nat[i])
            # the switching function that changed sign: leaving or reaching the upper or the lower ceiling
            use_hi = m == 1 or nm == 1
            g0, g1 = (g_hi[i], n_hi[i]) if use_hi else (g_lo[i], n_lo[i])
            new = 0 if m != 0 else nm
            if g0 == g1:
                continue
            a, b, ga, gb = 0.0, 1.0, g0, g1
            th = min(max(ga / (ga - gb), 0.0), 1.0)
            tol = 1e-9 * max(1.0, abs(g0), abs(g1))
            side = 0
            for _ in range(self.SECANT_ITERATIONS):   # Illinois secant on the interpolated flow
                _, t_hi, t_lo = self._clamp_state(dense(th), held)
                gt = t_hi[i] if use_hi else t_lo[i]
                if abs(gt) < tol:
                    break
                if (gt > 0) == (ga > 0):             # the new point replaces a; b retained
                    a, ga = th, gt
                    if side == -1:                   # b retained twice running: halve its weight (Illinois)
                        gb *= 0.5
                    side = -1
                else:
                    b, gb = th, gt
                    if side == 1:
                        ga *= 0.5
                    side = 1
                th = min(max(a + (b - a) * ga / (ga - gb), a), b)
            if th < best[0]:
                best = (th, int(i), new)
        return best

    # ------------------------------------------------------------------ observations
    def bus_voltages(self, X=None):
        """All 68 bus voltage phasors at state X (file order of buses)."""
        X = self.X if X is None else X
        E = self.algebraic(X)[5]
        return self._sol.Zbg @ (self.y_gen * E)

    def coi(self, X=None):
        """Centre-of-inertia angle (rad) and speed (pu), weights M_i = 2H_i on the system base."""
        X = self.X if X is None else X
        M = 2.0 * self.p.H
        return float(M @ X[0] / M.sum()), float(M @ X[1] / M.sum())

    def flat_state(self):
        return self.X.reshape(-1).copy()

    def set_flat_state(self, z):
        self.X = np.asarray(z, dtype=float).reshape(self.X.shape).copy()

    # ------------------------------------------------------------------ commands
    def set_pss(self, on):
        """Switch the analog PSS of each machine on/off (its states keep their values)."""
        self.pss_on = np.asarray(on, dtype=bool).copy()
        self._pss_gain = np.where(self.pss_on, self.pss.K, 0.0)
        self._any_pss = bool(self.pss_on.any())
        self._build_linear()

    @property
    def efd_direct(self) -> np.ndarray:
        """Which machines take ``efd_cmd`` as their field voltage (read-only array; assign a new mask)."""
        return self._efd_direct

    @efd_direct.setter
    def efd_direct(self, mask):
        # the folded RHS matrix depends on the mask: rebuilt here, once per change, not checked per RK4 step
        m = np.array(mask, dtype=bool).reshape(self.n)
        m.setflags(write=False)
        changed = not np.array_equal(m, getattr(self, "_efd_direct", None))
        self._efd_direct = m
        self._any_direct = bool(m.any())
        if changed and hasattr(self, "_A"):
            self._build_folded()

    def set_excitation(self, vss=None, efd_direct=None, efd_cmd=None, pss_on=None):
        """Apply the controllers' commands (held until the next call)."""
        if pss_on is not None and not np.array_equal(pss_on, self.pss_on):
            self.set_pss(pss_on)
        if vss is not None:
            self.vss = np.asarray(vss, dtype=float).copy()
        if efd_direct is not None:
            self.efd_direct = efd_direct
        if efd_cmd is not None:
            self.efd_cmd = np.asarray(efd_cmd, dtype=float).copy()


@njit
def _plant_rhs(X, Zgg, mc, Af, b, par, cmd, idx, mode, kout, exciter, dX):
    """dX/dt of the 16 plants on the network, into ``dX``: the subtransient EMFs and Norton currents, the
    network solution V = Zgg I_N, the stator currents in each rotor frame, Te, then the folded linear
    part (``Plant._build_folded``: (A2)-(A6*), ST1A transducer, TGOV1, PSS) and, with ``exciter``, the
    exciter kernel's correction.  The same equations as ``Plant.algebraic`` + ``Plant.rhs_reference``."""
    R, n = X.shape
    iEdc = int(mc[9, 0])
    IN = np.empty(n, dtype=np.complex128)
    ejd = np.empty(n, dtype=np.complex128)
    for g in range(n):
        c, s_ = math.cos(X[0, g]), math.sin(X[0, g])
        ejd[g] = complex(c, s_)
        Eqpp = mc[0, g] * X[3, g] + mc[1, g] * X[4, g]
        Edpp = mc[2, g] * X[2, g] - mc[3, g] * X[5, g]
        if iEdc >= 0:
            Edpp += X[iEdc, g]
        IN[g] = complex(mc[5, g], mc[6, g]) * complex(Eqpp, Edpp) * ejd[g]
    Vt = np.empty(n)
    Id = np.empty(n)
    Ifd = np.zeros(n)
    for g in range(n):
        V = 0j
        for k in range(n):
            V += Zgg[g, k] * IN[k]
        I = IN[g] - V * complex(mc[5, g], mc[6, g])
        Ir = I * ejd[g].conjugate()
        id_, iq = Ir.imag, Ir.real
        Te = (V * I.conjugate()).real + mc[4, g] * (I.real * I.real + I.imag * I.imag)
        vt = abs(V)
        Vt[g], Id[g] = vt, id_
        for r in range(R):
            acc = b[r, g] + Af[g, r, R] * id_ + Af[g, r, R + 1] * iq + Af[g, r, R + 2] * Te + Af[g, r, R + 3] * vt
            for k in range(R):
                acc += Af[g, r, k] * X[k, g]
            dX[r, g] = acc
        # X_ad I_fd (machine_models.sixth_order.field_current), for the KC term of the ceiling
        Ifd[g] = X[3, g] - mc[7, g] * (mc[0, g] * id_ + mc[1, g] * (X[4, g] - X[3, g]) / mc[8, g])
    if exciter:
        _excitation_kernel(X, Vt, Ifd, par, cmd, idx, dX, mode, kout)


NATURAL = 2   # mode value: decide the clamp from the state (no freezing)


@njit
def _excitation_kernel(X, Vt, Ifd, par, cmd, idx, dX, mode, out):
    """Per machine: the field voltage through the ST1A and its limits (machine_models.exciter's cores),
    the affine value the folded RHS matrix assumes, and dVA/dt (TA > 0).  One compiled pass for all
    machines.  ``par`` rows: Vref, PSS output coefficients k0..k3, Vs_min, Vs_max, KA, VIMAX, VIMIN,
    VAMAX, VAMIN, VRMAX, VRMIN, KC, TA, cEq; ``cmd`` rows: direct mask, efd_cmd, vss; ``idx``: rows of Vr,
    Va (-1: none), ps1..ps3 in X, then the flags pss_limits, limited (421.5 model), limit_direct.

    ``mode`` per machine: NATURAL (clamp as the state says), or the output clamp's branch frozen for an
    integration step (-1 at Vt VRMIN, 0 inside, +1 at the upper ceiling), which keeps the ODE smooth
    inside the step so that ``Plant.integrate`` can locate the crossing (``out`` receives, per machine,
    the natural branch and the switching functions VA - upper and VA - lower).
    With ``dX`` (the folded RHS) the kernel adds cEq (Efd - Efd_affine) to its E'q row and sets dVA/dt
    in place (the RHS path); without it, it only returns the three arrays."""
    iVr, iVa, ips1, ips2, ips3 = idx[0], idx[1], idx[2], idx[3], idx[4]
    pss_lim, limited, limit_direct = idx[5] != 0, idx[6] != 0, idx[7] != 0
    n = Vt.shape[0]
    e = np.empty(n)
    e_aff = np.empty(n)
    dVa = np.zeros(n)
    for i in range(n):
        Vref, KA = par[0, i], par[7, i]
        lo, hi = ceiling(Vt[i], Ifd[i], par[12, i], par[13, i], par[14, i])
        if cmd[0, i] != 0.0:                      # a direct field-voltage command
            va = cmd[1, i]
            e_aff[i] = va
            clamped = limited and limit_direct
        else:
            pss = par[1, i] * X[1, i] - par[2, i] * X[ips1, i] - par[3, i] * X[ips2, i] - par[4, i] * X[ips3, i]
            e_aff[i] = KA * (Vref + cmd[2, i] + pss - X[iVr, i])
            if pss_lim:
                pss = clamp(pss, par[5, i], par[6, i])
            u = Vref + cmd[2, i] + pss - X[iVr, i]
            if iVa >= 0:
                va = X[iVa, i]
                if limited:
                    dVa[i] = va_rate(u, va, KA, par[8, i], par[9, i], par[10, i], par[11, i], par[15, i])
                else:
                    dVa[i] = (KA * u - va) / par[15, i]
            elif limited:
                va = regulator(u, KA, par[8, i], par[9, i], par[10, i], par[11, i])
            else:
                va = KA * u
            clamped = limited
        if not clamped:
            e[i] = va
            continue
        nat = 1 if va > hi else (-1 if va < lo else 0)
        m = nat if mode[i] == 2 else mode[i]
        e[i] = hi if m == 1 else (lo if m == -1 else va)
        out[0, i] = nat
        out[1, i] = va - hi
        out[2, i] = va - lo
    if dX is not None:
        for i in range(n):
            dX[3, i] += par[16, i] * (e[i] - e_aff[i])
            if iVa >= 0:
                dX[iVa, i] = dVa[i]
    return e, e_aff, dVa
