"""The graph over several hosts: unicast-peer DDS profiles, parts, ``lyapgrid launch --netns``.

The namespace tests run the real thing as root: three network namespaces linked through a bridge,
each part of the graph inside its own (``ip netns exec``), discovery by unicast peers only.  They
check that the lock-step result equals the single-host run, that participants from a fourth
namespace (one with Fast DDS's default multicast discovery, one that knows the run's addresses) are
not matched while a participant inside the peer set is, that the sockets are bound to the one
interface with no multicast group joined, and that every namespace and process is gone afterwards,
also after Ctrl-C and SIGKILL.  Every namespace a test creates is deleted by a fixture whatever
happens.  About 60-90 s on 2 cores.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lyapgrid.launch import dds
from lyapgrid.launch.procs import alive

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
PROBE = REPO / "tests" / "netns_probe.py"
CAN_NETNS = hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("ip") is not None and shutil.which("tc") is not None
needs_netns = pytest.mark.skipif(not CAN_NETNS, reason="network namespaces need root, ip and tc")
if os.environ.get("LYAPGRID_REQUIRE_NETNS") == "1" and not CAN_NETNS:   # CI sets it: there these must run
    raise RuntimeError("LYAPGRID_REQUIRE_NETNS=1 but network namespaces are not available (root, ip, tc)")


# ---------------------------------------------------------------------------- no root needed
def test_profile_has_the_peers_and_no_multicast():
    x = dds.profile_xml("198.18.7.2", ("198.18.7.1", "198.18.7.2", "198.18.7.3"), 41)
    import xml.etree.ElementTree as ET
    root = ET.fromstring(x)
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    part = root.find(".//d:participant", ns)
    assert part.get("is_default_profile") == "true"
    peers = [a.text for a in part.findall(".//d:initialPeersList//d:address", ns)]
    assert peers == ["198.18.7.2", "198.18.7.1", "198.18.7.3"]
    assert [a.text for a in part.findall(".//d:metatrafficUnicastLocatorList//d:address", ns)] == ["198.18.7.2"]
    assert [a.text for a in part.findall(".//d:defaultUnicastLocatorList//d:address", ns)] == ["198.18.7.2"]
    assert part.find(".//d:metatrafficMulticastLocatorList", ns) is None and "239.255" not in x
    assert part.find(".//d:useBuiltinTransports", ns).text == "false"
    tr = root.find(".//d:transport_descriptor", ns)
    assert tr.find("d:type", ns).text == "UDPv4" and tr.find("d:maxInitialPeersRange", ns).text == "41"
    assert [a.text for a in tr.findall("d:interfaceWhiteList/d:address", ns)] == ["198.18.7.2"]


def test_peer_lists_and_addresses_are_checked():
    assert dds.parse_peers("198.18.0.1, 198.18.0.2,198.18.0.1") == ("198.18.0.1", "198.18.0.2")
    for bad, why in (("", "no address"), ("198.18.0.1,host-b", "not an IPv4 address"),
                     ("239.255.0.1", "not a unicast"), ("0.0.0.0", "not a unicast")):
        with pytest.raises(dds.PeerError, match=why):
            dds.parse_peers(bad)
    assert dds.own_address(("127.0.0.1", "198.18.254.9")) == "127.0.0.1"
    with pytest.raises(dds.PeerError, match="none of these addresses is this host's"):
        dds.own_address(("198.18.254.9",))
    with pytest.raises(dds.PeerError, match="not an address of this host"):
        dds.own_address(("127.0.0.1",), "198.18.254.9")


def _desc(layout="grouped", **settings):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import controller_assignment
    from lyapgrid.launch import LaunchOptions, description_from_options
    o = LaunchOptions(scenario=load_scenario("fault54"), duration=1.0, controllers=controller_assignment("LYPF2"),
                      record="/tmp/unused", layout=layout, **settings)
    return description_from_options(o)


def test_parts_select_processes_and_descriptions_round_trip():
    from lyapgrid.launch import LaunchDescription
    from lyapgrid.launch.description import DescriptionError
    d = _desc()
    assert d.part_processes(("sim",)) == ["sim"] and d.part_processes(("dse", "ctrl")) == ["dse_group", "ctrl_group"]
    assert d.part_processes(("ctrl_group",)) == ["ctrl_group"]
    per_gen = _desc("per-generator")
    with pytest.raises(DescriptionError, match="--part dse: no process of this description holds only estimator"):
        per_gen.part_processes(("dse",))
    with pytest.raises(DescriptionError, match="--part gpu: not sim, dse, ctrl or a process"):
        d.part_processes(("gpu",))
    assert len(_desc("per-node").part_processes(("dse",))) == 16
    back = LaunchDescription.from_dict(json.loads(json.dumps(d.to_dict())))
    assert back.to_dict() == d.to_dict()
    assert [n.fqn for n in back.nodes] == [n.fqn for n in d.nodes]
    assert back.sim.parameters["scenario"] == d.sim.parameters["scenario"].to_dict()
    with pytest.raises(DescriptionError, match="not a lyapgrid launch description"):
        LaunchDescription.from_dict({"nodes": []})


@pytest.mark.parametrize("args, msg", [
    (["--part", "dse", "--peers", "127.0.0.1"], "--part: every host of a run must use the same ROS domain"),
    (["--part", "dse", "--domain-id", "9"], "--part: say where the other parts run with --peers"),
    (["--part", "dse", "--domain-id", "9", "--peers", "127.0.0.1,198.18.0"], "--peers 198.18.0: not an IPv4"),
    (["--peers", "198.18.254.9", "--domain-id", "9"], "none of these addresses is this host's"),
    (["--netns", "--peers", "127.0.0.1"], "--netns: runs every part itself"),
    (["--layout", "per-generator", "--part", "ctrl", "--domain-id", "9", "--peers", "127.0.0.1"],
     "--part ctrl: no process of this description holds only controller nodes"),
])
def test_host_options_refused_in_one_line(tmp_path, args, msg):
    r = subprocess.run([PY, "-m", "lyapgrid", "launch", "--duration", "1", "--record", str(tmp_path / "r")] + args,
                       cwd=REPO, capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, LYAPGRID_STATE_DIR=str(tmp_path / "state")))
    err = [line for line in r.stderr.strip().splitlines() if "warning" not in line]
    assert r.returncode == 2 and len(err) == 1 and msg in err[0], r.stderr
    assert not (tmp_path / "r").exists()


def test_bag_merge_needs_the_leading_hosts_part(tmp_path):
    from lyapgrid.bag_parts import MergeError, merge_hosts
    from lyapgrid.bag_writer import BagWriter
    w = BagWriter(tmp_path / "host" / "parts" / "dse_group", storage="mcap")
    c = w.add_connection("/grid/events", "std_msgs/msg/String")
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    w.write(c, 1, serialize_message(String(data="{}")))
    w.close({})
    with pytest.raises(MergeError, match="no leading host's part"):
        merge_hosts([tmp_path / "host"], tmp_path / "out")
    with pytest.raises(MergeError, match="no such folder"):
        merge_hosts([tmp_path / "nowhere"], tmp_path / "out")
    r = subprocess.run([PY, "-m", "lyapgrid", "bag", "merge", str(tmp_path / "host")], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "--out" in r.stderr.strip().splitlines()[-1]


# ---------------------------------------------------------------------------- namespaces (root)
@pytest.fixture
def lab_guard():
    """Delete every namespace named in the netns.json of these run folders (and their outsiders)."""
    from lyapgrid.launch.netns import kill_namespace, namespaces
    runs = []
    yield runs
    left = set(namespaces())
    for rd in runs:
        p = Path(rd) / "netns.json"
        if not p.exists():
            continue
        info = json.loads(p.read_text())
        for ns in [f"{info['prefix']}-out"] + list(info["namespaces"].values()) + [info["bridge_namespace"]]:
            if ns in left:
                kill_namespace(ns)


def _start(run_dir: Path, duration: float, *extra):
    cmd = [PY, "-m", "lyapgrid.launcher", "--netns", "--scenario", "fault54", "--duration", str(duration),
           "--controller", "LYPF2", "--states", "estimated", "--layout", "grouped", "--record", str(run_dir),
           "--json", "--no-progress", "--command-timeout", "10", *extra]
    return subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, PYTHONPATH=str(REPO)))


def _wait_for(pred, timeout, what, proc=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the launcher exited ({proc.returncode}) while waiting for {what}: "
                                 f"{proc.stderr.read()[-2000:]}")
        time.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def _connected(run_dir: Path):
    """The simulator runs: the graph was connected and the leader said start."""
    try:
        return "running" in (run_dir / "hosts" / "sim" / "logs" / "sim.log").read_text()
    except OSError:
        return False


def _ns_pids(info) -> set:
    out = set()
    for ns in info["namespaces"].values():
        r = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
        out |= {int(p) for p in r.stdout.split() if p.isdigit()}
    return out


def _sockets(ns: str) -> list:
    r = subprocess.run(["ip", "netns", "exec", ns, "cat", "/proc/net/udp"], capture_output=True, text=True)
    out = []
    for line in r.stdout.splitlines()[1:]:
        h = line.split()[1].split(":")[0]
        out.append(".".join(str(int(h[i:i + 2], 16)) for i in (6, 4, 2, 0)))
    return out


@pytest.fixture(scope="module")
def netns_run(tmp_path_factory):
    """One --netns run (4 s of fault54, LYPF2 on estimates, grouped) with probes while it runs: a
    participant inside the peer set (the simulator's namespace, the run's profile), which pauses the run
    while it looks (7 s) and resumes it, and two in a fourth namespace on the same bridge (4 s): Fast
    DDS defaults (multicast) and one that knows every address."""
    if not CAN_NETNS:
        pytest.skip("network namespaces need root, ip and tc")
    from lyapgrid.launch.netns import NetLab, dropped_packets, kill_namespace, namespaces
    tmp = tmp_path_factory.mktemp("netns")
    rd = tmp / "run"
    proc = _start(rd, 4.0)
    probes, outsider = {}, None
    try:
        _wait_for(lambda: (rd / "netns.json").exists(), 120, "netns.json", proc)
        info = json.loads((rd / "netns.json").read_text())
        _wait_for(lambda: _connected(rd), 120, "the graph to connect", proc)
        outsider = NetLab.joining(info)
        out_addr = outsider.add_host("out", 4)
        peers = list(info["addresses"].values())
        prof = tmp / "outsider.xml"
        prof.write_text(dds.profile_xml(out_addr, tuple(peers), 40))
        dom = str(info["domain_id"])
        run_id = json.loads((rd / "hosts" / "sim" / "graph.json").read_text())["run_id"]
        cmds = {"insider": ["ip", "netns", "exec", info["namespaces"]["sim"], PY, str(PROBE), "--profile",
                            str(rd / "hosts" / "sim" / "config" / "fastdds.xml"), "--pause", run_id, "--seconds", "7"],
                "outsider_default": ["ip", "netns", "exec", outsider.ns["out"], PY, str(PROBE), "--publish"],
                "outsider_peers": ["ip", "netns", "exec", outsider.ns["out"], PY, str(PROBE), "--publish",
                                   "--profile", str(prof)]}
        ps = {k: subprocess.Popen(c + ["--domain", dom, "--out", str(tmp / f"{k}.json")]
                                  + ([] if k == "insider" else ["--seconds", "4"]), cwd=REPO,
                                  env=dict(os.environ, PYTHONPATH=str(REPO)), stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True) for k, c in cmds.items()}
        sockets = {h: _sockets(ns) for h, ns in info["namespaces"].items()}
        maddr = {h: subprocess.run(["ip", "-n", ns, "maddr", "show", "dev", "eth0"], capture_output=True,
                                   text=True).stdout for h, ns in info["namespaces"].items()}
        for k, p in ps.items():
            p.wait(timeout=60)
            probes[k] = json.loads((tmp / f"{k}.json").read_text())
        probes["dropped_at_sim"] = dropped_packets(info["namespaces"]["sim"])
        pids = _ns_pids(info)
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=120)
        if outsider is not None:
            outsider.destroy()
        if (rd / "netns.json").exists():
            i = json.loads((rd / "netns.json").read_text())
            for ns in list(i["namespaces"].values()) + [i["bridge_namespace"]]:
                if ns in namespaces():
                    kill_namespace(ns)
    summary = json.loads(out.strip().splitlines()[-1])
    return {"dir": rd, "summary": summary, "stderr": err, "probes": probes, "info": info, "pids": pids,
            "sockets": sockets, "maddr": maddr, "rc": proc.returncode}


@needs_netns
def test_netns_lockstep_equals_single_host(netns_run, tmp_path, monkeypatch):
    """The three parts in three namespaces give the single-host run's trajectory (and the in-process one)."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.bag_reader import read_bag
    from lyapgrid.closed_loop import build_run, controller_assignment
    from lyapgrid.launch import LaunchOptions
    from lyapgrid.launch.run import Launch
    s = netns_run["summary"]
    assert netns_run["rc"] == 0 and s["status"] == "ok", (s["status"], netns_run["stderr"][-2000:])
    assert s["sim"]["n_fallback_events"] == 0 and s["sim"]["steps"] == 400
    assert {h: p["status"] for h, p in s["parts"].items()} == {"sim": "ok", "dse": "ok", "ctrl": "ok"}
    b = read_bag(netns_run["dir"])
    assert b.closed and b.finished and b.metadata["network"]["discovery"] == "unicast peers"
    assert b.metadata["network"]["multicast"] is False and sorted(b.metadata["network"]["peers"]) == \
        sorted(netns_run["info"]["addresses"].values())
    # every host's part is in the one bag: the estimators', the controllers' and the simulator's topics
    for t in ("/g07/state_estimate", "/g07/excitation", "/g07/pmu", "/grid/plant_state", "/g07/controller_type"):
        assert b.counts.get(t, 0) >= (1 if t.endswith("controller_type") else 400), t
    st = b.plant_state()
    K = len(st["step"])
    assert K == 400 and np.array_equal(st["step"], np.arange(400))
    X = st["X"].reshape(K, -1)
    sim, loop = build_run(load_scenario("fault54"), "LYPF2", states="estimated", seed=0)
    a = sim.run(4.0, loop).arrays()
    assert np.max(np.abs(X - a["X"][:K])) < 1e-9
    assert np.ptp(a["X"][:K, list(a["state_names"]).index("omega_G01")]) > 1e-4
    # the single-host run of the same graph (1.5 s: lock-step runs are a prefix of longer ones)
    monkeypatch.setenv("LYAPGRID_STATE_DIR", str(tmp_path / "state"))
    o = LaunchOptions(scenario=load_scenario("fault54"), duration=1.5, controllers=controller_assignment("LYPF2"),
                      record=str(tmp_path / "single"), states="estimated", layout="grouped", quiet=True,
                      command_timeout_s=10.0, first_step_timeout_s=40.0)
    single = Launch(o).run()
    assert single["status"] == "ok"
    Xs = read_bag(single["run_dir"]).plant_state()["X"].reshape(150, -1)
    assert np.max(np.abs(X[:150] - Xs)) < 1e-9
    assert b.metadata["contexts_sha256"] == read_bag(single["run_dir"]).metadata["contexts_sha256"]


