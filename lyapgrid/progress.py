"""Progress of long work on stderr (tqdm), for the command line and the studies.

Bars go to stderr, so ``--json`` output on stdout stays one clean document.  Whether a bar is
drawn follows ``LYAPGRID_PROGRESS``: ``auto`` (default: when stderr is a terminal), ``always``
(also into a pipe or a log file) or ``never``.  Lines printed while a bar is on screen go
through :func:`write`, so they appear above the bar, in the order they happen.
"""
from __future__ import annotations

import os
import sys
import time


def _mode() -> str:
    m = os.environ.get("LYAPGRID_PROGRESS", "auto").strip().lower()
    return m if m in ("auto", "always", "never") else "auto"


def enabled(stream=None) -> bool:
    """Is a progress display wanted on ``stream`` (default stderr)?"""
    m = _mode()
    if m == "never":
        return False
    if m == "always":
        return True
    stream = sys.stderr if stream is None else stream
    return bool(getattr(stream, "isatty", lambda: False)())


def bar(total, desc: str, unit: str = "step", on: bool | None = None, file=None, seconds: bool = False):
    """A tqdm bar on stderr (a disabled one when progress is off).

    ``seconds``: ``total`` and the updates are simulated seconds (floats), shown as "3.20/20.00 s"."""
    from tqdm import tqdm
    file = sys.stderr if file is None else file
    on = enabled(file) if on is None else on
    kw = dict(total=total, desc=desc, unit=unit, file=file, disable=not on, leave=True, dynamic_ncols=True,
              mininterval=0.5)
    if seconds:
        kw.update(unit="s", bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} s simulated "
                                       "[{elapsed}<{remaining}]")
    return tqdm(**kw)


def write(msg: str, file=None):
    """Print a line without breaking a bar that is on screen (tqdm.write)."""
    from tqdm import tqdm
    tqdm.write(msg, file=sys.stdout if file is None else file)
