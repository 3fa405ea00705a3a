"""The execution layer (lyapgrid/execution.py) on an embedded Dask LocalCluster, and its bad input."""
from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import time

import pytest

from lyapgrid import execution
from lyapgrid.errors import UserError

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def slow_square(x):
    """Later inputs finish first (completion order is the reverse of the input order)."""
    time.sleep(0.05 * (4 - x))
    return x * x, os.getpid()


def fails_on_three(x):
    if x == 3:
        raise ValueError("three is bad")
    return x


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_results_in_input_order_whatever_the_completion_order_with_progress():
    seen, lines = [], []
    out = execution.map_tasks(slow_square, range(5), n_workers=2, progress=lines.append, unit="cases",
                              on_result=lambda i, r, st: seen.append((i, st.done, st.running, st.left)),
                              label=lambda x, r: f"x={x}")
    assert [r[0] for r in out] == [0, 1, 4, 9, 16]
    assert len({r[1] for r in out}) == 2 and os.getpid() not in {r[1] for r in out}   # two worker processes
    assert sorted(i for i, *_ in seen) == list(range(5)) and [d for _, d, _, _ in seen] == [1, 2, 3, 4, 5]
    assert all(d + run + left == 5 and 0 <= run <= 2 for _, d, run, left in seen)
    assert len(lines) == 5 and all("cases done" in ln and "running" in ln and "left" in ln for ln in lines)
    assert "ETA" in lines[0] and "ETA" not in lines[-1] and lines[-1].startswith("5/5 cases done")


def test_one_worker_runs_in_this_process_with_the_same_results():
    out = execution.map_tasks(slow_square, range(3), n_workers=1)
    assert [r[0] for r in out] == [0, 1, 4] and {r[1] for r in out} == {os.getpid()}


def test_a_failing_task_raises_its_own_error():
    with pytest.raises(ValueError, match="three is bad"):
        execution.map_tasks(fails_on_three, range(5), n_workers=2)


def test_session_keeps_one_cluster_for_several_maps():
    with execution.session(n_workers=2) as eng:
        a = execution.map_tasks(slow_square, range(3))
        client = eng.client
        b = execution.map_tasks(slow_square, range(3, 5))
        assert eng.client is client and client is not None
        assert {r[1] for r in a + b} <= set(eng.client.run(os.getpid).values())
    assert eng.client is None and eng.cluster is None


def test_status_line_and_eta():
    st = execution.Status(total=10, done=2, running=2, elapsed_s=60.0, unit="cases")
    assert st.left == 6 and st.eta_s == pytest.approx(240.0)
    assert st.line() == "2/10 cases done, 2 running, 6 left, 1m00s elapsed, ETA 4m00s"
    assert execution.Status(10, 0, 2, 5.0).eta_s is None


@pytest.mark.parametrize("text,want", [("tcp://10.0.0.5:8786", "tcp://10.0.0.5:8786"),
                                       ("10.0.0.5:8786", "tcp://10.0.0.5:8786"),
                                       ("tls://host.example:9000", "tls://host.example:9000"), ("", None)])
def test_scheduler_addresses(text, want):
    assert execution.scheduler_address(text) == want


@pytest.mark.parametrize("text", ["tcp://10.0.0.5", "http://10.0.0.5:8786", "tcp://:8786", "tcp://h:99999", "h:port"])
def test_bad_scheduler_addresses_are_one_line_errors(text):
    with pytest.raises(UserError, match="--scheduler"):
        execution.scheduler_address(text)


def test_bad_worker_count(monkeypatch):
    monkeypatch.setenv("LYAPGRID_WORKERS", "two")
    with pytest.raises(UserError, match="LYAPGRID_WORKERS"):
        execution.local_workers()
    monkeypatch.setenv("LYAPGRID_WORKERS", "1")
    assert execution.local_workers() == 1


def test_unreachable_scheduler_is_a_one_line_error_within_seconds():
    addr = f"tcp://127.0.0.1:{free_port()}"        # nothing listens there
    t0 = time.perf_counter()
    with pytest.raises(UserError, match="cannot reach the Dask scheduler"):
        execution.map_tasks(math.sqrt, [1.0, 4.0], scheduler=addr)
    assert time.perf_counter() - t0 < 15


def test_a_scheduler_without_workers_is_a_one_line_error(monkeypatch, tmp_path):
    port = free_port()
    p = subprocess.Popen([sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", str(port),
                          "--no-dashboard", "--dashboard-address", "127.0.0.1:0"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        monkeypatch.setenv("LYAPGRID_WAIT_WORKERS_S", "1")
        for _ in range(3):                                 # the scheduler may still be starting
            try:
                execution.map_tasks(math.sqrt, [1.0, 4.0], scheduler=f"tcp://127.0.0.1:{port}")
            except UserError as e:
                if "no workers" in str(e):
                    assert "dask worker tcp://127.0.0.1:" in str(e)
                    break
                time.sleep(2)
        else:
            pytest.fail("no 'has no workers' error")
    finally:
        os.killpg(p.pid, 9)
        p.wait(timeout=30)


def _start(*args):
    env = {**os.environ, "PYTHONPATH": REPO}
    return subprocess.Popen([sys.executable, "-m", "lyapgrid", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=REPO, env=env)


def test_cli_bad_input_names_the_problem(tmp_path):
    """Unreachable scheduler, unknown bus, unknown controller: one line each on stderr, no traceback (the
    commands run at the same time)."""
    addr = f"tcp://127.0.0.1:{free_port()}"
    cases = [(["--buses", "54", "--controllers", "PSS", "--scheduler", addr],
              ["cannot reach the Dask scheduler at " + addr]),
             (["--buses", "99"], ["no bus 99"]),
             (["--buses", "54", "--controllers", "PSS", "NOPE"], ["unknown controller", "NOPE"])]
    t0 = time.perf_counter()
    procs = [(_start("study", "atlas", *args, "--out", str(tmp_path / f"o{k}")), args, words)
             for k, (args, words) in enumerate(cases)]
    for p, args, words in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 2 and all(w in err for w in words), (args, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
    assert time.perf_counter() - t0 < 60
    assert not any((tmp_path / f"o{k}" / "atlas.csv").exists() for k in range(len(cases)))


@pytest.mark.parametrize("opts,words", [
    ({"buses": ["99"]}, ["no bus 99"]), ({"buses": ["5"]}, ["islands"]),
    ({"buses": ["54"], "controllers": ["PSS,NOPE"]}, ["unknown controller", "NOPE"]),
    ({"buses": ["54"], "lines": ["1-2"]}, ["no line 1-2"]), ({"buses": ["54"], "lines": ["53_54"]}, ["not a line A-B"]),
    ({"buses": ["x54"]}, ["'x54' is not a bus number"]), ({"buses": ["54"], "tol_ms": 0.0}, ["--tol-ms"]),
    ({"buses": ["54"], "seeds": 0}, ["--seeds"]), ({"buses": ["54"], "tve": -1.0}, ["--tve"]),
    ({"buses": ["54"], "workers": 0}, ["--workers"])])
def test_atlas_options_are_checked_before_anything_runs(opts, words):
    from lyapgrid.studies import atlas
    with pytest.raises(UserError) as e:
        atlas.run(opts, lambda m: pytest.fail(f"progress before the check: {m}"))
    assert all(w in str(e.value) for w in words), str(e.value)
