"""Launching the ROS 2 graph of a run: launch descriptions, the run, its processes and clean-up.

    from lyapgrid.launch import LaunchDescription, Node, Process, Record, Settings, launch
    summary = launch(description)                       # or: lyapgrid launch --file my_launch.py

Modules, one job each:

* :mod:`.description`  the launch description (nodes with package, executable, name, namespace,
  parameters; process grouping; recording; settings) and its validation; the CLI's layouts;
* :mod:`.options`      ``lyapgrid launch``'s options and the description they stand for;
* :mod:`.cli`          command-line arguments, launch files (``NAME:=VALUE`` launch arguments);
* :mod:`.run`          one run: resolve, prepare the folder, start, wait, run, finish;
* :mod:`.recorder`     raw subscriptions into the bag (:mod:`lyapgrid.bag_writer`);
* :mod:`.zygote`       the fork server for fast start-up;  :mod:`.procs`  child processes;
* :mod:`.domain`       ROS_DOMAIN_ID validation and locks;  :mod:`.shm`  Fast DDS /dev/shm clean-up;
* :mod:`.janitor`      the clean-up that outlives a killed launcher;
* :mod:`.runs`         run ids, ``graph.json``, which run is live (``lyapgrid set-controller``);
* :mod:`.progress`     the progress bar.

The nodes never import this package: they run in ``ros_runtime`` processes that read the process
manifests written here.
"""
from .description import (CTRL, DSE, LAYOUTS, SIM, DescriptionError, LaunchDescription, Node, Process,  # noqa: F401
                          Record, Settings, layout_processes)
from .options import LaunchOptions, description_from_options  # noqa: F401


def launch(description) -> dict:
    """Run ``description`` (a LaunchDescription or LaunchOptions); the summary dict."""
    from .run import Launch
    return Launch(description).run()


def main(generate, argv=None) -> int:
    """``sys.exit(main(generate_launch_description))`` at the end of a launch file."""
    from .cli import file_main
    return file_main(generate, argv)


def __getattr__(name):
    if name in ("Launch", "LaunchError"):
        from . import run
        return getattr(run, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
