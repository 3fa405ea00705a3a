"""Helpers of the tests that start real ROS processes: what a run leaves behind."""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

from lyapgrid.launch.procs import alive, group_members
from lyapgrid.launch.shm import owner, shm_in_use


class ShmWatch:
    """The Fast DDS shm files the processes of one run map, sampled while it runs (from graph.json):
    on this shared machine other engineers' graphs create and remove their own files meanwhile, so
    only files one of our processes used are ours to check."""

    def __init__(self, run_dir: Path, extra_pids=()):
        import threading
        from lyapgrid.launch.shm import shm_entries
        self.run_dir, self.pids, self.names = Path(run_dir), set(extra_pids), set()
        self.before = shm_entries()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()

    def _sample(self):
        gj = self.run_dir / "graph.json"
        if gj.exists():
            try:
                g = json.loads(gj.read_text())
                self.pids |= {v["pid"] for v in g["processes"].values()}
            except (ValueError, KeyError):
                pass
        for pid in list(self.pids):
            try:
                with open(f"/proc/{pid}/maps") as f:
                    for line in f:
                        if "/dev/shm/fastrtps" in line or "/dev/shm/sem.fastrtps" in line:
                            self.names.add(line.rsplit("/dev/shm/", 1)[1].strip().replace(" (deleted)", ""))
            except OSError:
                pass

    def _loop(self):
        while not self._stop.wait(0.3):
            self._sample()

    def stop(self) -> set:
        self._stop.set()
        self._t.join(timeout=5)
        return self.names


def _mtime(name: str) -> float:
    try:
        return os.stat(f"/dev/shm/{name}").st_mtime
    except OSError:
        return 0.0


def assert_clean(run_dir: Path, watch: ShmWatch):
    """No process of the run left (children, their process groups, zygote, janitor), no shm file one of
    its processes used left behind unless a live process still uses it."""
    names = watch.stop()
    g = json.loads((run_dir / "graph.json").read_text())
    pids = [v["pid"] for v in g["processes"].values()] + [g[k] for k in ("zygote_pid", "janitor_pid") if g.get(k)]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and (any(alive(p) for p in pids) or any(group_members(p) for p in pids)):
        time.sleep(0.1)
    assert not [p for p in pids if alive(p)], "orphan child processes"
    assert not [m for p in pids for m in group_members(p)], "processes left in the children's groups"
    assert names, "no shared-memory file of the run was seen (the watch saw no process)"
    ours = {n for n in names if os.path.exists(f"/dev/shm/{n}")}
    for n in list(names):                     # a port file's companions are the port's
        base = n[:-3] if n.endswith(("_el", "_sl")) else n
        for extra in (f"{base}_el", f"sem.{base}_mutex"):
            if os.path.exists(f"/dev/shm/{extra}"):
                ours.add(extra)
    # a file touched after the run ended is another graph's (the port files 7000... are shared by every
    # participant on the host, whatever its domain)
    end = max((run_dir / f).stat().st_mtime for f in ("launch_summary.json", "graph.json") if (run_dir / f).exists())
    ours = {n for n in ours if _mtime(n) <= end + 1.0}
    # ... and one another live process used when the run cleaned up (recorded in the summary) is not ours
    try:
        ours -= set(json.loads((run_dir / "launch_summary.json").read_text()).get("shm_kept_in_use", []))
    except (OSError, ValueError):
        pass
    used = shm_in_use(exclude=(os.getpid(),)) if ours else set()
    # a companion (X_el, sem.X_mutex) whose file X a live process maps is in use too (lyapgrid.launch.shm.owner)
    stale = {n for n in ours if n not in used and owner(n) not in used}
    assert not stale, (f"Fast DDS shared-memory files left: {sorted(stale)[:5]} ({len(stale)} of {len(names)} used; "
                       f"existed before the run: {sorted(stale & watch.before)[:5]})")
