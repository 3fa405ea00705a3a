"""``lyapgrid launch --live``: a Foxglove WebSocket with the run's signals while it goes.

A WebSocket client of our own (tests/ws_client.py, the standard library only: an independent client of
the Foxglove WebSocket protocol) connects while a short lock-step run goes, receives the five channels'
advertisements, subscribes and checks a few messages of each against what the run recorded.  About
20-30 s on 2 cores.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
TOPICS = ["/live/speed", "/live/terminal_voltage", "/live/efd", "/live/estimate", "/live/law"]

import foxglove  # noqa: E402,F401 - a dependency (pyproject.toml): missing, these tests fail, never skip


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    from .ws_client import watch
    tmp = tmp_path_factory.mktemp("live")
    rd = tmp / "run"
    cmd = [PY, "-m", "lyapgrid.launcher", "--live", "--live-port", "0", "--scenario", "fault54", "--duration", "4",
           "--controller", "LYPF2", "--states", "estimated", "--layout", "grouped", "--record", str(rd), "--json",
           "--no-progress", "--command-timeout", "10"]
    p = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=dict(os.environ, PYTHONPATH=str(REPO), LYAPGRID_STATE_DIR=str(tmp / "state")))
    try:
        end = time.monotonic() + 120
        while not (rd / "graph.json").exists():
            assert p.poll() is None, p.stderr.read()[-2000:]
            assert time.monotonic() < end, "no graph.json"
            time.sleep(0.1)
        g = json.loads((rd / "graph.json").read_text())
        host, port = g["live"]["url"][len("ws://"):].rsplit(":", 1)
        got = watch(host, int(port), TOPICS, n_each=20, timeout=120)
        out, err = p.communicate(timeout=300)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return {"dir": rd, "got": got, "graph": g, "summary": json.loads(out), "stderr": err}


def test_live_channels_are_advertised_and_stream(live_run):
    got, s = live_run["got"], live_run["summary"]
    assert s["status"] == "ok", (s["status"], live_run["stderr"][-2000:])
    assert got["protocol"] in ("foxglove.sdk.v1", "foxglove.websocket.v1") and got["server"]["name"] == "lyapgrid"
    assert sorted(got["channels"]) == sorted(TOPICS)
    assert all(c["encoding"] == "json" for c in got["channels"].values())
    assert live_run["graph"]["live"]["channels"] == TOPICS
    assert s["live"]["messages"] >= 5 * 400 and s["live"]["url"] == live_run["graph"]["live"]["url"]
    for t in TOPICS:
        steps = [m["step"] for m in got["messages"][t]]
        assert len(steps) >= 20 and steps == sorted(steps) and len(set(steps)) == len(steps), t


def test_live_messages_are_the_runs_signals(live_run):
    """Speed and Efd as the bag recorded them at the same step, |V| at the generator buses, the estimator's
    omega as its /gNN/state_estimate said, the law in use."""
    from lyapgrid.bag_reader import read_bag
    import msgs_schema as ms
    b = read_bag(live_run["dir"])
    st, ap = b.plant_state(), b.applied()
    row = {int(k): i for i, k in enumerate(st["step"])}
    msgs = live_run["got"]["messages"]
    gens = [f"G{g:02d}" for g in range(1, 17)]
    for m in msgs["/live/speed"]:
        w = st["X"][row[m["step"]], ms.PLANT_STATE_ROWS.index("omega")]
        assert [m[g] for g in gens] == list(w) and m["t"] == pytest.approx(0.01 * m["step"])
    arow = {int(k): i for i, k in enumerate(ap["step"])}
    for m in msgs["/live/efd"]:
        assert [m[g] for g in gens] == list(ap["efd"][arow[m["step"]]])
    for m in msgs["/live/terminal_voltage"]:
        assert all(0.8 < m[g] < 1.2 for g in gens)
    e7 = b.estimate(7)
    erow = {int(k): i for i, k in enumerate(e7["step"])}
    for m in msgs["/live/estimate"]:
        assert set(m["omega"]) == set(gens) and all(math.isfinite(v) for v in m["omega"].values())
        assert m["omega"]["G07"] == float(e7["x"][erow[m["step"]], 1])
    laws = [m for m in msgs["/live/law"] if m["step"] >= 5]
    assert laws and all(m[g] == "LYPF2" for m in laws for g in gens) and all(m["fallback"] == [] for m in laws)
    assert np.isfinite([m["G01"] for m in msgs["/live/speed"]]).all()


def test_live_refused_where_it_cannot_listen(tmp_path):
    r = subprocess.run([PY, "-m", "lyapgrid", "launch", "--live", "--live-port", "70000", "--duration", "1",
                        "--record", str(tmp_path / "r")], cwd=REPO, capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, LYAPGRID_STATE_DIR=str(tmp_path / "state")))
    err = [line for line in r.stderr.strip().splitlines() if "warning" not in line]
    assert r.returncode == 2 and len(err) == 1 and "--live-port 70000: not a port number" in err[0], r.stderr
    r = subprocess.run([PY, "-m", "lyapgrid", "launch", "--live-every", "2", "--duration", "1",
                        "--record", str(tmp_path / "r")], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "go with --live" in r.stderr
