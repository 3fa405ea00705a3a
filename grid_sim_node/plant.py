"""The 16-machine plant: Model 2.2 machines + ST1A + TGOV1 on the network, as one explicit ODE.

State matrix ``X`` has one row per state kind and one column per generator (rows in
``Plant.state_rows``); flattened row-major it is the plant state vector whose names are
``Plant.state_names`` (``"delta_G01"`` ...).

Inputs held constant over an exchange interval (zero-order hold, set by the controllers):
  * ``vss``        supplementary signal into the ST1A summing junction (PSS, LYPF2);
  * ``efd_direct`` boolean mask: machine takes ``efd_cmd`` as its field voltage (LYP1, LYP2,
    LYPF1 replace the AVR); its ST1A transducer state keeps running so the AVR can take over;
  * ``tm_dist``    additive mechanical-torque disturbance (scenario Tm step, NOTES 2.2 [choice C6]).

Equations: the device families of ``machine_models`` (Model 2.2 with its stator/network interface,
ST1A, TGOV1, PSS), called per machine from one compiled pass (``_plant_rhs``) around the network
solution; ``rhs_reference`` is an independent numpy transcription of the same notes, kept to test it.

Integration: classical fixed-step RK4 (see ``integrate``), compiled per step (``_rk4``).  The fastest plant eigenvalues are
about -100 1/s (ST1A transducer, Tr = 0.01 s) and the subtransient modes (-20 ... -60 1/s), so
RK4's real-axis limit |lambda h| < 2.78 allows h = 10 ms; the default h = 5 ms keeps |lambda h| <= 0.5
for accuracy (step-halving results in docs/simulator.md and tests/test_simulator.py).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from machine_models import OMEGA_S, ST1AParams, TGOV1Params, init_sixth_order, stack
from machine_models._jit import njit
from machine_models.exciter import NATURAL, ceiling, st1a, st1a_coefficients
from machine_models.governor import tgov1, tgov1_coefficients
from machine_models.params import MachineParams, PSSParams
from machine_models.pss import pss, pss_coefficients
from machine_models.sixth_order import coefficients, emf, ifd, norton, rotor, sixth_order, stator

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


def machine_shares(grid, S_bus):
    """Each machine's complex power from its bus's generation ``S_bus`` (one entry per machine, the bus
    value): where several machines share a bus (PSS/E cases: NPCC's buses 23 and 54), the bus total is
    split by the machines' own PG and QG of the raw file (by their MVA bases where those sum to 0), so
    that the machines together inject what the power flow solved, not each of them all of it."""
    S = np.array(S_bus, dtype=complex)
    buses = [int(b) for b in grid.gen_bus]
    machines = grid.raw.get("machines", [])
    for bus in {b for b in buses if buses.count(b) > 1}:
        idx = [i for i, b in enumerate(buses) if b == bus]
        mva = np.array([float(machines[i].get("mva_base", 1.0)) for i in idx])
        shares = []
        for key in ("pg", "qg"):
            v = np.array([float(machines[i].get(key, 0.0)) for i in idx])
            shares.append(v / v.sum() if abs(v.sum()) > 1e-9 else mva / mva.sum())
        total = S[idx[0]]
        S[idx] = total.real * shares[0] + 1j * total.imag * shares[1]
    return S


def case_exciter(grid, ex: ST1AParams) -> ST1AParams:
    """The exciter data a plant of ``grid`` runs with: the case's own (per machine, from its dyr records,
    docs/cases.md) in the variant of ``ex`` (its ``model`` and ``limit_direct``) when ``ex`` carries the
    default data, else ``ex`` itself (data given in code win).  For the 68-bus case both are the G9 record."""
    own = getattr(grid, "st1a", None)
    if own is None:
        return ex
    base = ST1AParams()
    default = all(np.array_equal(np.asarray(getattr(ex, f), float), np.asarray(getattr(base, f), float))
                  for f in ("KA", "TR", "VRMAX", "VRMIN", "KC", "VIMAX", "VIMIN", "TA", "VAMAX", "VAMIN"))
    return replace(own, model=ex.model, limit_direct=ex.limit_direct) if default else ex


def exciter_name(ex: ST1AParams) -> str:
    """Inverse of ``exciter_params``: the variant name of an exciter parameter set."""
    if ex.model == "ideal":
        return "ideal"
    return "st1a" if ex.limit_direct else "st1a-path"


class Plant:
    """Sixteen generators on the 68-bus network; see module docstring."""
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
        ex = case_exciter(grid, config.exciter)
        self.regulator_lag = bool(np.any(np.asarray(ex.TA, float) > 0))
        if self.regulator_lag:                   # ST1A with TA > 0: the regulator output VA is a state (of the
            rows.append("Va")                    # machines with TA = 0 it is unused and stays at its start)
        rows += ["Tm", "Psv", "ps1", "ps2", "ps3"]
        self.state_rows = tuple(rows)
        self.row = {r: k for k, r in enumerate(rows)}
        self.state_names = tuple(f"{r}_G{g:02d}" for r in rows for g in range(1, self.n + 1))
        # every numeric exciter field as a per-machine array (a scalar applies to all 16)
        self.ex = replace(ex, **{f: np.broadcast_to(np.asarray(getattr(ex, f), float), (self.n,)).copy()
                                 for f in ("KA", "TR", "VRMAX", "VRMIN", "KC", "VIMAX", "VIMIN", "TA", "VAMAX", "VAMIN")})
        # Conventional PSS (B.2)-(B.6): an analog device in each excitation system, continuous and
        # fed by the rotor slip.  Data: TF set on G1..G12; G13..G16 (no TF data) get the G1-G8 set
        # so that they can be switched on as a variant.  On/off per machine via ``pss_on``.  Another case's
        # machines without PSS data take its first PSS record, or the G1-G8 set where it has none.
        default_pss = grid.pss[min(grid.pss)] if grid.pss else PSSParams()
        self.pss = stack([grid.pss.get(g, default_pss) for g in range(1, self.n + 1)])
        self.pss_has_data = np.array([g in grid.pss for g in range(1, self.n + 1)])
        M = 2.0 * np.asarray(p.H, dtype=float)
        self._coi_w = M / M.sum()               # centre-of-inertia weights
        self.z_gen = p.ra + 1j * p.xd2          # system base
        self.y_gen = 1.0 / self.z_gen
        # the coefficient vectors of the device families, one row per machine (machine_models)
        self._C6 = coefficients(p)
        self._CX = st1a_coefficients(self.ex)
        # a machine of an imported case without an exciter record holds its field voltage
        # (grid_sim_node.data.held_exciter: TR = inf, so Vr stays at Vt0; st1a_coefficients: no limits)
        self.held_efd = ~np.isfinite(np.asarray(self.ex.TR, float))
        self._CP = pss_coefficients(self.pss, limits=config.pss_limits)
        # rows of the optional and of the control states in X (-1: absent), and the governor switch
        r = self.row
        self._rows = np.array([r.get("Edc", -1), r["Vr"], r.get("Va", -1), r["Tm"], r["Psv"], r["ps1"], r["ps2"],
                               r["ps3"], int(config.governors)], dtype=np.int64)
        self._natural = np.full(self.n, NATURAL, dtype=np.int64)
        self._kout = np.zeros((3, self.n))         # st1a side outputs: natural branch, VA - upper, VA - lower
        self._kend = np.zeros((3, self.n))
        self._work = np.zeros((4, self.n), dtype=np.complex128)
        self._stages = np.zeros((5,) + (len(rows), self.n))
        self._held_key = self._held_U = None
        self.initialize(pf)

    # ------------------------------------------------------------------ initialization
    def initialize(self, pf: PowerFlowResult):
        """Every state from the power flow: an exact equilibrium (NOTES 1.4)."""
        grid, p = self.grid, self.p
        self.pf = pf
        gi = np.array([grid.bus_index(b) for b in grid.gen_bus])
        V = pf.V[gi]
        S = machine_shares(grid, pf.S_gen[gi])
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
        R = self.cfg.governor_droop / rating
        TSV, TCH = np.full(self.n, float(self.cfg.governor_tsv)), np.full(self.n, float(self.cfg.governor_tch))
        if grid.governors:                        # an imported case: a machine without a governor record holds
            R[:] = np.inf                         # its Tm (1/R = 0: Psv and Tm stay at Pc = Te0, docs/cases.md)
        for g, gp in grid.governors.items():      # an imported case's own TGOV1 / IEEEG1 data (docs/cases.md)
            R[g - 1], TSV[g - 1], TCH[g - 1] = gp.R, gp.TSV, gp.TCH
        if not grid.governors:                    # the 68-bus data: one typical set [choice C5], as scalars
            TSV, TCH = self.cfg.governor_tsv, self.cfg.governor_tch
        self.gov = TGOV1Params(R=R, TSV=TSV, TCH=TCH)
        self._CG = tgov1_coefficients(self.gov)
        self.vss = np.zeros(self.n)
        self.pss_on = np.zeros(self.n, dtype=bool)
        self.efd_direct = np.zeros(self.n, dtype=bool)
        self.efd_cmd = self.Efd0.copy()
        self.tm_dist = np.zeros(self.n)
        self.X0 = X.copy()
        self._sol = self.net.solution(self.topology)

    # ------------------------------------------------------------------ topology
    def set_topology(self, topo: Topology):
        self.topology = self.net.topology_with_loads(topo)
        self._sol = self.net.solution(self.topology)

    def set_load_admittance(self, y_load):
        self.net.set_loads(y_load)
        self.set_topology(self.topology)

    # ------------------------------------------------------------------ algebra
    def outputs(self, X=None, held=None):
        """The algebraic outputs at state X with the held inputs, in one compiled pass (``_plant_outputs``):
        dict of V, I (terminal phasors, network frame), Id, Iq, Te, E (E'' in the network frame), efd and
        the exciter's (efd_lo, efd_hi) (+/-inf for the ideal model)."""
        X = self.X if X is None else X
        U = self._held() if held is None else held
        n = self.n
        cplx = np.empty((3, n), dtype=np.complex128)
        real = np.empty((6, n))
        _plant_outputs(X, self._sol.Zgg, self._C6, self._CX, self._CP, self._rows, U, cplx, real)
        if self.ex.model == "ideal":
            real[4], real[5] = -np.inf, np.inf
        elif self.held_efd.any():
            real[4, self.held_efd], real[5, self.held_efd] = -np.inf, np.inf
        return dict(V=cplx[0], I=cplx[1], E=cplx[2], Id=real[0], Iq=real[1], Te=real[2], efd=real[3],
                    efd_lo=real[4], efd_hi=real[5])

    def algebraic(self, X):
        """Network solution at state X: terminal V and I (network frame), Id, Iq, Te, E''."""
        o = self.outputs(X)
        return o["V"], o["I"], o["Id"], o["Iq"], o["Te"], o["E"]

    def pss_output(self, X):
        """Vss of the analog PSS at state X (zero where off): ``machine_models.pss.pss`` per machine."""
        return np.array([pss(self._CP[g], X[1, g], *X[self._rows[5]:self._rows[7] + 1, g])[3] if self.pss_on[g]
                         else 0.0 for g in range(self.n)])

    def efd(self, X, V=None, Id=None):
        """Field voltage at state X: the ST1A (with Vss and the PSS) or the direct command, through the
        exciter's limits (machine_models/exciter.py).  (``V``, ``Id``: accepted for compatibility; the
        compiled pass forms them itself.)"""
        return self.outputs(X)["efd"]

    def efd_ceiling(self, X, V=None, Id=None):
        """(lower, upper) field voltage each exciter can deliver at state X (+/-inf for the ideal model)."""
        o = self.outputs(X)
        return o["efd_lo"], o["efd_hi"]

    # Held inputs, rows of ``_held()``: direct-Efd mask, efd_cmd, vss, Vref, Tm disturbance, governor set point,
    # PSS switch (machine_models' device functions take them per machine).
    _U = ("direct", "efd_cmd", "vss", "Vref", "tm_dist", "Pc", "pss_on")

    def _held(self):
        """The held inputs packed for the compiled passes (rows ``_U``).  Packed again only when one of the
        seven input arrays was replaced: every writer assigns a new array (``set_excitation``, the events,
        ``initialize``), and the key holds the arrays themselves, so an identity test cannot be fooled by a
        reused address.  The packed array is shared: its readers never write it."""
        key = (self._efd_direct, self.efd_cmd, self.vss, self.Vref, self.tm_dist, self.Pc, self.pss_on)
        old = self._held_key
        if old is not None and all(a is b for a, b in zip(key, old)):
            return self._held_U
        U = np.empty((7, self.n))
        U[0] = self._efd_direct
        U[1] = self.efd_cmd
        U[2] = self.vss
        U[3] = self.Vref
        U[4] = self.tm_dist
        U[5] = self.Pc
        U[6] = self.pss_on
        self._held_key, self._held_U = key, U
        return U

    def rhs(self, X, held=None):
        """dX/dt at state X with the held inputs (``held``: ``_held()`` computed once for the RK4 step):
        one compiled pass, ``_plant_rhs`` (network solution, then machine_models' device functions per
        machine); ``rhs_reference`` is the independent numpy form it is tested against."""
        U = self._held() if held is None else held
        dX = np.empty_like(X)
        _plant_rhs(X, self._sol.Zgg, self._C6, self._CX, self._CP, self._CG, self._rows, U, self._natural, self._work,
                   dX, self._kout)
        return dX

    def rhs_reference(self, X):
        """Term-by-term RHS in plain numpy, written from NOTES 1.1, 2.1-2.3 and 3.1 and the 421.5 chain of
        docs/models.md with the data as ``MachineParams``, ``ST1AParams``, ``PSSParams`` hold them, without
        any function of ``machine_models``: the independent, readable check of ``rhs``
        (tests/test_simulator.py, tests/test_single_source.py).  Slow; never used by a run."""
        p, r, ex, pp = self.p, self.row, self.ex, self.pss
        delta, omega, Ed, Eq, psi1d, psi2q = X[:6]
        Vr, Tm, Psv = X[r["Vr"]], X[r["Tm"]], X[r["Psv"]]
        Edc = X[r["Edc"]] if self.dummy_coil else 0.0
        Kd1, Kd2 = (p.xd2 - p.xl) / (p.xd1 - p.xl), (p.xd1 - p.xd2) / (p.xd1 - p.xl)
        Kq1, Kq2 = (p.xq2 - p.xl) / (p.xq1 - p.xl), (p.xq1 - p.xq2) / (p.xq1 - p.xl)
        # network: Norton sources E''/(Ra + j x''d), V = Zgg I_N, stator current (E'' - V)/(Ra + j x''d)
        E = (Kd1 * Eq + Kd2 * psi1d + 1j * (Kq1 * Ed - Kq2 * psi2q + Edc)) * np.exp(1j * delta)
        z = p.ra + 1j * p.xd2
        V = self._sol.Zgg @ (E / z)
        I = (E - V) / z
        Ir = I * np.exp(-1j * delta)
        Id, Iq = Ir.imag, Ir.real
        Te = np.real(V * np.conj(I)) + p.ra * np.abs(I) ** 2
        Vt = np.abs(V)
        # PSS: washout and two lead-lags on the slip
        on = self.pss_on
        p1 = pp.K * omega - X[r["ps1"]]
        p2 = p1 - X[r["ps2"]]
        y1 = p1 + (pp.T11 - pp.T12) / pp.T12 * p2
        p3 = y1 - X[r["ps3"]]
        vs = y1 + (pp.T21 - pp.T22) / pp.T22 * p3
        if self.cfg.pss_limits:
            vs = np.clip(vs, pp.Vs_min, pp.Vs_max)
        vs = np.where(on, vs, 0.0)
        # ST1A: regulator (or its lag state), direct command, output ceiling Vt VRMIN .. Vt VRMAX - KC Ifd
        Ifd = Eq - (p.xd - p.xd1) * (Kd1 * Id + Kd2 * (psi1d - Eq) / (p.xd1 - p.xl))
        u = self.Vref + self.vss + vs - Vr
        limited = ex.model != "ideal"
        ui = np.clip(u, ex.VIMIN, ex.VIMAX) if limited else u
        dVa = None
        va = np.clip(ex.KA * ui, ex.VAMIN, ex.VAMAX) if limited else ex.KA * u
        if self.regulator_lag:                   # per machine: the lag state where TA > 0
            lag = np.asarray(ex.TA, float) > 0
            Va = X[r["Va"]]
            va = np.where(lag, Va, va)
            dVa = (ex.KA * ui - Va) / np.where(lag, ex.TA, 1.0)
            if limited:
                dVa = np.where(((Va >= ex.VAMAX) & (dVa > 0)) | ((Va <= ex.VAMIN) & (dVa < 0)), 0.0, dVa)
            dVa = np.where(self.efd_direct | ~lag, 0.0, dVa)
        va = np.where(self.efd_direct, self.efd_cmd, va)
        efd = va
        if limited:
            cl = (~self.efd_direct | bool(ex.limit_direct)) & ~self.held_efd
            with np.errstate(invalid="ignore"):          # a held machine's infinite ceiling at Vt = 0
                efd = np.where(cl, np.clip(va, Vt * ex.VRMIN, Vt * ex.VRMAX - ex.KC * Ifd), va)
        dX = np.zeros_like(X)
        dX[0] = OMEGA_S * omega
        dX[1] = (Tm + self.tm_dist - Te - p.D * omega) / (2.0 * p.H)
        dX[2] = (-Ed - (p.xq - p.xq1) * (Kq1 * Iq + Kq2 * (psi2q + Ed) / (p.xq1 - p.xl))) / p.Tq10
        dX[3] = (efd - Eq + (p.xd - p.xd1) * (Kd1 * Id + Kd2 * (psi1d - Eq) / (p.xd1 - p.xl))) / p.Td10
        dX[4] = (Eq + (p.xd1 - p.xl) * Id - psi1d) / p.Td20
        dX[5] = (-Ed + (p.xq1 - p.xl) * Iq - psi2q) / p.Tq20
        if self.dummy_coil:
            dX[r["Edc"]] = ((p.xd2 - p.xq2) * Iq - Edc) / p.Tc
        dX[r["Vr"]] = (Vt - Vr) / ex.TR
        if dVa is not None:
            dX[r["Va"]] = dVa
        if self.cfg.governors:
            dX[r["Tm"]] = (Psv - Tm) / self.gov.TCH
            dX[r["Psv"]] = (self.Pc - omega / self.gov.R - Psv) / self.gov.TSV
        dX[r["ps1"]] = np.where(on, p1 / pp.Tw, 0.0)
        dX[r["ps2"]] = np.where(on, p2 / pp.T12, 0.0)
        dX[r["ps3"]] = np.where(on, p3 / pp.T22, 0.0)
        return dX

    def integrate(self, h: float):
        """One classical RK4 step of length h with the inputs held.

        With the exciter's limits (421.5 model) Efd is continuous but its slope jumps where a ceiling
        starts or stops acting, which costs RK4 its order (docs/simulator.md, "Limit crossings").  So the
        clamp branches are frozen for the step; if the step ends with a machine on another branch, the
        crossing instant is located on that machine's switching function (secant), the step is taken to
        it, the branch switched, and the rest of the step integrated: every RK4 stage then sees a smooth
        right-hand side, and the result converges at fourth order through the crossings.  Compiled:
        ``_rk4_steps`` and ``_crossing_step``."""
        self.integrate_steps(h, 1)

    def integrate_steps(self, h: float, count: int):
        """``count`` steps of :meth:`integrate` (the same arithmetic) in one compiled call: the natural
        branches at each step's end are the next step's first stage, as ``integrate`` computes them."""
        Xn = np.empty_like(self.X)
        _rk4_steps(self.X, float(h), int(count), self.ex.model != "ideal", self.SECANT_ITERATIONS, self.ON_CEILING,
                   self._sol.Zgg, self._C6, self._CX, self._CP, self._CG, self._rows, self._held(), self._work,
                   self._stages, Xn, self._kout, self._kend)
        self.X = Xn
        self.t += h * count

    # ------------------------------------------------------------------ observations
    def bus_voltages(self, X=None):
        """All 68 bus voltage phasors at state X (file order of buses)."""
        X = self.X if X is None else X
        E = self.algebraic(X)[5]
        return self._sol.Zbg @ (self.y_gen * E)

    def coi(self, X=None):
        """Centre-of-inertia angle (rad) and speed (pu), weights M_i = 2H_i on the system base."""
        X = self.X if X is None else X
        w = self._coi_w
        return float(w @ X[0]), float(w @ X[1])

    def angle_spread(self) -> float:
        """Largest rotor-angle distance from the centre of inertia (rad); inf if any state is not finite
        (``_angle_spread``, one compiled pass: the simulator asks after every exchange interval)."""
        return _angle_spread(self.X, self._coi_w)

    def flat_state(self):
        return self.X.reshape(-1).copy()

    def set_flat_state(self, z):
        self.X = np.asarray(z, dtype=float).reshape(self.X.shape).copy()

    # ------------------------------------------------------------------ commands
    def set_pss(self, on):
        """Switch the analog PSS of each machine on/off (its states keep their values)."""
        self.pss_on = np.asarray(on, dtype=bool).copy()

    @property
    def efd_direct(self) -> np.ndarray:
        """Which machines take ``efd_cmd`` as their field voltage (read-only array; assign a new mask)."""
        return self._efd_direct

    @efd_direct.setter
    def efd_direct(self, mask):
        m = np.array(mask, dtype=bool).reshape(self.n)
        m.setflags(write=False)
        self._efd_direct = m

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


