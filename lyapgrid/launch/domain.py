"""ROS_DOMAIN_ID for a run: validated, checked free, held for the run.

* ``0..232`` only (ROS 2's limit: higher ids map to UDP ports above 65535).
* Free means: no other lyapgrid run holds it (an ``flock``-ed file per id in
  ``/tmp/lyapgrid-domains``, ``LYAPGRID_DOMAIN_DIR`` to move it; the file also names the run that
  holds it, which ``lyapgrid set-controller --domain-id`` reads) and no DDS participant of this host
  has bound a UDP port of the domain (7400 + 250*id ... +249, the RTPS port mapping; this catches a
  ROS graph that is not ours).
* Without an explicit id, a random free one in 1..232 (0 is every ROS user's default).
"""
from __future__ import annotations

import fcntl
import json
import os
import random
from pathlib import Path

DOMAIN_MIN, DOMAIN_MAX = 0, 232
PORT_BASE, DOMAIN_GAIN = 7400, 250


class DomainError(ValueError):
    """A domain id that cannot be used; one-line reason."""


def lock_dir() -> Path:
    return Path(os.environ.get("LYAPGRID_DOMAIN_DIR", "/tmp/lyapgrid-domains"))


def check_domain_id(domain_id) -> int:
    try:
        d = int(domain_id)
    except (TypeError, ValueError):
        raise DomainError(f"--domain-id {domain_id!r}: not an integer (ROS domain ids are "
                          f"{DOMAIN_MIN}..{DOMAIN_MAX})") from None
    if isinstance(domain_id, float) and not domain_id.is_integer():
        raise DomainError(f"--domain-id {domain_id!r}: not an integer")
    if not DOMAIN_MIN <= d <= DOMAIN_MAX:
        raise DomainError(f"--domain-id {d}: ROS domain ids are {DOMAIN_MIN}..{DOMAIN_MAX}")
    return d


def bound_udp_ports() -> set:
    ports = set()
    for f in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(f) as fh:
                next(fh, None)
                for line in fh:
                    parts = line.split()
                    if len(parts) > 1:
                        ports.add(int(parts[1].rsplit(":", 1)[1], 16))
        except OSError:
            continue
    return ports


def dds_ports_in_use(domain_id: int, ports: set | None = None) -> list:
    """UDP ports of domain ``domain_id`` that some socket on this host has bound."""
    lo = PORT_BASE + DOMAIN_GAIN * int(domain_id)
    ports = bound_udp_ports() if ports is None else ports
    return sorted(p for p in ports if lo <= p < lo + DOMAIN_GAIN)


def holder(domain_id: int) -> dict | None:
    """What the lyapgrid run holding ``domain_id`` wrote into its lock file, or None if no run holds it."""
    p = lock_dir() / f"{int(domain_id)}.lock"
    try:
        f = open(p, "r")
    except OSError:
        return None
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except OSError:
            try:
                return json.loads(f.read() or "{}")
            except ValueError:
                return {}
        fcntl.flock(f, fcntl.LOCK_UN)
        return None


class DomainLock:
    """A free ROS_DOMAIN_ID, held (flock) until :meth:`release` or the end of the process."""

    def __init__(self, domain_id: int | None = None, info: dict | None = None):
        d = lock_dir()
        d.mkdir(parents=True, exist_ok=True)
        explicit = domain_id is not None
        ids = [check_domain_id(domain_id)] if explicit else random.sample(range(1, DOMAIN_MAX + 1), DOMAIN_MAX)
        ports = bound_udp_ports()
        for i in ids:
            f = open(d / f"{i}.lock", "a+")
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                f.close()
                if explicit:
                    h = holder(i) or {}
                    who = f" (run {h['run_dir']}, launcher pid {h.get('pid')})" if h.get("run_dir") else ""
                    raise DomainError(f"--domain-id {i}: ROS_DOMAIN_ID {i} is in use by another lyapgrid run{who}")
                continue
            busy = dds_ports_in_use(i, ports)
            if busy:
                fcntl.flock(f, fcntl.LOCK_UN)
                f.close()
                if explicit:
                    raise DomainError(f"--domain-id {i}: ROS_DOMAIN_ID {i} is in use: a DDS participant on this "
                                      f"host has bound its UDP port(s) {', '.join(map(str, busy[:4]))}")
                continue
            self.id, self._f = i, f
            self.set_info(info or {})
            return
        raise DomainError("no free ROS_DOMAIN_ID (every id in 1..232 is taken by a lyapgrid run or a DDS participant)")

    def set_info(self, info: dict):
        """Name the run that holds the domain (read by :func:`holder`)."""
        self._f.seek(0)
        self._f.truncate()
        self._f.write(json.dumps({**info, "pid": os.getpid(), "domain_id": self.id}))
        self._f.flush()

    def release(self):
        try:
            self._f.seek(0)
            self._f.truncate()
            fcntl.flock(self._f, fcntl.LOCK_UN)
            self._f.close()
        except Exception:
            pass
