"""The disturbances of the paper's studies on any case (issue 12): which faults and which loads.

The paper names buses of the 68-bus system (faults at 54, 47, 60 and 27; loads at 61 and 47).  On that
system every study keeps them.  On another case (``--case``) the same study needs a rule, and the rule
is written once, here, so that every study picks the same buses:

* faults (:func:`default_faults`): at the buses of the largest controllable machines by rating (the
  machines the laws act on; classical and exciter-less machines only when those run out) or, for a
  machine behind its step-up transformer, at the transformer's network side; each cleared by opening a
  line at that bus whose loss leaves the network connected.  One fault per bus, largest machine first.
* loads (:func:`largest_loads`): the buses with the largest active load of the power flow, largest
  first (ties by bus number).  The paper's load events (+10 % and +7 % at two buses; +50 MW and +70 MW
  on the operating point) act on the case's two largest loads.

The rules and their effect are stated in docs/cases.md and in each study's table caption.
"""
from __future__ import annotations

from dataclasses import dataclass

PAPER_CASE = "ieee68"
PAPER_FIGURE_MACHINES = (1, 8, 13)     # the machines the 68-bus figures show


def is_paper_grid(grid) -> bool:
    """The paper's 68-bus system (``grid`` None is its data file): its buses, its paper columns."""
    return grid is None or grid.name == PAPER_CASE


@dataclass(frozen=True)
class Fault:
    """A three-phase fault at ``bus`` cleared by opening circuit ``circuit`` of ``line`` = (a, b), any bus
    and line of the grid (the atlas, ``--case``); the paper's are ``cct.FAULTS`` (shipped scenarios)."""
    bus: int
    line: tuple
    circuit: int = 1

    @property
    def label(self) -> str:
        return f"bus {self.bus}, line {self.line[0]}-{self.line[1]}" + (f" (circuit {self.circuit})"
                                                                        if self.circuit != 1 else "")

    def scenario(self, start=1.0, duration=0.18):
        from grid_sim_node.scenario import fault_scenario
        return fault_scenario(self.bus, self.line, self.circuit, start=start, duration=duration)


def parse_fault(text: str) -> Fault:
    """``BUS:A-B`` (``--fault`` on another case) as a :class:`Fault`; a one-line error otherwise."""
    from lyapgrid.errors import UserError
    try:
        bus, line = str(text).split(":")
        a, b = line.split("-")
        return Fault(int(bus), (int(a), int(b)))
    except ValueError:
        raise UserError(f"--fault {text!r}: write BUS:A-B, e.g. 2:2-7") from None


def default_faults(grid, count=2) -> list:
    """``count`` faults of the case (module doc): at the buses of the largest controllable machines, each
    cleared by opening a line at that bus whose loss leaves the network connected (networkx), one per bus."""
    import networkx as nx
    br = grid.raw["branches"]
    G = nx.MultiGraph()
    G.add_nodes_from(int(b) for b in grid.bus_numbers)
    for b in br:
        G.add_edge(int(b["from"]), int(b["to"]), key=b["id"])
    order = _by_size(grid)
    out, used = [], set()
    for i in order:
        gbus = int(grid.gen_bus[i])
        sides = [gbus] + [int(b["to"] if b["from"] == gbus else b["from"]) for b in br
                          if gbus in (b["from"], b["to"]) and b["kind"] == "transformer"]
        for bus in sides:
            if bus in used:
                continue
            for b in br:
                if b["kind"] != "line" or bus not in (b["from"], b["to"]):
                    continue
                H = G.copy()
                H.remove_edge(int(b["from"]), int(b["to"]), key=b["id"])
                if nx.is_connected(H):
                    out.append(Fault(bus, (int(b["from"]), int(b["to"])), int(b.get("circuit", 1))))
                    used.add(bus)
                    break
            if bus in used:
                break
        if len(out) == count:
            break
    return out