@needs_netns
def test_netns_only_the_peers_take_part(netns_run):
    """No multicast, sockets on the one interface, and nobody from a fourth namespace is matched: not a
    participant with Fast DDS's default (multicast) discovery, not one that lists the run's addresses
    as its peers (the namespaces' peer filter drops it), while one inside the peer set sees the graph."""
    p, info = netns_run["probes"], netns_run["info"]
    graph = {"/grid/sim", "/run/recorder"} | {f"/g{g:02d}/{r}" for g in range(1, 17) for r in ("dse", "controller")}
    ins = set(p["insider"]["nodes"])
    assert p["insider"]["paused"]
    assert graph <= ins, f"the insider did not see the graph: {sorted(graph - ins)[:5]}"
    assert p["insider"]["pmu7_publishers"] == 1 and p["insider"]["excitation7_subscribers"] == 1
    # the graph was live during the outsiders' window: the run finished after they had looked
    finished = (netns_run["dir"] / "sim_summary.json").stat().st_mtime
    assert max(p["outsider_default"]["t1"], p["outsider_peers"]["t1"]) < finished
    for k in ("outsider_default", "outsider_peers"):
        seen = set(p[k]["nodes"])
        assert not (seen & graph), f"{k} matched the graph: {sorted(seen & graph)[:5]}"
        assert p[k]["pmu7_publishers"] == 0 and p[k]["excitation7_subscribers"] == 0
    assert p["dropped_at_sim"] > 0, "the outsider that knows the addresses sent nothing the filter saw"
    # their malformed commands never reached the simulator
    s = netns_run["summary"]
    assert s["sim"]["n_rejected"] == 0
    # every socket of the parts is bound to its namespace's address; no multicast group joined
    for h, addrs in netns_run["sockets"].items():
        assert addrs and set(addrs) <= {info["addresses"][h]}, (h, addrs)
        assert "239.255" not in netns_run["maddr"][h]