# ---------------------------------------------------------------------------------------- compiled passes
# Held-input rows (Plant._U) and the entries of Plant._rows.
U_DIRECT, U_EFD, U_VSS, U_VREF, U_TMD, U_PC, U_PSS = range(7)
R_EDC, R_VR, R_VA, R_TM, R_PSV, R_PS1, R_PS2, R_PS3, R_GOV = range(9)


@njit
def _angle_spread(X, w):
    """max_i |delta_i - sum_k w_k delta_k| over the machines, inf if X holds a non-finite number."""
    n = X.shape[1]
    c = 0.0
    for g in range(n):
        c += w[g] * X[0, g]
    sep = 0.0
    for r in range(X.shape[0]):
        for g in range(n):
            if not np.isfinite(X[r, g]):
                return np.inf
    for g in range(n):
        sep = max(sep, abs(X[0, g] - c))
    return sep


@njit
def _network(X, Zgg, C6, rows, work):
    """The network interface: per machine e^{j delta} (work[0]) and E'' (work[1], ``emf``), the Norton
    currents (``norton``) and the terminal voltages V = Zgg I_N (work[3]); NOTES 3.1."""
    n = X.shape[1]
    iEdc = rows[R_EDC]
    for g in range(n):
        ejd = rotor(X[0, g])
        E = emf(C6[g], ejd, X[2, g], X[3, g], X[4, g], X[5, g], X[iEdc, g] if iEdc >= 0 else 0.0)
        work[0, g], work[1, g], work[2, g] = ejd, E, norton(C6[g], E)
    for g in range(n):
        V = 0j
        for k in range(n):
            V += Zgg[g, k] * work[2, k]
        work[3, g] = V


