"""One run of a launch description: check it, write the run folder, start the processes, record,
shut down, summarize.

Phases of :meth:`Launch.run` (each a method):

1. ``resolve``  every check that can fail before anything is written (the description, the scenario,
   the laws against each generator's context, the run folder, the ROS domain): a :class:`LaunchError`
   here leaves no folder behind;
2. ``prepare``  the run folder: ``config/run_config.json``, ``config/gNN.json``, one process
   manifest per process (``config/processes/NAME.json``, what ``ros_runtime.host`` runs) and
   ``config/launch.json`` (the resolved description);
3. ``start``    the janitor (:mod:`.janitor`), the launcher's own ROS node with the recorder, the
   child processes, ``graph.json``;
4. ``wait_connected`` until every node and link of the graph is matched;
5. ``run_loop`` start, watch (hooks, children, progress, timeouts) until the simulator finishes;
6. ``finish``   stop the children, close the bag with the status, shut ROS down, clean /dev/shm,
   write ``launch_summary.json``.

Status: ``ok``; ``degraded`` (the run completed but a node process died during it; the reasons in
``degraded``); ``interrupted`` (SIGINT) / ``terminated`` (SIGTERM); ``wall timeout``;
``simulator exited (RC) before finishing``; ``error: ...``.

**Several hosts** (``settings.part`` / ``peers``): each host runs the processes of its part with a
Fast DDS profile of unicast peers (:mod:`.dds`).  The part with the simulator *leads*: it publishes
the run metadata, waits for the whole graph, starts and stops the run (``stop`` on ``/run/control``
at its end) and records the foreign topics.  Any other part *follows*: it waits for the leader's
``/run/metadata``, checks that its own description gives the same run (scenario, laws, seed, layout,
each generator's context, ...), takes the leader's run id, starts its processes and ends with the
leader's ``finished`` event or ``stop`` (or when the leader has left the graph).  A part keeps its
bag parts (``RUN/parts``); ``lyapgrid bag merge`` makes one bag of the hosts' folders.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import msgs_schema as ms
from lyapgrid import code_version

from lyapgrid.bag_parts import LAUNCHER_PART, merge, parts_dir

from . import domain as D
from . import procs as P
from .description import DescriptionError, LaunchDescription, Settings
from .options import LaunchOptions, description_from_options
from .runs import current_pointer, new_run_id, proc_start_time

# a DSE process's batch flushes a step that has not completed when none of its frames came for
# this long (dse_node.node.BatchHost).  Lock-step: only a guard (a newer step's frame flushes too,
# and the simulator retransmits); real time: a lost or late frame does not hold the others back.
DSE_BATCH_TIMEOUT_S = {"lockstep": 0.05, "realtime": 0.003}
COMMAND_TIMEOUT_S = {"lockstep": 1.0, "realtime": 0.2}
STATUS_BY_SIGNAL = {signal.SIGINT: "interrupted", signal.SIGTERM: "terminated"}


class LaunchError(RuntimeError):
    """A launch that cannot start or went wrong; one-line reason."""


class Launch:
    """``Launch(description_or_options, hooks=[(step, fn(launch)), ...]).run() -> summary dict``."""

    def __init__(self, what, hooks=()):
        self.o = what if isinstance(what, LaunchOptions) else None
        self._what = what
        self.desc: LaunchDescription | None = what if isinstance(what, LaunchDescription) else None
        self.hooks = sorted(hooks, key=lambda h: h[0])
        self.procs: dict = {}
        self.zygote = self.janitor = self.node = self.recorder = self.domain = None
        self.exit_codes: dict = {}
        self.degraded: list = []
        self.shm_used: set = set()              # Fast DDS shm files the run's processes were seen to map
        self.timings: dict = {}
        self.run_id = new_run_id()
        self.run_dir = None
        self.local: list | None = None          # names of the processes this host runs (None: not resolved yet)
        self.leads = True                       # this host runs the simulator (and so leads the run)
        self.profile = None                     # the Fast DDS profile of a run over several hosts
        self.own_address = None
        self.live = None                        # the Foxglove bridge (--live)

    @property
    def settings(self) -> Settings:
        return self.desc.settings

    def log(self, msg):
        if not self.settings.quiet:
            print(f"[launch] {msg}", file=sys.stderr, flush=True)

    # ================================================================ 1. resolve (nothing on disk)
    def resolve(self):
        from grid_sim_node.node import build_simulation
        from grid_sim_node.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
        from lyap_controller_node.registry import UnknownControllerError, make_law
        from grid_sim_node.data.psse import CaseError
        from lyapgrid.closed_loop import local_contexts
        try:
            if self.desc is None:
                self.desc = description_from_options(self._what)
            d = self.desc
            d.validate()
            self.run_dir = Path(d.record.path).resolve()
            if self.run_dir.exists() and not self.run_dir.is_dir():
                raise LaunchError(f"--record {self.run_dir}: exists and is not a folder")
            if self.run_dir.exists() and any(self.run_dir.iterdir()) and not self.settings.overwrite:
                raise LaunchError(f"{self.run_dir} exists and is not empty (choose another --record or --overwrite)")
            sp = dict(d.sim.parameters)
            grid = d.grid()
            gens = list(grid.controllable)
            sc = sp.get("scenario", "fault54")
            if isinstance(sc, str):
                sc = load_scenario(sc, grid)
            elif isinstance(sc, dict):
                sc = parse_scenario(sc, name=sc.get("name", "scenario"), grid=grid)
            elif not isinstance(sc, Scenario):
                raise LaunchError(f"{d.sim.fqn}: scenario must be a name, a TOML file or a dict")
            sc = sc.with_fault_timing(sp.get("fault_start"), sp.get("fault_duration"))
            self.scenario = sc
            mode = sp.get("mode", "lockstep")
            timeout = sp.get("command_timeout_s") or COMMAND_TIMEOUT_S[mode]
            relay = d.relay_generators()
            est = [g for g in gens if g not in relay]
            by_gen = {n.generator: n for n in d.by_role("controller")}
            self.cfg = dict(
                case=str(sp.get("case", "ieee68")), dyr=sp.get("dyr"), case_name=grid.name,
                n_gen=grid.n_gen, n_bus=grid.n_bus, generators=gens,
                uncontrolled_machines=list(grid.uncontrolled),
                scenario=sc.to_dict(), duration=float(sp.get("duration", 1.0)),
                exchange_dt=float(sp.get("exchange_dt", 0.01)), tve_pct=float(sp.get("tve_pct", 0.1)),
                seed=int(sp.get("seed", 0)),
                plant={"dt": float(sp.get("dt", 0.005)), "exciter": str(sp.get("exciter", "st1a")),
                       "governors": bool(sp.get("governors", True))},
                mode=mode, command_timeout_s=float(timeout), retransmit_s=float(sp.get("retransmit_s", 0.25)),
                first_step_timeout_s=float(sp.get("first_step_timeout_s", 10.0)),
                deadline_frac=float(sp.get("deadline_frac", 0.9)),
                realtime_handshake=bool(sp.get("realtime_handshake", True)), states=d.states(), true_state_gens=relay,
                expected_subscribers={"pmu": [0 if g in relay else 1 for g in gens],
                                      "true_state": [1] * len(gens)},
                expected_pmu_subscribers=0 if not est else 1, output_dir=str(self.run_dir),
                # one law per machine (the in-process loop's list): AVR for the machines without nodes
                controllers=[by_gen[g].parameters.get("controller_type", "AVR") if g in by_gen else "AVR"
                             for g in range(1, grid.n_gen + 1)],
                dse_models=[d.node_of("dse", g).parameters.get("model", "sixth") for g in gens],
                model=self._common_model(), dse_batch=any(p.batch_estimators for p in d.process_list()),
                dse_batch_timeout_s=DSE_BATCH_TIMEOUT_S[mode],
                stop_on_loss_of_sync=bool(sp.get("stop_on_loss_of_sync", True)), run_id=self.run_id,
                stream_qos=str(sp.get("stream_qos", "reliable")))
            sim = build_simulation(dict(self.cfg))
            self.cfg["plant_state_rows"] = list(sim.plant.state_rows)
            self.bus_numbers = [int(b) for b in sim.grid.bus_numbers]
            self.gen_bus = [int(b) for b in sim.grid.gen_bus]
            self.H = [float(h) for h in sim.plant.p.H]
            self.contexts = [c for c in local_contexts(sim) if c.gen in by_gen]
            for ctx in self.contexts:
                make_law(self.cfg["controllers"][ctx.gen - 1], ctx)   # a law that cannot build fails here
            unc = self.cfg["uncontrolled_machines"]
            if unc:
                self.log(f"case {grid.name}: {len(unc)} machines without excitation to control "
                         f"({', '.join(f'G{g:02d}' for g in unc[:6])}{' ...' if len(unc) > 6 else ''}: classical or "
                         "without an exciter record) run on their AVR, with no estimator or controller node")
            self._resolve_hosts()
            self.domain = D.DomainLock(self.settings.domain_id, {"run_id": self.run_id, "run_dir": str(self.run_dir),
                                                                  "transport": self.settings.transport})
        except (DescriptionError, D.DomainError, ScenarioError, UnknownControllerError, FileNotFoundError,
                CaseError) as e:
            raise LaunchError(e.args[0] if e.args else str(e)) from None

    def _resolve_hosts(self):
        """Which processes run here, who leads, this host's address among the peers."""
        from .dds import PeerError, own_address
        st, d = self.settings, self.desc
        allp = [p.name for p in d.process_list()]
        self.local = d.part_processes(st.part) if st.part else allp
        sim_proc = next(p.name for p in d.process_list() if d.sim.fqn in p.nodes)
        self.leads = sim_proc in self.local
        if st.peers:
            try:
                self.own_address = own_address(st.peers, st.interface)
            except PeerError as e:
                raise LaunchError(str(e)) from None
        if st.part and st.domain_id is None:
            raise LaunchError("--part: every host of a run must use the same ROS domain: give --domain-id N")
        if st.netns:
            raise LaunchError("--netns is run by lyapgrid.launch.netns (Launch.run delegates to it)")
        if st.live and not self.leads:
            raise LaunchError("--live: serve it from the leading host (the part with the simulator)")

    @property
    def whole_graph_here(self) -> bool:
        return self.local is not None and len(self.local) == len(self.desc.process_list())

    def contexts_digest(self) -> str:
        """sha256 of every generator's context record: two hosts of one run must compute the same."""
        import hashlib
        return hashlib.sha256(json.dumps([ms.context_record(c) for c in self.contexts], sort_keys=True)
                              .encode()).hexdigest()

    def _common_model(self) -> str:
        models = {n.parameters.get("model", "sixth") for n in self.desc.by_role("dse")}
        if models == {"true"}:
            return "true"
        models.discard("true")
        return models.pop() if len(models) == 1 else "mixed"

    # ================================================================ 2. prepare (the run folder)
    def prepare(self):
        import shutil
        rd = self.run_dir
        if rd.exists() and any(rd.iterdir()):
            shutil.rmtree(rd)                                      # --overwrite (checked in resolve)
        (rd / "config" / "processes").mkdir(parents=True, exist_ok=True)
        (rd / "logs").mkdir(exist_ok=True)
        (rd / "config" / "run_config.json").write_text(json.dumps(self.cfg, indent=1))
        for ctx in self.contexts:
            (rd / "config" / f"g{ctx.gen:02d}.json").write_text(json.dumps(ms.context_record(ctx)))
        (rd / "config" / "description.json").write_text(json.dumps(self.desc.to_dict(), indent=1, default=str))
        if self.settings.peers:
            from .dds import write_profile
            # every process of the graph may share one host: the discovery ports of that many participants
            n_part = len(self.desc.process_list()) + 8
            self.profile = write_profile(rd / "config" / "fastdds.xml", self.own_address, self.settings.peers, n_part)
        self.all_processes = {p.name: list(p.nodes) for p in self.desc.process_list()}
        self.manifests = {}
        if self.leads:
            self.write_manifests()

    def write_manifests(self):
        """One manifest per process this host runs (the followers once they know the leader's run id)."""
        rd = self.run_dir
        by_fqn = {n.fqn: n for n in self.desc.nodes}
        for proc in self.desc.process_list():
            if proc.name not in self.local:
                continue
            nodes = [by_fqn[f] for f in proc.nodes]
            n_est = sum(1 for n in nodes if n.role == "dse" and n.parameters.get("model", "sixth") != "true")
            group = proc.name if proc.batch_estimators and n_est >= 2 else ""
            entries = [{"package": n.package, "executable": n.executable, "name": n.fqn.rsplit("/", 1)[1],
                        "namespace": n.fqn.rsplit("/", 1)[0] or "/", "parameters": self.node_parameters(n, group)}
                       for n in nodes]
            path = rd / "config" / "processes" / f"{proc.name}.json"
            rec = {"path": str(parts_dir(rd) / proc.name), "storage": self.desc.record.storage}
            path.write_text(json.dumps({"process": proc.name, "run_id": self.run_id, "nodes": entries,
                                        "record": rec}, indent=1))
            self.manifests[proc.name] = (path, [n.fqn for n in nodes])
        (rd / "config" / "launch.json").write_text(json.dumps({
            "run_id": self.run_id, "layout": self.desc.layout, "source": self.desc.source,
            "processes": {name: fqns for name, (_, fqns) in self.manifests.items()},
            "record": {"path": str(rd), "storage": self.desc.record.storage},
            "settings": vars(self.settings), "part": list(self.local), "leads": self.leads,
            "own_address": self.own_address}, indent=1, default=str))

    def node_parameters(self, n, batch_group: str) -> dict:
        """A node's parameters as its process manifest gives them (what only the launcher knows added)."""
        cfg, rd = self.cfg, self.run_dir
        if n.role == "sim":
            return {"run_config": str(rd / "config" / "run_config.json"), "run_id": self.run_id}
        g = n.generator
        base = {"generator": g, "context_file": str(rd / "config" / f"g{g:02d}.json"), "run_id": self.run_id,
                "stream_qos": cfg["stream_qos"]}
        if n.role == "dse":
            model = n.parameters.get("model", "sixth")
            return {**base, "model": model, "tve_pct": float(n.parameters.get("tve_pct", cfg["tve_pct"])),
                    "batch_group": batch_group if model != "true" else "",
                    "batch_timeout_s": float(cfg["dse_batch_timeout_s"])}
        return {**base, "controller_type": n.parameters.get("controller_type", "AVR")}

    def env(self) -> dict:
        from .dds import PROFILE_ENV, PROFILE_UNSET, profile_env
        e = dict(os.environ)
        e.update(ROS_DOMAIN_ID=str(self.domain.id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                 ROS_HOME=str(self.run_dir / "ros_home"), ROS_LOG_DIR=str(self.run_dir / "ros_home" / "log"),
                 OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1",
                 PYTHONPATH=os.pathsep.join([str(P.REPO)] + ([e["PYTHONPATH"]] if e.get("PYTHONPATH") else [])))
        e.pop("ROS_LOCALHOST_ONLY", None)
        for k in PROFILE_ENV:                    # a profile of an earlier run in this process is not this run's
            e.pop(k, None)
        if self.profile is not None:             # several hosts: the peers profile decides, nothing else
            for k in PROFILE_UNSET:
                e.pop(k, None)
            e.update(profile_env(self.profile))
        elif self.settings.transport == "udp":
            e["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
        return e

    def network(self) -> dict:
        """How the graph's participants find each other (metadata, graph.json)."""
        if self.profile is None:
            return {"discovery": "localhost", "transport": self.settings.transport}
        return {"discovery": "unicast peers", "peers": list(self.settings.peers), "transport": "udp (profile)",
                "multicast": False}

    def metadata(self) -> dict:
        c, d = self.cfg, self.desc
        models = c["dse_models"]
        dse_model = ("true-state relay" if c["states"] == "true" else
                     models[0] if len(set(models)) == 1 else "mixed")
        return {"kind": "run_metadata", "v": ms.JSON_VERSION, "step": 0, "t": 0.0,
                "scenario": c["scenario"], "controllers": list(c["controllers"]), "seed": c["seed"],
                "tve_pct": c["tve_pct"], "exchange_dt": c["exchange_dt"], "duration": c["duration"], "plant": c["plant"],
                "mode": c["mode"], "states": c["states"], "dse_model": dse_model,
                "layout": d.layout, "separate": list(d.separate), "dse_batch": bool(c["dse_batch"]),
                "transport": self.settings.transport, "command_timeout_s": c["command_timeout_s"],
                "code_version": code_version(), "layout_versions": ms.LAYOUT_VERSIONS, "json_version": ms.JSON_VERSION,
                "schema_labels": {k: s.label for k, s in ms.SCHEMAS.items()},
                "bus_numbers": self.bus_numbers, "gen_bus": self.gen_bus, "H_system_base": self.H,
                "n_steps": int(round(c["duration"] / c["exchange_dt"])), "plant_state_rows": list(c["plant_state_rows"]),
                "law_codes": list(ms.law_codes()), "modes": list(ms.MODES), "domain_id": self.domain.id,
                "started_unix": time.time(), "run_id": self.run_id, "storage": d.record.storage,
                "dse_models": list(models), "processes": dict(self.all_processes),
                "launch_file": d.source, "network": self.network(), "contexts_sha256": self.contexts_digest(),
                "stream_qos": c["stream_qos"], "case": c["case_name"],
                "case_files": {"case": c["case"], "dyr": c["dyr"]}, "n_gen": c["n_gen"], "n_bus": c["n_bus"],
                "generators": list(c["generators"]), "uncontrolled_machines": list(c["uncontrolled_machines"])}

    # ================================================================ 3. start
    def _start_janitor(self, env):
        try:
            self.janitor = subprocess.Popen([sys.executable, "-m", "lyapgrid.launch.janitor", str(self.run_dir),
                                             str(current_pointer())], env=env, cwd=str(P.REPO), stdin=subprocess.PIPE,
                                            stdout=subprocess.PIPE, stderr=open(self.run_dir / "logs" / "janitor.log", "w"),
                                            text=True, start_new_session=True)
            line = self.janitor.stdout.readline()          # its /dev/shm snapshot is taken before any ROS process
            if "ready" not in line:
                raise OSError(f"janitor said {line!r}")
        except OSError as e:
            self.log(f"no janitor ({e}): a SIGKILL of this launcher would leave shared-memory files")
            self.janitor = None

    def _tell_janitor(self, **msg):
        if self.janitor is not None:
            try:
                self.janitor.stdin.write(json.dumps(msg) + "\n")
                self.janitor.stdin.flush()
            except (OSError, ValueError):
                pass

    def start(self, env):
        import rclpy
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import String

        from lyapgrid.bag_writer import BagWriter
        from ros_runtime import make_executor

        from .recorder import Recorder
        from .dds import PROFILE_ENV, PROFILE_UNSET
        for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_HOME", "ROS_LOG_DIR") + PROFILE_UNSET + PROFILE_ENV:
            if k in env:                          # this process's own participant sees what the children see
                os.environ[k] = env[k]
            else:
                os.environ.pop(k, None)
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        self.context = rclpy.Context()
        # args: not sys.argv, whose launch arguments (NAME:=VALUE) rcl would take for remapping rules
        rclpy.init(args=[sys.argv[0]], context=self.context, domain_id=self.domain.id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.executor = make_executor(self.context)
        ns, name = ms.RECORDER_NODE if self.leads else ("/run", self.follower_node_name())
        self.node = Node(name, namespace=ns, context=self.context)
        self.executor.add_node(self.node)
        meta = self.metadata()
        self.meta_json = json.dumps(meta) if self.leads else None
        from ros_runtime.recording import RecordingPublisher
        sink = BagWriter(parts_dir(self.run_dir) / LAUNCHER_PART, self.desc.record.storage)
        sink.custom["lyapgrid.part"] = self.part_info()          # at every checkpoint: a killed host's parts merge
        if self.leads:
            sink.custom["lyapgrid.metadata"] = self.meta_json
            sink.custom["lyapgrid.run_id"] = self.run_id
        self.recorder = rec = Recorder(self.node, sink)
        rec.watch(ms.EVENTS_TOPIC, ms.STRING_TYPE)              # the node processes record these
        if self.leads:
            rec.watch(ms.STEP_STATS_TOPIC, ms.ARRAY_TYPE)
            rec.add("/rosout", "rcl_interfaces/msg/Log")        # foreign topics: recorded once, by the leader
            rec.add("/parameter_events", "rcl_interfaces/msg/ParameterEvent")
        else:                                                   # a follower: the leader's metadata and stop
            rec.watch(ms.RUN_METADATA_TOPIC, ms.STRING_TYPE)
            rec.watch(ms.RUN_CONTROL_TOPIC, ms.STRING_TYPE)

        def pub(topic, qos):
            return RecordingPublisher(self.node.create_publisher(String, topic, qos), rec, topic, ms.STRING_TYPE)
        self.events_pub = pub(ms.EVENTS_TOPIC, ms.qos_events())
        self.t_spawn = time.perf_counter()
        if not self.leads:                        # children once the leader's run id is known (wait_connected)
            self._env = env
            return
        self.ctl_pub = pub(ms.RUN_CONTROL_TOPIC, ms.qos_latched())
        self.meta_pub = pub(ms.RUN_METADATA_TOPIC, ms.qos_latched())
        self.meta_pub.publish(String(data=self.meta_json))
        if self.settings.live:
            self.start_live(meta)
        self.start_children(env)
        self.write_graph()

    def start_live(self, meta):
        from .live import LiveBridge
        st = self.settings
        try:
            self.live = LiveBridge(self.node, meta, host=st.live_host, port=st.live_port, every=st.live_every)
        except Exception as e:                    # a taken port, a bad address: say so before anything runs
            raise LaunchError(f"--live: cannot serve on {st.live_host}:{st.live_port} ({e})") from None
        self.log(f"live: Foxglove WebSocket at {self.live.url} (channels {', '.join(self.live.info()['channels'])})")

    def part_info(self) -> str:
        return json.dumps({"processes": self.local, "leads": self.leads, "address": self.own_address})

    def follower_node_name(self) -> str:
        import re
        return "part_" + re.sub(r"[^A-Za-z0-9_]", "_", "_".join(self.settings.part or self.local))[:60]

    def start_children(self, env):
        logs = self.run_dir / "logs"
        if self.settings.spawn == "fork":
            from .zygote import SpawnError, Zygote
            self.zygote = Zygote(env, logs)
            self._tell_janitor(pids=[self.zygote.proc.pid])
            try:
                for name, (manifest, _) in self.manifests.items():
                    self.procs[name] = self.zygote.spawn(name, manifest, logs / f"{name}.log")
                    self._tell_janitor(pids=[self.procs[name].pid])
            except SpawnError as e:
                raise LaunchError(str(e)) from None
            return
        for name, (manifest, _) in self.manifests.items():
            self.procs[name] = P.spawn_exec(name, manifest, logs / f"{name}.log", env)
            self._tell_janitor(pids=[self.procs[name].pid])

    def write_graph(self):
        d = self.desc
        graph = {"domain_id": self.domain.id, "run_id": self.run_id, "run_dir": str(self.run_dir),
                 "launcher_pid": os.getpid(), "launcher_start_time": proc_start_time(),
                 "transport": self.settings.transport, "discovery_range": "LOCALHOST", "mode": self.cfg["mode"],
                 "layout": d.layout, "controllers": list(self.cfg["controllers"]),
                 "case": self.cfg["case_name"], "generators": list(self.cfg["generators"]),
                 "controller_nodes": [d.node_of("controller", g).fqn for g in self.cfg["generators"]],
                 "processes": {n: {"pid": p.pid, "manifest": self.manifests[n][0].name, "nodes": self.manifests[n][1]}
                               for n, p in self.procs.items()},
                 "zygote_pid": self.zygote.proc.pid if self.zygote is not None else None,
                 "janitor_pid": self.janitor.pid if self.janitor is not None else None,
                 "network": self.network(), "part": list(self.local), "leads": self.leads,
                 "dds_profile": str(self.profile) if self.profile is not None else None,
                 "live": self.live.info() if self.live is not None else None}
        (self.run_dir / "graph.json").write_text(json.dumps(graph, indent=1))
        cur = current_pointer()
        cur.parent.mkdir(parents=True, exist_ok=True)
        cur.write_text(str(self.run_dir / "graph.json"))

    # ================================================================ 4. wait for the graph
    def expected_nodes(self) -> set:
        return {n.fqn for n in self.desc.nodes}

    def graph_connected(self):
        nd = self.node
        have = {(ns.rstrip("/") + "/" + n) for n, ns in nd.get_node_names_and_namespaces()}
        if not self.expected_nodes() <= have:
            miss = sorted(self.expected_nodes() - have)
            return False, f"{len(miss)} nodes not yet seen ({', '.join(miss[:4])})"
        relay = set(self.cfg["true_state_gens"])
        for g in self.cfg["generators"]:
            need = [(ms.pmu_topic(g), 1, 0 if g in relay else 1), (ms.estimate_topic(g), 1, 1),
                    (ms.excitation_topic(g), 1, 1)]
            if g in relay:
                need.append((ms.true_state_topic(g), 1, 1))
            for topic, npub, nsub in need:
                if nd.count_publishers(topic) < npub or nd.count_subscribers(topic) < nsub:
                    return False, f"{topic} not connected"
        return True, "connected"

    # the fields a follower's own description must give as the leader's did (the same run)
    SAME_RUN = ("scenario", "controllers", "seed", "tve_pct", "exchange_dt", "duration", "plant", "mode", "states",
                "dse_models", "layout", "processes", "command_timeout_s", "dse_batch", "layout_versions",
                "json_version", "law_codes", "n_steps", "contexts_sha256", "stream_qos", "case", "n_gen",
                "generators")

    def follow_connect(self):
        """A follower: the leader's metadata (its run id), the same run checked, then this host's processes."""
        deadline = time.monotonic() + self.settings.connect_timeout_s
        self.log(f"domain {self.domain.id}: part {','.join(self.local)} waits for the leading host's /run/metadata "
                 f"(peers {','.join(self.settings.peers)})")
        rec = self.recorder
        while rec.metadata is None:
            self.spin(0.05)
            if time.monotonic() > deadline:
                raise LaunchError(f"no run metadata from the leading host (the part with the simulator) after "
                                  f"{self.settings.connect_timeout_s} s in ROS domain {self.domain.id}: is it "
                                  f"running, with the same --domain-id and --peers {','.join(self.settings.peers)}?")
        theirs = rec.metadata
        mine = self.metadata()
        for k in self.SAME_RUN:
            if theirs.get(k) != mine.get(k):
                a, b = json.dumps(theirs.get(k), default=str), json.dumps(mine.get(k), default=str)
                raise LaunchError(f"part {','.join(self.local)}: not the leading host's run: {k} is "
                                  f"{a[:80]}{'...' if len(a) > 80 else ''} there and {b[:80]}{'...' if len(b) > 80 else ''} "
                                  "here (run every part with the same options, or --file RUN/config/description.json)")
        if theirs.get("code_version") != mine.get("code_version"):
            self.log(f"note: the leading host runs code {theirs.get('code_version')}, this host {mine.get('code_version')}")
        self.run_id = theirs["run_id"]
        self.meta_json = json.dumps(theirs)
        self.recorder.sink.custom.update({"lyapgrid.metadata": self.meta_json, "lyapgrid.run_id": self.run_id})
        self.domain.set_info({"run_id": self.run_id, "run_dir": str(self.run_dir), "transport": self.settings.transport})
        self.write_manifests()
        self.start_children(self._env)
        self.write_graph()
        mine_nodes = {f for n in self.local for f in self.all_processes[n]}
        while True:
            self.spin(0.05)
            have = {(ns.rstrip("/") + "/" + n) for n, ns in self.node.get_node_names_and_namespaces()}
            if mine_nodes <= have:
                break
            dead = {n: p.poll() for n, p in self.procs.items() if p.poll() is not None}
            if dead:
                raise LaunchError(f"process(es) exited before their nodes came up: {dead} (see {self.run_dir}/logs)")
            if time.monotonic() > deadline:
                miss = sorted(mine_nodes - have)
                raise LaunchError(f"{len(miss)} nodes of this part not up after {self.settings.connect_timeout_s} s "
                                  f"({', '.join(miss[:4])})")
        self.timings["startup_s"] = time.perf_counter() - self.t_spawn
        self.sample_shm()
        self.log(f"run {self.run_id}: {len(self.procs)} processes of part {','.join(self.local)} up in "
                 f"{self.timings['startup_s']:.1f} s; following the leading host")

    def wait_connected(self):
        if not self.leads:
            return self.follow_connect()
        self.log(f"domain {self.domain.id}, run {self.run_id}: {len(self.procs)} processes ({self.desc.layout}), "
                 "waiting for the graph")
        deadline = time.monotonic() + self.settings.connect_timeout_s
        while True:
            self.spin(0.05)
            ok, why = self.graph_connected()
            if ok:
                break
            dead = {n: p.poll() for n, p in self.procs.items() if p.poll() is not None}
            if dead:
                raise LaunchError(f"process(es) exited before the graph connected: {dead} (see {self.run_dir}/logs)")
            if time.monotonic() > deadline:
                hint = "" if self.whole_graph_here else (
                    f" (this host runs {', '.join(self.local)}; are the other parts running, with --domain-id "
                    f"{self.domain.id} and --peers {','.join(self.settings.peers)}?)")
                raise LaunchError(f"graph not connected after {self.settings.connect_timeout_s} s: {why}{hint}")
        self.timings["startup_s"] = time.perf_counter() - self.t_spawn
        self.sample_shm()
        self.recorder.discover()
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            self.spin(0.05)

    # ================================================================ 5. run
    def spin(self, dt=0.05):
        self.executor.spin_once(timeout_sec=dt)

    def control(self, command: str, **kw):
        self.ctl_pub.publish(ms.encode_json("run_control", max(self.recorder.last_step, 0), self.recorder.last_t,
                                            command=command, run_id=self.run_id, **kw))

    def pause(self):
        self.control("pause")

    def resume(self):
        self.control("resume")

    def event(self, kind, **kw):
        """A launcher event on /grid/events, stamped with the last step and simulated time the recorder saw."""
        self.events_pub.publish(ms.encode_json(kind, max(self.recorder.last_step, 0), self.recorder.last_t,
                                               node="/run/launcher", **kw))

    def child_of(self, node_id: str):
        """(process name, process) running node ``node_id``: 'ctrl:7', 'dse:3', 'sim' or a node name."""
        fq = node_id
        if not node_id.startswith("/"):
            role, _, g = node_id.partition(":")
            role = {"ctrl": "controller"}.get(role, role)
            fq = (self.desc.sim if role == "sim" else self.desc.node_of(role, int(g))).fqn
        for name, (_, fqns) in self.manifests.items():
            if fq in fqns:
                return name, self.procs[name]
        raise LaunchError(f"no process runs {node_id}")

    LEADER_GONE_S = 10.0        # a follower ends when the leader's node has been gone this long

    def follow_loop(self) -> str:
        """A follower: watch this host's processes until the leader's ``finished``/``stop`` (or its absence)."""
        rec, cfg = self.recorder, self.cfg
        dur = cfg["duration"]
        wall_to = self.settings.wall_timeout_s or (self.settings.connect_timeout_s + 60.0 + 20.0 * dur
                                                   + (dur if cfg["mode"] == "realtime" else 0))
        t_run = time.perf_counter()
        leader = "/".join(ms.RECORDER_NODE)
        seen = last_poll = time.monotonic()
        status = None
        while status is None:
            self.spin(0.05)
            now = time.monotonic()
            if now - last_poll < 0.1:
                continue
            last_poll = now
            self._watch_children()
            if rec.stop is not None:
                theirs = rec.stop.get("status", "ok")
                status = "ok" if theirs in ("ok", "degraded") else f"leading host: {theirs}"
            elif rec.finished is not None:
                status = "ok"
            elif self.procs and all(n in self.exit_codes for n in self.procs):
                status = "error: every process of this part exited"
            elif now - seen > 1.0:
                names = {(ns.rstrip("/") + "/" + n) for n, ns in self.node.get_node_names_and_namespaces()}
                if leader in names:
                    seen = now
                elif now - seen > self.LEADER_GONE_S:
                    status = f"error: the leading host's launcher ({leader}) left the graph {self.LEADER_GONE_S:.0f} s ago"
            if status is None and time.perf_counter() - t_run > wall_to:
                status = "wall timeout"
        end = time.monotonic() + 0.5             # the last answers go out before the processes stop
        while time.monotonic() < end:
            self.spin(0.05)
        self.timings["run_wall_s"] = time.perf_counter() - t_run
        if status == "ok" and self.degraded:
            status = "degraded"
        return status

    def _watch_children(self, skip=None):
        rec = self.recorder
        for n, p in self.procs.items():
            if p is not skip and n not in self.exit_codes and p.poll() is not None:
                self.exit_codes[n] = p.returncode
                nodes = self.manifests[n][1]
                why = f"process {n} ({', '.join(nodes[:3])}{' ...' if len(nodes) > 3 else ''}) exited with " \
                      f"{p.returncode} at step {max(rec.last_step, 0)}"
                self.degraded.append(why)
                self.log(why)
                self.event("child_exited", process=n, nodes=nodes, returncode=p.returncode)

    def run_loop(self) -> str:
        if not self.leads:
            return self.follow_loop()
        from .progress import RunProgress
        rec, cfg = self.recorder, self.cfg
        self.log(f"graph connected in {self.timings['startup_s']:.1f} s; starting")
        self.control("start")
        t_run = time.perf_counter()
        dur = cfg["duration"]
        wall_to = self.settings.wall_timeout_s or (60.0 + 20.0 * dur + (dur if cfg["mode"] == "realtime" else 0))
        hooks = list(self.hooks)
        n_steps = int(round(dur / cfg["exchange_dt"]))
        bar = RunProgress(n_steps, cfg["exchange_dt"], enabled=self.settings.progress)
        sim_proc = self.procs[next(n for n, (_, f) in self.manifests.items() if self.desc.sim.fqn in f)]
        last_disc = last_poll = last_own = time.monotonic()
        status = "ok"
        try:
            while True:
                self.spin(0.05)              # returns after each recorded message
                while hooks and rec.last_step >= hooks[0][0]:
                    _, fn = hooks.pop(0)
                    fn(self)
                now = time.monotonic()
                if now - last_poll < 0.1:    # children, progress and timeouts: 10 checks a second is plenty
                    continue
                last_poll = now
                bar.update(rec.last_step, rec.last_t)
                if now - last_own > 0.5:     # the launcher maps the ports of whoever it talks to (set-controller too)
                    from .shm import mapped_by
                    self.shm_used |= mapped_by([os.getpid()])
                    last_own = now
                self._watch_children(skip=sim_proc)
                if rec.finished is not None or sim_proc.poll() is not None:
                    break
                if time.perf_counter() - t_run > wall_to:
                    status = "wall timeout"
                    self.log(f"wall timeout {wall_to:.0f} s: stopping")
                    break
                if now - last_disc > 2.0:
                    rec.discover()
                    self.sample_shm()
                    last_disc = now
            # wait for the sim to exit (it lingers briefly to flush), draining the recorder
            end = time.monotonic() + 5.0
            while sim_proc.poll() is None and time.monotonic() < end:
                self.spin(0.05)
            bar.update(rec.last_step, rec.last_t)
        finally:
            bar.close()
        self.timings["run_wall_s"] = time.perf_counter() - t_run
        if rec.finished is None and status == "ok":
            status = f"simulator exited ({sim_proc.poll()}) before finishing"
        if status == "ok" and self.degraded:
            status = "degraded"
        return status

    def sample_shm(self):
        from .shm import mapped_by
        self.shm_used |= mapped_by([os.getpid()] + [p.pid for p in self.procs.values()])

    # ================================================================ 6. finish
    def finish(self, status: str) -> list:
        from ros_runtime.shutdown import ignore_signals
        ignore_signals()                          # a second Ctrl-C must not cut the clean-up short
        try:
            self.sample_shm()
        except Exception:
            pass
        if (self.leads and not self.whole_graph_here and self.node is not None
                and getattr(self, "ctl_pub", None) is not None):
            try:                                  # the other hosts' parts end with this (latched: late ones too)
                self.control("stop", status=status)
                end = time.monotonic() + 0.2
                while time.monotonic() < end:
                    self.spin(0.05)
            except Exception:
                pass
        P.stop(self.procs, self.settings.grace_s, self.log)
        if self.zygote is not None:
            self.zygote.close()
        if self.node is not None:
            try:
                end = time.monotonic() + 0.3
                while time.monotonic() < end:
                    self.spin(0.05)
            except Exception:
                pass
        if self.recorder is not None:
            custom = {"lyapgrid.metadata": self.meta_json or "", "lyapgrid.status": status, "lyapgrid.run_id": self.run_id,
                      "lyapgrid.part": self.part_info()}
            try:
                self.recorder.close(custom)
            except Exception as e:
                self.log(f"bag close failed: {e}")
            t0 = time.perf_counter()
            if not self.whole_graph_here:         # the other hosts hold the rest: lyapgrid bag merge
                self.log(f"bag parts of this host kept in {parts_dir(self.run_dir)} (lyapgrid bag merge makes one bag "
                         "of every host's run folder)")
            else:
                try:                              # the node processes' parts and the launcher's: one bag
                    self.n_recorded = merge(self.run_dir, custom, self.desc.record.storage)
                    self.timings["merge_s"] = time.perf_counter() - t0
                except Exception as e:
                    self.log(f"merging the bag parts failed ({e}); they stay in {parts_dir(self.run_dir)}: "
                             "run `lyapgrid bag repair` to merge them")
        if self.live is not None:
            self.live_info = self.live.info()
            self.live.close()
        if self.node is not None:
            import rclpy
            try:
                self.executor.shutdown(timeout_sec=1.0)
                self.node.destroy_node()
            except Exception:
                pass
            try:
                rclpy.shutdown(context=self.context)
            except Exception:
                pass
        return []

    def run(self) -> dict:
        from ros_runtime.shutdown import Interrupted
        from .shm import clean_shm, shm_entries
        if self.desc is None:
            try:
                self.desc = description_from_options(self._what)
            except DescriptionError as e:
                raise LaunchError(str(e)) from None
        if self.desc.settings.netns:              # the parts in network namespaces of this host
            from .netns import NetnsLaunch
            return NetnsLaunch(self.desc, hooks=self.hooks).run()
        t_launch = time.perf_counter()
        self.resolve()                            # LaunchError: nothing written, nothing held
        main_thread = threading.current_thread() is threading.main_thread()
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main_thread else {}
        interrupted = None
        status = "error: did not start"
        try:
            self.prepare()
            env = self.env()
            self._start_janitor(env)
            shm_before = shm_entries()
            if main_thread:
                from ros_runtime.shutdown import install_signal_handlers
                install_signal_handlers()
            try:
                self.start(env)
                self.domain.set_info({"run_id": self.run_id, "run_dir": str(self.run_dir),
                                      "transport": self.settings.transport})
                self.wait_connected()
                status = self.run_loop()
            except Interrupted as e:
                interrupted = e
                status = STATUS_BY_SIGNAL.get(e.signum, "interrupted")
                self.log(f"{status}: shutting down")
            except KeyboardInterrupt:
                interrupted = Interrupted(signal.SIGINT)
                status = "interrupted"
                self.log("interrupted: shutting down")
            except LaunchError as e:
                status = f"error: {e}"
                self.log(status)
            finally:
                self.finish(status)
            self.shm_kept = []
            removed = clean_shm(shm_before, used_by_run=self.shm_used, kept=self.shm_kept)
            summary = self.summary(status, removed, t_launch)
        finally:
            try:
                cur = current_pointer()
                if cur.exists() and cur.read_text().strip() == str(self.run_dir / "graph.json"):
                    cur.unlink()
            except OSError:
                pass
            self.domain.release()
            self._tell_janitor(done=True)
            if self.janitor is not None:
                try:
                    self.janitor.stdin.close()
                    self.janitor.wait(timeout=5)
                except (OSError, subprocess.TimeoutExpired):
                    pass
            for s, h in old.items():
                signal.signal(s, h)
        if interrupted is not None:
            raise interrupted
        return summary

    def summary(self, status, removed, t_launch) -> dict:
        p = self.run_dir / "sim_summary.json"
        sim_summary = json.loads(p.read_text()) if p.exists() else {}
        s = {"status": status, "run_id": self.run_id, "run_dir": str(self.run_dir), "bag": str(self.run_dir / "bag"),
             "storage": self.desc.record.storage, "domain_id": self.domain.id, "layout": self.desc.layout,
             "mode": self.cfg["mode"], "processes": len(self.procs), **self.timings,
             "total_wall_s": time.perf_counter() - t_launch,
             "exit_codes": {n: p.returncode for n, p in self.procs.items()}, "degraded": list(self.degraded),
             "messages_recorded": getattr(self, "n_recorded", 0), "network": self.network(),
             "part": list(self.local or ()), "leads": self.leads, "live": getattr(self, "live_info", None),
             "shm_removed": removed, "shm_kept_in_use": getattr(self, "shm_kept", []), "sim": sim_summary}
        (self.run_dir / "launch_summary.json").write_text(json.dumps(s, indent=1, default=str))
        return s
