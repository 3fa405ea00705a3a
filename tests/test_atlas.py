"""The transient-stability atlas (lyapgrid study atlas): its cases and table, on a real Dask cluster
(`dask scheduler` + two `dask worker` processes on 127.0.0.1), with a worker killed mid-atlas, and
interrupted by SIGINT and resumed.  The atlas is tiny (2 faults x 2 laws, 16 ms bisection)."""
from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from lyapgrid.errors import UserError
from lyapgrid.studies import atlas

REPO = Path(__file__).resolve().parent.parent
TINY = ["--buses", "54", "60", "--lines", "53-54", "60-61", "--controllers", "PSS", "AVR", "--tol-ms", "16"]
TINY_OPTS = {"buses": ["54", "60"], "lines": ["53-54", "60-61"], "controllers": ["PSS", "AVR"], "tol_ms": 16.0}
# The kill and resume tests need cases that last (a compiled plant bisects a tiny case in well under a second):
# two laws that survive the fault, so that every case is a full 1 ms bisection of about 12 simulations.
SLOW = ["--buses", "54", "60", "--lines", "53-54", "60-61", "--controllers", "PSS", "LYPF2", "--tol-ms", "1"]
SLOW_OPTS = {"buses": ["54", "60"], "lines": ["53-54", "60-61"], "controllers": ["PSS", "LYPF2"], "tol_ms": 1.0}
CCT_COLS = ("bus", "line", "circuit", "controller", "seed", "cct_ms", "bracket_lo_ms", "bracket_hi_ms",
            "simulations", "note")
RESULT_COLS = CCT_COLS + ("W_tk", "wtk_stable")


# ----------------------------------------------------------------------------------------- cheap parts
def test_contingencies_every_bus_and_every_line_islanding_ones_listed():
    faults, excluded = atlas.contingencies()
    from grid_sim_node.data import load_grid
    grid = load_grid()
    pairs = sum(2 for _ in grid.raw["branches"])
    assert len(faults) + len(excluded) == pairs == 172
    gens = {int(b) for b in grid.gen_bus}
    # a generator's step-up transformer islands its machine: its terminal bus is never screened
    assert not {f.bus for f in faults} & gens
    assert {e["bus"] for e in excluded} >= gens
    ex = {(e["bus"], e["line"]): e["islands"] for e in excluded}
    assert ex[(54, "1-54")] == [1] and ex[(68, "19-68")] == [4, 5, 19, 20]
    # the paper's three faults are cases, the double line 47-48 gives two
    assert atlas.Fault(54, (53, 54)) in faults and atlas.Fault(60, (60, 61)) in faults
    assert atlas.Fault(47, (47, 48), 1) in faults and atlas.Fault(47, (47, 48), 2) in faults
    assert len(faults) == 136


def test_fault_scenario_is_the_shipped_one_and_runs_the_same():
    from grid_sim_node.scenario import fault_scenario, load_scenario
    from lyapgrid.studies.common import RunSpec, execute
    shipped, built = load_scenario("fault54"), fault_scenario(54, (53, 54))
    assert built.fault == shipped.fault and built.timed_events() == shipped.timed_events()
    kw = dict(controller="PSS", duration=1.5, fault_start=1.0, fault_duration=0.1, keep=("t", "X"))
    a, b = execute(RunSpec(scenario="fault54", **kw)), execute(RunSpec(scenario=built, **kw))
    assert np.array_equal(a["X"], b["X"]) and a["events"] == b["events"]


def _row(**kw):
    r = {c: None for c in atlas.COLUMNS}
    r.update(bus=54, line="53-54", circuit=1, controller="PSS", seed=0, cct_ms=None, bracket_lo_ms=1200.0,
             bracket_hi_ms=float("inf"), simulations=6, note="stable up to 1200 ms", W_tk=1 / 3,
             wtk_stable=True, wall_s=1.5, cpu_s=1.25, worker="h:1", finished_utc="x")
    r.update(atlas.Settings().columns())
    r.update(kw)
    return r


