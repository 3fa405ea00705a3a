"""Fast DDS shared-memory files: which exist, which a live process uses, removing the stale ones.

With ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` rmw_fastrtps uses shared memory even with
``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (every process maps ``/dev/shm/fastrtps_*``), and a process that
is killed leaves its segment and port files behind.  A live participant keeps its segments and
ports mapped (or open) for its whole life, so a file nobody maps is stale.
"""
from __future__ import annotations

import os
import time

SHM_DIR = "/dev/shm"
SHM_PATTERNS = ("fastrtps_", "sem.fastrtps_", "fast_datasharing", "sem.fast_datasharing")
STALE_AGE_S = 60.0


def shm_entries() -> set:
    try:
        return {p for p in os.listdir(SHM_DIR) if p.startswith(SHM_PATTERNS)}
    except OSError:
        return set()


def shm_in_use(exclude=()) -> set:
    """Names of /dev/shm files some live process maps or holds open (``exclude``: pids to ignore)."""
    used = set()
    skip = {str(p) for p in exclude}
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or pid in skip:
            continue
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        used.add(line.rsplit("/dev/shm/", 1)[1].strip().replace(" (deleted)", ""))
        except OSError:
            continue
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                tgt = os.readlink(f"/proc/{pid}/fd/{fd}")
                if tgt.startswith("/dev/shm/"):
                    used.add(tgt[9:])
        except OSError:
            continue
    return used


def owner(name: str) -> str:
    """The file a companion belongs to: ``X_el`` / ``X_sl`` (a segment's or port's lock files) and
    ``sem.X_mutex`` (a port's named semaphore) belong to ``X``, which a live participant maps."""
    if name.startswith("sem.") and name.endswith("_mutex"):
        name = name[4:-6]
    return name[:-3] if name.endswith(("_el", "_sl")) else name


def mapped_by(pids) -> set:
    """The Fast DDS shm files the processes ``pids`` map now."""
    out = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/maps") as f:
                for line in f:
                    if "/dev/shm/" in line:
                        n = line.rsplit("/dev/shm/", 1)[1].strip().replace(" (deleted)", "")
                        if n.startswith(SHM_PATTERNS):
                            out.add(n)
        except OSError:
            continue
    return out


def clean_shm(before: set, exclude=None, used_by_run=(), kept=None) -> list:
    """Remove Fast DDS shm files that no other live process uses: those created since ``before``,
    those the run's own processes were seen to map (``used_by_run``: the port files 7000... are
    shared by every participant on the host whatever its domain, so a run reuses files that existed
    before it), and older ones untouched for ``STALE_AGE_S`` (a crashed participant's segment, or a
    port file that two overlapping runs each thought the other's).

    ``kept`` (a list): the files left because another live process uses them, appended.
    The caller's own mappings do not count (``exclude``, default this process): once its ROS
    context is shut down it keeps the segments of crashed or killed children mapped (Fast DDS caches
    them), which would otherwise leave their files behind."""
    now = time.time()
    new = set()
    ours = set(used_by_run) | {f"sem.{owner(n)}_mutex" for n in used_by_run} | {f"{owner(n)}_el" for n in used_by_run}
    for name in shm_entries():
        if name not in before or name in ours:
            new.add(name)
            continue
        try:
            if now - os.stat(f"{SHM_DIR}/{name}").st_mtime > STALE_AGE_S:
                new.add(name)
        except OSError:
            pass
    if not new:
        return []
    used = shm_in_use(exclude=(os.getpid(),) if exclude is None else exclude)
    removed = []
    for name in sorted(new):
        if name in used or owner(name) in used:
            if kept is not None:         # the caller's record: another live process uses it now
                kept.append(name)
            continue
        try:
            os.unlink(f"{SHM_DIR}/{name}")
            removed.append(name)
        except OSError:
            pass
    return removed
