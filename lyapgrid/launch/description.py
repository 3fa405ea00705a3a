"""A launch description in the shape ROS 2 launch files have: a list of nodes, each with its
package, executable, name, namespace and parameters, plus how the nodes are grouped into processes
and what is recorded.

    from lyapgrid.launch import LaunchDescription, Node, Process, Record

    def generate_launch_description(duration=5.0, record="bags/mine"):
        nodes = [Node(package="grid_sim_node", executable="sim", name="sim", namespace="/grid",
                      parameters={"scenario": "fault54", "duration": duration})]
        for g in range(1, 17):
            ns = f"/g{g:02d}"
            nodes.append(Node(package="dse_node", executable="dse", name="dse", namespace=ns,
                              parameters={"generator": g, "model": "sixth"}))
            nodes.append(Node(package="lyap_controller_node", executable="controller", name="controller",
                              namespace=ns, parameters={"generator": g, "controller_type": "LYPF2"}))
        return LaunchDescription(nodes, processes=[...], record=Record(record))

Executables (the node packages' ``EXECUTABLES``) and their parameters:

* ``grid_sim_node`` / ``sim`` (exactly one): the run's settings, ``SIM_PARAMETERS`` (scenario name,
  TOML file or dict; duration; seed; tve_pct; exchange_dt; dt; exciter; governors; mode;
  command_timeout_s; ...).
* the case: the simulator's ``case`` (a shipped name, a PSS/E ``.raw`` with ``dyr``, or a JSON case
  file; default ``ieee68``) decides the generators: one DSE and one controller node per
  controllable machine of it (``GridData.controllable``), none for the others.
* ``dse_node`` / ``dse`` (one per controllable generator): ``generator``; ``model`` (``sixth``, ``third`` or
  ``true``: no filter, relay the true states); ``tve_pct`` (default: the simulator's).
* ``lyap_controller_node`` / ``controller`` (one per controllable generator): ``generator``, ``controller_type``.

The launcher fills in what only it knows (each node's ``context_file``, ``run_id``, the simulator's
``run_config``, the batching of the estimators that share a process).  ``processes``: a list of
:class:`Process` (every node in exactly one; None: one process per node).  ``record``: the run
folder and the bag storage.  ``settings``: how the graph is started (:class:`Settings`).

:meth:`LaunchDescription.validate` checks all of it and raises :class:`DescriptionError` with one
line naming what is wrong and where.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace

import msgs_schema as ms

SIM = ("grid_sim_node", "sim")
DSE = ("dse_node", "dse")
CTRL = ("lyap_controller_node", "controller")
ROLES = {SIM: "sim", DSE: "dse", CTRL: "controller"}

# user-level parameters of each executable -> (type(s), check or None, meaning)
SIM_PARAMETERS = {
    "case": ((str,), "the grid: shipped case name (lyapgrid cases), PSS/E FILE.raw (with dyr) or JSON case file"),
    "dyr": ((str, type(None)), "PSS/E dynamics file of a FILE.raw case"),
    "scenario": ((str, dict, object), "shipped scenario name, TOML file, or a Scenario"),
    "duration": ((int, float), "simulated seconds"),
    "seed": ((int,), "PMU noise seed"),
    "tve_pct": ((int, float), "PMU total vector error, percent"),
    "exchange_dt": ((int, float), "exchange interval, s"),
    "dt": ((int, float), "RK4 step, s"),
    "exciter": ((str,), "exciter model: st1a (IEEE 421.5 ceilings, default), st1a-path or ideal"),
    "governors": ((bool,), "TGOV1 governors (False: Tm constant)"),
    "fault_start": ((int, float, type(None)), "fault start, s (fault scenarios)"),
    "fault_duration": ((int, float, type(None)), "fault duration, s (fault scenarios)"),
    "mode": ((str,), "lockstep or realtime"),
    "command_timeout_s": ((int, float, type(None)), "AVR fallback timeout, s (default 1.0 lock-step, 0.2 real time)"),
    "retransmit_s": ((int, float), "lock-step re-send interval, s"),
    "first_step_timeout_s": ((int, float), "grace for step 0's commands while the links between nodes still match, s"),
    "deadline_frac": ((int, float), "real time: commands awaited this fraction of the interval"),
    "realtime_handshake": ((bool,), "real time: settle step 0 as in lock-step, then start the clock (default true)"),
    "stop_on_loss_of_sync": ((bool,), "end the run when synchronism is lost"),
    "stream_qos": ((str,), "QoS of the per-generator streams: reliable (default) or best_effort"),
}
DSE_PARAMETERS = {"generator": ((int,), "a controllable machine of the case, 1..n"), "model": ((str,), "sixth, third, true or a plugin estimator"),
                  "tve_pct": ((int, float), "TVE class the filter assumes, percent (default: the simulator's)")}
CTRL_PARAMETERS = {"generator": ((int,), "a controllable machine of the case, 1..n"), "controller_type": ((str,), "law name")}
PARAMETERS = {SIM: SIM_PARAMETERS, DSE: DSE_PARAMETERS, CTRL: CTRL_PARAMETERS}
MODELS = ("sixth", "third", "true")          # built in; plugin estimators (docs/plugins.md) are accepted too
PART_ROLES = {"sim": "sim", "dse": "dse", "ctrl": "controller"}
PART_LABELS = {"sim": "the simulator", "dse": "estimator nodes", "ctrl": "controller nodes"}
STORAGES = ("mcap", "sqlite3")
TRANSPORTS = ("udp", "default")
SPAWNS = ("fork", "exec")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_PROC = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")


class DescriptionError(ValueError):
    """A launch description that cannot run; one-line reason."""


@dataclass
class Node:
    """One node: ``package`` and ``executable`` name what runs, ``name`` and ``namespace`` what it
    is called in the graph (None: the executable's default, ``/grid/sim``, ``/gNN/dse``,
    ``/gNN/controller``), ``parameters`` its start-up parameter values."""
    package: str
    executable: str
    name: str | None = None
    namespace: str | None = None
    parameters: dict = field(default_factory=dict)

    @property
    def role(self) -> str | None:
        return ROLES.get((self.package, self.executable))

    @property
    def generator(self) -> int | None:
        g = self.parameters.get("generator")
        return g if isinstance(g, int) and not isinstance(g, bool) else None

    @property
    def fqn(self) -> str:
        """Fully qualified node name (``/g07/controller``)."""
        if self.role == "sim":
            ns, name = ms.SIM_NODE
        elif self.role in ("dse", "controller") and self.generator and self.generator >= 1:
            ns, name = (ms.dse_node_name if self.role == "dse" else ms.controller_node_name)(self.generator)
        else:
            ns, name = "/", self.executable
        ns = self.namespace if self.namespace is not None else ns
        name = self.name if self.name is not None else name
        ns = "/" + ns.strip("/") if ns.strip("/") else ""
        return f"{ns}/{name}"


@dataclass
class Process:
    """Nodes that run in one process (one executor).  ``batch_estimators``: the estimating DSE nodes
    of this process step their filters as one bank (same estimates; ``dse_node.node.BatchHost``)."""
    name: str
    nodes: list
    batch_estimators: bool = True


@dataclass
class Record:
    """The run folder (bag in ``path/bag``) and the bag storage (``mcap``, rosbag2's default on
    Jazzy, or ``sqlite3``)."""
    path: str
    storage: str = "mcap"


@dataclass
class Settings:
    """How the graph is started and watched (not part of any node)."""
    transport: str = "udp"               # udp (FASTDDS_BUILTIN_TRANSPORTS=UDPv4) or default (SHM + UDP)
    domain_id: int | None = None         # None: a free one
    spawn: str = "fork"                  # fork: from a zygote that imported everything once; exec
    connect_timeout_s: float = 60.0
    grace_s: float = 3.0
    wall_timeout_s: float | None = None
    overwrite: bool = False
    quiet: bool = False                  # no [launch] log lines on stderr
    progress: bool = False               # a progress bar on stderr while the run goes
    part: tuple = ()                     # run only these processes here (role names sim/dse/ctrl or process names)
    peers: tuple = ()                    # IPv4 addresses of every host of the run: unicast discovery, no multicast
    interface: str | None = None         # this host's address among the peers (None: the one that is local)
    netns: bool = False                  # run the parts in three network namespaces of this host (launch/netns.py)
    links: tuple = ()                    # --netns: impaired directions "FROM:TO:delay=S,jitter=S,loss=P" (linkemu.py)
    live: bool = False                   # serve the run's signals over a Foxglove WebSocket (launch/live.py)
    live_host: str = "127.0.0.1"
    live_port: int = 8765                # 0: any free port (graph.json says which)
    live_every: int = 1                  # log every N-th step


@dataclass
class LaunchDescription:
    nodes: list
    processes: list | None = None
    record: Record | None = None
    settings: Settings = field(default_factory=Settings)
    layout: str = "custom"               # a name for the grouping (metadata); the CLI's --layout name
    separate: tuple = ()                 # (metadata) nodes the CLI put in processes of their own
    source: str = ""                     # the launch file it came from, if any

    # ---------------------------------------------------------------- queries
    def by_role(self, role: str) -> list:
        return [n for n in self.nodes if n.role == role]

    @property
    def sim(self) -> Node:
        return self.by_role("sim")[0]

    def node_of(self, role: str, gen: int) -> Node:
        return next(n for n in self.nodes if n.role == role and n.generator == gen)

    def process_list(self) -> list:
        if self.processes is not None:
            return list(self.processes)
        out = []
        for n in self.nodes:
            pname = n.fqn.strip("/").replace("/", "_")
            out.append(Process(pname, [n.fqn]))
        return out

    def grid(self):
        """The case the simulator's ``case`` / ``dyr`` parameters name (GridData); DescriptionError for a
        bad name or file."""
        return case_grid(self.sim.parameters)

    def generators(self) -> list:
        """The generators with nodes: the case's controllable machines."""
        return list(self.grid().controllable)

    def relay_generators(self) -> list:
        """Generators whose DSE node relays true states (``model: true``)."""
        return sorted(n.generator for n in self.by_role("dse") if n.parameters.get("model") == "true")

    def states(self) -> str:
        """'true' (every DSE node relays true states), 'estimated' (none does) or 'mixed'."""
        r = len(self.relay_generators())
        return "true" if r == len(self.by_role("dse")) else "estimated" if r == 0 else "mixed"

    def with_overrides(self, record: str | None = None, **settings) -> "LaunchDescription":
        """A copy with another run folder and/or settings (the CLI's ``--record``, ``--domain-id``, ...)."""
        rec = self.record if record is None else replace(self.record or Record(record), path=record)
        st = replace(self.settings, **{k: v for k, v in settings.items() if v is not None})
        return replace(self, record=rec, settings=st)

    # ---------------------------------------------------------------- validation
    def validate(self):
        """DescriptionError (one line) for anything that would not run."""
        from lyap_controller_node.registry import controller_names
        err = DescriptionError
        if not isinstance(self.nodes, (list, tuple)) or not self.nodes:
            raise err("launch description: no nodes")
        seen = {}
        for i, n in enumerate(self.nodes):
            if not isinstance(n, Node):
                raise err(f"launch description: node {i} is a {type(n).__name__}, not a lyapgrid.launch.Node")
            where = f"node {i} ({n.package}/{n.executable})"
            if n.role is None:
                known = ", ".join(f"{p}/{e}" for p, e in ROLES)
                raise err(f"launch description: {where}: unknown package/executable; known: {known}")
            if n.name is not None and not _NAME.match(str(n.name)):
                raise err(f"launch description: {where}: node name {n.name!r} is not a valid ROS name")
            if n.namespace is not None and not all(_NAME.match(p) for p in str(n.namespace).strip("/").split("/") if p):
                raise err(f"launch description: {where}: namespace {n.namespace!r} is not a valid ROS namespace")
            if not isinstance(n.parameters, dict):
                raise err(f"launch description: {where}: parameters must be a dict")
            spec = PARAMETERS[(n.package, n.executable)]
            for k, v in n.parameters.items():
                if k not in spec:
                    raise err(f"launch description: {n.fqn}: unknown parameter {k!r}; {n.executable} takes "
                              f"{', '.join(spec)}")
                types = spec[k][0]
                if object not in types and (not isinstance(v, types) or isinstance(v, bool) and bool not in types):
                    raise err(f"launch description: {n.fqn}: parameter {k} = {v!r} should be "
                              f"{' or '.join(t.__name__ for t in types if t is not type(None))} ({spec[k][1]})")
                if isinstance(v, float) and not math.isfinite(v):
                    raise err(f"launch description: {n.fqn}: parameter {k} = {v!r} is not finite")
            if n.fqn in seen:
                raise err(f"launch description: two nodes named {n.fqn} (nodes {seen[n.fqn]} and {i})")
            seen[n.fqn] = i
        sims = self.by_role("sim")
        if len(sims) != 1:
            raise err(f"launch description: {len(sims)} simulator nodes (grid_sim_node/sim); exactly one is needed")
        sp = sims[0].parameters
        dur = sp.get("duration", 1.0)
        if not dur > 0:
            raise err(f"launch description: {sims[0].fqn}: duration must be > 0 s, got {dur!r}")
        from grid_sim_node.plant import EXCITERS
        if sp.get("exciter", "st1a") not in EXCITERS:
            raise err(f"launch description: {sims[0].fqn}: exciter {sp['exciter']!r}; choose {', '.join(EXCITERS)}")
        if sp.get("stream_qos", "reliable") not in ms.STREAM_QOS:
            raise err(f"launch description: {sims[0].fqn}: stream_qos {sp['stream_qos']!r}; choose reliable or best_effort")
        if sp.get("mode", "lockstep") not in ("lockstep", "realtime"):
            raise err(f"launch description: {sims[0].fqn}: mode {sp['mode']!r}; choose lockstep or realtime")
        for k in ("tve_pct",):
            if k in sp and sp[k] < 0:
                raise err(f"launch description: {sims[0].fqn}: {k} must be >= 0, got {sp[k]!r}")
        for k in ("exchange_dt", "dt", "retransmit_s", "command_timeout_s", "first_step_timeout_s"):
            if sp.get(k) is not None and not sp[k] > 0:
                raise err(f"launch description: {sims[0].fqn}: {k} must be > 0, got {sp[k]!r}")
        grid = self.grid()
        gens = set(grid.controllable)
        laws = controller_names()
        from dse_node.factory import estimator_names
        models = tuple(MODELS) + tuple(m for m in estimator_names() if m not in MODELS)
        for role, label in (("dse", "estimator node (dse_node/dse)"),
                            ("controller", "controller node (lyap_controller_node/controller)")):
            have = {}
            for n in self.by_role(role):
                g = n.generator
                if g is None or not 1 <= g <= grid.n_gen:
                    raise err(f"launch description: {n.fqn}: parameter generator must be 1..{grid.n_gen} "
                              f"(the machines of the case {grid.name}), got {n.parameters.get('generator')!r}")
                if g not in gens:
                    why = "a classical machine (GENCLS)" if g in grid.classical else "a machine without an exciter record"
                    raise err(f"launch description: {n.fqn}: G{g:02d} of the case {grid.name} is {why}: it has no "
                              "excitation to estimate or control, so no estimator or controller node")
                if g in have:
                    raise err(f"launch description: G{g:02d} has two {role} nodes ({have[g]} and {n.fqn})")
                have[g] = n.fqn
                if role == "dse":
                    m = n.parameters.get("model", "sixth")
                    if m not in models:
                        raise err(f"launch description: {n.fqn}: model {m!r}; choose {', '.join(models)}")
                    if n.parameters.get("tve_pct", 0) < 0:
                        raise err(f"launch description: {n.fqn}: tve_pct must be >= 0")
                else:
                    law = n.parameters.get("controller_type", "AVR")
                    if law not in laws:
                        raise err(f"launch description: {n.fqn}: unknown controller {law!r}; known controllers: "
                                  f"{', '.join(laws)}")
            missing = [g for g in grid.controllable if g not in have]
            if missing:
                raise err(f"launch description: G{missing[0]:02d} has no {label}"
                          + (f" (nor {len(missing) - 1} more generators)" if len(missing) > 1 else ""))
        self._validate_processes(seen)
        if self.record is None or not str(self.record.path or ""):
            raise err("launch description: no record path (Record(path) or --record DIR)")
        if self.record.storage not in STORAGES:
            raise err(f"launch description: record storage {self.record.storage!r}; choose {' or '.join(STORAGES)}")
        st = self.settings
        if st.transport not in TRANSPORTS:
            raise err(f"launch description: transport {st.transport!r}; choose {' or '.join(TRANSPORTS)}")
        if st.spawn not in SPAWNS:
            raise err(f"launch description: spawn {st.spawn!r}; choose {' or '.join(SPAWNS)}")
        for k in ("connect_timeout_s", "grace_s"):
            if not getattr(st, k) > 0:
                raise err(f"launch description: settings.{k} must be > 0")
        if st.part:
            self.part_processes(st.part)
        if st.live and not (isinstance(st.live_port, int) and 0 <= st.live_port <= 65535):
            raise err(f"--live-port {st.live_port}: not a port number (0..65535)")
        if st.live and not (isinstance(st.live_every, int) and st.live_every >= 1):
            raise err(f"--live-every {st.live_every}: a whole number >= 1")
        if st.part and not st.peers:
            raise err("--part: say where the other parts run with --peers ADDR,... (every host's address)")

    # ---------------------------------------------------------------- parts (several hosts)
    def part_processes(self, part) -> list:
        """The processes of ``part`` (a tuple of names): ``sim``, ``dse``, ``ctrl`` take every process
        holding only nodes of that kind (the simulator's process for ``sim``); any other name is a
        process name.  DescriptionError (one line) for a name that selects nothing."""
        procs = self.process_list()
        role_of = {n.fqn: n.role for n in self.nodes}
        out = []
        for name in part:
            role = PART_ROLES.get(name)
            if role is not None:
                got = [p.name for p in procs if p.nodes and all(role_of.get(f) == role for f in p.nodes)]
                if not got:
                    raise DescriptionError(
                        f"--part {name}: no process of this description holds only {PART_LABELS[name]} (its "
                        f"processes: {', '.join(p.name for p in procs[:6])}{' ...' if len(procs) > 6 else ''}); "
                        "name processes instead, or use a layout that separates them (per-node, grouped)")
            elif any(p.name == name for p in procs):
                got = [name]
            else:
                raise DescriptionError(f"--part {name}: not sim, dse, ctrl or a process of this description "
                                       f"({', '.join(p.name for p in procs[:6])}{' ...' if len(procs) > 6 else ''})")
            out += [g for g in got if g not in out]
        return out

    # ---------------------------------------------------------------- as JSON (the same run on another host)
    def to_dict(self) -> dict:
        """Plain data (JSON): nodes, processes, record, settings; a Scenario parameter becomes its dict.
        ``LaunchDescription.from_dict`` gives the description back (``lyapgrid launch --file run.json``)."""
        def value(v):
            return v.to_dict() if hasattr(v, "to_dict") else v
        return {"lyapgrid_launch_description": 1,
                "nodes": [{"package": n.package, "executable": n.executable, "name": n.name, "namespace": n.namespace,
                           "parameters": {k: value(v) for k, v in n.parameters.items()}} for n in self.nodes],
                "processes": None if self.processes is None else
                [{"name": p.name, "nodes": list(p.nodes), "batch_estimators": bool(p.batch_estimators)}
                 for p in self.processes],
                "record": None if self.record is None else {"path": self.record.path, "storage": self.record.storage},
                "settings": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(self.settings).items()},
                "layout": self.layout, "separate": list(self.separate), "source": self.source}

    @classmethod
    def from_dict(cls, d: dict, where: str = "launch description") -> "LaunchDescription":
        if not isinstance(d, dict) or d.get("lyapgrid_launch_description") != 1:
            raise DescriptionError(f"{where}: not a lyapgrid launch description (JSON written by lyapgrid launch)")
        try:
            nodes = [Node(n["package"], n["executable"], n.get("name"), n.get("namespace"), dict(n.get("parameters") or {}))
                     for n in d["nodes"]]
            procs = None if d.get("processes") is None else [
                Process(p["name"], list(p["nodes"]), bool(p.get("batch_estimators", True))) for p in d["processes"]]
            rec = None if d.get("record") is None else Record(d["record"]["path"], d["record"].get("storage", "mcap"))
            known = set(Settings.__dataclass_fields__)
            st = {k: (tuple(v) if isinstance(v, list) else v) for k, v in (d.get("settings") or {}).items() if k in known}
            return cls(nodes, processes=procs, record=rec, settings=Settings(**st), layout=d.get("layout", "custom"),
                       separate=tuple(d.get("separate") or ()), source=d.get("source", ""))
        except (KeyError, TypeError) as e:
            raise DescriptionError(f"{where}: malformed launch description ({type(e).__name__}: {e})") from None

    def _validate_processes(self, names: dict):
        if self.processes is None:
            return
        err = DescriptionError
        where = {}
        pnames = set()
        for p in self.processes:
            if not isinstance(p, Process):
                raise err(f"launch description: processes must be lyapgrid.launch.Process, got {type(p).__name__}")
            if not _PROC.match(p.name) or p.name in pnames:
                raise err(f"launch description: process name {p.name!r} is " +
                          ("used twice" if p.name in pnames else "not a plain file name"))
            pnames.add(p.name)
            if not p.nodes:
                raise err(f"launch description: process {p.name} has no nodes")
            for fq in p.nodes:
                if fq not in names:
                    raise err(f"launch description: process {p.name}: no node named {fq}")
                if fq in where:
                    raise err(f"launch description: node {fq} is in two processes ({where[fq]} and {p.name})")
                where[fq] = p.name
        left = [fq for fq in names if fq not in where]
        if left:
            raise err(f"launch description: node {left[0]} is in no process"
                      + (f" (nor {len(left) - 1} more)" if len(left) > 1 else ""))


