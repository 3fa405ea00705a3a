"""Launch the ROS 2 node graph for one run, record every topic into a rosbag, shut down cleanly.

    python -m lyapgrid.launcher --scenario fault54 --duration 5 --controller PSS --record bags/run1
    lyapgrid launch ...            (same options)

Run folder (``--record DIR``)::

    DIR/bag/            rosbag2 bag (sqlite3 or mcap), written with rosbags from raw subscriptions
    DIR/config/         run_config.json (simulator) and gNN.json (each generator's own context)
    DIR/graph.json      domain id, transport, node list, pids: what ``lyapgrid set-controller`` reads
    DIR/logs/           one log per child process; DIR/ros_home/ (ROS_HOME, ROS_LOG_DIR)
    DIR/sim_summary.json, DIR/sim_trajectory.npz   the simulator's own dump
    DIR/launch_summary.json

While a run is live, ``~/.lyapgrid/current_run`` (override with ``LYAPGRID_STATE_DIR``) holds the
path of its graph.json; ``set-controller`` uses it when no ``--run`` is given.

Isolation: each run takes a free ROS_DOMAIN_ID in 1..232 (an flock'ed file per id in
``/tmp/lyapgrid-domains``), ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, and by default
FASTDDS_BUILTIN_TRANSPORTS=UDPv4 (which rmw_fastrtps overrides in the LOCALHOST range: the
processes still map shared-memory segments, so the clean-up below matters).  Children are in their own process
groups, die with the launcher (PR_SET_PDEATHSIG), get SIGINT then SIGKILL after a grace period;
Fast DDS shared-memory files that appeared during the run and that no live process maps are
removed at the end.

``host`` sub-mode (used for the children): ``python -m lyapgrid.launcher host --run-dir DIR --spec
dse:1,2+ctrl:1,2`` runs the listed nodes in one process with one EventsExecutor.
"""
from __future__ import annotations

import argparse
import ctypes
import fcntl
import json
import os
import random
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgs_schema as ms
from lyapgrid import code_version

REPO = Path(__file__).resolve().parent.parent
LAYOUTS = ("per-node", "per-generator", "grouped", "compact")
# a DSE process's batch flushes a step that has not completed when none of its frames came for
# this long (dse_node.node.BatchHost).  Lock-step: only a guard (a newer step's frame flushes too,
# and the simulator retransmits); real time: a lost or late frame does not hold the others back.
DSE_BATCH_TIMEOUT_S = {"lockstep": 0.05, "realtime": 0.003}


class LaunchError(RuntimeError):
    pass


# ============================================================================ child processes
def parse_spec(spec: str) -> list:
    """'sim' | 'dse:1,2' | 'ctrl:1-16' joined by '+' -> [(role, [gens])]."""
    out = []
    for part in spec.split("+"):
        role, _, gens = part.partition(":")
        if role == "sim":
            out.append(("sim", []))
            continue
        if role not in ("dse", "ctrl"):
            raise LaunchError(f"bad process spec part {part!r}")
        gl = []
        for item in gens.split(","):
            a, _, b = item.partition("-")
            gl += list(range(int(a), int(b or a) + 1))
        out.append((role, gl))
    return out


def _spin_until_shutdown(executor, rclpy, context):
    from rclpy.executors import ExternalShutdownException
    try:
        while context.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass


def host_main(roles_or_spec, argv=None, run_dir: str | None = None):
    """Run nodes in this process.  ``roles_or_spec``: a spec list from parse_spec, or ['dse'] etc.
    for a standalone node configured by ``--ros-args``.  With ``LYAPGRID_PROFILE=DIR`` in the
    environment the process runs under cProfile and dumps ``DIR/<pid>.prof`` (profiling aid)."""
    prof_dir = os.environ.get("LYAPGRID_PROFILE")
    if prof_dir:
        import cProfile
        pr = cProfile.Profile()
        pr.enable()
        try:
            return _host_main(roles_or_spec, argv, run_dir)
        finally:
            pr.disable()
            Path(prof_dir).mkdir(parents=True, exist_ok=True)
            pr.dump_stats(str(Path(prof_dir) / f"{os.getpid()}.prof"))
    return _host_main(roles_or_spec, argv, run_dir)


