"""Fixed-step simulation of the plant with scenario events, PMU sampling and external commands.

Time is divided into exchange intervals (default 10 ms).  At each exchange instant t_k the
simulator takes a PMU frame (measured and true phasors), hands it to whoever computes the
excitation commands (in-process controllers, or the ROS node's subscribers), applies the
returned commands with a zero-order hold, and integrates to t_{k+1} with RK4 sub-steps.
Events (faults, clearings, line trips, load steps, Tm steps) may fall anywhere: a sub-step is
cut at the event time, the event changes the network (cached per topology) or the inputs, and
integration continues.  The step API (``frame``/``apply``/``advance``) is what the ROS
simulator node drives; ``run`` is the in-process loop.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .data import GridData, load_grid
from .network import Topology, branch_flow
from .plant import Plant, PlantConfig
from .pmu import PMU, PMUFrame
from .powerflow import solve_power_flow
from .scenario import Scenario, ScenarioError

INTERTIE = (60, 61)  # NETS-NYPS intertie monitored in every run


@dataclass
class ExcitationCommands:
    """Per-generator commands: Vss into the ST1A, or a direct field voltage where efd_direct;
    ``pss_on`` switches the machine's analog PSS (the "PSS+AVR" baseline)."""
    vss: np.ndarray
    efd_direct: np.ndarray
    efd_cmd: np.ndarray
    pss_on: np.ndarray | None = None

    @classmethod
    def avr(cls, n):
        return cls(np.zeros(n), np.zeros(n, dtype=bool), np.zeros(n), np.zeros(n, dtype=bool))


def operating_point(grid: GridData, scenario: Scenario):
    """Power flow of the scenario's operating point (base case unless [operating_point])."""
    add = np.zeros(grid.n_bus, dtype=complex)
    for e in scenario.load_add:
        add[grid.bus_index(e["bus"])] += complex(e.get("p_mw", 0.0), e.get("q_mvar", 0.0)) / grid.base_mva
    return solve_power_flow(grid, load_add=add if scenario.load_add else None)


def steps_for(duration: float, T: float) -> int:
    """Exchange steps of a run of ``duration`` s; ScenarioError unless duration is finite and > 0."""
    try:
        d = float(duration)
    except (TypeError, ValueError):
        d = math.nan
    if not (math.isfinite(d) and d > 0):
        raise ScenarioError(f"run duration must be a finite number of seconds > 0, got {duration!r}")
    return int(round(d / T))


@dataclass
class Event:
    time: float
    label: str
    apply: object  # callable(sim)


class Trajectory:
    """Recorded samples at the exchange instants (pre-command, i.e. the state at t_k)."""

    def __init__(self, plant: Plant):
        self.plant = plant
        self.t, self.X, self.efd, self.Vbus, self.intertie_p, self.Pe = [], [], [], [], [], []
        self.vss, self.efd_direct = [], []
        self.efd_lo, self.efd_hi = [], []

    def append(self, sim: "Simulation"):
        pl = sim.plant
        o = sim.outputs()
        V, I = o["V"], o["I"]
        Vbus = pl._sol.Zbg @ (pl.y_gen * o["E"])
        self.t.append(pl.t)
        self.X.append(pl.X.reshape(-1).copy())
        self.efd.append(o["efd"])
        self.efd_lo.append(o["efd_lo"])
        self.efd_hi.append(o["efd_hi"])
        self.Vbus.append(Vbus)
        self.Pe.append((V * np.conj(I)).real)
        self.vss.append(pl.vss.copy())
        self.efd_direct.append(pl.efd_direct.copy())
        p = 0.0
        for br in sim.intertie_branches:
            if br["id"] not in pl.topology.open_branches:
                p += branch_flow(pl.grid, Vbus, br).real
        self.intertie_p.append(p)

    def arrays(self) -> dict:
        pl = self.plant
        X = np.array(self.X)
        out = {
            "t": np.array(self.t), "X": X, "state_names": np.array(pl.state_names),
            "efd": np.array(self.efd), "vss": np.array(self.vss), "efd_direct": np.array(self.efd_direct),
            "efd_lo": np.array(self.efd_lo), "efd_hi": np.array(self.efd_hi),
            "Vbus": np.array(self.Vbus), "bus_numbers": pl.grid.bus_numbers,
            "intertie_60_61_p": np.array(self.intertie_p), "Pe": np.array(self.Pe),
            "gen_bus": pl.grid.gen_bus, "H": pl.p.H, "X0": pl.X0.reshape(-1), "Efd0": pl.Efd0,
        }
        gi = np.array([pl.grid.bus_index(b) for b in pl.grid.gen_bus])
        out["Vt"] = np.abs(out["Vbus"][:, gi])
        return out


