"""lyapgrid: the command line, the in-process closed loop, studies, metrics, bag analysis and launcher."""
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