@njit(inline="always")
def _machine(X, g, C6, CX, CP, rows, U, mode, work):
    """One machine's algebraic outputs: (Id, Iq, I, Te, Vt, Efd and the st1a outputs, the PSS's
    derivatives) from ``stator``, ``ifd``, ``pss`` and ``st1a`` (machine_models) at the network solution."""
    c = C6[g]
    Id, Iq, I, Te = stator(c, work[0, g], work[1, g], work[3, g])
    vt = abs(work[3, g])
    if U[U_PSS, g] != 0.0:
        dp1, dp2, dp3, vpss = pss(CP[g], X[1, g], X[rows[R_PS1], g], X[rows[R_PS2], g], X[rows[R_PS3], g])
    else:
        dp1, dp2, dp3, vpss = 0.0, 0.0, 0.0, 0.0
    iVa = rows[R_VA]
    ex = st1a(CX[g], X[rows[R_VR], g], X[iVa, g] if iVa >= 0 else 0.0, vt, ifd(c, X[3, g], X[4, g], Id),
              U[U_VREF, g] + U[U_VSS, g] + vpss, U[U_DIRECT, g] != 0.0, U[U_EFD, g], mode[g])
    return Id, Iq, I, Te, vt, ex, dp1, dp2, dp3


@njit
def _plant_rhs(X, Zgg, C6, CX, CP, CG, rows, U, mode, work, dX, kout):
    """dX/dt of the 16 plants on the network, into ``dX``: the network solution (``_network``), then per
    machine the device functions of machine_models: ``stator`` (A9*), ``pss`` (B.2)-(B.6), ``st1a``
    (A15)-(A16) with the 421.5 limits, ``sixth_order`` (A2)-(A7), ``tgov1`` (A17)-(A18).  ``mode``: the
    clamp branch per machine (NATURAL or frozen, see ``Plant.integrate``); ``kout`` receives the natural
    branch and the switching functions VA - upper, VA - lower per machine."""
    _network(X, Zgg, C6, rows, work)
    iEdc, iVa, iTm, iPsv = rows[R_EDC], rows[R_VA], rows[R_TM], rows[R_PSV]
    for g in range(X.shape[1]):
        Id, Iq, I, Te, vt, ex, dp1, dp2, dp3 = _machine(X, g, C6, CX, CP, rows, U, mode, work)
        efd, va, dVr, dVa, nat, g_hi, g_lo = ex
        kout[0, g], kout[1, g], kout[2, g] = nat, g_hi, g_lo
        d = sixth_order(C6[g], X[1, g], X[2, g], X[3, g], X[4, g], X[5, g], X[iEdc, g] if iEdc >= 0 else 0.0,
                        Id, Iq, efd, X[iTm, g] + U[U_TMD, g], Te)
        for k in range(6):
            dX[k, g] = d[k]
        if iEdc >= 0:
            dX[iEdc, g] = d[6]
        dX[rows[R_VR], g] = dVr
        if iVa >= 0:
            dX[iVa, g] = dVa
        if rows[R_GOV] != 0:
            dX[iTm, g], dX[iPsv, g] = tgov1(CG[g], X[1, g], X[iTm, g], X[iPsv, g], U[U_PC, g])
        else:
            dX[iTm, g], dX[iPsv, g] = 0.0, 0.0
        dX[rows[R_PS1], g], dX[rows[R_PS2], g], dX[rows[R_PS3], g] = dp1, dp2, dp3


