"""A minimal WebSocket client (RFC 6455) on the standard library, for the tests of ``lyapgrid launch --live``:
an independent client of the Foxglove WebSocket protocol (JSON control messages; binary message data:
opcode 1, subscription id u32, log time u64, payload)."""
from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time


class WebSocket:
    def __init__(self, host: str, port: int, protocols=("foxglove.sdk.v1", "foxglove.websocket.v1"), timeout=10.0):
        self.sock = socket.create_connection((host, port), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        req = (f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
               f"Sec-WebSocket-Protocol: {', '.join(protocols)}\r\n\r\n")
        self.sock.sendall(req.encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed during the handshake")
            head += chunk
        head, self._buf = head.split(b"\r\n\r\n", 1)
        status = head.split(b"\r\n", 1)[0]
        if b" 101 " not in status + b" ":
            raise ConnectionError(f"handshake refused: {status!r}")
        self.protocol = next((line.split(b":", 1)[1].strip().decode() for line in head.split(b"\r\n")
                              if line.lower().startswith(b"sec-websocket-protocol:")), None)

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError("closed")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def recv(self):
        """(opcode, payload) of the next data frame (text 1, binary 2); answers pings."""
        data, first = b"", None
        while True:
            b0, b1 = self._read(2)
            op, fin = b0 & 0x0F, b0 & 0x80
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            mask = self._read(4) if b1 & 0x80 else None
            payload = self._read(n)
            if mask:
                payload = bytes(c ^ mask[i % 4] for i, c in enumerate(payload))
            if op == 0x9:
                self._send(0xA, payload)
                continue
            if op == 0x8:
                raise ConnectionError("closed by the server")
            if op in (0x1, 0x2):
                first, data = op, payload
            elif op == 0x0:
                data += payload
            if fin and first is not None:
                return first, data

    def _send(self, op: int, payload: bytes):
        mask = os.urandom(4)
        n = len(payload)
        head = bytes([0x80 | op])
        head += bytes([0x80 | n]) if n < 126 else (bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536
                                                   else bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(head + mask + bytes(c ^ mask[i % 4] for i, c in enumerate(payload)))

    def send_json(self, obj):
        self._send(0x1, json.dumps(obj).encode())

    def close(self):
        try:
            self._send(0x8, b"")
        except OSError:
            pass
        self.sock.close()


def watch(host: str, port: int, topics, n_each: int = 3, timeout: float = 30.0) -> dict:
    """Connect, wait for the channels of ``topics`` to be advertised, subscribe, and collect ``n_each``
    decoded JSON messages per topic: {"channels": {topic: channel}, "messages": {topic: [...]}, "server": info}."""
    ws = WebSocket(host, port)
    chans, subs, msgs, info = {}, {}, {}, None
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end:
            op, data = ws.recv()
            if op == 1:
                m = json.loads(data)
                if m.get("op") == "serverInfo":
                    info = m
                elif m.get("op") == "advertise":
                    new = []
                    for c in m["channels"]:
                        if c["topic"] in topics and c["topic"] not in chans:
                            chans[c["topic"]] = c
                            sid = len(subs) + 1
                            subs[sid] = c["topic"]
                            new.append({"id": sid, "channelId": c["id"]})
                    if new:
                        ws.send_json({"op": "subscribe", "subscriptions": new})
            elif data[:1] == b"\x01":
                sid, _ts = struct.unpack("<IQ", data[1:13])
                topic = subs.get(sid)
                if topic is not None:
                    msgs.setdefault(topic, []).append(json.loads(data[13:]))
            if len(chans) == len(topics) and all(len(msgs.get(t, [])) >= n_each for t in topics):
                break
    finally:
        ws.close()
    return {"channels": chans, "messages": msgs, "server": info, "protocol": ws.protocol}