def case_grid(sim_parameters: dict):
    """GridData of a simulator's ``case`` / ``dyr`` parameters (the 68-bus system by default)."""
    from grid_sim_node.data import load_case
    from grid_sim_node.data.cases import CaseError
    try:
        return load_case(sim_parameters.get("case") or "ieee68", sim_parameters.get("dyr"))
    except CaseError as e:
        raise DescriptionError(f"launch description: case: {e}") from None


# ---------------------------------------------------------------------------- the CLI's layouts
LAYOUTS = ("per-node", "per-generator", "grouped", "compact")


def layout_processes(nodes: list, layout: str, separate=()) -> list:
    """The process grouping of ``lyapgrid launch --layout`` (``separate``: node ids such as
    ``ctrl:7`` in processes of their own)."""
    def nid(n):
        return "sim" if n.role == "sim" else f"{'ctrl' if n.role == 'controller' else 'dse'}:{n.generator}"
    sep = set(separate)
    bad = [s for s in sep if s not in {nid(n) for n in nodes} or s == "sim"]
    if bad:
        raise DescriptionError(f"--separate {bad[0]}: not a node id (dse:N or ctrl:N, N a generator with nodes)")
    sim = [n for n in nodes if n.role == "sim"]
    gens = sorted({n.generator for n in nodes if n.role != "sim"})
    by = {nid(n): n for n in nodes}
    procs = [Process("sim", [n.fqn for n in sim])]
    sep_procs = [Process(s.replace(":", ""), [by[s].fqn]) for s in sorted(sep)]
    if layout == "per-node":
        for role in ("dse", "ctrl"):
            procs += [Process(f"{role}{g:02d}", [by[f"{role}:{g}"].fqn]) for g in gens if f"{role}:{g}" in by]
        return procs
    if layout == "per-generator":
        for g in gens:
            ids = [i for i in (f"dse:{g}", f"ctrl:{g}") if i in by and i not in sep]
            if ids:
                procs.append(Process(f"gen{g:02d}", [by[i].fqn for i in ids]))
        return procs + sep_procs
    if layout == "grouped":
        for role in ("dse", "ctrl"):
            ids = [f"{role}:{g}" for g in gens if f"{role}:{g}" in by and f"{role}:{g}" not in sep]
            if ids:
                procs.append(Process(f"{role}_group", [by[i].fqn for i in ids]))
        return procs + sep_procs
    if layout == "compact":            # the simulator, and every DSE and controller node in one process
        ids = [f"{role}:{g}" for role in ("dse", "ctrl") for g in gens if f"{role}:{g}" in by and f"{role}:{g}" not in sep]
        if ids:
            procs.append(Process("nodes", [by[i].fqn for i in ids]))
        return procs + sep_procs
    raise DescriptionError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