def _host_main(roles_or_spec, argv=None, run_dir: str | None = None):
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.experimental import EventsExecutor
    argv = sys.argv if argv is None else argv
    rclpy.init(args=argv)
    context = rclpy.get_default_context()
    executor = EventsExecutor(context=context)
    nodes, sim_node, batch = [], None, None
    rd = Path(run_dir) if run_dir else None
    cfg = json.loads((rd / "config" / "run_config.json").read_text()) if rd else {}
    # several estimating DSE nodes in this process: one batched filter bank for them (dse_node.group)
    items = [i if isinstance(i, tuple) else (i, [None]) for i in roles_or_spec]
    n_dse = sum(len(gens or [None]) for role, gens in items if role == "dse")
    if rd and n_dse >= 2 and cfg.get("states") == "estimated" and cfg.get("dse_batch", True):
        from dse_node.node import BatchHost
        batch = BatchHost(float(cfg.get("dse_batch_timeout_s") or DSE_BATCH_TIMEOUT_S[cfg.get("mode", "lockstep")]))
    try:
        for role, gens in items:
            for g in (gens or [None]):
                ctxf = str(rd / "config" / f"g{g:02d}.json") if rd and g else None
                if role == "sim":
                    from grid_sim_node.node import SimNode
                    sim_node = SimNode(str(rd / "config" / "run_config.json") if rd else None)
                    nodes.append(sim_node)
                elif role == "dse":
                    from dse_node.node import DSENode
                    model = ("true" if cfg.get("states") == "true" else cfg.get("model")) if rd else None
                    nodes.append(DSENode(g, ctxf, model, tve_pct=cfg.get("tve_pct") if rd else None, batch=batch))
                elif role == "ctrl":
                    from lyap_controller_node.node import ControllerNode
                    nodes.append(ControllerNode(g, ctxf, cfg["controllers"][g - 1] if rd else None))
        for n in nodes:
            executor.add_node(n.node)
        if sim_node is not None:
            try:
                sim_node.run(executor)
            except (KeyboardInterrupt, ExternalShutdownException):
                sim_node.node.get_logger().warning("interrupted; writing what was simulated")
                sim_node.write_outputs(time.perf_counter() - (sim_node.t0_wall or time.perf_counter()), [])
        else:
            _spin_until_shutdown(executor, rclpy, context)
    finally:
        if batch is not None:
            print(batch.summary(), flush=True)
        for n in nodes:
            try:
                executor.remove_node(n.node)
                n.node.destroy_node()
            except Exception:
                pass
        try:
            executor.shutdown(timeout_sec=1.0)
        except Exception:
            pass
        if context.ok():
            rclpy.shutdown()
    return 0


# ============================================================================ zygote (fast start-up)
# Python start-up and the imports (rclpy, numpy, scipy, filterpy, the cores) cost 1-2 s of CPU per
# process, 2-5 s each when 33 start at once on 2 cores.  The zygote imports them once, then forks
# one child per node process; a forked child only creates its ROS context and nodes.  The zygote
# holds no ROS context and no threads when it forks.  Protocol on its stdin/stdout (one line each):
#   launcher -> zygote:  {"name", "spec", "log"}            zygote -> launcher: {"name", "pid"}
#   zygote -> launcher:  {"name", "exit": returncode}       (when it reaps a child)
ZYGOTE_IMPORTS = ("rclpy", "rclpy.node", "rclpy.experimental", "rclpy.executors", "rclpy.parameter",
                  "std_msgs.msg", "rosgraph_msgs.msg", "rcl_interfaces.msg", "rcl_interfaces.srv",
                  "numpy", "dse_node.node", "dse_node.factory", "lyap_controller_node.node",
                  "lyap_controller_node.registry")
# (not grid_sim_node: estimator and controller processes must not contain the simulator; the one
# simulator process imports it itself)


def zygote_main(run_dir: str):
    import importlib
    import select
    for m in ZYGOTE_IMPORTS:
        try:
            importlib.import_module(m)
        except Exception as e:            # the child will fail with the full error; say it here too
            print(f"zygote: import {m} failed: {e}", file=sys.stderr, flush=True)
    children = {}                         # pid -> name
    out = sys.stdout
    print(json.dumps({"ready": True}), file=out, flush=True)
    stdin_open = True
    while stdin_open or children:
        if stdin_open:
            r, _, _ = select.select([sys.stdin], [], [], 0.05)
            if r:
                line = sys.stdin.readline()
                if not line:
                    stdin_open = False      # the launcher is gone or done: reap and leave
                else:
                    req = json.loads(line)
                    pid = os.fork()
                    if pid == 0:
                        _zygote_child(req, run_dir)      # never returns
                    children[pid] = req["name"]
                    print(json.dumps({"name": req["name"], "pid": pid}), file=out, flush=True)
        else:
            time.sleep(0.05)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            name = children.pop(pid, None)
            if name is not None:
                rc = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
                print(json.dumps({"name": name, "exit": rc}), file=out, flush=True)
    return 0


def _zygote_child(req, run_dir):
    rc = 1
    try:
        _preexec()                                         # own process group, dies with the zygote
        fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        sys.stdout = os.fdopen(1, "w", buffering=1)
        sys.stderr = os.fdopen(2, "w", buffering=1)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.argv = [sys.argv[0], "host", "--run-dir", run_dir, "--spec", req["spec"]]
        rc = host_main(parse_spec(req["spec"]), [sys.argv[0]], run_dir=run_dir) or 0
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
        if not isinstance(e.code, int) and e.code is not None:
            print(e.code, file=sys.stderr)
    except BaseException:
        import traceback
        traceback.print_exc()
        rc = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except Exception:
            pass
        os._exit(rc)


class ForkedChild:
    """What the launcher needs of a Popen, for a process the zygote forked."""

    def __init__(self, name, pid, spec, zygote):
        self.name, self.pid, self.spec, self._z = name, pid, spec, zygote
        self.returncode = None

    def poll(self):
        self._z.pump()
        if self.returncode is None and not os.path.exists(f"/proc/{self.pid}") and self._z.proc.poll() is not None:
            self.returncode = -signal.SIGKILL       # the zygote died and took it along
        return self.returncode

    def wait(self, timeout=None):
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
            time.sleep(0.02)
        return self.returncode