@njit
def _plant_outputs(X, Zgg, C6, CX, CP, rows, U, cplx, real):
    """The algebraic outputs at X (``Plant.outputs``): cplx rows V, I, E''; real rows Id, Iq, Te, Efd and
    the ceiling (Vt VRMIN, Vt VRMAX - KC Ifd)."""
    n = X.shape[1]
    work = np.empty((4, n), dtype=np.complex128)
    mode = np.full(n, NATURAL, dtype=np.int64)
    _network(X, Zgg, C6, rows, work)
    for g in range(n):
        Id, Iq, I, Te, vt, ex, _, _, _ = _machine(X, g, C6, CX, CP, rows, U, mode, work)
        cplx[0, g], cplx[1, g], cplx[2, g] = work[3, g], I, work[1, g]
        real[0, g], real[1, g], real[2, g], real[3, g] = Id, Iq, Te, ex[0]
        c = CX[g]
        lo, hi = ceiling(vt, ifd(C6[g], X[3, g], X[4, g], Id), c[2], c[3], c[4])
        real[4, g], real[5, g] = lo, hi


@njit
def _rk4(X, h, Zgg, C6, CX, CP, CG, rows, U, mode, k1_mode, end, work, S, Xn, kout, kend):
    """One classical RK4 step of the plant, stages in S[0..3] (S[4]: the stage state).  k1: given in S[0]
    (``k1_mode`` 0), evaluated with ``mode`` (1), or with the natural branches, which are then written
    into ``mode`` and held for the other stages (2).  ``end``: the natural branches at Xn go to ``kend``."""
    R, n = X.shape
    if k1_mode == 2:
        nat = np.full(n, NATURAL, dtype=np.int64)
        _plant_rhs(X, Zgg, C6, CX, CP, CG, rows, U, nat, work, S[0], kout)
        for g in range(n):
            mode[g] = int(kout[0, g])
    elif k1_mode == 1:
        _plant_rhs(X, Zgg, C6, CX, CP, CG, rows, U, mode, work, S[0], kout)
    Y = S[4]
    for j in range(1, 4):
        a = 0.5 * h if j < 3 else h
        for r in range(R):
            for g in range(n):
                Y[r, g] = X[r, g] + a * S[j - 1, r, g]
        _plant_rhs(Y, Zgg, C6, CX, CP, CG, rows, U, mode, work, S[j], kend)
    h6 = h / 6.0
    for r in range(R):
        for g in range(n):
            Xn[r, g] = X[r, g] + h6 * (S[0, r, g] + 2.0 * S[1, r, g] + 2.0 * S[2, r, g] + S[3, r, g])
    if end:
        nat = np.full(n, NATURAL, dtype=np.int64)
        _plant_rhs(Xn, Zgg, C6, CX, CP, CG, rows, U, nat, work, S[4], kend)