def case_faults(grid, given=None, count=2) -> list:
    """The faults of a study on ``grid``: ``given`` (``BUS:A-B`` strings or :class:`Fault`), else
    :func:`default_faults`; each checked against the case (a bus or line it lacks is a one-line error)."""
    faults = [parse_fault(f) if isinstance(f, str) else f for f in (given or [])] or default_faults(grid, count)
    for f in faults:
        f.scenario().validate_values(grid)
    return faults


def default_scenario(grid, duration=0.18):
    """The run of a command given no ``--scenario``: the paper's ``fault54`` on the 68-bus system, else the
    case's first default fault (at its largest controllable machine) at 1 s, cleared after ``duration`` s."""
    if is_paper_grid(grid):
        return "fault54"
    f = default_faults(grid, count=1)[0]
    from grid_sim_node.scenario import fault_scenario
    return fault_scenario(f.bus, f.line, f.circuit, start=1.0, duration=duration, grid=grid)


def largest_loads(grid, count=2) -> list:
    """Bus numbers of the ``count`` largest active loads of the power flow, largest first."""
    loads = [(float(b.get("pload") or 0.0), int(b["bus"])) for b in grid.raw["buses"]]
    loads = [x for x in loads if x[0] > 0]
    return [bus for _, bus in sorted(loads, key=lambda x: (-x[0], x[1]))[:count]]


def load_step_scenario(steps, time=1.0, grid=None):
    """Constant-impedance load steps at ``time``: ``steps`` = [(bus, pct), ...] (P and Q scaled)."""
    from grid_sim_node.scenario import parse_scenario
    name = "load-step-" + "-".join(f"{b}" for b, _ in steps)
    text = ", ".join(f"{pct:+g} % at bus {b}" for b, pct in steps)
    return parse_scenario({"name": name, "description": f"Loads {text} at t = {time:g} s.",
                           "load_step": [{"time": float(time), "bus": int(b), "pct": float(p)} for b, p in steps]},
                          name=name, grid=grid)


def operating_point_scenario(bus, p_mw, tm_time=10.0, fraction=0.01, grid=None):
    """Another operating point (``p_mw`` MW more load at ``bus``, power flow re-solved), then the 1 % Tm
    step on every machine at ``tm_time``: the scenario of Table IX's cases II and III."""
    from grid_sim_node.scenario import parse_scenario
    name = f"load{bus}-{p_mw:g}mw"
    return parse_scenario({"name": name, "description": f"+{p_mw:g} MW load at bus {bus} (power flow re-solved), "
                           f"then the {100 * fraction:g} % Tm step on every machine at t = {tm_time:g} s.",
                           "operating_point": {"load_add": [{"bus": int(bus), "p_mw": float(p_mw), "q_mvar": 0.0}]},
                           "tm_step": [{"time": float(tm_time), "fraction": float(fraction), "gens": "all"}]},
                          name=name, grid=grid)


def largest_machines(grid, count=3) -> list:
    """Machine numbers (1-based) of the ``count`` largest controllable machines (then the others), largest
    first: the machines a study's figures show on a case where the paper's G1, G8 and G13 mean nothing."""
    return [i + 1 for i in _by_size(grid)[:count]]


def figure_machines(grid) -> list:
    """The machines a study's figures show: G1, G8, G13 on the 68-bus system, else the three largest
    controllable machines (:func:`largest_machines`)."""
    return list(PAPER_FIGURE_MACHINES) if is_paper_grid(grid) else largest_machines(grid, 3)


def _by_size(grid) -> list:
    """0-based machine indices, the controllable machines first, each group by decreasing rating.  On NPCC
    the two largest machines are classical equivalents that no law acts on: a fault there measures them."""
    ctl = set(grid.controllable)
    return sorted(range(grid.n_gen), key=lambda i: (i + 1 not in ctl, -float(grid.machine_stack.mva_base[i]), i))