class Simulation:
    """One run: plant + scenario events + PMU, stepped at the exchange interval."""

    def __init__(self, scenario: Scenario, config: PlantConfig = PlantConfig(), exchange_dt: float = 0.01,
                 tve_pct: float = 0.1, seed: int = 0, grid: GridData | None = None,
                 stop_on_loss_of_sync: bool = True):
        if not (exchange_dt > 0 and math.isfinite(exchange_dt)):
            raise ScenarioError(f"exchange interval must be a positive number of seconds, got {exchange_dt}")
        self.grid = grid or load_grid()
        scenario.validate_values(self.grid)
        self.scenario = scenario
        self.pf = operating_point(self.grid, scenario)
        self.plant = Plant(self.grid, self.pf, config)
        self.T = float(exchange_dt)
        self.n_sub = max(1, int(math.ceil(self.T / config.dt - 1e-9)))
        self.pmu = PMU(tve_pct, seed)
        self.k = 0
        self._X_interval_start = None    # plant state at the start of the interval that ends at frame k
        self._outputs = None             # (state, Plant.outputs) at the current exchange instant
        self.events = self._build_events(scenario)
        self.event_log: list = []
        self.stop_on_loss = stop_on_loss_of_sync
        self.lost_sync_time: float | None = None
        self.max_angle_sep_deg = 0.0
        self.intertie_branches = self.grid.branches_between(*INTERTIE)
        self.trajectory = Trajectory(self.plant)

    # ------------------------------------------------------------------ events
    def _branch_id(self, line, circuit):
        for br in self.grid.branches_between(*line):
            if br["circuit"] == circuit:
                return br["id"]
        raise ScenarioError(f"no line {line[0]}-{line[1]} circuit {circuit}")

    def _build_events(self, sc: Scenario):
        ev = []
        cfg = self.plant.cfg
        if sc.fault:
            f = sc.fault
            y = float(f.get("admittance", cfg.fault_admittance))
            bus = f["bus"]
            ev.append(Event(f["start"], f"fault on at bus {bus}",
                            lambda s, b=bus, y=y: s.plant.set_topology(s.plant.topology.with_fault(b, y))))
            opened = None
            if "open_line" in f:
                opened = self._branch_id(f["open_line"], f.get("circuit", 1))

            def clear(s, b=bus, br=opened):
                topo = s.plant.topology.without_fault(b)
                if br is not None:
                    topo = topo.with_open(br)
                s.plant.set_topology(topo)
            label = f"fault at bus {bus} cleared" + (f", line {f['open_line'][0]}-{f['open_line'][1]} opened"
                                                   if opened is not None else "")
            ev.append(Event(f["start"] + f["duration"], label, clear))
        for e in sc.line_trips:
            bid = self._branch_id(e["line"], e.get("circuit", 1))
            ev.append(Event(e["time"], f"line {e['line'][0]}-{e['line'][1]} tripped",
                            lambda s, b=bid: s.plant.set_topology(s.plant.topology.with_open(b))))
        for e in sc.load_steps:
            k = self.grid.bus_index(e["bus"])

            def step(s, k=k, e=e):
                y = s.plant.net.y_load.copy()
                v2 = abs(s.pf.V[k]) ** 2
                if "pct" in e:
                    y[k] *= 1.0 + e["pct"] / 100.0
                else:
                    dS = complex(e.get("p_mw", 0.0), e.get("q_mvar", 0.0)) / self.grid.base_mva
                    y[k] += np.conj(dS) / v2
                s.plant.set_load_admittance(y)
            ev.append(Event(e["time"], f"load step at bus {e['bus']}", step))
        for e in sc.tm_steps:
            gens = range(1, self.plant.n + 1) if e.get("gens", "all") == "all" else e["gens"]
            mask = np.zeros(self.plant.n)
            mask[[g - 1 for g in gens]] = 1.0

            def tm(s, e=e, mask=mask):
                s.plant.tm_dist = s.plant.tm_dist + e["fraction"] * s.plant.Te0 * mask
            ev.append(Event(e["time"], f"Tm step {100 * e['fraction']:+.2f} %", tm))
        ev.sort(key=lambda e: e.time)
        return ev

    def _fire_due(self, t):
        while self.events and self.events[0].time <= t + 1e-9:
            e = self.events.pop(0)
            e.apply(self)
            self.event_log.append((self.k, e.time, e.label))

    # ------------------------------------------------------------------ stepping
    @property
    def t(self):
        return self.plant.t

    def frame(self) -> PMUFrame:
        """PMU frame at the current exchange instant (true and noisy phasors)."""
        pl = self.plant
        o = self.outputs()
        return self.pmu.measure(self.k, pl.t, o["V"], o["I"])

    def outputs(self) -> dict:
        """The plant's algebraic outputs (``Plant.outputs``) at the current state with the commands in force,
        computed once per exchange instant: the frame, the trajectory sample and the field voltage the
        estimators measure share them (the cache is dropped by ``apply`` and ``advance``)."""
        pl = self.plant
        c = self._outputs
        if c is None or c[0] is not pl.X:
            c = self._outputs = (pl.X, pl.outputs())
        return c[1]

    def apply(self, cmd: ExcitationCommands | None):
        if cmd is None:
            return
        self._outputs = None
        self.plant.set_excitation(vss=cmd.vss, efd_direct=cmd.efd_direct, efd_cmd=cmd.efd_cmd, pss_on=cmd.pss_on)

    def efd_interval_start(self):
        """Each machine's field voltage at the start of the interval that ends at the current frame,
        just after that interval's commands took effect (a Vss or direct-Efd command steps Efd at the
        frame instant, so the previous frame's Efd is not what the machine saw); None before the first
        interval.  Call before applying the current frame's commands: it is the plant's Efd at the
        interval's starting state under the commands still in force."""
        return None if self._X_interval_start is None else self.plant.efd(self._X_interval_start)

    def advance(self):
        """Integrate over one exchange interval, firing events at their exact times."""
        pl = self.plant
        self._outputs = None
        self._X_interval_start = pl.X.copy()
        t_end = (self.k + 1) * self.T
        h = self.T / self.n_sub
        self._fire_due(pl.t)
        if not (self.events and self.events[0].time < t_end - 1e-12) and self.n_sub * h <= t_end - pl.t + 1e-12:
            pl.integrate_steps(h, self.n_sub)          # no event inside: the sub-steps in one compiled call
            if abs(pl.t - t_end) < 1e-12:
                pl.t = t_end
            self._fire_due(pl.t)                       # events at the interval's end (as after the last sub-step)
        while pl.t < t_end - 1e-12:
            nxt = t_end
            if self.events and self.events[0].time < t_end - 1e-12:
                nxt = max(self.events[0].time, pl.t)
            step = min(h, nxt - pl.t)
            if step > 1e-12:
                pl.integrate(step)
            if abs(pl.t - nxt) < 1e-12:
                pl.t = nxt
            self._fire_due(pl.t)
        pl.t = t_end
        self.k += 1
        self._check_sync()

    def _check_sync(self):
        pl = self.plant
        sep = pl.angle_spread()
        self.max_angle_sep_deg = max(self.max_angle_sep_deg, math.degrees(sep))
        if sep > math.pi and self.lost_sync_time is None:
            self.lost_sync_time = pl.t
            self.event_log.append((self.k, pl.t, "loss of synchronism (angle from COI > 180 deg)"))

    @property
    def in_synchronism(self):
        return self.lost_sync_time is None

    def run(self, duration: float, controller=None, progress=None, record: bool = True):
        """In-process loop: frame -> controller(frame, sim) -> apply -> advance, until duration.

        ``progress``: optional callable ``progress(sim)`` after every exchange step (the command
        line draws its progress bar and prints the plant events as they happen from it)."""
        n_steps = steps_for(duration, self.T)
        for _ in range(n_steps):
            fr = self.frame()
            if record:
                self.trajectory.append(self)
            if controller is not None:
                self.apply(controller(fr, self))
            self.advance()
            if progress is not None:
                progress(self)
            if self.lost_sync_time is not None and self.stop_on_loss:
                break
        if record:
            self.trajectory.append(self)
        return self.trajectory