@njit
def _at_hermite(X, c1, c2, c3, th, Zgg, C6, CX, CP, CG, rows, U, work, S, kout, Xt, nat0):
    """The natural-branch switching functions (into ``kout``) at the state X(th) of the step's cubic
    Hermite interpolant X + th s0 + th^2 (3 dX - 2 s0 - s1) + th^3 (s0 + s1 - 2 dX)."""
    R, n = X.shape
    for r in range(R):
        for g in range(n):
            Xt[r, g] = X[r, g] + th * (c1[r, g] + th * (c2[r, g] + th * c3[r, g]))
    _plant_rhs(Xt, Zgg, C6, CX, CP, CG, rows, U, nat0, work, S[4], kout)


@njit
def _first_crossing(X, Xn, k1, fn, left, mode, changed, g_hi, g_lo, n_hi, n_lo, nat, iters, Zgg, C6, CX, CP, CG,
                    rows, U, work, S, kout):
    """Earliest crossing among the ``changed`` machines within the step of length ``left`` from X to Xn on
    the frozen branches ``mode``: (fraction of ``left``, machine, its new branch).

    The crossing is searched on the cubic Hermite interpolant of the frozen-branch RK4 step (its end points
    X, Xn and their slopes k1, fn = f(Xn) on the frozen branches): fourth-order accurate like the step itself, so the located instant
    is as good as re-integrating to every secant iterate, at one RHS evaluation per iterate (the switching
    function at the interpolated state).  The switching function that changed sign (leaving or reaching
    the upper or the lower ceiling) is followed by an Illinois secant (``iters`` iterates) for one machine
    at a time: the one whose linear estimate comes first; the switching functions of all machines at its
    instant (one RHS) then confirm that no other crossed before it, or name those that did, which are
    searched next.  So a step in which many machines reach their ceilings costs one search per machine
    that actually switches, not one per machine per switch."""
    R, n = X.shape
    c1, c2, c3 = np.empty_like(X), np.empty_like(X), np.empty_like(X)
    for r in range(R):
        for g in range(n):
            dX, s0, s1 = Xn[r, g] - X[r, g], left * k1[r, g], left * fn[r, g]
            c1[r, g], c2[r, g], c3[r, g] = s0, 3.0 * dX - 2.0 * s0 - s1, s0 + s1 - 2.0 * dX
    Xt = np.empty_like(X)
    nat0 = np.full(n, NATURAL, dtype=np.int64)
    m = len(changed)
    hi = np.empty(m, dtype=np.bool_)
    G0, G1, lin = np.empty(m), np.empty(m), np.empty(m)
    allowed = np.zeros(m, dtype=np.bool_)
    for k in range(m):
        i = changed[k]
        hi[k] = mode[i] == 1 or nat[i] == 1
        G0[k], G1[k] = (g_hi[i], n_hi[i]) if hi[k] else (g_lo[i], n_lo[i])
        allowed[k] = G0[k] != G1[k]
        lin[k] = min(max(G0[k] / (G0[k] - G1[k]), 0.0), 1.0) if allowed[k] else 2.0
    best_th, best_i, best_new = 2.0, -1, 0
    for _ in range(2 * m + 2):          # each machine is searched at most a few times (see below)
        k = -1
        for j in range(m):              # the candidate: the earliest linear estimate among those allowed
            if allowed[j] and (k < 0 or lin[j] < lin[k]):
                k = j
        if k < 0:
            if best_i >= 0:
                return best_th, best_i, best_new
            return 1.0, changed[0], nat[changed[0]]
        i = changed[k]
        new = 0 if mode[i] != 0 else nat[i]
        a, b, ga, gb = 0.0, 1.0, G0[k], G1[k]
        th = lin[k]
        tol = 1e-9 * max(1.0, abs(G0[k]), abs(G1[k]))
        side = 0
        exact = False
        for _ in range(iters):
            _at_hermite(X, c1, c2, c3, th, Zgg, C6, CX, CP, CG, rows, U, work, S, kout, Xt, nat0)
            gt = kout[1, i] if hi[k] else kout[2, i]
            if abs(gt) < tol:
                exact = True
                break
            if (gt > 0) == (ga > 0):    # the new point replaces a; b retained
                a, ga = th, gt
                if side == -1:          # b retained twice running: halve its weight (Illinois)
                    gb *= 0.5
                side = -1
            else:
                b, gb = th, gt
                if side == 1:
                    ga *= 0.5
                side = 1
            th = min(max(a + (b - a) * ga / (ga - gb), a), b)
        if not exact:
            _at_hermite(X, c1, c2, c3, th, Zgg, C6, CX, CP, CG, rows, U, work, S, kout, Xt, nat0)
        earlier = False                 # did another machine's switching function change sign before th?
        for j in range(m):
            if j != k and G0[j] != G1[j]:
                gj = kout[1, changed[j]] if hi[j] else kout[2, changed[j]]
                flipped = (gj > 0) != (G0[j] > 0)
                allowed[j] = flipped
                earlier = earlier or flipped
            else:
                allowed[j] = False
        if not earlier:
            return th, i, new
        if th < best_th:
            best_th, best_i, best_new = th, i, new
    # Two searches that each see the other's switching function flipped before their own instant (a
    # machine at a terminal fault, Vt ~ 1e-4, whose switching functions barely leave zero): no order
    # between them can be confirmed, so the earliest located instant is taken (NPCC, fault at bus 53).
    return best_th, best_i, best_new


