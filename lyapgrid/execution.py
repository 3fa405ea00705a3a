"""Many independent tasks on Dask distributed: an embedded ``LocalCluster``, or a cluster of machines.

:func:`map_tasks` maps a picklable function over inputs and returns the results in the order of the
inputs, whichever worker ran which task and in whatever order they finished.  Every task is a pure
function of its input (noise is seeded), so the results are the same bit for bit in this process, on
the local cluster or on a remote one; only timing facts differ.

Where the tasks run:

* ``scheduler="tcp://HOST:8786"`` (``--scheduler``, or ``LYAPGRID_SCHEDULER``): an existing Dask
  cluster (``dask scheduler`` on one machine, ``dask worker tcp://HOST:8786`` on each; docs/studies.md).
  An unreachable address is a one-line :class:`~lyapgrid.errors.UserError` after ``connect_timeout`` s;
  a scheduler without workers one after ``LYAPGRID_WAIT_WORKERS_S`` (default 60) s.  Every task
  first checks that its worker runs the same lyapgrid code version and numerical libraries as this
  process (:class:`WorkerMismatch` otherwise): results from two code versions are never mixed.
* otherwise an embedded ``LocalCluster`` of worker processes (one thread each) on this machine, one
  per core or ``LYAPGRID_WORKERS`` (``--workers``), forked from a fork server that imported the
  simulator once (``PRELOAD``), no dashboard, Dask's logging at ERROR, bound to
  127.0.0.1 on free ports (no clash with another cluster's 8786/8787); closed when the work ends, also on Ctrl-C (running tasks are killed);
* in this process, without Dask, when one local worker is asked for or there is a single task.

A lost worker (killed, machine gone) is Dask's business: the scheduler reschedules its tasks on the
others, each task's result arrives once.  ``on_result(i, result, status)`` is called in this process as
each task finishes (a study stores its rows there, so an interrupted run loses no finished work);
``progress(line)`` gets one line per finished task with cases done, running and left and an ETA.

:func:`session` keeps one engine (one cluster) across several maps, e.g. the studies of one report.
"""
from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from dataclasses import dataclass

from lyapgrid.errors import UserError

ENV_WORKERS = "LYAPGRID_WORKERS"
ENV_SCHEDULER = "LYAPGRID_SCHEDULER"
ENV_WAIT_WORKERS = "LYAPGRID_WAIT_WORKERS_S"
POLL_S = 0.05


class WorkerMismatch(UserError):
    """A remote worker runs other code (lyapgrid version or numerical libraries) than this process."""


class TaskFailed(RuntimeError):
    """A task raised, or Dask gave up on it (it killed several workers in turn)."""


# ---------------------------------------------------------------------------------------- settings
def local_workers() -> int:
    """Worker processes of the embedded cluster: the cores, or ``LYAPGRID_WORKERS`` (at most the cores)."""
    cores = os.cpu_count() or 1
    raw = os.environ.get(ENV_WORKERS, "").strip()
    if not raw:
        return cores
    try:
        n = int(raw)
    except ValueError:
        raise UserError(f"{ENV_WORKERS} must be a whole number >= 1, got {raw!r}") from None
    if n < 1:
        raise UserError(f"{ENV_WORKERS} must be a whole number >= 1, got {raw!r}")
    return min(n, cores)


def scheduler_address(text) -> str | None:
    """``tcp://HOST:PORT`` (also tls://, ws://, wss://; a bare ``HOST:PORT`` means tcp), or None for the
    embedded cluster; anything else is a one-line UserError."""
    if text is None or not str(text).strip():
        return None
    s = str(text).strip()
    proto, sep, rest = s.partition("://")
    if not sep:
        proto, rest = "tcp", s
    if proto not in ("tcp", "tls", "ws", "wss"):
        raise UserError(f"--scheduler {s!r}: the protocol must be tcp://, tls://, ws:// or wss://")
    host, colon, port = rest.rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"--scheduler {s!r}: expected {proto}://HOST:PORT, e.g. tcp://10.0.0.5:8786")
    return f"{proto}://{host}:{int(port)}"