@needs_netns
def test_netns_run_leaves_nothing(netns_run):
    from lyapgrid.launch.netns import namespaces
    info = netns_run["info"]
    assert not [ns for ns in namespaces() if ns.startswith(info["prefix"])]
    assert netns_run["pids"] and not [q for q in netns_run["pids"] if alive(q)]
    rd = netns_run["dir"]
    assert not list(rd.glob("hosts/*/parts"))            # merged into RUN/bag
    assert (rd / "sim_trajectory.npz").exists() and json.loads((rd / "launch_summary.json").read_text())["status"] == "ok"


@needs_netns
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["SIGINT", "SIGKILL"])
def test_netns_signal_removes_everything(tmp_path, lab_guard, sig):
    """Ctrl-C: the parts stop in order, the bag is merged, the namespaces are deleted (exit 130).
    SIGKILL: the parts die with the launcher and the janitor deletes the namespaces; the hosts' parts
    are left, and ``lyapgrid bag merge`` makes one bag of them."""
    from lyapgrid.bag_reader import read_bag
    from lyapgrid.launch.netns import namespaces
    rd = tmp_path / "run"
    lab_guard.append(rd)
    proc = _start(rd, 30.0)
    try:
        _wait_for(lambda: (rd / "netns.json").exists(), 120, "netns.json", proc)
        info = json.loads((rd / "netns.json").read_text())
        _wait_for(lambda: _connected(rd), 120, "the graph to connect", proc)
        time.sleep(4.0)                               # step 0 waits for the last links; then steps go
        pids = _ns_pids(info)
        assert len(pids) >= 6                         # 3 part launchers, their zygotes and node processes
        proc.send_signal(sig)
        proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    _wait_for(lambda: not [ns for ns in namespaces() if ns.startswith(info["prefix"])], 30, "the namespaces to go")
    _wait_for(lambda: not [q for q in pids if alive(q)], 30, "the processes to go")
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert json.loads((rd / "launch_summary.json").read_text())["status"] == "interrupted"
        b = read_bag(rd)
    else:
        assert list(rd.glob("hosts/*/parts"))
        r = subprocess.run([PY, "-m", "lyapgrid", "bag", "merge", *map(str, sorted(rd.glob("hosts/*"))), "--out",
                            str(tmp_path / "merged"), "--json"], cwd=REPO, capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        b = read_bag(tmp_path / "merged")
    assert len(b.plant_state()["step"]) > 10 and b.counts.get("/g07/state_estimate", 0) > 10
    assert b.counts.get("/g07/excitation", 0) > 10
