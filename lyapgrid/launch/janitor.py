"""Clean-up that outlives the launcher: a small process in a session of its own.

A launcher can clean up after itself on every end it sees (completion, Ctrl-C, SIGTERM, a crashed
child); on SIGKILL it can do nothing.  Its children then die with it (``PR_SET_PDEATHSIG``), but
their Fast DDS shared-memory files stay in /dev/shm (about 200 for a 33-process graph).  So the
launcher starts this janitor first.  It notes the shm files that exist, then reads the launcher's
messages on its stdin (one JSON line each: ``{"pids": [...]}`` as children start, ``{"done": true}``
at a normal end) and notes, every second, which shm files those processes map.  When stdin closes without ``done`` (the launcher died), it kills whatever is left
in the children's process groups, waits for them to go, removes the shm files that appeared during
the run and no live process uses, clears the run's ``current_run`` pointer and writes
``launch_summary.json`` (status ``launcher died``, what it removed) unless the launcher wrote one.
The bag needs no janitor: it is readable up to its last checkpoint, and ``lyapgrid bag repair`` (or
the next ``lyapgrid analyse``) finishes it.

    python -m lyapgrid.launch.janitor RUN_DIR [CURRENT_RUN_FILE]
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

from .procs import alive, group_members
from .shm import clean_shm, mapped_by, shm_entries


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    run_dir = Path(argv[0])
    current = Path(argv[1]) if len(argv) > 1 else None
    signal.signal(signal.SIGINT, signal.SIG_IGN)        # Ctrl-C in the launcher's terminal is not for us
    before = shm_entries()
    t0 = time.time()
    print(json.dumps({"ready": True}), flush=True)
    import select
    pids, done, used = set(), False, set()
    launcher = os.getppid()                              # sampled like the children (it maps their ports), never killed
    buf, last = b"", 0.0
    fd = sys.stdin.fileno()
    while True:                                          # every second: which shm files the run maps
        r, _, _ = select.select([fd], [], [], 1.0)
        if time.monotonic() - last > 1.0:
            used |= mapped_by(pids | {launcher})
            last = time.monotonic()
        if not r:
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        buf += chunk
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            try:
                m = json.loads(line)
            except ValueError:
                continue
            pids.update(int(p) for p in m.get("pids", ()))
            done = done or bool(m.get("done"))
    if done:
        return 0
    # the launcher is gone without saying so
    for p in pids:
        for q in [p] + group_members(p):
            try:
                os.kill(q, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
    end = time.monotonic() + 10
    while time.monotonic() < end and any(alive(p) or group_members(p) for p in pids):
        time.sleep(0.05)
    kept = []
    removed = clean_shm(before, exclude=(os.getpid(),), used_by_run=used, kept=kept)
    graph = run_dir / "graph.json"
    try:
        if current is not None and current.exists() and current.read_text().strip() == str(graph):
            current.unlink()
    except OSError:
        pass
    summary = run_dir / "launch_summary.json"
    if not summary.exists():
        summary.write_text(json.dumps({
            "status": "launcher died", "run_dir": str(run_dir), "bag": str(run_dir / "bag"),
            "note": "the launcher was killed; the processes' bag parts (parts/) hold everything up to "
                    "their last checkpoint: run `lyapgrid bag repair` to merge them into one bag "
                    "(`lyapgrid analyse` reads them as they are)",
            "shm_removed": removed, "shm_kept_in_use": kept, "janitor_s": time.time() - t0}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
