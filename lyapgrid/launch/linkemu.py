"""A link emulator in user space: delay, jitter and loss per direction between the --netns hosts.

``tc netem`` is the usual tool; this machine's kernel is built without it (``CONFIG_NET_SCH_NETEM``
is not set: ``tc qdisc add ... netem`` answers "Specified qdisc kind is unknown"), and without the
``gact`` action and the ``fq`` qdisc a BPF program could not delay either.  What the kernel has is
the ``u32`` classifier and the ``mirred`` action: on the bridge port of host FROM, IPv4 frames for
host TO's address are redirected (tc ingress, before the bridge sees them) into a veth pair whose
other end this process reads; it holds each frame as netem would and writes it into TO's bridge
port, which hands it to TO's namespace.  Every other frame stays on the kernel bridge.  Per
impaired direction, the netem semantics it stands for:

* ``loss``: each frame is dropped with probability ``loss`` (independent; netem's default);
* ``delay`` and ``jitter``: each frame leaves at ``now + delay + U(-jitter, +jitter)`` (netem's
  jitter without a distribution table is uniform), in order of departure time, so jitter reorders
  frames as netem does.

Frames are forwarded whole (IP fragments, DDS data, heartbeats and acknowledgements alike: the
impairment hits the link, not a topic; ARP is not IPv4 and stays on the bridge).  A veth hands a
packet socket UDP frames whose checksum the receiving stack was meant to finish (checksum offload);
the emulator clears the UDP checksum of IPv4 frames (0: "no checksum", RFC 768), which receivers
accept.  The random stream is seeded (``--seed``).  One hop through this process costs about 30 us
(measured: a UDP ping-pong through it 98 us median against 39 us on the kernel bridge).

    ip netns exec BRIDGE_NS python -m lyapgrid.launch.linkemu \
        --line sim:dse:ysimdse:vdse:delay=0.02,jitter=0.005,loss=0.01 --stats FILE

It counts per direction the frames forwarded, dropped and their mean added delay, and writes them
to ``--stats`` (JSON) when it gets SIGINT or SIGTERM.
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import random
import select
import signal
import socket
import struct
import sys
import time

ETH_P_ALL = 0x0003
PACKET_OUTGOING = 4


class LinkSpec:
    """Impairment of one direction: delay and jitter (s), loss (probability)."""

    def __init__(self, delay: float = 0.0, jitter: float = 0.0, loss: float = 0.0):
        if not (delay >= 0 and jitter >= 0 and 0 <= loss <= 1):
            raise ValueError(f"link: delay and jitter must be >= 0 s and loss 0..1 (got {delay}, {jitter}, {loss})")
        if jitter > delay:
            raise ValueError(f"link: jitter {jitter} s above the delay {delay} s would send frames into the past")
        self.delay, self.jitter, self.loss = float(delay), float(jitter), float(loss)

    @classmethod
    def parse(cls, text: str) -> "LinkSpec":
        kw = {}
        for item in filter(None, text.split(",")):
            k, _, v = item.partition("=")
            if k not in ("delay", "jitter", "loss"):
                raise ValueError(f"link: unknown impairment {k!r} (delay, jitter, loss)")
            kw[k] = float(v)
        return cls(**kw)

    def __str__(self):
        return f"delay={self.delay},jitter={self.jitter},loss={self.loss}"

    @property
    def idle(self) -> bool:
        return self.delay == 0 and self.jitter == 0 and self.loss == 0


def clear_udp_checksum(frame: bytearray) -> bytearray:
    """IPv4 UDP (not a fragment): checksum field to 0 (a partial, offloaded checksum would be refused)."""
    if len(frame) >= 42 and frame[12] == 0x08 and frame[13] == 0x00 and frame[23] == 17:
        ihl = (frame[14] & 0x0F) * 4
        frag = ((frame[20] & 0x1F) << 8) | frame[21]
        more = frame[20] & 0x20
        if frag == 0 and not more and len(frame) >= 14 + ihl + 8:
            frame[14 + ihl + 6] = 0
            frame[14 + ihl + 7] = 0
    return frame


class DelayLines:
    """One delay line per impaired direction: frames read from its input device, held, written to
    its output device."""

    def __init__(self, lines: list, seed: int = 0):
        self.lines = []                             # (name, in_sock, out_sock, spec)
        for name, dev_in, dev_out, spec in lines:
            si = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
            si.bind((dev_in, 0))
            si.setblocking(False)
            si.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            so = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
            so.bind((dev_out, 0))
            so.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4 << 20)
            self.lines.append((name, si, so, spec))
        self.by_fd = {si.fileno(): i for i, (_, si, _, _) in enumerate(self.lines)}
        self.rng = random.Random(seed)
        self.queue: list = []                       # (departure, seq, line index, frame)
        self.seq = 0
        self.stats = [{"forwarded": 0, "dropped": 0, "delay_sum": 0.0} for _ in self.lines]
        self.send_errors = 0
        self.running = True

    def _send(self, i: int, frame):
        try:
            self.lines[i][2].send(frame)
        except OSError:                              # a full socket buffer: the frame is lost, as on a wire
            self.send_errors += 1

    def _take(self, i: int, frame: bytearray, now: float):
        spec, st = self.lines[i][3], self.stats[i]
        if spec.loss and self.rng.random() < spec.loss:
            st["dropped"] += 1
            return
        st["forwarded"] += 1
        d = spec.delay + (self.rng.uniform(-spec.jitter, spec.jitter) if spec.jitter else 0.0)
        if d <= 0:
            self._send(i, frame)
            return
        st["delay_sum"] += d
        self.seq += 1
        heapq.heappush(self.queue, (now + d, self.seq, i, frame))

    def run(self):
        poll = select.poll()
        for fd in self.by_fd:
            poll.register(fd, select.POLLIN)
        q = self.queue
        while self.running:
            now = time.monotonic()
            while q and q[0][0] <= now:
                _, _, i, frame = heapq.heappop(q)
                self._send(i, frame)
            wait = q[0][0] - now if q else 0.2
            # poll() sleeps whole milliseconds: the last 1.5 ms before a departure are slept in 0.5 ms pieces
            try:
                events = poll.poll(0 if wait <= 0.0015 else int(wait * 1000.0))
            except InterruptedError:
                continue
            if not events and q:
                rest = q[0][0] - time.monotonic()
                if 0 < rest <= 0.0015:
                    time.sleep(min(rest, 0.0005))
            now = time.monotonic()
            for fd, _ in events:
                i = self.by_fd[fd]
                si = self.lines[i][1]
                for _ in range(64):
                    try:
                        data, addr = si.recvfrom(65535)
                    except BlockingIOError:
                        break
                    if addr[2] == PACKET_OUTGOING:
                        continue
                    self._take(i, clear_udp_checksum(bytearray(data)), now)

    def report(self) -> dict:
        out = {}
        for (name, _, _, spec), v in zip(self.lines, self.stats):
            n = v["forwarded"]
            out[name] = {"spec": str(spec), "forwarded": n, "dropped": v["dropped"],
                         "loss_measured": v["dropped"] / max(1, n + v["dropped"]),
                         "mean_added_delay_ms": 1e3 * v["delay_sum"] / n if n else 0.0}
        return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m lyapgrid.launch.linkemu", description=__doc__.split("\n\n")[0])
    ap.add_argument("--line", action="append", default=[],
                    help="FROM:TO:IN_DEV:OUT_DEV:delay=S,jitter=S,loss=P (repeat)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--stats", default=None, help="JSON file written at the end")
    ap.add_argument("--ready", default=None, help="file created once every device is open")
    a = ap.parse_args(argv)
    lines = []
    for item in a.line:
        src, dst, dev_in, dev_out, spec = item.split(":", 4)
        lines.append((f"{src}>{dst}", dev_in, dev_out, LinkSpec.parse(spec)))
    dl = DelayLines(lines, a.seed)
    if os.environ.get("LYAPGRID_LINKEMU_FIFO", "1") != "0":
        try:                                    # a delay line late by a scheduler tick delays every frame
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(10))
        except (OSError, AttributeError):
            pass

    def stop(signum, frame):
        dl.running = False
    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    if a.ready:
        open(a.ready, "w").close()
    dl.run()
    if a.stats:
        with open(a.stats, "w") as f:
            json.dump({"directions": dl.report(), "send_errors": dl.send_errors, "seed": a.seed}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