def add_execution_arguments(p):
    """``--scheduler`` and ``--workers`` for a study with many independent simulations."""
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the simulations on this Dask cluster (dask scheduler + dask worker processes; "
                        f"default: ${ENV_SCHEDULER}, else an embedded cluster on this machine)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help=f"worker processes of the embedded cluster (default: ${ENV_WORKERS}, else one per core)")


def engine_options(opts) -> dict:
    """``scheduler``/``n_workers`` of a study's options (dict or argparse Namespace), checked."""
    get = opts.get if isinstance(opts, dict) else (lambda k, d=None: getattr(opts, k, d))
    n = get("workers")
    if n is not None and (isinstance(n, bool) or int(n) < 1):
        raise UserError(f"--workers must be a whole number >= 1, got {n!r}")
    return {"scheduler": get("scheduler"), "n_workers": None if n is None else int(n)}


# ------------------------------------------------------------------------------------------ status
def _hms(s) -> str:
    if s is None or s != s:
        return "?"
    s = int(round(s))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{(s % 3600) // 60:02d}m"


@dataclass(frozen=True)
class Status:
    """Where a map stands: ``done + running + left == total`` (``left``: not started yet)."""
    total: int
    done: int
    running: int
    elapsed_s: float
    unit: str = "tasks"

    @property
    def left(self) -> int:
        return max(0, self.total - self.done - self.running)

    @property
    def eta_s(self) -> float | None:
        """Seconds to go at this run's mean rate so far (None before the first task finished)."""
        if self.done == 0:
            return None
        return self.elapsed_s / self.done * (self.total - self.done)

    def line(self) -> str:
        eta = "" if self.done == self.total else f", ETA {_hms(self.eta_s)}"
        return (f"{self.done}/{self.total} {self.unit} done, {self.running} running, {self.left} left, "
                f"{_hms(self.elapsed_s)} elapsed{eta}")


# ------------------------------------------------------------------------------------------ worker
_BLAS_SETTERS = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads", "openblas_set_num_threads64_",
                 "openblas_set_num_threads", "MKL_Set_Num_Threads")
_BLAS_DONE: set = set()


def single_thread_blas() -> int:
    """Put every BLAS library loaded in this process (numpy's and scipy's OpenBLAS, MKL) on one thread,
    whatever ``OPENBLAS_NUM_THREADS`` was when numpy was imported: a multi-threaded BLAS sums in another
    order and the last digits change (LYPF2's W_tk by 3e-12 relative between a two-thread and a one-thread
    process).  Every task and every simulation calls it, so a result does not depend on the process it
    ran in.  Returns the number of libraries set."""
    import ctypes
    try:
        with open("/proc/self/maps") as f:
            libs = {ln.split()[-1] for ln in f if ".so" in ln and ("openblas" in ln.lower() or "mkl_rt" in ln)}
    except OSError:
        return 0
    n = 0
    for path in sorted(libs - _BLAS_DONE):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _BLAS_SETTERS:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn(1)
                n += 1
                break
        _BLAS_DONE.add(path)
    return n


def _task(fn, expected, x):
    """A task as it runs on a worker: one-thread BLAS, and (remote workers) the code check first."""
    single_thread_blas()
    if expected is not None:
        return _checked_call(fn, expected, x)
    return fn(x)


def worker_facts() -> dict:
    """What must agree between this process and a worker for the results to be the same."""
    import platform
    import numpy
    import scipy
    from lyapgrid import __version__, code_version
    try:
        import numba
        nb = numba.__version__
    except ImportError:
        nb = None
    return {"lyapgrid": __version__, "code_version": code_version(), "python": platform.python_version(),
            "numpy": numpy.__version__, "scipy": scipy.__version__, "numba": nb}


_FACTS: dict | None = None


def _checked_call(fn, expected, x):
    """Run ``fn(x)`` on a remote worker after checking the worker's code against the client's."""
    global _FACTS
    if _FACTS is None:
        _FACTS = worker_facts()
    diff = [f"{k} {_FACTS.get(k)} (client: {v})" for k, v in expected.items()
            if _FACTS.get(k) != v and "unknown" not in (str(_FACTS.get(k)), str(v))]
    if diff:
        import socket
        raise WorkerMismatch(f"worker on {socket.gethostname()} (pid {os.getpid()}) runs other code: "
                             + ", ".join(diff) + "; install the same version on every worker")
    return fn(x)


def _quiet_dask():
    import dask
    for name in ("distributed", "distributed.client", "distributed.scheduler", "distributed.nanny",
                 "distributed.worker", "distributed.core", "distributed.comm"):
        logging.getLogger(name).setLevel(logging.ERROR)
    dask.config.set({"distributed.admin.tick.limit": "60s", "distributed.worker.daemon": True,
                     "distributed.scheduler.allowed-failures": 3,
                     "distributed.comm.timeouts.connect": "10s"})


#: Imported once by the fork server the local workers are forked from (not by every worker).
PRELOAD = ("distributed", "numpy", "scipy.sparse.linalg", "lyapgrid.execution", "lyapgrid.studies.common",
           "lyapgrid.closed_loop", "grid_sim_node.simulation")


def _forkserver():
    """Local workers are forked from one fork server that imported ``PRELOAD``: a worker starts with the
    simulator already imported (spawned ones import it each, ~1-3 s), and exits without tearing the
    interpreter down (closing a spawned worker takes 1.5-3 s, a forked one 0.1 s)."""
    import dask
    dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})
    from distributed.utils import get_mp_context
    get_mp_context().set_forkserver_preload(list(PRELOAD))


