"""Command-line side of the launcher: ``lyapgrid launch`` options, launch files, ``python -m lyapgrid.launcher``.

A launch file is a Python file with ``generate_launch_description(**launch_arguments)`` returning a
:class:`LaunchDescription`; its keyword arguments (with their defaults) are its launch arguments,
given on the command line ROS-style as ``name:=value``::

    lyapgrid launch --file launch/mixed_laws.py duration:=2 record:=bags/mixed
    python launch/mixed_laws.py duration:=2 record:=bags/mixed        (the file ends with
                                                                       ``sys.exit(main(generate_launch_description))``)

``--record``, ``--domain-id``, ``--overwrite``, ``--transport``, ``--spawn``, ``--connect-timeout``
and ``--storage`` override the file's settings.
"""
from __future__ import annotations

import argparse
import importlib.util
import inspect
import json
import math
import sys
from pathlib import Path

from .description import LAYOUTS, DescriptionError, LaunchDescription
from .options import LaunchOptions
from .run import Launch, LaunchError


def add_launch_arguments(p):
    """``lyapgrid launch``'s options (and ``python -m lyapgrid.launcher``'s)."""
    from lyapgrid.run_options import add_case_arguments, add_run_arguments
    add_case_arguments(p)
    add_run_arguments(p, default_scenario="fault54", default_duration=None)
    # None: not given (a launch file refuses these options); the defaults are applied in options_from_args
    p.set_defaults(scenario=None, dt=None, exciter=None)
    p.add_argument("--file", default=None, help="a Python launch file (generate_launch_description); "
                                                "the run options above are then the file's business")
    p.add_argument("--layout", choices=LAYOUTS, default="per-node",
                   help="one process per node (default; 33 on the 68-bus system), per generator (17), grouped (3: "
                        "sim, all DSEs, all controllers) or compact (2: sim, all DSE and controller nodes)")
    p.add_argument("--separate", default="", help="comma list of nodes in their own process, e.g. ctrl:7")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default="lockstep",
                   help="lockstep: each step waits for every controller's command (reproducible); realtime: paced by "
                        "the wall clock")
    p.add_argument("--command-timeout", type=float, default=None,
                   help="s without a command before a generator falls back to its AVR (1.0 lock-step, 0.2 real time)")
    p.add_argument("--dse-model", choices=["sixth", "third"], default=None, help="estimator process model (default: the factory's, sixth)")
    p.add_argument("--stream-qos", choices=["reliable", "best-effort"], default="reliable",
                   help="QoS of the per-generator streams (PMU frames, estimates, commands): reliable (default) or "
                        "best-effort (a lost sample is not waited for: real time over a lossy link)")
    p.add_argument("--no-dse-batch", action="store_true",
                   help="step each DSE node's filter on its own even when several share a process (default: one "
                        "batched bank update per complete step; same estimates)")
    add_override_arguments(p)