@njit
def _crossing_step(X, Xn, fn, h, mode, k1, nat, g_hi, g_lo, n_hi, n_lo, iters, Zgg, C6, CX, CP, CG, rows, U, work,
                   S, Xout, kout, kend):
    """The rest of ``Plant.integrate``'s step of length h from X when a branch changed within it (``mode``:
    the frozen branches, ``k1`` the first stage on them, Xn the frozen-branch end and ``fn`` the slope there,
    g_*/n_* the switching functions at the start and at the end, ``nat`` the branches at the end): to the
    earliest crossing, switch, continue; into Xout.  The switching functions do not depend on the frozen
    branches (``st1a``), and on the natural branches the frozen RHS is the natural one bit for bit: so one
    evaluation at a crossing gives both the next piece's first stage and the switching functions there,
    and one at a piece's end both its natural branches and the interpolant's end slope."""
    R, n = X.shape
    Xc, Xe, Xt = X.copy(), Xn.copy(), np.empty_like(X)
    left = h
    for _ in range(4 * n + 4):          # at most a few crossings per step
        changed = np.nonzero(nat != mode)[0]
        theta, i, new = _first_crossing(Xc, Xe, k1, fn, left, mode, changed, g_hi, g_lo, n_hi, n_lo, nat, iters,
                                        Zgg, C6, CX, CP, CG, rows, U, work, S, kout)
        S[0] = k1
        _rk4(Xc, theta * left, Zgg, C6, CX, CP, CG, rows, U, mode, 0, False, work, S, Xt, kout, kend)
        Xc[:, :] = Xt
        left -= theta * left
        mode[i] = new
        # at the crossing: the next piece's first stage on the switched branches, and the switching functions
        _plant_rhs(Xc, Zgg, C6, CX, CP, CG, rows, U, mode, work, S[0], kout)
        g_hi[:], g_lo[:] = kout[1], kout[2]
        if left <= 1e-12:
            break
        k1[:, :] = S[0]
        _rk4(Xc, left, Zgg, C6, CX, CP, CG, rows, U, mode, 0, False, work, S, Xe, kout, kend)
        _plant_rhs(Xe, Zgg, C6, CX, CP, CG, rows, U, mode, work, fn, kend)   # the end: slope and branches
        for g in range(n):
            nat[g] = int(kend[0, g])
        n_hi[:], n_lo[:] = kend[1], kend[2]
        if np.all(nat == mode):
            Xc[:, :] = Xe
            break
    Xout[:, :] = Xc


