"""DDS settings of a graph whose parts run on several hosts: unicast discovery through a list of
peers, no multicast, UDP bound to one interface.

Fast DDS reads a participant profile from the XML file named by ``FASTRTPS_DEFAULT_PROFILES_FILE``
(``is_default_profile``); rmw_fastrtps builds every participant of the process from it when
``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT`` (any other range makes the rmw set discovery and
transports itself: LOCALHOST, for instance, adds shared memory).  The profile written here:

* ``initialPeersList``: every peer address (this host's too, for the other processes on it) with
  no port, so Fast DDS announces itself to the well-known discovery ports of participant ids
  ``0 .. maxInitialPeersRange-1`` at each address (7400 + 250·domain + 10 + 2·id);
* ``metatrafficUnicastLocatorList`` and ``defaultUnicastLocatorList``: this host's address only, and
  no multicast locator: with a unicast metatraffic locator given, Fast DDS adds no multicast one, so
  nothing joins 239.255.0.1 and nobody is discovered by multicast;
* one UDPv4 transport whose ``interfaceWhiteList`` is this host's address, and no built-in
  transports (no shared memory: processes on one host talk over that interface too, which is what
  lets ``--netns`` and link emulation see every message).

The peer list is **not** access control: DDS here is unauthenticated and unencrypted (these
wheels carry no DDS Security plugins), and a participant that knows one address and the domain id
can announce itself and is matched.  Deploy on a trusted network or a tunnel (docs/ros_graph.md,
"Several hosts").
"""
from __future__ import annotations

import ipaddress
import socket
from pathlib import Path
from xml.sax.saxutils import escape

PROFILE_ENV = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
BENCHMARK_NET = ipaddress.ip_network("198.18.0.0/15")      # RFC 2544: network benchmarks


class PeerError(ValueError):
    """A peer list or interface that cannot be used; one-line reason."""


def parse_peers(text, option: str = "--peers") -> tuple:
    """'198.18.0.1,198.18.0.2' -> ('198.18.0.1', '198.18.0.2'): IPv4 addresses, unique, in order."""
    items = [s.strip() for s in str(text or "").split(",") if s.strip()] if isinstance(text, str) else list(text or ())
    if not items:
        raise PeerError(f"{option}: no address given (a comma list of the hosts' IPv4 addresses)")
    out = []
    for s in items:
        try:
            a = ipaddress.IPv4Address(str(s))
        except ValueError:
            raise PeerError(f"{option} {s}: not an IPv4 address (host names are not resolved: give addresses)") from None
        if a.is_multicast or a.is_unspecified or str(a) == "255.255.255.255":
            raise PeerError(f"{option} {s}: not a unicast host address")
        if str(a) not in out:
            out.append(str(a))
    return tuple(out)


def is_local(addr: str) -> bool:
    """Whether ``addr`` is an address of this host (of this network namespace): can a socket bind it?"""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((addr, 0))
        return True
    except OSError:
        return False
    finally:
        s.close()


def own_address(peers: tuple, interface: str | None = None) -> str:
    """This host's address: ``interface`` if given (it must be local), else the one peer that is local."""
    if interface:
        (addr,) = parse_peers(interface, "--interface")
        if not is_local(addr):
            raise PeerError(f"--interface {addr}: not an address of this host")
        return addr
    mine = [a for a in peers if is_local(a)]
    if len(mine) != 1:
        raise PeerError(f"--peers {','.join(peers)}: " + (
            "none of these addresses is this host's (add it, or give --interface ADDR)" if not mine else
            f"{len(mine)} of them are this host's ({', '.join(mine)}): say which with --interface ADDR"))
    return mine[0]


def _loc(addr: str) -> str:
    return f"<locator><udpv4><address>{escape(addr)}</address></udpv4></locator>"


def profile_xml(own: str, peers: tuple, max_participants: int) -> str:
    """The Fast DDS XML profile of one host (see the module docstring)."""
    peer_list = "".join(_loc(p) for p in dict.fromkeys((own,) + tuple(peers)))
    return f"""<?xml version="1.0" encoding="UTF-8" ?>
<!-- written by lyapgrid launch: unicast discovery through the run's peers, no multicast, UDP on {escape(own)} only -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
 <profiles>
  <transport_descriptors>
   <transport_descriptor>
    <transport_id>lyapgrid_udp</transport_id>
    <type>UDPv4</type>
    <maxInitialPeersRange>{int(max_participants)}</maxInitialPeersRange>
    <interfaceWhiteList><address>{escape(own)}</address></interfaceWhiteList>
   </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="lyapgrid_peers" is_default_profile="true">
   <rtps>
    <userTransports><transport_id>lyapgrid_udp</transport_id></userTransports>
    <useBuiltinTransports>false</useBuiltinTransports>
    <defaultUnicastLocatorList>{_loc(own)}</defaultUnicastLocatorList>
    <builtin>
     <metatrafficUnicastLocatorList>{_loc(own)}</metatrafficUnicastLocatorList>
     <initialPeersList>{peer_list}</initialPeersList>
    </builtin>
   </rtps>
  </participant>
 </profiles>
</dds>
"""


def write_profile(path: Path, own: str, peers: tuple, max_participants: int) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(profile_xml(own, peers, max_participants))
    return path


def profile_env(path) -> dict:
    """Environment of a process that uses the profile (and nothing of Fast DDS's own choosing)."""
    e = {k: str(path) for k in PROFILE_ENV}
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return e


PROFILE_UNSET = ("FASTDDS_BUILTIN_TRANSPORTS", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS", "ROS_DISCOVERY_SERVER")
