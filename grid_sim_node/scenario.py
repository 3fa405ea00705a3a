"""Scenario files (TOML): disturbances and run settings, validated with one-line errors.

Format (every table optional)::

    name = "fault54"
    description = "..."
    [run]               # duration (s), exchange_dt (s), tve_pct, seed, controller, states
    [fault]             # bus, start, duration, open_line = [a, b], circuit (default 1), admittance
    [[line_trip]]       # time, line = [a, b], circuit
    [[load_step]]       # time, bus, and either p_mw/q_mvar (added) or pct (scales P and Q)
    [[tm_step]]         # time, fraction (of Tm0), gens = "all" | [1, 2, ...]
    [operating_point]   # load_add = [{bus, p_mw, q_mvar}]: re-solved power flow before t = 0
    [controller]        # default = "PSS", per_generator = {"13" = "AVR"}

Shipped names (``--scenario NAME``): see ``SHIPPED``.
"""
from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

SCENARIO_DIR = Path(__file__).with_name("scenarios")
SHIPPED = ("none", "fault54", "fault47", "fault60", "fault27", "load-step", "load61-50mw",
           "load47-70mw", "tm-step")

_KEYS = {
    "": {"name", "description", "run", "fault", "line_trip", "load_step", "tm_step", "operating_point",
         "controller"},
    "run": {"duration", "exchange_dt", "tve_pct", "seed", "controller", "states"},
    "fault": {"bus", "start", "duration", "open_line", "circuit", "admittance"},
    "line_trip": {"time", "line", "circuit"},
    "load_step": {"time", "bus", "p_mw", "q_mvar", "pct"},
    "tm_step": {"time", "fraction", "gens"},
    "operating_point": {"load_add"},
    "load_add": {"bus", "p_mw", "q_mvar"},
    "controller": {"default", "per_generator"},
}


class ScenarioError(ValueError):
    """A scenario file or argument is wrong; the message names the problem in one line."""


