"""The process host: the nodes of one process manifest, one executor, an orderly shutdown.

A process manifest (JSON, written by the launcher)::

    {"process": "dse_group",
     "nodes": [{"package": "dse_node", "executable": "dse", "name": "dse", "namespace": "/g01",
                "parameters": {"generator": 1, "context_file": "...", ...}}, ...]}

Each node is built by ``<package>.node.EXECUTABLES[<executable>](NodeContext)`` in manifest order,
added to the process's executor, then either the one node with a ``run(executor)`` method drives
the process (the simulator) or the executor serves callbacks until SIGINT/SIGTERM.  With
``LYAPGRID_PROFILE=DIR`` in the environment the process runs under cProfile and dumps
``DIR/<pid>.prof``.
"""
from __future__ import annotations

import importlib
import json
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path


class ProcessContext:
    """What the nodes of one process share: resources made once (e.g. a batched filter bank) and
    clean-up hooks that run once at shutdown, after the nodes stopped."""

    def __init__(self, name: str, nodes: list):
        self.name = name
        self.nodes = nodes                   # the manifest's node entries (dicts)
        self._shared: dict = {}
        self._hooks: list = []
        self.recorder = None                 # ros_runtime.recording.PartRecorder when the manifest records

    def shared(self, key, factory):
        """The process-wide object for ``key`` (``factory()`` the first time it is asked for)."""
        if key not in self._shared:
            self._shared[key] = factory()
        return self._shared[key]

    def on_shutdown(self, fn):
        self._hooks.append(fn)

    def run_shutdown_hooks(self):
        for fn in self._hooks:
            try:
                fn()
            except Exception as e:
                print(f"ros_runtime: shutdown hook failed: {e}", flush=True)


@dataclass
class NodeContext:
    """One node's construction arguments: name and namespace (None: the node's default), its
    parameter values (start-up overrides; ``--ros-args -p`` values of a standalone node come on
    top through rclpy), the rclpy context and the process it lives in."""
    package: str
    executable: str
    name: str | None = None
    namespace: str | None = None
    parameters: dict = field(default_factory=dict)
    context: object = None
    process: ProcessContext | None = None

    def publisher(self, node, msg_cls, topic: str, qos):
        """``node.create_publisher``; in a recording process, one that also writes what it publishes
        into the process's bag part (:mod:`ros_runtime.recording`)."""
        pub = node.create_publisher(msg_cls, topic, qos)
        rec = self.process.recorder if self.process is not None else None
        if rec is None:
            return pub
        from .recording import RecordingPublisher, msgtype_of
        return RecordingPublisher(pub, rec, pub.topic_name, msgtype_of(msg_cls))

    def record_received(self, topic: str, msg_cls, raw):
        """Record a message this node received and rejected (no other process of ours holds it)."""
        rec = self.process.recorder if self.process is not None else None
        if rec is not None and isinstance(raw, (bytes, bytearray, memoryview)):
            from .recording import msgtype_of
            rec.put(topic, msgtype_of(msg_cls), raw)

    def overrides(self) -> list:
        from rclpy.parameter import Parameter
        return [Parameter(k, value=v) for k, v in self.parameters.items() if v is not None]


def resolve(package: str, executable: str):
    """The factory of ``executable`` in ``package`` (``<package>.node.EXECUTABLES``)."""
    try:
        mod = importlib.import_module(f"{package}.node")
    except ImportError as e:
        raise SystemExit(f"ros_runtime: no node package {package!r} ({e})") from None
    table = getattr(mod, "EXECUTABLES", {})
    if executable not in table:
        raise SystemExit(f"ros_runtime: package {package!r} has no executable {executable!r} "
                         f"(it has: {', '.join(table) or 'none'})")
    return table[executable]


def read_manifest(path) -> dict:
    d = json.loads(Path(path).read_text())
    if not isinstance(d, dict) or not isinstance(d.get("nodes"), list):
        raise SystemExit(f"ros_runtime: {path}: not a process manifest (no 'nodes' list)")
    return d


def host_main(manifest: dict, argv=None) -> int:
    """Run the nodes of ``manifest`` in this process until they finish or a signal stops them."""
    prof_dir = os.environ.get("LYAPGRID_PROFILE")
    if not prof_dir:
        return _host(manifest, argv)
    import cProfile
    pr = cProfile.Profile()
    pr.enable()
    try:
        return _host(manifest, argv)
    finally:
        pr.disable()
        Path(prof_dir).mkdir(parents=True, exist_ok=True)
        pr.dump_stats(str(Path(prof_dir) / f"{os.getpid()}.prof"))


def _host(manifest: dict, argv=None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from .executor import make_executor, spin_until_shutdown
    from .shutdown import ignore_signals, teardown
    rclpy.init(args=sys.argv if argv is None else argv)
    context = rclpy.get_default_context()
    executor = make_executor(context)
    proc = ProcessContext(manifest.get("process", "main"), manifest["nodes"])
    rec_spec = manifest.get("record")
    if rec_spec:
        from .recording import PartRecorder
        # parts are internal to a run and always MCAP (the merge writes the run's bag in its storage)
        proc.recorder = PartRecorder(rec_spec["path"], storage="mcap")
    nodes = []
    try:
        for spec in manifest["nodes"]:
            factory = resolve(spec["package"], spec["executable"])
            nodes.append(factory(NodeContext(spec["package"], spec["executable"], spec.get("name"),
                                             spec.get("namespace"), dict(spec.get("parameters") or {}),
                                             context, proc)))
        for n in nodes:
            executor.add_node(n.node)
        drivers = [n for n in nodes if callable(getattr(n, "run", None))]
        if len(drivers) > 1:
            raise SystemExit(f"ros_runtime: {len(drivers)} nodes of process {proc.name} drive a loop of their own; "
                             "at most one can")
        if drivers:
            try:
                drivers[0].run(executor)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass
        else:
            spin_until_shutdown(executor, context)
    finally:
        ignore_signals()
        proc.run_shutdown_hooks()
        teardown(executor, nodes, context)
        if proc.recorder is not None:
            proc.recorder.close({"lyapgrid.part": proc.name, "lyapgrid.status": "part closed"})
    return 0


def run_standalone(package: str, executable: str, argv=None) -> int:
    """One node in this process, configured by ``--ros-args`` (``python -m dse_node.node --ros-args ...``)."""
    return host_main({"process": executable, "nodes": [{"package": package, "executable": executable}]}, argv)


def main(argv=None) -> int:
    import argparse
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(prog="python -m ros_runtime.host", description="run the nodes of a process manifest")
    ap.add_argument("manifest", help="process manifest (JSON)")
    a, rest = ap.parse_known_args(argv)
    return host_main(read_manifest(a.manifest), [sys.argv[0]] + rest)


if __name__ == "__main__":
    sys.exit(main())
