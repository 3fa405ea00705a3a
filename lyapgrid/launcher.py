"""Launch the ROS 2 node graph for one run, record every topic into a rosbag, shut down cleanly.

    python -m lyapgrid.launcher --scenario fault54 --duration 5 --controller PSS --record bags/run1
    lyapgrid launch ...                            (same options)
    lyapgrid launch --file launch/mixed_laws.py    (a launch description in Python)

The launcher lives in :mod:`lyapgrid.launch` (one module per job: description, run, recorder,
zygote, domain, shm, janitor, runs, cli); this module keeps the entry point and the names other
code imported from here.

Run folder (``--record DIR``)::

    DIR/bag/            rosbag2 bag (mcap by default, or sqlite3), written with rosbags from raw subscriptions
    DIR/config/         run_config.json (simulator), gNN.json (each generator's own context),
                        processes/NAME.json (what each process runs), launch.json
    DIR/graph.json      run id, domain id, transport, nodes, pids: what ``lyapgrid set-controller`` reads
    DIR/logs/           one log per child process (and zygote.log, janitor.log); DIR/ros_home/
    DIR/sim_summary.json, DIR/sim_trajectory.npz   the simulator's own dump
    DIR/launch_summary.json
"""
from __future__ import annotations

import sys

from .launch.cli import add_launch_arguments, launch_from_args, main, options_from_args  # noqa: F401
from .launch.description import LAYOUTS, layout_processes  # noqa: F401
from .launch.domain import DomainError, DomainLock  # noqa: F401
from .launch.options import LaunchOptions  # noqa: F401
from .launch.recorder import Recorder  # noqa: F401
from .launch.run import DSE_BATCH_TIMEOUT_S, Launch, LaunchError  # noqa: F401
from .launch.runs import state_dir  # noqa: F401
from .launch.shm import clean_shm, shm_entries, shm_in_use  # noqa: F401

_shm_entries = shm_entries      # the names tests and benchmarks used

if __name__ == "__main__":
    sys.exit(main())