@dataclass
class Scenario:
    name: str
    description: str = ""
    run: dict = field(default_factory=dict)
    fault: dict | None = None
    line_trips: list = field(default_factory=list)
    load_steps: list = field(default_factory=list)
    tm_steps: list = field(default_factory=list)
    load_add: list = field(default_factory=list)
    controller: dict = field(default_factory=dict)
    source: str = ""

    def to_dict(self) -> dict:
        d = {"name": self.name, "description": self.description, "run": self.run}
        if self.fault:
            d["fault"] = self.fault
        for k, v in (("line_trip", self.line_trips), ("load_step", self.load_steps), ("tm_step", self.tm_steps)):
            if v:
                d[k] = v
        if self.load_add:
            d["operating_point"] = {"load_add": self.load_add}
        if self.controller:
            d["controller"] = self.controller
        return d

    def with_fault_timing(self, start=None, duration=None) -> "Scenario":
        """Override the fault start/duration (``--fault-start``/``--fault-duration``)."""
        if start is None and duration is None:
            return self
        if self.fault is None:
            raise ScenarioError(f"scenario '{self.name}' has no fault; --fault-start/--fault-duration do not apply")
        f = dict(self.fault)
        if start is not None:
            f["start"] = float(start)
        if duration is not None:
            f["duration"] = float(duration)
        out = Scenario(**{**self.__dict__, "fault": f})
        out.validate_values()
        return out

    @property
    def last_event_time(self) -> float:
        ts = [0.0]
        if self.fault:
            ts.append(self.fault["start"] + self.fault["duration"])
        ts += [e["time"] for e in self.line_trips + self.load_steps + self.tm_steps]
        return max(ts)

    def timed_events(self) -> list:
        """(what, time) of every timed event, e.g. ("fault at bus 54", 1.0), ("fault clearing", 1.18)."""
        ev = []
        if self.fault:
            f = self.fault
            ev.append((f"fault at bus {f['bus']}", float(f["start"])))
            ev.append((f"clearing of the bus-{f['bus']} fault", float(f["start"]) + float(f["duration"])))
        ev += [(f"trip of line {e['line'][0]}-{e['line'][1]}", float(e["time"])) for e in self.line_trips]
        ev += [(f"load step at bus {e['bus']}", float(e["time"])) for e in self.load_steps]
        ev += [("Tm step", float(e["time"])) for e in self.tm_steps]
        return sorted(ev, key=lambda e: e[1])

    def events_after(self, t_end: float) -> list:
        """The timed events a run that ends at ``t_end`` does not reach (an event at t_end itself
        does not fire: the last interval ends there)."""
        return [(what, t) for what, t in self.timed_events() if t >= t_end - 1e-9]

    def summary(self) -> str:
        """One line of what the scenario does, built from its contents (for ``lyapgrid scenarios``)."""
        parts = []
        for e in self.load_add:
            parts.append(f"operating point +{e.get('p_mw', 0):g} MW" + (f" +{e['q_mvar']:g} Mvar" if e.get("q_mvar") else "")
                         + f" at bus {e['bus']}")
        if self.fault:
            f = self.fault
            parts.append(f"fault at bus {f['bus']}, {f['start']:g} s, {1e3 * f['duration']:g} ms"
                         + (f", opens {f['open_line'][0]}-{f['open_line'][1]}" if "open_line" in f else ""))
        for e in self.line_trips:
            parts.append(f"line {e['line'][0]}-{e['line'][1]} trips at {e['time']:g} s")
        for e in self.load_steps:
            amount = f"{e['pct']:+g} %" if "pct" in e else f"{e.get('p_mw', 0):+g} MW"
            parts.append(f"load at bus {e['bus']} {amount} at {e['time']:g} s")
        for e in self.tm_steps:
            gens = "every machine" if e.get("gens", "all") == "all" else "G" + ",".join(map(str, e["gens"]))
            parts.append(f"Tm {100 * e['fraction']:+g} % on {gens} at {e['time']:g} s")
        if "duration" in self.run:
            parts.append(f"runs {self.run['duration']:g} s")
        return "; ".join(parts) or "no disturbance"

    def validate_values(self, grid=None):
        """Check numbers, times and that named buses and lines exist."""
        where = f"scenario '{self.name}'"

        def num(v, what, lo=None):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                raise ScenarioError(f"{where}: {what} must be a finite number, got {v!r}")
            if lo is not None and v < lo:
                raise ScenarioError(f"{where}: {what} must be >= {lo}, got {v!r}")
            return float(v)

        def bus(v, what):
            if isinstance(v, bool) or not isinstance(v, int):
                raise ScenarioError(f"{where}: {what} must be a bus number (integer), got {v!r}")
            if grid is not None:
                try:
                    grid.bus_index(v)
                except ValueError as e:
                    raise ScenarioError(f"{where}: {what}: {e}") from None
            return v

        def line(v, circuit, what):
            if not (isinstance(v, list) and len(v) == 2):
                raise ScenarioError(f"{where}: {what} must be [from_bus, to_bus], got {v!r}")
            a, b = bus(v[0], what), bus(v[1], what)
            if grid is not None:
                brs = grid.branches_between(a, b)
                if not brs:
                    raise ScenarioError(f"{where}: {what}: there is no line {a}-{b}")
                if circuit not in [br["circuit"] for br in brs]:
                    raise ScenarioError(f"{where}: {what}: line {a}-{b} has no circuit {circuit}")

        for k in ("duration", "exchange_dt"):
            if k in self.run:
                num(self.run[k], f"[run] {k}", lo=1e-6)
        if "tve_pct" in self.run:
            num(self.run["tve_pct"], "[run] tve_pct", lo=0.0)
        if "seed" in self.run and not isinstance(self.run["seed"], int):
            raise ScenarioError(f"{where}: [run] seed must be an integer")
        if "states" in self.run and self.run["states"] not in ("true", "estimated"):
            raise ScenarioError(f"{where}: [run] states must be 'true' or 'estimated', got {self.run['states']!r}")
        if self.fault is not None:
            f = self.fault
            for k in ("bus", "start", "duration"):
                if k not in f:
                    raise ScenarioError(f"{where}: [fault] needs '{k}'")
            bus(f["bus"], "[fault] bus")
            num(f["start"], "[fault] start", lo=0.0)
            num(f["duration"], "[fault] duration", lo=0.0)
            if "admittance" in f:
                num(f["admittance"], "[fault] admittance", lo=1e-9)
            if "open_line" in f:
                line(f["open_line"], f.get("circuit", 1), "[fault] open_line")
        for e in self.line_trips:
            num(e.get("time", None), "[[line_trip]] time", lo=0.0)
            line(e.get("line"), e.get("circuit", 1), "[[line_trip]] line")
        for e in self.load_steps:
            num(e.get("time", None), "[[load_step]] time", lo=0.0)
            bus(e.get("bus"), "[[load_step]] bus")
            if "pct" in e and ("p_mw" in e or "q_mvar" in e):
                raise ScenarioError(f"{where}: [[load_step]] at bus {e['bus']}: give either pct or p_mw/q_mvar, not both")
            if not ({"pct", "p_mw", "q_mvar"} & set(e)):
                raise ScenarioError(f"{where}: [[load_step]] at bus {e['bus']}: needs pct or p_mw/q_mvar")
            for k in ("pct", "p_mw", "q_mvar"):
                if k in e:
                    num(e[k], f"[[load_step]] {k}")
        for e in self.tm_steps:
            num(e.get("time", None), "[[tm_step]] time", lo=0.0)
            num(e.get("fraction", None), "[[tm_step]] fraction")
            g = e.get("gens", "all")
            n_gen = grid.n_gen if grid is not None else 16
            if g != "all" and not (isinstance(g, list) and all(
                    isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= n_gen for x in g)):
                raise ScenarioError(f"{where}: [[tm_step]] gens must be 'all' or a list of generator numbers 1..{n_gen}")
        for e in self.load_add:
            bus(e.get("bus"), "[operating_point] load_add bus")
            for k in ("p_mw", "q_mvar"):
                if k in e:
                    num(e[k], f"[operating_point] load_add {k}")
        return self


