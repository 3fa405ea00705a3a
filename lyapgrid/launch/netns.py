"""The graph as on three hosts, on this one: ``lyapgrid launch --netns``.

Three network namespaces (simulator, estimators, controllers), each with one veth link into a
bridge that lives in a fourth namespace, addresses in 198.18.0.0/15 (set aside for network
benchmarks, RFC 2544) only; nothing is created in the host's own namespace.  Each part runs in its
namespace exactly as it would on a host of its own (``ip netns exec NS python -m lyapgrid.launcher
--file RUN/config/description.json --part sim --peers A,B,C --domain-id N --record RUN/hosts/sim``):
unicast discovery through the three addresses, no multicast, UDP on its one interface, no shared
memory (:mod:`.dds`).  Each namespace also drops, at the ingress of its link, UDP from any address
that is not one of the run's peers (a ``tc`` u32 filter redirecting to a link that is down: this
kernel has no ``gact`` action), so even a participant that knows an address is not matched.

At the end (also on Ctrl-C, SIGTERM, an error): the parts are stopped (SIGINT, then SIGKILL), the
hosts' bag parts merged into ``RUN/bag`` (:func:`lyapgrid.bag_parts.merge_hosts`), every process
left in the namespaces killed and the namespaces deleted (which removes their links).  A janitor
process in a session of its own does the last step if this process is killed (SIGKILL).

Run folder: ``RUN/bag``, ``RUN/hosts/{sim,dse,ctrl}/`` (each part's own run folder: config, logs,
its launch summary), ``RUN/netns.json`` (namespaces, addresses), ``RUN/logs/part_NAME.log``,
``RUN/sim_summary.json``, ``RUN/sim_trajectory.npz`` and ``RUN/launch_summary.json``.
"""
from __future__ import annotations

import ipaddress
import json
import os
import random
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from . import procs as P

HOSTS = ("sim", "dse", "ctrl")               # namespace name suffix == --part value
NET = ipaddress.ip_network("198.18.0.0/15")


class NetnsError(RuntimeError):
    """A namespace operation that failed; one-line reason."""


def parse_links(items) -> dict:
    """["sim:dse:delay=0.02,jitter=0.005,loss=0.01", ...] -> {("sim", "dse"): LinkSpec}; ValueError (one line)."""
    from .linkemu import LinkSpec
    out = {}
    for item in items or ():
        src, sep, rest = str(item).partition(":")
        dst, sep2, spec = rest.partition(":")
        if not (sep and sep2) or src not in HOSTS or dst not in HOSTS or src == dst:
            raise ValueError(f"--link {item}: FROM:TO:delay=S,jitter=S,loss=P with FROM, TO two of {', '.join(HOSTS)}")
        try:
            out[(src, dst)] = LinkSpec.parse(spec)
        except ValueError as e:
            raise ValueError(f"--link {item}: {e}") from None
    return out


def _run(args, check=True) -> subprocess.CompletedProcess:
    try:
        r = subprocess.run(args, capture_output=True, text=True, timeout=30)
    except FileNotFoundError:
        raise NetnsError(f"{args[0]}: not found (iproute2 is needed for --netns)") from None
    if check and r.returncode != 0:
        raise NetnsError(f"{' '.join(args)}: {(r.stderr or r.stdout).strip().splitlines()[-1:] or ['failed']}")
    return r


def namespaces() -> list:
    """Names of the network namespaces of this host (``ip netns list``)."""
    r = _run(["ip", "netns", "list"], check=False)
    return [line.split()[0] for line in r.stdout.splitlines() if line.strip()]


def kill_namespace(ns: str):
    """SIGKILL every process in ``ns``, then delete it (its links go with it)."""
    for _ in range(20):
        r = _run(["ip", "netns", "pids", ns], check=False)
        pids = [int(p) for p in r.stdout.split() if p.isdigit()]
        if not pids:
            break
        for p in pids:
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.1)
    _run(["ip", "netns", "del", ns], check=False)