def test_table_round_trip_partial_line_settings_and_lock(tmp_path):
    t = atlas.Table(tmp_path)
    t.append(_row())
    t.append(_row(controller="AVR", cct_ms=221.9, bracket_lo_ms=221.875, bracket_hi_ms=230.46875, note=""))
    with open(t.path, "a") as f:
        f.write("54,53-54,1,LYP1,0,12")                  # a row cut short by a kill
    rows = t.read()
    assert len(rows) == 2 and t.path.read_text().endswith("\n")
    assert rows[0]["W_tk"] == 1 / 3 and rows[0]["bracket_hi_ms"] == float("inf") and rows[0]["cct_ms"] is None
    assert rows[1]["cct_ms"] == 221.9 and rows[1]["bracket_hi_ms"] == 230.46875 and rows[0]["wtk_stable"] is True
    with open(t.path, newline="") as f:                   # plain CSV: one header, one row per case
        table = list(csv.reader(f))
    assert tuple(table[0]) == atlas.COLUMNS and len(table) == 3 and {r[-1] for r in table[1:]} == {rows[0]["code_version"]}
    assert table[1][atlas.COLUMNS.index("bracket_hi_ms")] == "inf" and table[1][atlas.COLUMNS.index("W_tk")] == repr(1 / 3)
    other = atlas.Settings(tol_ms=4.0).columns()
    with pytest.raises(UserError, match="tol_ms"):
        atlas.check_settings(rows, other, t.path)
    atlas.check_settings(rows, atlas.Settings().columns(), t.path)
    t.lock()
    try:
        with pytest.raises(UserError, match="another atlas run"):
            atlas.Table(tmp_path).lock()
    finally:
        t.unlock()
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "atlas.csv").write_text("a,b\n1,2\n")
    with pytest.raises(UserError, match="not an atlas table"):
        atlas.Table(tmp_path / "bad").read()


# ------------------------------------------------------------------------------------- real clusters
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(mark=None):
    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "LYAPGRID_PROGRESS": "never"}
    if mark:
        env["LYAPGRID_TEST_MARK"] = mark
    return env