@contextlib.contextmanager
def _sigint_blocked():
    """While the local cluster starts, SIGINT is ignored (and blocked, so that one sent meanwhile waits):
    the worker processes spawned now inherit the ignored disposition, so Ctrl-C (sent to the whole
    process group) reaches only this process, which then closes the cluster; a Ctrl-C during the start
    is delivered right after it."""
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)


# ------------------------------------------------------------------------------------------ engine
class Engine:
    """Where tasks run; started on first use, closed by :meth:`close` (or ``with Engine(...)``)."""

    def __init__(self, scheduler=None, n_workers: int | None = None, connect_timeout: float = 5.0):
        self.scheduler = scheduler_address(scheduler if scheduler is not None else os.environ.get(ENV_SCHEDULER))
        self.n_workers = int(n_workers) if n_workers else local_workers()
        if self.n_workers < 1:
            raise UserError(f"--workers must be a whole number >= 1, got {n_workers!r}")
        self.connect_timeout = float(connect_timeout)
        self.client = None
        self.cluster = None
        self._expected = None
        self.keep = False               # a session's engine: start every local worker, not one per task

    # -- lifecycle
    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close(interrupted=exc_type is not None and issubclass(exc_type, KeyboardInterrupt))
        return False

    def inline_for(self, n_tasks: int) -> bool:
        return self.scheduler is None and self.client is None and (self.n_workers == 1 or n_tasks <= 1)

    def start(self, n_tasks: int | None = None):
        """Connect to the scheduler, or start the local cluster (at most one worker per task)."""
        if self.client is not None:
            return self
        _quiet_dask()
        from distributed import Client
        if self.scheduler:
            try:
                self.client = Client(self.scheduler, timeout=self.connect_timeout, set_as_default=False)
            except (OSError, TimeoutError) as e:
                why = " ".join(str(e).split()) or type(e).__name__
                if "timed out" in why.lower():
                    why = "no answer; is `dask scheduler` running there and the port open?"
                raise UserError(f"cannot reach the Dask scheduler at {self.scheduler} within "
                                f"{self.connect_timeout:g} s: {why}") from None
            wait = float(os.environ.get(ENV_WAIT_WORKERS, "60"))
            try:
                self.client.wait_for_workers(1, timeout=wait)
            except (TimeoutError, OSError):
                self.close()
                raise UserError(f"the Dask scheduler at {self.scheduler} has no workers after {wait:g} s; "
                                f"start some with: dask worker {self.scheduler}") from None
            self._expected = worker_facts()
            return self
        from distributed import LocalCluster
        _forkserver()
        n = self.n_workers if n_tasks is None or self.keep else max(1, min(self.n_workers, n_tasks))
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        # No dashboard; the scheduler's HTTP routes (health, metrics) on a free port of 127.0.0.1, never
        # 8787 (dashboard_address=None would still try 8787 and warn when another cluster holds it).
        with _sigint_blocked():
            self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                        dashboard_address="127.0.0.1:0", worker_dashboard_address=None,
                                        scheduler_kwargs={"dashboard": False}, silence_logs=logging.ERROR)
            self.client = Client(self.cluster, set_as_default=False)
        return self

    def close(self, interrupted: bool = False):
        """Close the client (and the local cluster).  ``interrupted``: kill running tasks at once instead
        of letting the workers finish them (Ctrl-C)."""
        client, cluster = self.client, self.cluster
        self.client = self.cluster = None
        with contextlib.suppress(Exception):
            if client is not None:
                client.close(timeout=5)
        if cluster is not None:
            if interrupted:
                import asyncio
                with contextlib.suppress(Exception):
                    cluster.sync(lambda: asyncio.gather(*[w.close(timeout=0.5, reason="interrupted")
                                                          for w in list(cluster.workers.values())]))
            with contextlib.suppress(Exception):
                cluster.close(timeout=20)

    def describe(self, n_tasks: int | None = None) -> str:
        if self.inline_for(n_tasks or 2):
            return "this process (one worker)"
        if self.client is None:
            return f"an embedded Dask cluster (up to {self.n_workers} worker processes)"
        nthreads = self.client.nthreads()
        where = f"the Dask scheduler at {self.scheduler}" if self.scheduler else "an embedded Dask cluster"
        return f"{where}: {len(nthreads)} workers, {sum(nthreads.values())} threads"

    # -- work
    def map(self, fn, inputs, on_result=None, progress=None, label=None, unit="tasks", name=None):
        """``[fn(x) for x in inputs]``, in parallel; see the module docstring."""
        inputs = list(inputs)
        if not inputs:
            return []
        if self.inline_for(len(inputs)):
            return self._map_inline(fn, inputs, on_result, progress, label, unit)
        self.start(len(inputs))
        return self._map_dask(fn, inputs, on_result, progress, label, unit, name)

    def _report(self, i, x, r, st, on_result, progress, label):
        if on_result is not None:
            on_result(i, r, st)
        if progress is not None:
            progress(st.line() + (f": {label(x, r)}" if label else ""))

    def _map_inline(self, fn, inputs, on_result, progress, label, unit):
        single_thread_blas()
        t0 = time.perf_counter()
        out = []
        for i, x in enumerate(inputs):
            r = fn(x)
            out.append(r)
            st = Status(len(inputs), i + 1, 0 if i + 1 == len(inputs) else 1, time.perf_counter() - t0, unit)
            self._report(i, x, r, st, on_result, progress, label)
        return out

    def _map_dask(self, fn, inputs, on_result, progress, label, unit, name):
        from dask.base import tokenize
        from distributed import as_completed
        client = self.client
        n = len(inputs)
        prefix = name or getattr(fn, "__name__", "task")
        t0 = time.perf_counter()
        # keys: unique in this map (the index) and across clients of a shared scheduler (the content)
        keys = [f"lyapgrid-{prefix}-{i}-{tokenize(fn, x)}" for i, x in enumerate(inputs)]
        futs = []
        try:
            futs = client.map(_task, [fn] * n, [self._expected] * n, inputs, key=keys, pure=False)
            index = {f.key: i for i, f in enumerate(futs)}
            out = [None] * n
            left = set(index)
            done = as_completed(futs, loop=client.loop, with_results=False)
            running, t_running = 0, -math.inf
            while left:
                batch = done.next_batch(block=False)
                if not batch:
                    time.sleep(POLL_S)
                    continue
                batch = sorted(batch, key=lambda f: index[f.key])
                for f in batch:
                    if f.status != "finished":
                        self._raise_failed(f, inputs[index[f.key]], label, index[f.key])
                results = client.gather(batch)
                now = time.perf_counter()
                if now - t_running > 1.0:            # at most one look at the workers per second
                    running, t_running = self._running(left - {f.key for f in batch}), now
                for f, r in zip(batch, results):
                    i = index[f.key]
                    out[i] = r
                    left.discard(f.key)
                    f.release()
                    st = Status(n, n - len(left), min(running, len(left)), now - t0, unit)
                    self._report(i, inputs[i], r, st, on_result, progress, label)
            return out
        except BaseException:
            with contextlib.suppress(Exception):
                client.cancel([f for f in futs if not f.done()])
            raise

    def _running(self, keys) -> int:
        """Our tasks being computed now: per worker, those it is processing, at most its threads."""
        try:
            proc = self.client.processing()
            nthreads = self.client.nthreads()
        except Exception:
            return len(keys)
        return sum(min(nthreads.get(w, 1), sum(1 for k in ks if k in keys)) for w, ks in proc.items())

    @staticmethod
    def _raise_failed(f, x, label, i):
        what = f"task {i}"
        if label:
            with contextlib.suppress(Exception):
                what = label(x, None)
        if f.status == "cancelled":
            raise TaskFailed(f"{what}: cancelled by the Dask scheduler (was it stopped or restarted?)")
        exc = f.exception()
        if isinstance(exc, UserError):
            raise exc
        if type(exc).__name__ == "KilledWorker":
            raise TaskFailed(f"{what}: Dask gave up after the task's workers died in turn ({exc})") from None
        raise exc


# ----------------------------------------------------------------------------------------- helpers
_SESSION: Engine | None = None


@contextlib.contextmanager
def session(scheduler=None, n_workers: int | None = None):
    """One engine for every :func:`map_tasks` inside the block that asks for the same place."""
    global _SESSION
    prev = _SESSION
    with Engine(scheduler, n_workers) as eng:
        eng.keep = True
        _SESSION = eng
        try:
            yield eng
        finally:
            _SESSION = prev


def map_tasks(fn, inputs, *, scheduler=None, n_workers: int | None = None, on_result=None, progress=None,
              label=None, unit: str = "tasks", name: str | None = None) -> list:
    """``[fn(x) for x in inputs]`` on the engine of the current :func:`session` (when it runs where
    asked), else on a new one closed afterwards.  See the module docstring."""
    want = scheduler_address(scheduler if scheduler is not None else os.environ.get(ENV_SCHEDULER))
    eng = _SESSION
    if eng is not None and eng.scheduler == want and (n_workers is None or n_workers == eng.n_workers):
        return eng.map(fn, inputs, on_result, progress, label, unit, name)
    with Engine(want, n_workers) as eng:
        return eng.map(fn, inputs, on_result, progress, label, unit, name)
