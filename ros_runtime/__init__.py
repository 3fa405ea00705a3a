"""The ROS 2 process runtime the nodes run in: process host, executor, shutdown, parameters.

A node package exposes ``EXECUTABLES = {"name": factory}`` in its ``node`` module (the counterpart
of a ROS 2 package's executables); ``factory(NodeContext)`` returns an object with ``.node`` (the
rclpy Node) and optionally ``.run(executor)`` (a node that drives its own loop, such as the
simulator) and ``.close()`` (called once at shutdown).  The host runs the nodes one *process
manifest* lists in one process with one executor:

    python -m ros_runtime.host config/processes/dse_group.json     (what the launcher starts)
    python -m dse_node.node --ros-args -p generator:=7 -p context_file:=g07.json   (one node)

Nothing here knows the node packages or the launcher: the launcher (``lyapgrid.launch``) imports
the runtime and writes the manifests; the nodes import the runtime; the runtime imports a node
module only by the package name a manifest gives.
"""
from .executor import make_executor, spin_for, spin_until_shutdown  # noqa: F401
from .host import NodeContext, ProcessContext, host_main, read_manifest, run_standalone  # noqa: F401
from .params import declare  # noqa: F401
from .shutdown import Interrupted, install_signal_handlers, teardown  # noqa: F401