class Zygote:
    def __init__(self, env, run_dir: Path):
        import queue
        import threading
        self.proc = subprocess.Popen([sys.executable, "-m", "lyapgrid.launcher", "zygote", "--run-dir", str(run_dir)],
                                     env=env, cwd=str(REPO), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=open(run_dir / "logs" / "zygote.log", "w"), text=True,
                                     preexec_fn=_preexec)
        self.q = queue.Queue()
        self.children = {}
        threading.Thread(target=self._read, daemon=True).start()
        self.ready = False

    def _read(self):
        for line in self.proc.stdout:
            try:
                self.q.put(json.loads(line))
            except ValueError:
                pass
        self.q.put({"eof": True})

    def pump(self, block_s: float = 0.0):
        import queue
        got = []
        try:
            got.append(self.q.get(timeout=block_s) if block_s else self.q.get_nowait())
            while True:
                got.append(self.q.get_nowait())
        except queue.Empty:
            pass
        for m in got:
            if m.get("ready"):
                self.ready = True
            elif "exit" in m and m["name"] in self.children:
                self.children[m["name"]].returncode = m["exit"]
            elif "pid" in m:
                self._last_pid = m
            elif m.get("eof"):
                self.eof = True
        return got

    def spawn(self, name, spec, log: Path, timeout=120.0) -> ForkedChild:
        end = time.monotonic() + timeout
        while not self.ready:
            if self.proc.poll() is not None or time.monotonic() > end:
                raise LaunchError(f"zygote did not start (exit {self.proc.poll()}; see {log.parent}/zygote.log)")
            self.pump(0.05)
        self._last_pid = None
        self.proc.stdin.write(json.dumps({"name": name, "spec": spec, "log": str(log)}) + "\n")
        self.proc.stdin.flush()
        while self._last_pid is None or self._last_pid["name"] != name:
            if self.proc.poll() is not None or time.monotonic() > end:
                raise LaunchError(f"zygote did not fork {name} (see {log.parent}/zygote.log)")
            self.pump(0.05)
        ch = self.children[name] = ForkedChild(name, self._last_pid["pid"], spec, self)
        return ch

    def close(self):
        try:
            self.proc.stdin.close()
        except Exception:
            pass
        try:
            self.proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(timeout=3)
        self.pump()


# ============================================================================ launcher
def state_dir() -> Path:
    return Path(os.environ.get("LYAPGRID_STATE_DIR", Path.home() / ".lyapgrid"))


class DomainLock:
    """A free ROS_DOMAIN_ID: an flock'ed file per id, held for the run."""

    def __init__(self, domain_id: int | None = None):
        d = Path("/tmp/lyapgrid-domains")
        d.mkdir(exist_ok=True)
        ids = [domain_id] if domain_id is not None else random.sample(range(1, 233), 232)
        for i in ids:
            f = open(d / f"{i}.lock", "w")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                continue
            self.id, self._f = i, f
            return
        raise LaunchError("no free ROS_DOMAIN_ID (all 1..232 locked)" if domain_id is None
                          else f"ROS_DOMAIN_ID {domain_id} is in use by another lyapgrid run")

    def release(self):
        try:
            fcntl.flock(self._f, fcntl.LOCK_UN)
            self._f.close()
        except Exception:
            pass


def _preexec():
    os.setpgid(0, 0)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except Exception:
        pass


SHM_PATTERNS = ("fastrtps_", "sem.fastrtps_", "fast_datasharing", "sem.fast_datasharing")


def _shm_entries():
    try:
        return {p for p in os.listdir("/dev/shm") if p.startswith(SHM_PATTERNS)}
    except OSError:
        return set()


def _shm_in_use(exclude=()):
    """Names of /dev/shm files some live process maps or holds open (``exclude``: pids to ignore)."""
    used = set()
    skip = {str(p) for p in exclude}
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or pid in skip:
            continue
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        used.add(line.rsplit("/dev/shm/", 1)[1].strip().replace(" (deleted)", ""))
        except OSError:
            continue
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                tgt = os.readlink(f"/proc/{pid}/fd/{fd}")
                if tgt.startswith("/dev/shm/"):
                    used.add(tgt[9:])
        except OSError:
            continue
    return used


STALE_AGE_S = 60.0


def clean_shm(before: set) -> list:
    """Remove Fast DDS shm files that no other live process uses: those created since ``before``,
    and older ones untouched for ``STALE_AGE_S`` (a crashed participant's segment, or a port file
    that two overlapping runs each thought the other's).

    The launcher's own mappings do not count: once its ROS context is shut down it keeps the
    segments of crashed or killed children mapped (Fast DDS caches them), which would otherwise
    leave their files behind.  A live participant maps its segments and ports for its whole
    life, so an unmapped file is stale (the age limit covers one being created right now)."""
    now = time.time()
    new = set()
    for name in _shm_entries():
        if name not in before:
            new.add(name)
            continue
        try:
            if now - os.stat(f"/dev/shm/{name}").st_mtime > STALE_AGE_S:
                new.add(name)
        except OSError:
            pass
    if not new:
        return []
    used = _shm_in_use(exclude=(os.getpid(),))
    removed = []
    for name in sorted(new):
        base = name[:-3] if name.endswith("_el") or name.endswith("_sl") else name
        if name in used or base in used:
            continue
        try:
            os.unlink(f"/dev/shm/{name}")
            removed.append(name)
        except OSError:
            pass
    return removed


