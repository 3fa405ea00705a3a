"""Watching a live run: ``lyapgrid launch --live`` serves the graph's signals over a Foxglove WebSocket.

None of rqt_plot, PlotJuggler or foxglove_bridge comes with these wheels; Foxglove's own Python SDK
(``foxglove-sdk``) serves channels over the Foxglove WebSocket protocol, which the Foxglove app opens
(Open connection -> Foxglove WebSocket -> ``ws://HOST:PORT``).  The bridge runs in the launcher's
process, on the launcher's node (the launcher spins it anyway): it subscribes, raw, to
``/grid/plant_state``, ``/grid/applied_excitation``, ``/grid/bus_phasors`` and the 16
``/gNN/state_estimate`` (19 deliveries per step; the monitoring topics have no other subscriber in a
normal run) and logs one JSON message per step and channel, every ``every``-th step:

* ``/live/speed``             {"step", "t", "G01" .. "G16"}: rotor speed deviation (slip, pu)
* ``/live/terminal_voltage``  {"step", "t", "G01" ..}: |V| at each generator's bus (pu)
* ``/live/efd``               {"step", "t", "G01" ..}: field voltage (pu)
* ``/live/estimate``          {"step", "t", "omega": {"G01" ..}, "delta": {..}, "valid": {..}}: what
  each generator's estimator told its controller for that step
* ``/live/law``               {"step", "t", "G01": "LYPF2" ..., "fallback": [generators on their AVR]}:
  the law whose command the simulator applied (its law code), "AVR" where it fell back

Message paths such as ``/live/speed.G07`` plot directly.  The SDK's server thread (Rust) does the
sending; a client that does not keep up loses the oldest messages (its backlog), the run does not
wait for it.  ``benchmarks/bench_ros.py --live`` measures what it costs the real-time loop.
"""
from __future__ import annotations

import math

import msgs_schema as ms

CHANNELS = ("/live/speed", "/live/terminal_voltage", "/live/efd", "/live/estimate", "/live/law")


def gen_labels(n: int) -> list:
    """Column names of the per-generator channels: G01..Gn."""
    return [f"G{g:02d}" for g in range(1, n + 1)]


GENS = gen_labels(ms.N_GEN)          # the 68-bus system's


def _per_gen_schema(title, unit, gens=GENS):
    return {"type": "object", "title": title,
            "properties": {"step": {"type": "integer"}, "t": {"type": "number", "description": "simulated time, s"},
                           **{g: {"type": "number", "description": unit} for g in gens}}}