def _check_keys(table, section, where):
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: [{section}] must be a table")
    allowed = _KEYS[section]
    for k in table:
        if k not in allowed:
            label = f"[{section}]" if section else "top level"
            raise ScenarioError(f"{where}: unknown key '{k}' in {label}; allowed: {', '.join(sorted(allowed))}")


def parse_scenario(data: dict, name: str, source: str = "", grid=None) -> Scenario:
    where = f"scenario '{name}'"
    _check_keys(data, "", where)
    for k in ("run", "fault", "operating_point", "controller"):
        if k in data:
            _check_keys(data[k], k, where)
    lists = {}
    for k in ("line_trip", "load_step", "tm_step"):
        v = data.get(k, [])
        if not isinstance(v, list):
            raise ScenarioError(f"{where}: {k} must be an array of tables ([[{k}]])")
        for e in v:
            _check_keys(e, k, where)
        lists[k] = v
    op = data.get("operating_point", {})
    for e in op.get("load_add", []):
        _check_keys(e, "load_add", where)
    sc = Scenario(name=data.get("name", name), description=data.get("description", ""),
                  run=dict(data.get("run", {})), fault=data.get("fault"),
                  line_trips=lists["line_trip"], load_steps=lists["load_step"], tm_steps=lists["tm_step"],
                  load_add=list(op.get("load_add", [])), controller=dict(data.get("controller", {})),
                  source=source)
    return sc.validate_values(grid)


def load_scenario(name_or_path: str, grid=None) -> Scenario:
    """A shipped scenario by name, or a TOML file by path."""
    p = Path(name_or_path)
    if name_or_path in SHIPPED:
        p = SCENARIO_DIR / f"{name_or_path}.toml"
    elif not p.exists():
        raise ScenarioError(f"no scenario '{name_or_path}': not a shipped name ({', '.join(SHIPPED)}) and no such file")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario file {p}: not valid TOML: {e}") from None
    except OSError as e:
        raise ScenarioError(f"scenario file {p}: cannot read: {e.strerror}") from None
    return parse_scenario(data, name=p.stem, source=str(p), grid=grid)


def fault_scenario(bus: int, open_line, circuit: int = 1, start: float = 1.0, duration: float = 0.18,
                   admittance: float | None = None, grid=None) -> Scenario:
    """A three-phase fault at ``bus`` cleared by opening circuit ``circuit`` of the line ``open_line``
    = (a, b), built by :func:`parse_scenario` (so it is checked like a file: with ``grid`` the bus and
    the line must exist).  ``fault_scenario(54, (53, 54))`` is the shipped ``fault54``."""
    a, b = (int(x) for x in open_line)
    f = {"bus": int(bus), "start": float(start), "duration": float(duration), "open_line": [a, b],
         "circuit": int(circuit)}
    if admittance is not None:
        f["admittance"] = float(admittance)
    name = f"fault{bus}-line{a}-{b}" + (f"-c{circuit}" if circuit != 1 else "")
    return parse_scenario({"name": name, "description": f"Three-phase fault at bus {bus} at t = {start:g} s, cleared "
                           f"by opening line {a}-{b} (circuit {circuit}).", "fault": f}, name=name, grid=grid)
