"""lyapgrid: everything above the model, estimator, controller and message packages.

Layers, top down (nothing imports a layer above it; tests/test_cli.py::test_import_directions):

* command line: ``cli.py`` and ``commands/`` (parse options, call the layers below, print);
* studies and report: ``studies/``, ``report.py``;
* analyses: ``metrics.py``, ``linearize.py``, ``dse_study.py``, ``bag_reader.py``, ``bag_analysis.py``, ``plots.py``;
* running things: ``closed_loop.py`` (in-process loop), ``launcher.py`` (ROS 2 graph), ``graph_client.py``,
  ``progress.py``, ``errors.py``.
"""
__version__ = "0.1.0"


def code_version() -> str:
    """``git describe`` of the checkout this package runs from (recorded in bags and reports), or 'unknown'."""
    import subprocess
    from pathlib import Path
    try:
        return subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, timeout=10).stdout.strip() or "unknown"
    except Exception:
        return "unknown"
