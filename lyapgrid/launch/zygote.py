"""Fast start-up: one process imports rclpy, numpy, scipy, filterpy and the estimator and controller
cores once, then forks one child per node process.

Python start-up and those imports cost 1-2 s of CPU per process, 2-5 s each when 33 start at once
on 2 cores.  A forked child only creates its ROS context and nodes (``ros_runtime.host``).  The
zygote holds no ROS context and no threads when it forks, and does not import the simulator
(estimator and controller processes must not contain it; the simulator's process imports it
itself).  Protocol on the zygote's stdin/stdout, one JSON line each::

    launcher -> zygote:  {"name", "manifest", "log"}      zygote -> launcher: {"name", "pid"}
    zygote -> launcher:  {"name", "exit": returncode}     (when it reaps a child)

    python -m lyapgrid.launch.zygote      (started by the launcher; ends when its stdin closes)
"""
from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from .procs import REPO, preexec

ZYGOTE_IMPORTS = ("rclpy", "rclpy.node", "rclpy.experimental", "rclpy.executors", "rclpy.parameter",
                  "std_msgs.msg", "rosgraph_msgs.msg", "rcl_interfaces.msg", "rcl_interfaces.srv",
                  "numpy", "ros_runtime.host", "dse_node.node", "dse_node.factory", "lyap_controller_node.node",
                  "lyap_controller_node.registry")


class SpawnError(RuntimeError):
    pass


# ---------------------------------------------------------------------------- the zygote process
def zygote_main() -> int:
    import importlib
    import select
    for m in ZYGOTE_IMPORTS:
        try:
            importlib.import_module(m)
        except Exception as e:            # the child will fail with the full error; say it here too
            print(f"zygote: import {m} failed: {e}", file=sys.stderr, flush=True)
    children = {}                         # pid -> name
    out = sys.stdout
    print(json.dumps({"ready": True}), file=out, flush=True)
    stdin_open = True
    while stdin_open or children:
        if stdin_open:
            r, _, _ = select.select([sys.stdin], [], [], 0.05)
            if r:
                line = sys.stdin.readline()
                if not line:
                    stdin_open = False      # the launcher is gone or done: reap and leave
                else:
                    req = json.loads(line)
                    pid = os.fork()
                    if pid == 0:
                        _child(req)          # never returns
                    children[pid] = req["name"]
                    print(json.dumps({"name": req["name"], "pid": pid}), file=out, flush=True)
        else:
            time.sleep(0.05)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            name = children.pop(pid, None)
            if name is not None:
                rc = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
                print(json.dumps({"name": name, "exit": rc}), file=out, flush=True)
    return 0


def _child(req):
    rc = 1
    try:
        preexec()                                          # own process group, dies with the zygote
        fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        sys.stdout = os.fdopen(1, "w", buffering=1)
        sys.stderr = os.fdopen(2, "w", buffering=1)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        from ros_runtime.host import host_main, read_manifest
        sys.argv = [sys.argv[0], req["manifest"]]
        rc = host_main(read_manifest(req["manifest"]), [sys.argv[0]]) or 0
    except SystemExit as e:
        rc = e.code if isinstance(e.code, int) else 1
        if not isinstance(e.code, int) and e.code is not None:
            print(e.code, file=sys.stderr)
    except BaseException:
        import traceback
        traceback.print_exc()
        rc = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        except Exception:
            pass
        os._exit(rc)


# ---------------------------------------------------------------------------- the launcher's side
class ForkedChild:
    """What the launcher needs of a Popen, for a process the zygote forked."""

    def __init__(self, name, pid, manifest, zygote):
        self.name, self.pid, self.manifest, self._z = name, pid, manifest, zygote
        self.returncode = None

    def poll(self):
        self._z.pump()
        if self.returncode is None and not os.path.exists(f"/proc/{self.pid}") and self._z.proc.poll() is not None:
            self.returncode = -signal.SIGKILL       # the zygote died and took it along
        return self.returncode

    def wait(self, timeout=None):
        end = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if end is not None and time.monotonic() > end:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
            time.sleep(0.02)
        return self.returncode


class Zygote:
    def __init__(self, env, logs: Path):
        self.logs = logs
        self.proc = subprocess.Popen([sys.executable, "-m", "lyapgrid.launch.zygote"], env=env, cwd=str(REPO),
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=open(logs / "zygote.log", "w"), text=True, preexec_fn=preexec)
        self.q = queue.Queue()
        self.children = {}
        self.ready = False
        self._last_pid = None
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            try:
                self.q.put(json.loads(line))
            except ValueError:
                pass
        self.q.put({"eof": True})

    def pump(self, block_s: float = 0.0):
        got = []
        try:
            got.append(self.q.get(timeout=block_s) if block_s else self.q.get_nowait())
            while True:
                got.append(self.q.get_nowait())
        except queue.Empty:
            pass
        for m in got:
            if m.get("ready"):
                self.ready = True
            elif "exit" in m and m["name"] in self.children:
                self.children[m["name"]].returncode = m["exit"]
            elif "pid" in m:
                self._last_pid = m
        return got

    def spawn(self, name, manifest: Path, log: Path, timeout=120.0) -> ForkedChild:
        end = time.monotonic() + timeout
        while not self.ready:
            if self.proc.poll() is not None or time.monotonic() > end:
                raise SpawnError(f"zygote did not start (exit {self.proc.poll()}; see {self.logs}/zygote.log)")
            self.pump(0.05)
        self._last_pid = None
        self.proc.stdin.write(json.dumps({"name": name, "manifest": str(manifest), "log": str(log)}) + "\n")
        self.proc.stdin.flush()
        while self._last_pid is None or self._last_pid["name"] != name:
            if self.proc.poll() is not None or time.monotonic() > end:
                raise SpawnError(f"zygote did not fork {name} (see {self.logs}/zygote.log)")
            self.pump(0.05)
        ch = self.children[name] = ForkedChild(name, self._last_pid["pid"], str(manifest), self)
        return ch

    def close(self):
        try:
            self.proc.stdin.close()
        except Exception:
            pass
        try:
            self.proc.wait(timeout=3)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(timeout=3)
        self.pump()


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.SIG_IGN)      # the launcher ends it by closing stdin
    sys.exit(zygote_main())