@dataclass
class LaunchOptions:
    scenario: object                 # Scenario
    duration: float
    controllers: list                # 16 names
    record: str
    seed: int = 0
    tve_pct: float = 0.1
    exchange_dt: float = 0.01
    plant: dict = field(default_factory=lambda: {"dt": 0.005, "exciter": "st1a", "governors": True})
    mode: str = "lockstep"
    states: str = "estimated"        # estimated (UKF in each DSE node) or true (DSE nodes relay true states)
    layout: str = "per-node"
    separate: tuple = ()             # node ids ('ctrl:7') to run in a process of their own
    storage: str = "sqlite3"
    transport: str = "udp"           # udp (FASTDDS_BUILTIN_TRANSPORTS=UDPv4) or default (SHM + UDP)
    command_timeout_s: float | None = None
    retransmit_s: float = 0.25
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


def process_specs(layout: str, n: int = ms.N_GEN, separate=()) -> dict:
    """Process name -> spec string for a layout."""
    sep = set(separate)
    if layout == "per-node":
        procs = {"sim": "sim"}
        procs.update({f"dse{g:02d}": f"dse:{g}" for g in range(1, n + 1)})
        procs.update({f"ctrl{g:02d}": f"ctrl:{g}" for g in range(1, n + 1)})
        return procs
    if layout == "per-generator":
        procs = {"sim": "sim"}
        for g in range(1, n + 1):
            parts = [p for p in (f"dse:{g}", f"ctrl:{g}") if p not in sep]
            if parts:
                procs[f"gen{g:02d}"] = "+".join(parts)
        for s in sep:
            procs[s.replace(":", "")] = s
        return procs
    if layout == "grouped":
        procs = {"sim": "sim"}
        for role in ("dse", "ctrl"):
            gl = [g for g in range(1, n + 1) if f"{role}:{g}" not in sep]
            if gl:
                procs[f"{role}_group"] = f"{role}:" + ",".join(map(str, gl))
        for s in sorted(sep):
            procs[s.replace(":", "")] = s
        return procs
    if layout == "compact":            # the simulator, and every DSE and controller node in one process
        procs = {"sim": "sim"}
        parts = [f"{role}:{g}" for role in ("dse", "ctrl") for g in range(1, n + 1) if f"{role}:{g}" not in sep]
        if parts:
            procs["nodes"] = "+".join(parts)
        for s in sorted(sep):
            procs[s.replace(":", "")] = s
        return procs
    raise LaunchError(f"unknown layout {layout!r}; choose one of {', '.join(LAYOUTS)}")


class Recorder:
    """Raw subscriptions on every topic of the graph, written straight into a rosbag2 bag."""

    def __init__(self, node, bag_dir: Path, storage: str):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
        self.node = node
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        plug = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
        self.writer = Writer(bag_dir, version=9, storage_plugin=plug)
        self.writer.open()
        self.conns, self.subs, self.counts = {}, {}, {}
        self.last_step = -1
        self.finished = None
        self.events = []
        self._last_commit = time.monotonic()
        self.closed = False

    def add(self, topic: str, msgtype: str):
        import importlib
        if topic in self.subs:
            return
        pkg, _, name = msgtype.split("/")
        cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
        self.conns[topic] = self.writer.add_connection(topic, msgtype, typestore=self.ts)
        self.counts[topic] = 0
        self.subs[topic] = self.node.create_subscription(cls, topic, lambda raw, t=topic: self._on(t, raw),
                                                         ms.qos_recorder(topic), raw=True)

    def write_now(self, topic: str, msgtype: str, msg):
        """Serialize a rosbags message object and write it (for messages the launcher itself makes)."""
        if topic not in self.conns:
            self.add(topic, msgtype)
        self.writer.write(self.conns[topic], time.time_ns(), self.ts.serialize_cdr(msg, msgtype))

    def _on(self, topic, raw):
        if self.closed:
            return
        self.writer.write(self.conns[topic], time.time_ns(), raw)
        self.counts[topic] += 1
        if topic == ms.STEP_STATS_TOPIC:
            try:
                m = self.ts.deserialize_cdr(raw, ms.ARRAY_TYPE)
                self.last_step = max(self.last_step, int(m.data[0]))
            except Exception:
                pass
        elif topic == ms.EVENTS_TOPIC:
            try:
                d = json.loads(self.ts.deserialize_cdr(raw, ms.STRING_TYPE).data)
                self.events.append(d)
                if d.get("kind") == "finished":
                    self.finished = d
            except Exception:
                pass
        now = time.monotonic()
        if now - self._last_commit > 1.0:
            self.commit()
            self._last_commit = now

    def commit(self):
        """Make what is written so far durable (sqlite3), so a killed launcher leaves a readable bag."""
        conn = getattr(getattr(self.writer, "storage", None), "conn", None)
        if conn is not None and hasattr(conn, "commit"):
            try:
                conn.commit()
            except Exception:
                pass

    def discover(self):
        """Subscribe to topics that appeared in the graph and have a type the typestore knows."""
        for topic, types in self.node.get_topic_names_and_types():
            if topic not in self.subs and len(types) == 1 and types[0] in self.ts.types:
                try:
                    self.add(topic, types[0])
                except Exception:
                    pass

    def close(self, custom: dict):
        self.closed = True
        for k, v in custom.items():
            self.writer.set_custom_data(k, v)
        self.writer.close()


