"""``lyapgrid launch``'s options as one dataclass, and the launch description they stand for."""
from __future__ import annotations

from dataclasses import dataclass, field

from .description import CTRL, DSE, SIM, LaunchDescription, Node, Record, Settings, layout_processes


@dataclass
class LaunchOptions:
    scenario: object                 # Scenario (or a shipped name / TOML path)
    duration: float
    controllers: list                # one law name per machine of the case (16 for the 68-bus system)
    record: str
    case: str = "ieee68"             # the grid (grid_sim_node.data.load_case): shipped name, FILE.raw or JSON
    dyr: str | None = None           # the PSS/E dynamics file of a FILE.raw case
    seed: int = 0
    tve_pct: float = 0.1
    exchange_dt: float = 0.01
    plant: dict = field(default_factory=lambda: {"dt": 0.005, "exciter": "st1a", "governors": True})
    mode: str = "lockstep"
    states: str = "estimated"        # estimated (UKF in each DSE node) or true (DSE nodes relay true states)
    layout: str = "per-node"
    separate: tuple = ()             # node ids ('ctrl:7') to run in a process of their own
    storage: str = "mcap"
    transport: str = "udp"           # udp (FASTDDS_BUILTIN_TRANSPORTS=UDPv4) or default (SHM + UDP)
    command_timeout_s: float | None = None
    retransmit_s: float = 0.25
    first_step_timeout_s: float = 10.0  # step 0 waits at least this long (links between nodes still matching)
    connect_timeout_s: float = 60.0
    grace_s: float = 3.0
    wall_timeout_s: float | None = None
    domain_id: int | None = None
    model: str = ""
    overwrite: bool = False
    quiet: bool = False
    stop_on_loss_of_sync: bool = True
    spawn: str = "fork"              # fork: children forked by a zygote that imported everything once; exec
    dse_batch: bool = True           # batch the UKF updates of the DSE nodes sharing a process (dse_node.group)
    progress: bool = False           # a progress bar on stderr
    part: tuple = ()                 # several hosts: the processes this host runs (sim, dse, ctrl or process names)
    peers: tuple = ()                # several hosts: every host's IPv4 address (unicast discovery, no multicast)
    interface: str | None = None     # this host's address (default: the peer address that is local)
    netns: bool = False              # the parts in three network namespaces of this host (lyapgrid.launch.netns)
    links: tuple = ()                # --netns: "FROM:TO:delay=S,jitter=S,loss=P" per impaired direction
    stream_qos: str = "reliable"     # the per-generator streams: reliable or best_effort
    live: bool = False               # a Foxglove WebSocket with the run's signals (lyapgrid.launch.live)
    live_host: str = "127.0.0.1"
    live_port: int = 8765
    live_every: int = 1


def description_from_options(o: LaunchOptions) -> LaunchDescription:
    """The launch description of the CLI's options: 1 simulator, and one DSE and one controller node
    per controllable machine of the case (16 + 16 on the 68-bus system) with their default names,
    grouped by ``layout``."""
    from .description import DescriptionError, case_grid
    if o.states not in ("true", "estimated"):
        raise DescriptionError(f"unknown states {o.states!r}; choose true or estimated")
    case = {"case": str(o.case or "ieee68"), **({"dyr": str(o.dyr)} if o.dyr else {})}
    grid = case_grid(case)
    if len(o.controllers) != grid.n_gen:
        raise DescriptionError(f"{len(o.controllers)} controllers given; the case {grid.name} has {grid.n_gen} "
                               "machines (one name each)")
    plant = {"dt": 0.005, "exciter": "st1a", "governors": True, **(o.plant or {})}
    sim = Node(*SIM, parameters=dict(**({} if case == {"case": "ieee68"} else case),
        scenario=o.scenario, duration=float(o.duration), seed=int(o.seed), tve_pct=float(o.tve_pct),
        exchange_dt=float(o.exchange_dt), dt=float(plant["dt"]), exciter=str(plant["exciter"]),
        governors=bool(plant["governors"]), mode=o.mode, command_timeout_s=o.command_timeout_s,
        retransmit_s=float(o.retransmit_s), first_step_timeout_s=float(o.first_step_timeout_s),
        stop_on_loss_of_sync=bool(o.stop_on_loss_of_sync), stream_qos=str(o.stream_qos)))
    model = "true" if o.states == "true" else (o.model or "sixth")
    nodes = [sim]
    for g in grid.controllable:
        nodes.append(Node(*DSE, parameters={"generator": g, "model": model, "tve_pct": float(o.tve_pct)}))
    for g in grid.controllable:
        nodes.append(Node(*CTRL, parameters={"generator": g, "controller_type": o.controllers[g - 1]}))
    procs = layout_processes(nodes, o.layout, o.separate)
    for p in procs:
        p.batch_estimators = bool(o.dse_batch)
    return LaunchDescription(
        nodes, processes=procs, record=Record(o.record, o.storage), layout=o.layout, separate=tuple(o.separate),
        settings=Settings(transport=o.transport, domain_id=o.domain_id, spawn=o.spawn,
                          connect_timeout_s=o.connect_timeout_s, grace_s=o.grace_s, wall_timeout_s=o.wall_timeout_s,
                          overwrite=o.overwrite, quiet=o.quiet, progress=o.progress, part=tuple(o.part),
                          peers=tuple(o.peers), interface=o.interface, netns=bool(o.netns),
                          links=tuple(o.links), live=bool(o.live), live_host=o.live_host, live_port=int(o.live_port),
                          live_every=int(o.live_every)))