def add_override_arguments(p):
    """What a launch file's settings take from the command line (and ``lyapgrid launch`` has too)."""
    p.add_argument("launch_args", nargs="*", metavar="NAME:=VALUE",
                   help="launch arguments of a launch file (e.g. duration:=2)")
    p.add_argument("--record", default=None, help="run folder (bag in RECORD/bag); required unless a launch file names one")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default=None,
                   help="bag storage: mcap (default, as rosbag2 on Jazzy) or sqlite3")
    p.add_argument("--transport", choices=["udp", "default"], default=None,
                   help="udp (default) sets FASTDDS_BUILTIN_TRANSPORTS=UDPv4, default leaves Fast DDS's own choice; "
                        "with the LOCALHOST discovery range rmw_fastrtps uses shared memory either way (measured), "
                        "so stale /dev/shm segments are cleaned at the end of every run")
    p.add_argument("--connect-timeout", type=float, default=None, help="s to wait for the graph to connect (60)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID 0..232 (default: a free one in 1..232)")
    p.add_argument("--spawn", choices=["fork", "exec"], default=None,
                   help="fork (default): node processes forked from one process that imported everything; "
                        "exec: each a fresh python (slower start-up)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    lv = p.add_argument_group("watching a live run (docs/ros_graph.md, 'Watching a live run')")
    lv.add_argument("--live", action="store_true",
                    help="serve per-generator speed, terminal voltage, Efd, estimates and the law in use over a "
                         "Foxglove WebSocket while the run goes (open ws://HOST:PORT in the Foxglove app)")
    lv.add_argument("--live-host", default=None, help="address the WebSocket listens on (default 127.0.0.1)")
    lv.add_argument("--live-port", type=int, default=None, help="its port (default 8765; 0: any free one)")
    lv.add_argument("--live-every", type=int, default=None, help="send every N-th step (default 1: every step)")
    g = p.add_argument_group("several hosts (docs/ros_graph.md, 'Several hosts')")
    g.add_argument("--part", default=None,
                   help="run only this part of the graph on this host: sim, dse, ctrl (the processes holding only "
                        "the simulator / estimators / controllers) or process names, comma-separated; the host "
                        "with sim leads the run. Needs --peers and --domain-id (the same on every host)")
    g.add_argument("--peers", default=None,
                   help="IPv4 addresses of every host of the run, comma-separated: discovery by unicast to these "
                        "only (no multicast), DDS traffic bound to this host's one (UDP, no shared memory)")
    g.add_argument("--interface", default=None,
                   help="this host's address among --peers (default: the one address of the list this host has)")
    g.add_argument("--netns", action="store_true",
                   help="run the simulator, estimator and controller parts in three network namespaces of this "
                        "host linked through a bridge (addresses in 198.18.0.0/15), as on three hosts; needs root")
    g.add_argument("--link", action="append", default=None, metavar="FROM:TO:delay=S,jitter=S,loss=P",
                   help="--netns: impair the direction FROM -> TO (sim, dse, ctrl) like tc netem: constant delay, "
                        "uniform jitter, independent loss (a switch in user space: this kernel has no netem); repeat")
    p.add_argument("--overwrite", action="store_true", help="reuse a non-empty run folder (its content is deleted)")


# ---------------------------------------------------------------------------- launch files
def parse_launch_args(items) -> dict:
    out = {}
    for it in items or ():
        name, sep, value = it.partition(":=")
        if not sep or not name.isidentifier():
            raise LaunchError(f"{it!r}: a launch argument is NAME:=VALUE")
        out[name] = value
    return out


def _convert(value: str, default, name: str):
    if isinstance(default, bool):
        if value.lower() in ("true", "1", "yes"):
            return True
        if value.lower() in ("false", "0", "no"):
            return False
        raise LaunchError(f"launch argument {name}:={value}: not true or false")
    if isinstance(default, (int, float)) and not isinstance(default, bool):
        try:
            v = type(default)(float(value)) if isinstance(default, float) else int(value)
        except ValueError:
            raise LaunchError(f"launch argument {name}:={value}: not a number") from None
        if isinstance(v, float) and not math.isfinite(v):
            raise LaunchError(f"launch argument {name}:={value}: not a finite number")
        return v
    return value


def call_generate(generate, launch_args: dict, where: str) -> LaunchDescription:
    """``generate(**launch_args)`` with each value converted to the type of the parameter's default."""
    sig = inspect.signature(generate)
    params = sig.parameters
    if not any(p.kind == p.VAR_KEYWORD for p in params.values()):
        unknown = [k for k in launch_args if k not in params]
        if unknown:
            known = ", ".join(f"{k}:={p.default!r}" for k, p in params.items() if p.default is not p.empty) or "none"
            raise LaunchError(f"{where}: unknown launch argument {unknown[0]!r}; its arguments: {known}")
    kw = {k: _convert(v, params[k].default if k in params and params[k].default is not params[k].empty else v, k)
          for k, v in launch_args.items()}
    try:
        desc = generate(**kw)
    except (DescriptionError, LaunchError, ValueError) as e:
        raise LaunchError(f"{where}: {e}") from None
    if not isinstance(desc, LaunchDescription):
        raise LaunchError(f"{where}: generate_launch_description returned a {type(desc).__name__}, "
                          "not a lyapgrid.launch.LaunchDescription")
    desc.source = desc.source or where
    return desc


def load_launch_file(path, launch_args: dict) -> LaunchDescription:
    p = Path(path)
    if not p.is_file():
        raise LaunchError(f"--file {path}: no such launch file")
    if p.suffix == ".json":                   # a description written by the launcher (config/description.json)
        if launch_args:
            raise LaunchError(f"--file {p}: a JSON launch description takes no launch arguments")
        try:
            d = json.loads(p.read_text())
        except ValueError as e:
            raise LaunchError(f"--file {p}: not JSON ({e})") from None
        try:
            return LaunchDescription.from_dict(d, str(p))
        except DescriptionError as e:
            raise LaunchError(str(e)) from None
    spec = importlib.util.spec_from_file_location(f"lyapgrid_launch_file_{p.stem}", p)
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    except SyntaxError as e:
        raise LaunchError(f"{p}:{e.lineno}: syntax error: {e.msg}") from None
    gen = getattr(mod, "generate_launch_description", None)
    if not callable(gen):
        raise LaunchError(f"{p}: no generate_launch_description() function")
    return call_generate(gen, launch_args, str(p))


# ---------------------------------------------------------------------------- options -> description
def options_from_args(args) -> LaunchOptions:
    from grid_sim_node.plant import exciter_name
    from lyapgrid.closed_loop import controller_assignment
    from lyapgrid.run_options import resolve_run
    for k, default in (("dt", 0.005), ("exciter", "st1a")):     # no --scenario: resolve_run's default
        if getattr(args, k, None) is None:
            setattr(args, k, default)
    r = resolve_run(args)
    pc = r["config"]
    if not math.isfinite(r["duration"]):
        raise LaunchError(f"--duration {r['duration']}: must be a finite number of seconds")
    hs = host_settings(args)
    grid = r["grid"]
    n = grid.n_gen if grid is not None else 16
    return LaunchOptions(
        **hs, scenario=r["scenario"], duration=r["duration"], controllers=controller_assignment(r["controller"], n),
        case=args.case or "ieee68", dyr=args.dyr,
        record=args.record, seed=int(r["seed"]), tve_pct=r["tve_pct"], exchange_dt=float(r["exchange_dt"]),
        plant={"dt": pc.dt, "exciter": exciter_name(pc.exciter), "governors": bool(pc.governors)},
        mode=args.mode, states=r["states"], layout=args.layout, separate=tuple(s for s in args.separate.split(",") if s),
        storage=args.storage or "mcap", transport=args.transport or "udp", command_timeout_s=args.command_timeout,
        connect_timeout_s=args.connect_timeout or 60.0, domain_id=args.domain_id, model=args.dse_model or "",
        overwrite=args.overwrite, quiet=getattr(args, "json", False), spawn=args.spawn or "fork",
        dse_batch=not args.no_dse_batch, progress=not getattr(args, "no_progress", False),
        stream_qos=args.stream_qos.replace("-", "_"))


_RUN_OPTIONS = ("scenario", "fault", "duration", "controller", "states", "tve", "seed", "exchange_dt", "dt", "exciter",
                "fault_start", "fault_duration", "command_timeout", "dse_model")
# --stream-qos has a default (reliable): with --file it is the launch file's business (the sim's stream_qos)
_RUN_FLAGS = ("efd_limits", "no_governor", "no_dse_batch")


def description_from_args(args) -> LaunchDescription:
    if not args.file:
        if args.launch_args:
            raise LaunchError(f"{args.launch_args[0]!r}: launch arguments go with --file")
        if not args.record:
            raise LaunchError("--record DIR is required (the run folder)")
        from .options import description_from_options
        try:
            return description_from_options(options_from_args(args))
        except DescriptionError as e:
            raise LaunchError(str(e)) from None
    given = [o for o in _RUN_OPTIONS if getattr(args, o, None) is not None] + [o for o in _RUN_FLAGS if getattr(args, o, False)]
    if (args.case or "ieee68") != "ieee68" or args.dyr:
        given.insert(0, "case")
    if args.layout != "per-node" or args.separate or args.mode != "lockstep" or args.stream_qos != "reliable":
        given.append("layout" if args.layout != "per-node" else "separate" if args.separate else
                     "mode" if args.mode != "lockstep" else "stream_qos")
    if given:
        raise LaunchError(f"--{given[0].replace('_', '-')}: not used with --file (the launch file sets the simulator's "
                          "parameters; give its launch arguments as NAME:=VALUE)")
    desc = load_launch_file(args.file, parse_launch_args(args.launch_args))
    return override(desc, args)


def override(desc: LaunchDescription, args) -> LaunchDescription:
    """The command line's --record, --domain-id, ... over a launch file's settings."""
    d = desc.with_overrides(record=args.record, domain_id=args.domain_id, transport=args.transport, spawn=args.spawn,
                            connect_timeout_s=args.connect_timeout, overwrite=args.overwrite or None,
                            quiet=getattr(args, "json", False) or None,
                            progress=not getattr(args, "no_progress", False), **host_settings(args))
    if args.storage and d.record is not None:
        from dataclasses import replace
        d = replace(d, record=replace(d.record, storage=args.storage))
    return d


def host_settings(args) -> dict:
    """--part, --peers, --interface, --netns as Settings fields (only those given)."""
    from .dds import PeerError, parse_peers
    out = {}
    try:
        if getattr(args, "part", None):
            out["part"] = tuple(s.strip() for s in args.part.split(",") if s.strip())
            if not out["part"]:
                raise LaunchError("--part: no part named (sim, dse, ctrl or process names)")
        if getattr(args, "peers", None):
            out["peers"] = parse_peers(args.peers)
        if getattr(args, "interface", None):
            out["interface"] = parse_peers(args.interface, "--interface")[0]
    except PeerError as e:
        raise LaunchError(str(e)) from None
    if getattr(args, "netns", False):
        if out:
            raise LaunchError(f"--netns: runs every part itself (in namespaces of this host); it takes no "
                              f"--{next(iter(out))}")
        out["netns"] = True
    if getattr(args, "live", False):
        out["live"] = True
        for k in ("live_host", "live_port", "live_every"):
            if getattr(args, k, None) is not None:
                out[k] = getattr(args, k)
    elif any(getattr(args, k, None) is not None for k in ("live_host", "live_port", "live_every")):
        raise LaunchError("--live-host/--live-port/--live-every go with --live")
    if getattr(args, "link", None):
        if not out.get("netns"):
            raise LaunchError("--link: impairs a link between the namespaces of --netns")
        from .netns import parse_links
        try:
            parse_links(args.link)
        except ValueError as e:
            raise LaunchError(str(e)) from None
        out["links"] = tuple(args.link)
    return out


def launch_from_args(args) -> dict:
    return Launch(description_from_args(args)).run()


# ---------------------------------------------------------------------------- entry points
def _run_and_print(desc_or_args, json_out: bool) -> int:
    from ros_runtime.shutdown import Interrupted
    try:
        out = Launch(desc_or_args).run() if isinstance(desc_or_args, LaunchDescription) else launch_from_args(desc_or_args)
    except (LaunchError, ValueError, FileNotFoundError) as e:
        print(f"lyapgrid launch: error: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        return 128 + int(e.signum)
    except KeyboardInterrupt:
        return 130
    print(json.dumps(out, indent=None if json_out else 1, default=str))
    return 0 if out["status"] == "ok" else 1


def main(argv=None) -> int:
    """``python -m lyapgrid.launcher`` (same options as ``lyapgrid launch``; prints the summary as JSON)."""
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="python -m lyapgrid.launcher", description="launch the ROS 2 node graph")
    ap.add_argument("--json", action="store_true")
    add_launch_arguments(ap)
    args = ap.parse_args(argv)
    try:
        _check_args(args)
    except LaunchError as e:
        print(f"lyapgrid launch: error: {e}", file=sys.stderr)
        return 2
    return _run_and_print(args, args.json)


def _check_args(args):
    from .domain import DomainError, check_domain_id
    if args.domain_id is not None:
        try:
            check_domain_id(args.domain_id)
        except DomainError as e:
            raise LaunchError(str(e)) from None


def file_main(generate, argv=None) -> int:
    """The ``__main__`` of a launch file: ``sys.exit(main(generate_launch_description))``.
    Takes ``NAME:=VALUE`` launch arguments and the override options (``--record``, ``--domain-id``, ...)."""
    argv = sys.argv[1:] if argv is None else argv
    where = getattr(sys.modules.get(getattr(generate, "__module__", ""), None), "__file__", None) or "launch file"
    params = inspect.signature(generate).parameters
    known = ", ".join(f"{k}:={p.default!r}" for k, p in params.items() if p.default is not p.empty) or "none"
    ap = argparse.ArgumentParser(prog=Path(where).name, description=(generate.__doc__ or inspect.getmodule(generate).__doc__
                                                                     or "a lyapgrid launch file").strip().split("\n")[0],
                                 epilog=f"launch arguments: {known}")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    add_override_arguments(ap)
    args = ap.parse_args(argv)
    try:
        _check_args(args)
        desc = override(call_generate(generate, parse_launch_args(args.launch_args), where), args)
    except LaunchError as e:
        print(f"{ap.prog}: error: {e}", file=sys.stderr)
        return 2
    return _run_and_print(desc, args.json)