class Launch:
    def __init__(self, opts: LaunchOptions, hooks=()):
        self.o = opts
        self.hooks = sorted(hooks, key=lambda h: h[0])     # [(step, fn(launch))]
        self.run_dir = Path(opts.record).resolve()
        self.procs: dict = {}
        self.zygote = None
        self.exit_codes: dict = {}
        self.node = None
        self.recorder = None
        self.timings = {}

    # ---------------------------------------------------------------- setup
    def log(self, msg):
        if not self.o.quiet:
            print(f"[launch] {msg}", file=sys.stderr, flush=True)

    def prepare(self):
        o = self.o
        if o.mode not in ("lockstep", "realtime"):
            raise LaunchError(f"unknown mode {o.mode!r}; choose lockstep or realtime")
        if self.run_dir.exists() and any(self.run_dir.iterdir()):
            if not o.overwrite:
                raise LaunchError(f"{self.run_dir} exists and is not empty (choose another --record or --overwrite)")
            import shutil
            shutil.rmtree(self.run_dir)
        from grid_sim_node.node import build_simulation
        from lyap_controller_node.registry import make_law
        from lyapgrid.closed_loop import local_contexts
        (self.run_dir / "config").mkdir(parents=True, exist_ok=True)
        (self.run_dir / "logs").mkdir(exist_ok=True)
        timeout = o.command_timeout_s if o.command_timeout_s is not None else (1.0 if o.mode == "lockstep" else 0.2)
        if o.states not in ("true", "estimated"):
            raise LaunchError(f"unknown states {o.states!r}; choose true or estimated")
        self.cfg = dict(scenario=o.scenario.to_dict(), duration=o.duration, exchange_dt=o.exchange_dt,
                        tve_pct=o.tve_pct, seed=o.seed, plant=o.plant, mode=o.mode, command_timeout_s=timeout,
                        retransmit_s=o.retransmit_s, states=o.states,
                        expected_pmu_subscribers=1 if o.states == "true" else 2, output_dir=str(self.run_dir),
                        controllers=list(o.controllers), model=o.model, dse_batch=bool(o.dse_batch),
                        dse_batch_timeout_s=DSE_BATCH_TIMEOUT_S[o.mode],
                        stop_on_loss_of_sync=o.stop_on_loss_of_sync)
        (self.run_dir / "config" / "run_config.json").write_text(json.dumps(self.cfg, indent=1))
        sim = build_simulation({**self.cfg})
        self.bus_numbers = [int(b) for b in sim.grid.bus_numbers]
        self.gen_bus = [int(b) for b in sim.grid.gen_bus]
        self.H = [float(h) for h in sim.plant.p.H]
        for ctx in local_contexts(sim):
            make_law(o.controllers[ctx.gen - 1], ctx)       # unknown names fail here, before any process
            (self.run_dir / "config" / f"g{ctx.gen:02d}.json").write_text(json.dumps(ms.context_record(ctx)))

    def env(self):
        e = dict(os.environ)
        e.update(ROS_DOMAIN_ID=str(self.domain.id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                 ROS_HOME=str(self.run_dir / "ros_home"), ROS_LOG_DIR=str(self.run_dir / "ros_home" / "log"),
                 OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1",
                 PYTHONPATH=os.pathsep.join([str(REPO)] + ([e["PYTHONPATH"]] if e.get("PYTHONPATH") else [])))
        e.pop("ROS_LOCALHOST_ONLY", None)
        if self.o.transport == "udp":
            e["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
        elif self.o.transport != "default":
            raise LaunchError(f"unknown transport {self.o.transport!r} (udp or default)")
        return e

    def metadata(self) -> dict:
        o = self.o
        return {"kind": "run_metadata", "v": ms.JSON_VERSION, "step": 0, "t": 0.0,
                "scenario": o.scenario.to_dict(), "controllers": list(o.controllers), "seed": o.seed,
                "tve_pct": o.tve_pct, "exchange_dt": o.exchange_dt, "duration": o.duration, "plant": o.plant,
                "mode": o.mode, "states": o.states, "dse_model": "true-state relay" if o.states == "true" else (o.model or "sixth"),
                "layout": o.layout, "separate": list(o.separate), "dse_batch": bool(o.dse_batch), "transport": o.transport,
                "command_timeout_s": self.cfg["command_timeout_s"], "code_version": code_version(),
                "layout_versions": ms.LAYOUT_VERSIONS, "json_version": ms.JSON_VERSION,
                "schema_labels": {k: s.label for k, s in ms.SCHEMAS.items()},
                "bus_numbers": self.bus_numbers, "gen_bus": self.gen_bus, "H_system_base": self.H,
                "n_steps": int(round(o.duration / o.exchange_dt)), "plant_state_rows": list(ms.PLANT_STATE_ROWS),
                "law_codes": list(ms.LAW_CODES), "modes": list(ms.MODES), "domain_id": self.domain.id,
                "started_unix": time.time()}

    # ---------------------------------------------------------------- run
    def start_children(self, env):
        specs = process_specs(self.o.layout, ms.N_GEN, self.o.separate)
        if self.o.spawn == "fork":
            self.zygote = Zygote(env, self.run_dir)
            for name, spec in specs.items():
                self.procs[name] = self.zygote.spawn(name, spec, self.run_dir / "logs" / f"{name}.log")
            return
        if self.o.spawn != "exec":
            raise LaunchError(f"unknown spawn method {self.o.spawn!r} (fork or exec)")
        for name, spec in specs.items():
            logf = open(self.run_dir / "logs" / f"{name}.log", "w")
            cmd = [sys.executable, "-m", "lyapgrid.launcher", "host", "--run-dir", str(self.run_dir), "--spec", spec]
            self.procs[name] = subprocess.Popen(cmd, env=env, cwd=str(REPO), stdout=logf, stderr=subprocess.STDOUT,
                                                stdin=subprocess.DEVNULL, preexec_fn=_preexec)
            self.procs[name].spec = spec
            logf.close()

    def expected_nodes(self):
        names = {"/grid/sim"}
        for g in range(1, ms.N_GEN + 1):
            names.add(f"/g{g:02d}/dse")
            names.add(f"/g{g:02d}/controller")
        return names

    def graph_connected(self):
        nd = self.node
        have = {(ns.rstrip("/") + "/" + n) for n, ns in nd.get_node_names_and_namespaces()}
        if not self.expected_nodes() <= have:
            miss = sorted(self.expected_nodes() - have)
            return False, f"{len(miss)} nodes not yet seen ({', '.join(miss[:4])})"
        true = self.o.states == "true"
        for g in range(1, ms.N_GEN + 1):
            need = [(ms.pmu_topic(g), 1, 1 if true else 2), (ms.estimate_topic(g), 1, 2), (ms.excitation_topic(g), 1, 2)]
            if true:
                need.append((ms.true_state_topic(g), 1, 2))
            for topic, npub, nsub in need:
                if nd.count_publishers(topic) < npub or nd.count_subscribers(topic) < nsub:
                    return False, f"{topic} not connected"
        return True, "connected"

    def spin(self, dt=0.05):
        self.executor.spin_once(timeout_sec=dt)

    def control(self, command: str, **kw):
        self.ctl_pub.publish(ms.encode_json("run_control", max(self.recorder.last_step, 0), 0.0, command=command, **kw))

    def pause(self):
        self.control("pause")

    def resume(self):
        self.control("resume")

    def child_of(self, node_id: str):
        """The process running node ``node_id`` ('ctrl:7', 'dse:3', 'sim')."""
        role, _, g = node_id.partition(":")
        for name, p in self.procs.items():
            for r, gens in parse_spec(p.spec):
                if r == role and (role == "sim" or int(g) in gens):
                    return name, p
        raise LaunchError(f"no process runs {node_id}")

    def event(self, kind, **kw):
        self.events_pub.publish(ms.encode_json(kind, max(self.recorder.last_step, 0), 0.0, node="/run/launcher", **kw))

    def run(self) -> dict:
        o = self.o
        t_launch = time.perf_counter()
        self.prepare()
        self.domain = DomainLock(o.domain_id)
        env = self.env()
        for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_HOME", "ROS_LOG_DIR",
                  "FASTDDS_BUILTIN_TRANSPORTS"):
            if k in env:
                os.environ[k] = env[k]
        os.environ.pop("ROS_LOCALHOST_ONLY", None)
        shm_before = _shm_entries()
        import rclpy
        from rclpy.experimental import EventsExecutor
        from std_msgs.msg import String
        self.context = rclpy.Context()
        from rclpy.signals import SignalHandlerOptions
        rclpy.init(context=self.context, domain_id=self.domain.id, signal_handler_options=SignalHandlerOptions.NO)
        self.executor = EventsExecutor(context=self.context)
        from rclpy.node import Node
        self.node = Node(ms.RECORDER_NODE[1], namespace=ms.RECORDER_NODE[0], context=self.context)
        self.executor.add_node(self.node)
        status = "ok"
        summary = {}
        interrupted = False
        current = state_dir() / "current_run"
        try:
            self.recorder = rec = Recorder(self.node, self.run_dir / "bag", o.storage)
            for topic, typ in ms.all_topics().items():
                rec.add(topic, typ)
            rec.add("/rosout", "rcl_interfaces/msg/Log")
            rec.add("/parameter_events", "rcl_interfaces/msg/ParameterEvent")
            meta = self.metadata()
            self.meta_json = json.dumps(meta)
            self.ctl_pub = self.node.create_publisher(String, ms.RUN_CONTROL_TOPIC, ms.qos_latched())
            self.meta_pub = self.node.create_publisher(String, ms.RUN_METADATA_TOPIC, ms.qos_latched())
            self.events_pub = self.node.create_publisher(String, ms.EVENTS_TOPIC, ms.qos_events())
            self.meta_pub.publish(String(data=self.meta_json))
            t_spawn = time.perf_counter()
            self.start_children(env)
            graph = {"domain_id": self.domain.id, "run_dir": str(self.run_dir), "launcher_pid": os.getpid(),
                     "transport": o.transport, "discovery_range": "LOCALHOST", "mode": o.mode, "layout": o.layout,
                     "controllers": list(o.controllers),
                     "controller_nodes": [f"/g{g:02d}/controller" for g in range(1, ms.N_GEN + 1)],
                     "processes": {n: {"pid": p.pid, "spec": p.spec} for n, p in self.procs.items()},
                     "zygote_pid": self.zygote.proc.pid if self.zygote is not None else None}
            (self.run_dir / "graph.json").write_text(json.dumps(graph, indent=1))
            current.parent.mkdir(parents=True, exist_ok=True)
            current.write_text(str(self.run_dir / "graph.json"))
            self.log(f"domain {self.domain.id}: {len(self.procs)} processes ({o.layout}), waiting for the graph")
            deadline = time.monotonic() + o.connect_timeout_s
            why = ""
            while True:
                self.spin(0.05)
                ok, why = self.graph_connected()
                if ok:
                    break
                dead = {n: p.poll() for n, p in self.procs.items() if p.poll() is not None}
                if dead:
                    raise LaunchError(f"process(es) exited before the graph connected: {dead} (see {self.run_dir}/logs)")
                if time.monotonic() > deadline:
                    raise LaunchError(f"graph not connected after {o.connect_timeout_s} s: {why}")
            self.timings["startup_s"] = time.perf_counter() - t_spawn
            rec.discover()
            settle = time.monotonic() + 0.5
            while time.monotonic() < settle:
                self.spin(0.05)
            self.log(f"graph connected in {self.timings['startup_s']:.1f} s; starting")
            self.control("start")
            t_run = time.perf_counter()
            wall_to = o.wall_timeout_s or (60.0 + 20.0 * o.duration + (o.duration if o.mode == "realtime" else 0))
            hooks = list(self.hooks)
            last_disc = time.monotonic()
            sim_proc = self.procs["sim"]
            reported_dead = set()
            last_poll = 0.0
            while True:
                self.spin(0.05)              # returns after each recorded message
                while hooks and rec.last_step >= hooks[0][0]:
                    _, fn = hooks.pop(0)
                    fn(self)
                now = time.monotonic()
                if now - last_poll < 0.1:    # children and timeouts: 10 checks a second is plenty
                    continue
                last_poll = now
                for n, p in self.procs.items():
                    if n != "sim" and n not in reported_dead and p.poll() is not None:
                        reported_dead.add(n)
                        self.exit_codes[n] = p.returncode
                        self.log(f"child {n} ({p.spec}) exited with {p.returncode}")
                        self.event("child_exited", process=n, spec=p.spec, returncode=p.returncode)
                if rec.finished is not None or sim_proc.poll() is not None:
                    break
                if time.perf_counter() - t_run > wall_to:
                    status = "wall timeout"
                    self.log(f"wall timeout {wall_to:.0f} s: stopping")
                    break
                if time.monotonic() - last_disc > 2.0:
                    rec.discover()
                    last_disc = time.monotonic()
            # wait for the sim to exit (it lingers briefly to flush), draining the recorder
            end = time.monotonic() + 5.0
            while sim_proc.poll() is None and time.monotonic() < end:
                self.spin(0.05)
            self.timings["run_wall_s"] = time.perf_counter() - t_run
            if rec.finished is None and status == "ok":
                status = f"simulator exited ({sim_proc.poll()}) before finishing"
        except KeyboardInterrupt:
            interrupted = True
            status = "interrupted"
            self.log("interrupted: shutting down")
        except LaunchError as e:
            status = f"error: {e}"
            self.log(status)
        finally:
            self.shutdown_children()
            try:
                end = time.monotonic() + 0.3
                while time.monotonic() < end:
                    self.spin(0.05)
            except Exception:
                pass
            if self.recorder is not None:
                try:
                    self.recorder.close({"lyapgrid.metadata": self.meta_json, "lyapgrid.status": status})
                except Exception as e:
                    self.log(f"bag close failed: {e}")
            try:
                self.executor.shutdown(timeout_sec=1.0)
                self.node.destroy_node()
            except Exception:
                pass
            try:
                rclpy.shutdown(context=self.context)
            except Exception:
                pass
            removed = clean_shm(shm_before)
            try:
                if current.exists() and current.read_text().strip() == str(self.run_dir / "graph.json"):
                    current.unlink()
            except OSError:
                pass
            self.domain.release()
            sim_summary = {}
            p = self.run_dir / "sim_summary.json"
            if p.exists():
                sim_summary = json.loads(p.read_text())
            summary = {"status": status, "run_dir": str(self.run_dir), "bag": str(self.run_dir / "bag"),
                       "domain_id": self.domain.id, "layout": o.layout, "mode": o.mode, "processes": len(self.procs),
                       **self.timings, "total_wall_s": time.perf_counter() - t_launch,
                       "exit_codes": {n: p.returncode for n, p in self.procs.items()},
                       "messages_recorded": sum(self.recorder.counts.values()) if self.recorder else 0,
                       "shm_removed": removed, "sim": sim_summary}
            (self.run_dir / "launch_summary.json").write_text(json.dumps(summary, indent=1, default=str))
        if interrupted:
            raise KeyboardInterrupt
        return summary

    def shutdown_children(self):
        alive = {n: p for n, p in self.procs.items() if p.poll() is None}
        for p in alive.values():
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        end = time.monotonic() + self.o.grace_s
        while time.monotonic() < end and any(p.poll() is None for p in alive.values()):
            time.sleep(0.05)
        for n, p in alive.items():
            if p.poll() is None:
                self.log(f"{n} did not stop on SIGINT; SIGKILL")
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        for p in self.procs.values():
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
            try:                               # the whole group: nothing of ours left behind
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        if self.zygote is not None:
            self.zygote.close()


# ============================================================================ command line
def add_launch_arguments(p):
    from lyapgrid.commands._common import add_run_arguments
    add_run_arguments(p, default_scenario="fault54", default_duration=None)
    p.add_argument("--record", required=True, help="run folder (bag in RECORD/bag)")
    p.add_argument("--layout", choices=LAYOUTS, default="per-node",
                   help="one process per node (default, 33), per generator (17), grouped (3: sim, all DSEs, all "
                        "controllers) or compact (2: sim, all DSE and controller nodes)")
    p.add_argument("--separate", default="", help="comma list of nodes in their own process, e.g. ctrl:7")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep (default): each step waits for all 16 commands; realtime: steps paced by the wall "
                        "clock, late commands counted")
    p.add_argument("--storage", choices=["sqlite3", "mcap"], default="sqlite3", help="rosbag2 storage (default sqlite3)")
    p.add_argument("--transport", choices=["udp", "default"], default="udp",
                   help="udp (default) sets FASTDDS_BUILTIN_TRANSPORTS=UDPv4, default leaves Fast DDS's own choice; "
                        "with the LOCALHOST discovery range rmw_fastrtps uses shared memory either way (measured), "
                        "so stale /dev/shm segments are cleaned at the end of every run")
    p.add_argument("--command-timeout", type=float, default=None,
                   help="s without a command before a generator falls back to its AVR (1.0 lock-step, 0.2 real time)")
    p.add_argument("--connect-timeout", type=float, default=60.0,
                   help="seconds to wait for every node to connect before giving up (default 60)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one)")
    p.add_argument("--dse-model", choices=["sixth", "third"], default=None, help="estimator process model (default: the factory's, sixth)")
    p.add_argument("--spawn", choices=["fork", "exec"], default="fork",
                   help="fork (default): node processes forked from one process that imported everything; "
                        "exec: each a fresh python (slower start-up)")
    p.add_argument("--no-dse-batch", action="store_true",
                   help="step each DSE node's filter on its own even when several share a process (default: one "
                        "batched bank update per complete step; same estimates)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --record folder")