def _marked(mark) -> list:
    """Processes still alive that carry ``mark`` in their environment."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit() and int(d.name) != os.getpid():
            try:
                if f"LYAPGRID_TEST_MARK={mark}".encode() in (d / "environ").read_bytes():
                    out.append(int(d.name))
            except OSError:
                pass
    return out


def _kill_marked(mark):
    for pid in _marked(mark):
        try:
            os.kill(pid, signal.SIGKILL)
        except OSError:
            pass


class Cluster:
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1 (free ports), killed at the end."""

    def __init__(self, tmp):
        self.mark = uuid.uuid4().hex
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.procs = {}
        dask = [sys.executable, "-m", "dask"]
        self.logs = Path(tmp)
        self.procs["scheduler"] = subprocess.Popen(
            dask + ["scheduler", "--host", "127.0.0.1", "--port", str(self.port), "--no-dashboard",
                    "--dashboard-address", "127.0.0.1:0"],
            env=_env(self.mark), stdout=subprocess.DEVNULL, stderr=open(self.logs / "scheduler.log", "w"),
            start_new_session=True)
        for k in (0, 1):
            self.procs[f"w{k}"] = subprocess.Popen(
                dask + ["worker", self.address, "--nthreads", "1", "--nworkers", "1", "--no-nanny", "--no-dashboard",
                        "--name", f"w{k}", "--host", "127.0.0.1", "--local-directory", str(self.logs / f"w{k}")],
                env=_env(self.mark), stdout=subprocess.DEVNULL, stderr=open(self.logs / f"w{k}.log", "w"),
                start_new_session=True, cwd=str(self.logs))
        from distributed import Client
        self.client = Client(self.address, timeout=60, set_as_default=False)
        self.client.wait_for_workers(2, timeout=120)

    def pids(self) -> dict:
        """Worker address -> pid (the worker processes themselves: --no-nanny)."""
        return self.client.run(os.getpid)

    def close(self):
        try:
            self.client.close(timeout=5)
        except Exception:
            pass
        for p in self.procs.values():
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except OSError:
                pass
            p.wait(timeout=30)
        _kill_marked(self.mark)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = Cluster(tmp_path_factory.mktemp("dask"))
    try:
        yield c
    finally:
        c.close()
        assert not _marked(c.mark)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny atlas computed in this process (one worker: no Dask at all)."""
    out = tmp_path_factory.mktemp("ref")
    res = atlas.run({**TINY_OPTS, "workers": 1, "out": str(out)}, lambda m: None)
    assert res["computed"] == 4 and res["resumed"] == 0
    return res, read_csv(out / "atlas.csv")


@pytest.fixture(scope="module")
def slow_reference(tmp_path_factory):
    """The SLOW atlas computed in this process, without W_tk (one worker: no Dask at all)."""
    out = tmp_path_factory.mktemp("ref_slow")
    res = atlas.run({**SLOW_OPTS, "workers": 1, "out": str(out), "no_wtk": True}, lambda m: None)
    assert res["computed"] == 4 and all(c["cct_ms"] is not None for c in res["cases"])
    return res, read_csv(out / "atlas.csv")


def read_csv(path) -> list:
    with open(path) as f:
        return list(csv.DictReader(f))


def lyapgrid_atlas(out, *extra, env=None, wait=True, case=TINY):
    cmd = [sys.executable, "-m", "lyapgrid", "study", "atlas", *case, "--out", str(out), "--json", *extra]
    # SIGINT at its default in the child, as under a terminal's Ctrl-C: a test run started in the background
    # by a non-interactive shell inherits SIGINT ignored, and Python then keeps it ignored (no KeyboardInterrupt)
    p = subprocess.Popen(cmd, env=env or _env(), cwd=str(REPO), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True,
                         preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    if not wait:
        return p
    out_, err = p.communicate(timeout=600)
    assert p.returncode == 0, err[-3000:]
    return json.loads(out_), err


def cells(rows, cols=RESULT_COLS) -> list:
    return [tuple(r[c] for c in cols) for r in rows]


def test_atlas_on_a_real_cluster_equals_the_one_computed_in_process(cluster, request, tmp_path):
    p = lyapgrid_atlas(tmp_path, "--scheduler", cluster.address, wait=False)
    try:
        res, rows = request.getfixturevalue("reference")     # computed here while the cluster works
        out, err = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, err[-3000:]
    got = json.loads(out)
    assert got["computed"] == 4 and "2 workers" in err
    new = read_csv(tmp_path / "atlas.csv")
    assert cells(new) == cells(rows)                    # case for case, the same text of every number
    assert [(c["bus"], c["line"], c["controller"], c["cct_ms"], c["W_tk"]) for c in got["cases"]] == \
        [(c["bus"], c["line"], c["controller"], c["cct_ms"], c["W_tk"]) for c in res["cases"]]
    assert len({r["worker"] for r in new}) == 2        # both workers computed cases
    by = {(c["bus"], c["controller"]): c for c in got["cases"]}
    assert by[(54, "PSS")]["cct_ms"] is not None and by[(54, "PSS")]["simulations"] > 3
    assert (tmp_path / "atlas_network.png").stat().st_size > 10000
    assert (tmp_path / "atlas_cct_distribution.png").stat().st_size > 5000


def test_killing_a_worker_mid_atlas_loses_and_repeats_no_case(cluster, slow_reference, tmp_path):
    _, rows = slow_reference
    p = lyapgrid_atlas(tmp_path, "--scheduler", cluster.address, "--no-wtk", wait=False, case=SLOW)
    try:
        victim = None
        t0 = time.time()
        while victim is None and time.time() - t0 < 300 and p.poll() is None:
            busy = {a: ks for a, ks in cluster.client.processing().items()
                    if any(str(k).startswith("lyapgrid-atlas") for k in ks)}
            if len(busy) == 2 and (tmp_path / "atlas.csv").exists():   # one case in, both workers busy
                victim = sorted(busy)[0]
            else:
                time.sleep(0.05)
        assert victim is not None, "the atlas never kept both workers busy"
        os.kill(cluster.pids()[victim], signal.SIGKILL)
        out, err = p.communicate(timeout=600)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, err[-3000:]
    got = json.loads(out)
    new = read_csv(tmp_path / "atlas.csv")
    keys = [(r["bus"], r["line"], r["controller"]) for r in new]
    assert len(keys) == len(set(keys)) == 4 and got["computed"] == 4
    assert cells(new, CCT_COLS) == cells(rows, CCT_COLS)
    assert len(cluster.client.scheduler_info()["workers"]) == 1   # the victim is really gone


def test_a_worker_with_other_code_is_refused(cluster):
    """Every task first compares its worker's code version and numerical libraries with the client's."""
    from lyapgrid import execution
    with execution.Engine(cluster.address) as eng:
        eng.start()
        assert eng.map(abs, [-1, -2]) == [1, 2]
        eng._expected = {**eng._expected, "code_version": "v0-other"}
        with pytest.raises(execution.WorkerMismatch, match="runs other code: code_version"):
            eng.map(abs, [-3])


def test_interrupted_atlas_resumes_and_computes_only_the_missing_cases(slow_reference, tmp_path):
    _, rows = slow_reference
    mark = uuid.uuid4().hex
    env = {**_env(mark), "LYAPGRID_WORKERS": "2"}
    p = lyapgrid_atlas(tmp_path, "--no-wtk", env=env, wait=False, case=SLOW)
    try:
        t0 = time.time()
        while time.time() - t0 < 300 and p.poll() is None:
            if (tmp_path / "atlas.csv").exists() and len(read_csv(tmp_path / "atlas.csv")) >= 1:
                break
            time.sleep(0.1)
        os.killpg(p.pid, signal.SIGINT)                  # Ctrl-C: the whole process group
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 130, err[-3000:]
    assert "interrupted" in err and "Traceback" not in err
    first = read_csv(tmp_path / "atlas.csv")
    k = len(first)
    assert 1 <= k < 4, "the atlas finished before the interrupt: nothing to resume"
    t0 = time.time()
    while _marked(mark) and time.time() - t0 < 10:       # the embedded cluster went with the command
        time.sleep(0.2)
    assert not _marked(mark)
    got, err = lyapgrid_atlas(tmp_path, "--no-wtk", env=env, case=SLOW)
    assert got["resumed"] == k and got["computed"] == 4 - k and f"{k} already in" in err
    final = read_csv(tmp_path / "atlas.csv")
    keys = [(r["bus"], r["line"], r["controller"]) for r in final]
    assert len(keys) == len(set(keys)) == 4
    assert cells(final, CCT_COLS) == cells(rows, CCT_COLS)
    # the rows of the first run are kept as they were (same worker, same finishing time)
    before = {(r["bus"], r["line"], r["controller"]): r for r in first}
    assert all(r == before[(r["bus"], r["line"], r["controller"])] for r in final if
               (r["bus"], r["line"], r["controller"]) in before)
    # a third run has nothing to do
    got, _ = lyapgrid_atlas(tmp_path, "--no-wtk", env=env, case=SLOW)
    assert got["computed"] == 0 and got["resumed"] == 4
    # other settings in the same folder are refused, not mixed
    p = subprocess.run([sys.executable, "-m", "lyapgrid", "study", "atlas", *SLOW[:-1], "8", "--no-wtk",
                        "--out", str(tmp_path)], env=env, cwd=str(REPO), capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "tol_ms" in p.stderr and len(p.stderr.strip().splitlines()) == 1