@njit
def _rk4_steps(X, h, count, limited, iters, on_ceiling, Zgg, C6, CX, CP, CG, rows, U, work, S, Xn, kout, kend):
    """``count`` steps of ``Plant.integrate`` from X into Xn: the first stage on the natural branches,
    frozen for the step (a machine that starts on its ceiling's surface, |switching function| <=
    ``on_ceiling``, takes the branch the flow enters, read off a probe 1e-6 h ahead), and the natural
    branches at its end, which is the next step's first stage (same state, inputs, branches).  A step that
    ends with some machine on another branch (``limited``: the 421.5 model) is finished by
    ``_crossing_step``."""
    R, n = X.shape
    mode = np.empty(n, dtype=np.int64)
    nat = np.full(n, NATURAL, dtype=np.int64)
    Xn[:, :] = X
    Xs = np.empty_like(X)
    _plant_rhs(Xn, Zgg, C6, CX, CP, CG, rows, U, nat, work, S[0], kout)
    for step in range(count):
        on = False
        for g in range(n):
            mode[g] = int(kout[0, g])
            on = on or abs(kout[1, g]) <= on_ceiling or abs(kout[2, g]) <= on_ceiling
        if limited and on:
            # a law that clamps its own direct command to the ceiling starts the step exactly on the
            # switching surface: its branch is the one the flow enters (k1 holds on both branches there:
            # Efd is continuous at the surface)
            ks = kout.copy()
            for r in range(R):
                for g in range(n):
                    Xs[r, g] = Xn[r, g] + (1e-6 * h) * S[0, r, g]
            _plant_rhs(Xs, Zgg, C6, CX, CP, CG, rows, U, nat, work, S[4], kend)
            for g in range(n):
                if abs(ks[1, g]) <= on_ceiling or abs(ks[2, g]) <= on_ceiling:
                    mode[g] = int(kend[0, g])
            kout[:, :] = ks
        _rk4(Xn, h, Zgg, C6, CX, CP, CG, rows, U, mode, 0, False, work, S, Xs, kout, kend)   # k1 in S[0]
        if not limited and step == count - 1:
            Xn[:, :] = Xs
            return
        k1 = S[0].copy()
        g_hi, g_lo = kout[1].copy(), kout[2].copy()
        # the end on the frozen branches: the branches there, and (where they are the natural ones, bit for
        # bit the same) the next step's first stage
        _plant_rhs(Xs, Zgg, C6, CX, CP, CG, rows, U, mode, work, S[0], kend)
        if limited:
            endnat = np.empty(n, dtype=np.int64)
            for g in range(n):
                endnat[g] = int(kend[0, g])
            if not np.all(endnat == mode):
                Xe, fn = Xs.copy(), S[0].copy()
                _crossing_step(Xn, Xe, fn, h, mode, k1, endnat, g_hi, g_lo, kend[1].copy(), kend[2].copy(), iters,
                               Zgg, C6, CX, CP, CG, rows, U, work, S, Xs, kout, kend)
                Xn[:, :] = Xs
                if step < count - 1:       # the next step's first stage at the new state
                    _plant_rhs(Xn, Zgg, C6, CX, CP, CG, rows, U, nat, work, S[0], kout)
                continue
        Xn[:, :] = Xs
        kout[:, :] = kend