def options_from_args(args) -> LaunchOptions:
    from lyapgrid.closed_loop import controller_assignment
    from lyapgrid.commands._common import resolve_run
    from grid_sim_node.plant import exciter_name
    r = resolve_run(args)
    pc = r["config"]
    return LaunchOptions(
        scenario=r["scenario"], duration=r["duration"], controllers=controller_assignment(r["controller"]),
        record=args.record, seed=int(r["seed"]), tve_pct=r["tve_pct"], exchange_dt=float(r["exchange_dt"]),
        plant={"dt": pc.dt, "exciter": exciter_name(pc.exciter), "governors": bool(pc.governors)},
        mode=args.mode, states=r["states"], layout=args.layout, separate=tuple(s for s in args.separate.split(",") if s),
        storage=args.storage, transport=args.transport, command_timeout_s=args.command_timeout,
        connect_timeout_s=args.connect_timeout, domain_id=args.domain_id, model=args.dse_model or "",
        overwrite=args.overwrite, quiet=getattr(args, "json", False), spawn=getattr(args, "spawn", "fork"),
        dse_batch=not getattr(args, "no_dse_batch", False))


def launch_from_args(args) -> dict:
    o = options_from_args(args)
    return Launch(o).run()


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["zygote"]:
        ap = argparse.ArgumentParser(prog="lyapgrid.launcher zygote")
        ap.add_argument("--run-dir", required=True)
        a = ap.parse_args(argv[1:])
        signal.signal(signal.SIGINT, signal.SIG_IGN)      # the launcher ends it by closing stdin
        return zygote_main(a.run_dir)
    if argv[:1] == ["host"]:
        ap = argparse.ArgumentParser(prog="lyapgrid.launcher host")
        ap.add_argument("--run-dir", required=True)
        ap.add_argument("--spec", required=True)
        a, rest = ap.parse_known_args(argv[1:])
        return host_main(parse_spec(a.spec), [sys.argv[0]] + rest, run_dir=a.run_dir)
    ap = argparse.ArgumentParser(prog="python -m lyapgrid.launcher", description="launch the ROS 2 node graph")
    ap.add_argument("--json", action="store_true")
    add_launch_arguments(ap)
    args = ap.parse_args(argv)
    try:
        out = launch_from_args(args)
    except (LaunchError, ValueError, FileNotFoundError) as e:
        print(f"lyapgrid.launcher: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(json.dumps(out, indent=None if args.json else 1, default=str))
    return 0 if out["status"] == "ok" else 1


if __name__ == "__main__":
    sys.exit(main())
