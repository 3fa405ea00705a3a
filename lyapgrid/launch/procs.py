"""Child processes of a run: started in their own process group, dying with their parent, stopped
with SIGINT then SIGKILL after a grace period."""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
PR_SET_PDEATHSIG = 1


def preexec():
    """In the child before exec (or right after a fork): own process group, SIGKILL when the parent dies."""
    os.setpgid(0, 0)
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    except Exception:
        pass


def alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def group_members(pgid: int) -> list:
    out = []
    for p in os.listdir("/proc"):
        if p.isdigit():
            try:
                with open(f"/proc/{p}/stat") as f:
                    fields = f.read().rsplit(")", 1)[1].split()
                if int(fields[2]) == pgid and fields[0] != "Z":
                    out.append(int(p))
            except OSError:
                pass
    return out


def spawn_exec(name: str, manifest: Path, log: Path, env: dict):
    """A fresh Python running the process host on ``manifest`` (``--spawn exec``)."""
    with open(log, "w") as logf:
        p = subprocess.Popen([sys.executable, "-m", "ros_runtime.host", str(manifest)], env=env, cwd=str(REPO),
                             stdout=logf, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, preexec_fn=preexec)
    p.name, p.manifest = name, str(manifest)
    return p


def stop(procs: dict, grace_s: float, log=lambda m: None):
    """SIGINT to every live child's group, SIGKILL after ``grace_s``, then the whole groups."""
    alive_ = {n: p for n, p in procs.items() if p.poll() is None}
    for p in alive_.values():
        try:
            os.killpg(p.pid, signal.SIGINT)
        except ProcessLookupError:
            pass
    end = time.monotonic() + grace_s
    while time.monotonic() < end and any(p.poll() is None for p in alive_.values()):
        time.sleep(0.05)
    for n, p in alive_.items():
        if p.poll() is None:
            log(f"{n} did not stop on SIGINT; SIGKILL")
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    for p in procs.values():
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pass
        try:                               # the whole group: nothing of ours left behind
            os.killpg(p.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