class LiveBridge:
    """Subscriptions on ``node`` -> Foxglove channels on a WebSocket server at ``host:port`` (0: any)."""

    def __init__(self, node, metadata: dict, host: str = "127.0.0.1", port: int = 8765, every: int = 1,
                 name: str = "lyapgrid"):
        import foxglove
        from std_msgs.msg import Float64MultiArray
        self.every = max(1, int(every))
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.ctx)
        self.port = self.server.port
        self.host = host
        self.law_names = list(metadata.get("law_codes") or ms.law_codes())
        bus_index = {b: i for i, b in enumerate(metadata["bus_numbers"])}
        self.gen_bus_index = [bus_index[b] for b in metadata["gen_bus"]]
        self.nb = len(metadata["bus_numbers"])
        self.n = n = len(metadata["gen_bus"])
        self.gens = G = gen_labels(n)
        self.with_nodes = list(metadata.get("generators") or range(1, n + 1))   # machines with estimator nodes
        self.rows = tuple(metadata.get("plant_state_rows") or ms.PLANT_STATE_ROWS)
        self.schemas = ms.grid_schemas(n, self.nb, len(self.rows))
        ch = foxglove.Channel
        self.ch = {
            "speed": ch("/live/speed", schema=_per_gen_schema("rotor speed deviation", "pu", G), context=self.ctx),
            "vt": ch("/live/terminal_voltage", schema=_per_gen_schema("terminal voltage", "pu", G), context=self.ctx),
            "efd": ch("/live/efd", schema=_per_gen_schema("field voltage", "pu", G), context=self.ctx),
            "est": ch("/live/estimate", schema={"type": "object", "title": "state estimates"}, context=self.ctx),
            "law": ch("/live/law", schema={"type": "object", "title": "law in use"}, context=self.ctx),
        }
        self.pending: dict = {}            # step -> {gen index: (omega, delta, valid)}
        self.last: dict = {}               # channel -> the last step logged
        self.n_logged = 0
        q = ms.qos_stream(100)
        qg = ms.qos_generator_stream(str(metadata.get("stream_qos", "reliable")))
        self.subs = [node.create_subscription(Float64MultiArray, ms.PLANT_STATE_TOPIC, self._on_state, q, raw=True),
                     node.create_subscription(Float64MultiArray, ms.APPLIED_TOPIC, self._on_applied, q, raw=True),
                     node.create_subscription(Float64MultiArray, ms.BUS_PHASORS_TOPIC, self._on_bus, q, raw=True)]
        self.subs += [node.create_subscription(Float64MultiArray, ms.estimate_topic(g),
                                               lambda raw, i=g - 1: self._on_est(i, raw), qg, raw=True)
                      for g in self.with_nodes]

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _take(self, step) -> bool:
        return step % self.every == 0

    def _log(self, key, msg):
        if msg["step"] <= self.last.get(key, -1):
            return                          # a repeat (lock-step re-sends a frame; its answers come twice)
        self.last[key] = msg["step"]
        self.ch[key].log(msg)
        self.n_logged += 1

    def _on_state(self, raw):
        v = ms.unpack_raw(self.schemas["plant_state"], raw)
        k = int(v[0])
        if not self._take(k):
            return
        X = v[2:].reshape(len(self.rows), self.n)
        w = X[self.rows.index("omega")]
        self._log("speed", {"step": k, "t": float(v[1]), **{g: float(x) for g, x in zip(self.gens, w)}})

    def _on_bus(self, raw):
        v = ms.unpack_raw(self.schemas["bus_phasors"], raw)
        k = int(v[0])
        if not self._take(k):
            return
        re, im = v[2:2 + self.nb], v[2 + self.nb:2 + 2 * self.nb]
        self._log("vt", {"step": k, "t": float(v[1]),
                         **{g: math.hypot(re[j], im[j]) for g, j in zip(self.gens, self.gen_bus_index)}})

    def _on_applied(self, raw):
        d = ms.decode(self.schemas["applied_excitation"], raw)
        k = int(d["step"])
        if not self._take(k):
            return
        t = float(d["t"])
        G = self.gens
        self._log("efd", {"step": k, "t": t, **{g: float(x) for g, x in zip(G, d["efd"])}})
        fb = [g + 1 for g in range(self.n) if d["fallback"][g] > 0.5]
        # no command applied (law code 0: none arrived yet) or a fallback: the generator's AVR acts
        laws = {G[g]: ("AVR" if d["fallback"][g] > 0.5 or int(round(float(d["cmd_law"][g]))) == 0
                       else self._law(d["cmd_law"][g])) for g in range(self.n)}
        self._log("law", {"step": k, "t": t, **laws, "fallback": fb})

    def _law(self, code) -> str:
        c = int(round(float(code)))
        return self.law_names[c] if 0 <= c < len(self.law_names) else "?"

    def _on_est(self, i, raw):
        try:
            d = ms.decode(ms.ESTIMATE, raw)
        except ms.SchemaError:
            return                          # the controller node rejects (and records) it; nothing to show
        k = int(d["step"])
        if not self._take(k) or k <= self.last.get("est", -1):
            return
        x = d["x"]
        row = self.pending.setdefault(k, {})
        row[i] = (float(x[1]), float(x[0]), bool(d["valid"] > 0.5), float(d["t"]))
        if len(row) == len(self.with_nodes):
            self._flush(k)
        for old in [s for s in self.pending if s < k - 2 * self.every]:
            self._flush(old)                # a member that never answered: show what came

    def _flush(self, k):
        row = self.pending.pop(k, {})
        if not row:
            return
        t = next(iter(row.values()))[3]
        G = self.gens
        self._log("est", {"step": k, "t": t, "omega": {G[i]: r[0] for i, r in sorted(row.items())},
                          "delta": {G[i]: r[1] for i, r in sorted(row.items())},
                          "valid": {G[i]: r[2] for i, r in sorted(row.items())}})

    def close(self):
        for k in sorted(self.pending):
            self._flush(k)
        try:
            self.server.stop()
        except Exception:
            pass

    def info(self) -> dict:
        return {"url": self.url, "channels": list(CHANNELS), "every": self.every, "messages": self.n_logged}