def dropped_packets(ns: str, dev: str = "eth0") -> int:
    """Packets the peer filter (:meth:`NetLab.allow_only`) of namespace ``ns`` dropped so far."""
    r = _run(["tc", "-s", "-n", ns, "filter", "show", "dev", dev, "ingress"], check=False)
    n = 0
    for line in r.stdout.splitlines():
        parts = line.split()
        if parts[:1] == ["Sent"] and "pkt" in parts:
            n += int(parts[parts.index("pkt") - 1])
    return n


class NetLab:
    """Namespaces linked through a bridge: ``add_host(name)`` gives ``name`` a namespace, a link and
    an address; ``exec_prefix(name)`` runs a command in it; ``destroy()`` removes everything."""

    def __init__(self, prefix: str | None = None):
        self.prefix = prefix or f"lg{secrets.token_hex(2)}"
        base = int(NET.network_address) + 256 * random.randrange(NET.num_addresses // 256)
        self.subnet = ipaddress.ip_network(f"{ipaddress.IPv4Address(base)}/24")
        self.bridge = f"{self.prefix}-br"
        self.ns: dict = {}
        self.addr: dict = {}
        self.filtered: dict = {}
        self._janitor = None
        self._made: list = []
        self.switch = None                        # the user-space switch (links with impairments), a Popen

    @classmethod
    def joining(cls, info: dict) -> "NetLab":
        """A lab that adds hosts to the bridge of another one (``RUN/netns.json``); it removes only its own."""
        lab = cls(info["prefix"])
        lab.subnet = ipaddress.ip_network(info["subnet"])
        lab.bridge = info["bridge_namespace"]
        return lab

    def create(self):
        self._start_janitor()
        self._netns_add(self.bridge)
        b = self.bridge
        _run(["ip", "-n", b, "link", "set", "lo", "up"])
        _run(["ip", "-n", b, "link", "add", "br0", "type", "bridge"])
        _run(["ip", "-n", b, "link", "set", "br0", "up"])
        return self

    def start_switch(self, links: dict, stats: Path, seed: int = 0, timeout: float = 30.0):
        """Impaired directions (``links``: {(from, to): LinkSpec}) through :mod:`.linkemu`: on FROM's
        bridge port, IPv4 frames for TO's address are redirected (tc ingress, u32 + mirred) into a veth
        pair read by the delay lines, which write them into TO's port.  Returns once they run."""
        ready = stats.with_suffix(".ready")
        cmd = ["ip", "netns", "exec", self.bridge, sys.executable, "-m", "lyapgrid.launch.linkemu", "--seed", str(seed),
               "--stats", str(stats), "--ready", str(ready)]
        b = self.bridge
        ingress = set()
        for (src, dst), spec in links.items():
            x, y = f"x{src}{dst}"[:15], f"y{src}{dst}"[:15]
            _run(["ip", "-n", b, "link", "add", x, "type", "veth", "peer", "name", y])
            _run(["ip", "-n", b, "link", "set", x, "up"])
            _run(["ip", "-n", b, "link", "set", y, "up"])
            port = f"v{src}"
            if port not in ingress:
                _run(["tc", "-n", b, "qdisc", "add", "dev", port, "ingress"])
                ingress.add(port)
            _run(["tc", "-n", b, "filter", "add", "dev", port, "parent", "ffff:", "protocol", "ip", "prio", "1", "u32",
                  "match", "ip", "dst", f"{self.addr[dst]}/32", "action", "mirred", "egress", "redirect", "dev", x])
            cmd.append(f"--line={src}:{dst}:{y}:v{dst}:{spec}")
        self.emulated = True
        self.switch = subprocess.Popen(cmd, cwd=str(P.REPO), env=dict(os.environ, PYTHONPATH=str(P.REPO)),
                                       stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                       stderr=open(stats.with_suffix(".log"), "w"), preexec_fn=P.preexec)
        end = time.monotonic() + timeout
        while not ready.exists():
            if self.switch.poll() is not None or time.monotonic() > end:
                raise NetnsError(f"the link emulator did not start (see {stats.with_suffix('.log')})")
            time.sleep(0.05)

    def stop_switch(self) -> dict:
        """Stop the switch; what it counted per direction (its stats file)."""
        if self.switch is None:
            return {}
        if self.switch.poll() is None:
            self.switch.send_signal(signal.SIGINT)
            try:
                self.switch.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.switch.kill()
                self.switch.wait()
        self.switch = None
        return {}

    def _netns_add(self, ns: str):
        if ns in namespaces():
            raise NetnsError(f"network namespace {ns} exists already")
        self._tell(add=ns)                        # the janitor knows it before it exists
        _run(["ip", "netns", "add", ns])
        self._made.append(ns)

    def add_host(self, name: str, index: int | None = None) -> str:
        """A namespace ``PREFIX-name`` with ``eth0`` on the bridge and the address ``.index`` (default:
        the next one); returns the address."""
        ns = f"{self.prefix}-{name}"
        index = index if index is not None else len(self.addr) + 1
        addr = str(self.subnet.network_address + index)
        if ipaddress.ip_address(addr) not in NET:
            raise NetnsError(f"{addr}: outside {NET}")
        self._netns_add(ns)
        port = f"v{name}"[:15]
        _run(["ip", "-n", self.bridge, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns])
        _run(["ip", "-n", self.bridge, "link", "set", port, "master", "br0", "up"])
        _run(["ip", "-n", ns, "addr", "add", f"{addr}/{self.subnet.prefixlen}", "dev", "eth0"])
        _run(["ip", "-n", ns, "link", "set", "eth0", "up"])
        _run(["ip", "-n", ns, "link", "set", "lo", "up"])
        self.ns[name], self.addr[name] = ns, addr
        return addr

    def allow_only(self, name: str, peers) -> bool:
        """Drop UDP arriving on ``name``'s link from any address not in ``peers`` (tc ingress, u32:
        a peer's packets are classified and pass, any other UDP is redirected to a link that is down).
        False (and no filter) when this kernel's tc cannot do it."""
        ns = self.ns[name]
        try:
            _run(["ip", "-n", ns, "link", "add", "lgdrop0", "type", "veth", "peer", "name", "lgdrop1"])
            _run(["tc", "-n", ns, "qdisc", "add", "dev", "eth0", "ingress"])
            for p in peers:
                if p != self.addr[name]:
                    _run(["tc", "-n", ns, "filter", "add", "dev", "eth0", "parent", "ffff:", "protocol", "ip", "prio", "1",
                          "u32", "match", "ip", "src", f"{p}/32", "classid", "1:1"])
            _run(["tc", "-n", ns, "filter", "add", "dev", "eth0", "parent", "ffff:", "protocol", "ip", "prio", "2",
                  "u32", "match", "ip", "protocol", "17", "0xff", "action", "mirred", "egress", "redirect", "dev", "lgdrop0"])
        except NetnsError:
            _run(["tc", "-n", ns, "qdisc", "del", "dev", "eth0", "ingress"], check=False)
            self.filtered[name] = False
            return False
        self.filtered[name] = True
        return True

    def dropped(self, name: str) -> int:
        """Packets the peer filter of ``name`` dropped so far."""
        return dropped_packets(self.ns[name])

    def exec_prefix(self, name: str) -> list:
        return ["ip", "netns", "exec", self.ns[name]]

    def as_dict(self) -> dict:
        return {"prefix": self.prefix, "bridge_namespace": self.bridge, "subnet": str(self.subnet),
                "namespaces": dict(self.ns), "addresses": dict(self.addr), "peer_filter": dict(self.filtered),
                "switch": "kernel bridge" + (", impaired directions through linkemu delay lines"
                                             if getattr(self, "emulated", False) else "")}

    def destroy(self):
        try:
            self.stop_switch()
        except Exception:
            pass
        for ns in reversed(self._made):
            kill_namespace(ns)
        left = [ns for ns in self._made if ns in namespaces()]
        self._made = left
        if not left:
            self._tell(done=True)
        if self._janitor is not None:
            try:
                self._janitor.stdin.close()
                self._janitor.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                pass
            self._janitor = None
        if left:
            raise NetnsError(f"network namespaces left: {', '.join(left)}")

    # the janitor: deletes the namespaces if this process dies without doing it
    def _start_janitor(self):
        self._janitor = subprocess.Popen([sys.executable, "-m", "lyapgrid.launch.netns", "--janitor"],
                                         cwd=str(P.REPO), stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, text=True, start_new_session=True,
                                         env=dict(os.environ, PYTHONPATH=str(P.REPO)))

    def _tell(self, **msg):
        if self._janitor is not None:
            try:
                self._janitor.stdin.write(json.dumps(msg) + "\n")
                self._janitor.stdin.flush()
            except (OSError, ValueError):
                pass


def janitor_main() -> int:
    """Read ``{"add": NS}`` / ``{"done": true}`` lines; at EOF without ``done`` delete every NS named."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    names, done = [], False
    for line in sys.stdin:
        try:
            m = json.loads(line)
        except ValueError:
            continue
        if m.get("add"):
            names.append(m["add"])
        if m.get("done"):
            done = True
    if not done:
        time.sleep(0.5)                         # the parts die with their parent (PDEATHSIG) meanwhile
        for ns in reversed(names):
            kill_namespace(ns)
    return 0


# ---------------------------------------------------------------------------- the run
class NetnsLaunch:
    """``NetnsLaunch(description).run() -> summary``: the three parts in three namespaces."""

    def __init__(self, desc, hooks=()):
        self.desc = desc
        self.hooks = hooks
        self.parts: dict = {}
        self.lab = None
        self.domain = None

    def log(self, msg):
        if not self.desc.settings.quiet:
            print(f"[netns] {msg}", file=sys.stderr, flush=True)

    def check(self):
        from .description import DescriptionError
        from .run import LaunchError
        d = self.desc
        if self.hooks:
            raise LaunchError("--netns: hooks need the launcher's own node, which runs in the simulator's namespace")
        if d.settings.live:
            raise LaunchError("--netns: --live would listen inside the simulator's namespace; run --live on a host "
                              "of its own (--part sim)")
        if os.geteuid() != 0:
            raise LaunchError("--netns: needs root (it creates network namespaces)")
        if shutil.which("ip") is None:
            raise LaunchError("--netns: the ip command (iproute2) is not installed")
        try:
            d.validate()
            split = {h: d.part_processes((h,)) for h in HOSTS}
        except DescriptionError as e:
            raise LaunchError(f"--netns: {e}") from None
        left = [p.name for p in d.process_list() if not any(p.name in v for v in split.values())]
        if left:
            raise LaunchError(f"--netns: process(es) {', '.join(left)} hold nodes of several kinds; the three "
                              "namespaces take the simulator, the estimators and the controllers apart (per-node or "
                              "grouped layout)")
        self.split = split
        try:
            self.links = parse_links(d.settings.links)
        except ValueError as e:
            raise LaunchError(str(e)) from None
        rd = Path(d.record.path).resolve()
        if rd.exists() and not rd.is_dir():
            raise LaunchError(f"--record {rd}: exists and is not a folder")
        if rd.exists() and any(rd.iterdir()) and not d.settings.overwrite:
            raise LaunchError(f"{rd} exists and is not empty (choose another --record or --overwrite)")
        self.run_dir = rd

    def part_description(self) -> Path:
        """The description every part runs (``--file``): the same nodes and processes, one host's settings."""
        from dataclasses import replace
        d = self.desc
        st = replace(d.settings, netns=False, part=(), peers=(), interface=None, domain_id=None, quiet=False,
                     progress=False, overwrite=False, links=())
        pd = replace(d, settings=st)
        p = self.run_dir / "config" / "description.json"
        p.write_text(json.dumps(pd.to_dict(), indent=1, default=str))
        return p

    def spawn(self, host: str, desc_file: Path, peers: list):
        rd, st = self.run_dir, self.desc.settings
        state = rd / "state" / host
        state.mkdir(parents=True, exist_ok=True)
        cmd = self.lab.exec_prefix(host) + [
            sys.executable, "-m", "lyapgrid.launcher", "--file", str(desc_file), "--part", host,
            "--peers", ",".join(peers), "--interface", self.lab.addr[host], "--domain-id", str(self.domain.id),
            "--record", str(rd / "hosts" / host), "--no-progress",
            "--connect-timeout", str(st.connect_timeout_s)]
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(P.REPO)] + ([os.environ["PYTHONPATH"]]
                                                                             if os.environ.get("PYTHONPATH") else [])),
                   LYAPGRID_DOMAIN_DIR=str(state / "domains"), LYAPGRID_STATE_DIR=str(state), PYTHONUNBUFFERED="1")
        out = open(rd / "logs" / f"part_{host}.json", "w")
        err = open(rd / "logs" / f"part_{host}.log", "w")
        p = subprocess.Popen(cmd, cwd=str(P.REPO), env=env, stdout=out, stderr=err, stdin=subprocess.DEVNULL,
                             preexec_fn=P.preexec)
        out.close()
        err.close()
        self.parts[host] = p

    def stop_parts(self, grace_s: float):
        live = {h: p for h, p in self.parts.items() if p.poll() is None}
        for p in live.values():
            try:
                os.killpg(p.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        end = time.monotonic() + grace_s
        while time.monotonic() < end and any(p.poll() is None for p in live.values()):
            time.sleep(0.1)
        for h, p in self.parts.items():
            if p.poll() is None:
                self.log(f"part {h} did not stop on SIGINT; SIGKILL")
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def wait_parts(self) -> None:
        """Until every part has ended; the followers get a while after the leader to see its stop."""
        d, st = self.desc, self.desc.settings
        dur = float(d.sim.parameters.get("duration", 1.0))
        realtime = d.sim.parameters.get("mode", "lockstep") == "realtime"
        limit = st.wall_timeout_s or (st.connect_timeout_s + 90.0 + 20.0 * dur + (dur if realtime else 0))
        t0 = time.monotonic()
        lead_end = None
        while any(p.poll() is None for p in self.parts.values()):
            time.sleep(0.1)
            now = time.monotonic()
            if lead_end is None and self.parts["sim"].poll() is not None:
                lead_end = now
            if lead_end is not None and now - lead_end > 30.0:
                self.log("the simulator's part ended 30 s ago; stopping the others")
                break
            if now - t0 > limit:
                self.log(f"parts still running after {limit:.0f} s; stopping them")
                break

    def run(self) -> dict:
        from ros_runtime.shutdown import Interrupted, install_signal_handlers, ignore_signals
        from . import domain as D
        from .run import STATUS_BY_SIGNAL, LaunchError
        self.check()
        t_launch = time.perf_counter()
        main_thread = threading.current_thread() is threading.main_thread()
        old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main_thread else {}
        try:
            self.domain = D.DomainLock(self.desc.settings.domain_id, {"run_dir": str(self.run_dir), "netns": True})
        except D.DomainError as e:
            raise LaunchError(str(e)) from None
        interrupted, status, reasons = None, "error: did not start", []
        summary = {}
        try:
            if self.run_dir.exists():
                shutil.rmtree(self.run_dir)
            for sub in ("config", "logs", "hosts"):
                (self.run_dir / sub).mkdir(parents=True, exist_ok=True)
            if main_thread:
                install_signal_handlers()
            try:
                desc_file = self.part_description()
                self.lab = NetLab().create()
                for h in HOSTS:
                    self.lab.add_host(h)
                peers = [self.lab.addr[h] for h in HOSTS]
                for h in HOSTS:
                    self.lab.allow_only(h, peers)
                if self.links:
                    seed = int(self.desc.sim.parameters.get("seed", 0))
                    self.lab.start_switch(self.links, self.run_dir / "logs" / "links.json", seed=seed)
                (self.run_dir / "netns.json").write_text(json.dumps({**self.lab.as_dict(), "domain_id": self.domain.id,
                                                                     "pid": os.getpid()}, indent=1))
                self.log(f"namespaces {', '.join(self.lab.ns.values())} on {self.lab.subnet} (bridge in "
                         f"{self.lab.bridge}); peer filter {'on' if all(self.lab.filtered.values()) else 'off'}; "
                         f"domain {self.domain.id}")
                for h in ("dse", "ctrl", "sim"):
                    self.spawn(h, desc_file, peers)
                self.wait_parts()
                status = "ok"
            except Interrupted as e:
                interrupted = e
                status = STATUS_BY_SIGNAL.get(e.signum, "interrupted")
                self.log(f"{status}: stopping the parts")
            except KeyboardInterrupt:
                interrupted = Interrupted(signal.SIGINT)
                status = "interrupted"
            except NetnsError as e:
                status = f"error: {e}"
                self.log(status)
            finally:
                ignore_signals()
                self.stop_parts(self.desc.settings.grace_s + 20.0)
                if self.lab is not None:
                    self.lab.stop_switch()
            summary = self.finish(status, interrupted, t_launch)
        finally:
            try:
                if self.lab is not None:
                    self.lab.destroy()
            except NetnsError as e:
                self.log(str(e))
                reasons.append(str(e))
            self.domain.release()
            for s, h in old.items():
                signal.signal(s, h)
        if interrupted is not None:
            raise interrupted
        return summary

    def part_summary(self, host: str) -> dict:
        try:
            text = (self.run_dir / "logs" / f"part_{host}.json").read_text().strip()
            return json.loads(text) if text else {}
        except (OSError, ValueError):
            return {}

    def finish(self, status: str, interrupted, t_launch) -> dict:
        from lyapgrid.bag_parts import MergeError, merge_hosts
        rd = self.run_dir
        parts = {h: self.part_summary(h) for h in HOSTS}
        lead = parts["sim"]
        degraded = []
        if interrupted is None:
            if not lead:
                status = f"error: the simulator's part printed no summary (see {rd}/logs/part_sim.log)"
            else:
                status = lead.get("status", "error: no status")
                for h in ("dse", "ctrl"):
                    s = parts[h].get("status") or f"no summary (exit {self.parts[h].returncode if h in self.parts else '-'})"
                    if s != "ok":
                        degraded.append(f"part {h}: {s} (see {rd}/logs/part_{h}.log)")
                if status == "ok" and degraded:
                    status = "degraded"
        merged, t0 = {}, time.perf_counter()
        sources = [rd / "hosts" / h for h in HOSTS if (rd / "hosts" / h).is_dir()]
        try:
            merged = merge_hosts(sources, rd, storage=self.desc.record.storage)
            for s in sources:
                shutil.rmtree(s / "parts", ignore_errors=True)
        except (MergeError, OSError, ValueError) as e:
            self.log(f"merging the hosts' bag parts failed ({e}); they stay in {rd}/hosts/*/parts "
                     "(lyapgrid bag merge)")
        links = {}
        try:
            links = json.loads((rd / "logs" / "links.json").read_text()) if self.links else {}
        except (OSError, ValueError):
            pass
        for f in ("sim_summary.json", "sim_trajectory.npz"):
            if (rd / "hosts" / "sim" / f).exists():
                shutil.copy2(rd / "hosts" / "sim" / f, rd / f)
        s = {"status": status, "run_id": lead.get("run_id"), "run_dir": str(rd), "bag": str(rd / "bag"),
             "storage": self.desc.record.storage, "domain_id": self.domain.id, "layout": self.desc.layout,
             "mode": lead.get("mode"), "processes": sum(int(p.get("processes") or 0) for p in parts.values()),
             "startup_s": lead.get("startup_s"), "run_wall_s": lead.get("run_wall_s"),
             "merge_s": time.perf_counter() - t0, "total_wall_s": time.perf_counter() - t_launch,
             "exit_codes": {h: p.returncode for h, p in self.parts.items()}, "degraded": degraded,
             "messages_recorded": merged.get("messages", 0),
             "netns": self.lab.as_dict() if self.lab is not None else None,
             "network": {"discovery": "unicast peers", "peers": list((self.lab.addr if self.lab else {}).values()),
                         "multicast": False, "namespaces": True},
             "parts": {h: {k: p.get(k) for k in ("status", "processes", "startup_s", "degraded", "leads")}
                       for h, p in parts.items()},
             "links": links,
             "sim": lead.get("sim", {})}
        (rd / "launch_summary.json").write_text(json.dumps(s, indent=1, default=str))
        return s


if __name__ == "__main__":
    if sys.argv[1:] == ["--janitor"]:
        sys.exit(janitor_main())
    sys.exit("usage: python -m lyapgrid.launch.netns --janitor   (started by lyapgrid launch --netns)")
