"""Runs on this host: ids, the run folder's ``graph.json``, the current-run pointer, and which run
is live (what ``lyapgrid set-controller`` asks before it touches a node).

Every launch gets a run id (``uuid4`` hex, 12 characters).  It is in the run's metadata, its
``graph.json``, its domain lock file, and a read-only ``run_id`` parameter of every node, so a
client that names a run reaches only that run's nodes: a finished run is reported finished at
once, and a node of another run that now uses the same domain refuses to be touched.
"""
from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

from . import domain as D


class RunNotLive(ValueError):
    """The run named is finished, was never started, or cannot be found; one-line reason."""


def new_run_id() -> str:
    return uuid.uuid4().hex[:12]


def state_dir() -> Path:
    return Path(os.environ.get("LYAPGRID_STATE_DIR", Path.home() / ".lyapgrid"))


def current_pointer() -> Path:
    return state_dir() / "current_run"


def _pid_alive(pid, start_time=None) -> bool:
    """``pid`` is alive (and, with ``start_time`` from /proc/PID/stat, still the same process)."""
    try:
        with open(f"/proc/{int(pid)}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, TypeError, ValueError):
        return False
    if fields[0] == "Z":
        return False
    return start_time is None or int(fields[19]) == int(start_time)


def proc_start_time(pid=None) -> int:
    with open(f"/proc/{pid or os.getpid()}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[19])


def read_graph(run_dir) -> dict:
    gj = Path(run_dir) / "graph.json"
    if not gj.exists():
        raise RunNotLive(f"{run_dir}: no graph.json (not a run folder, or the run never started)")
    try:
        return json.loads(gj.read_text())
    except ValueError as e:
        raise RunNotLive(f"{gj}: unreadable graph.json ({e})") from None


def live_run(run_dir=None, domain_id=None) -> dict:
    """The live run named by ``run_dir`` (its folder), or the one in ``domain_id``, or the current one:
    ``{"run_id", "domain_id", "transport", "run_dir", "controller_nodes"}``.  :class:`RunNotLive` at once
    (no ROS involved) if that run is finished or unknown."""
    if run_dir is None and domain_id is None:
        cur = current_pointer()
        if not cur.exists():
            raise RunNotLive("no running graph known: give --run DIR or --domain-id N")
        run_dir = Path(cur.read_text().strip()).parent
    if run_dir is not None:
        g = read_graph(run_dir)
        summary = Path(run_dir) / "launch_summary.json"
        if summary.exists():
            try:
                st = json.loads(summary.read_text()).get("status", "?")
            except ValueError:
                st = "?"
            raise RunNotLive(f"run {run_dir} (id {g.get('run_id', '?')}) has finished (status: {st})")
        if not _pid_alive(g.get("launcher_pid"), g.get("launcher_start_time")):
            raise RunNotLive(f"run {run_dir} is not live: its launcher (pid {g.get('launcher_pid')}) is gone")
        if domain_id is not None and int(domain_id) != int(g["domain_id"]):
            raise RunNotLive(f"run {run_dir} uses ROS domain {g['domain_id']}, not {domain_id}")
        return {"run_id": g.get("run_id"), "domain_id": int(g["domain_id"]), "transport": g.get("transport", "udp"),
                "run_dir": str(run_dir), "controller_nodes": g.get("controller_nodes"),
                "generators": g.get("generators"), "case": g.get("case", "ieee68"),
                "dds_profile": g.get("dds_profile")}
    d = D.check_domain_id(domain_id)
    h = D.holder(d)
    if h is None:
        busy = D.dds_ports_in_use(d)
        if not busy:
            raise RunNotLive(f"nothing runs in ROS domain {d}: no lyapgrid run holds it and no DDS participant "
                             "on this host uses it")
        # not a lyapgrid run: someone else's graph lives there; there is no run id to check
        return {"run_id": None, "domain_id": d, "transport": "udp", "run_dir": None, "controller_nodes": None}
    if h.get("run_dir"):
        return live_run(run_dir=h["run_dir"], domain_id=d)
    return {"run_id": h.get("run_id"), "domain_id": d, "transport": h.get("transport", "udp"),
            "run_dir": None, "controller_nodes": None}
