"""Impaired links in real time: where does each law lose damping or synchronism?

The ROS 2 graph over three network namespaces (``lyapgrid launch --netns``: simulator, estimators,
controllers), in real-time mode, with delay, jitter and loss on the PMU -> estimator link (simulator
to the estimators' host) and/or the controller -> plant link (controllers' host to the simulator).
netem's semantics (constant delay, uniform jitter, independent loss per frame) are applied to every
frame of that direction, DDS data, heartbeats and acknowledgements alike, by the user-space delay
lines of :mod:`lyapgrid.launch.linkemu` (this machine's kernel has no ``sch_netem``).  The baseline
point ``none`` also goes through the delay lines (idle), so every point pays the same forwarding cost.

Per law and point: the scenario's synchronism (``lyapgrid.metrics.synchronism``), the damping of the
electromechanical oscillation after the disturbance (the least damped significant mode and the
dominant one of ``lyapgrid.metrics.oscillation_modes``, a matrix pencil on the 16 COI-relative
speeds over ``--window``), the late fraction of the commands, the AVR fallbacks and what the delay
lines measured (frames dropped, mean added delay); beside it the in-process run of the same law
(no network: the ideal loop).  A point *loses damping* where the least damped mode's ratio falls
below half of the law's own unimpaired real-time run, or below zero (a growing oscillation).

The fault is moved to ``--fault-start`` (2 s): in real time the first half second after the start has
no commands while the last links of the graph match (the generators stay on their AVR meanwhile), and
the disturbance should find the loop settled.  Synchronism is the simulator's criterion (no machine
more than 180 degrees from the centre of inertia), as ``lyapgrid simulate`` reports it.

Needs root (network namespaces) and runs one real-time graph at a time (each takes the machine);
the default is small: two laws, four points, 12 s each (about 4 minutes).  ``table(result)`` gives
the table as (header, rows).
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

NAME = "netem"
TITLE = "Delay, jitter and loss on the PMU and command links, real time over three hosts (namespaces)"
OUT_HELP = "folder for netem.md, netem.json, the figure and runs/ (the runs' folders with --keep-runs)"
LAWS = ("PSS", "LYPF2")
LINKS = {"pmu": [("sim", "dse")], "cmd": [("ctrl", "sim")], "both": [("sim", "dse"), ("ctrl", "sim")]}
DEFAULT_POINTS = ("none", "both:delay=0.02,jitter=0.005", "both:delay=0.05,jitter=0.01", "both:loss=0.05")


def parse_point(text: str) -> dict:
    """'none' or 'LINK:delay=S,jitter=S,loss=P' (LINK: pmu, cmd, both) -> {"label", "links": [...]}."""
    from lyapgrid.launch.linkemu import LinkSpec
    text = str(text).strip()
    if text == "none":
        return {"label": "none", "where": "-", "spec": LinkSpec(),
                "links": [f"{a}:{b}:delay=0" for a, b in LINKS["both"]]}
    where, sep, spec = text.partition(":")
    if not sep or where not in LINKS:
        raise ValueError(f"--point {text}: none or LINK:delay=S,jitter=S,loss=P with LINK pmu, cmd or both")
    s = LinkSpec.parse(spec)
    other = [(a, b) for a, b in LINKS["both"] if (a, b) not in LINKS[where]]
    return {"label": text, "where": where, "spec": s,
            "links": [f"{a}:{b}:{s}" for a, b in LINKS[where]] + [f"{a}:{b}:delay=0" for a, b in other]}


def add_arguments(p):
    p.add_argument("--controller", action="append", metavar="LAW",
                   help=f"law(s), repeat the option for several (default {' '.join(LAWS)})")
    p.add_argument("--point", action="append", metavar="SPEC",
                   help="impairment point: none, or LINK:delay=S,jitter=S,loss=P with LINK pmu (simulator -> "
                        "estimators), cmd (controllers -> simulator) or both; repeat (default: "
                        + ", ".join(DEFAULT_POINTS) + ")")
    p.add_argument("--scenario", default="fault54", help="scenario (default fault54)")
    p.add_argument("--duration", type=float, default=12.0, help="simulated seconds per run (default 12)")
    p.add_argument("--fault-start", type=float, default=2.0, help="fault scenarios: fault start, s (default 2)")
    p.add_argument("--window", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                   help="damping window, s (default: 2 s after the last event to the end of the run)")
    p.add_argument("--command-timeout", type=float, default=0.2,
                   help="s without a command before a generator falls back to its AVR (default 0.2, the graph's)")
    p.add_argument("--states", choices=["true", "estimated"], default="estimated",
                   help="laws on the UKF estimates (default) or on the true states")
    p.add_argument("--exchange-dt", type=float, default=0.01, help="exchange interval, s (default 0.01: 100 Hz)")
    p.add_argument("--stream-qos", choices=["reliable", "best-effort"], default="reliable",
                   help="QoS of the per-generator streams (default reliable, the graph's default)")
    p.add_argument("--layout", choices=["grouped", "per-node"], default="grouped", help="process layout (grouped)")
    p.add_argument("--keep-runs", action="store_true", help="keep each run's folder (bag, logs) under OUT/runs")


def _opts(opts: dict) -> dict:
    from grid_sim_node.scenario import load_scenario
    sc = load_scenario(opts.get("scenario", "fault54"))
    fs = opts.get("fault_start", 2.0) if sc.fault else None
    sc = sc.with_fault_timing(fs, None)
    dur = float(opts.get("duration", 12.0))
    return {"laws": opts.get("controller") or list(LAWS), "points": opts.get("point") or list(DEFAULT_POINTS),
            "scenario": opts.get("scenario", "fault54"), "fault_start": fs, "duration": dur, "_scenario": sc,
            "window": tuple(opts.get("window") or (sc.last_event_time + 2.0, dur)),
            "command_timeout_s": float(opts.get("command_timeout", 0.2)), "states": opts.get("states", "estimated"),
            "exchange_dt": float(opts.get("exchange_dt", 0.01)),
            "stream_qos": str(opts.get("stream_qos", "reliable")).replace("-", "_"),
            "layout": opts.get("layout", "grouped"), "keep_runs": bool(opts.get("keep_runs", False)),
            "out": opts.get("out", "runs/study_netem")}


def _score(a: dict, t0: float, t1: float, in_sync) -> dict:
    from lyapgrid.metrics import oscillation_damping, synchronism
    run = {k: a[k] for k in ("t", "X", "state_names", "H")}
    sync = synchronism(run)
    d = oscillation_damping(run, t0, t1)
    ld, dom = d["least_damped"], d["dominant"]
    return {"in_synchronism": None if in_sync is None else bool(in_sync),
            "max_angle_from_coi_deg": sync["max_angle_from_coi_deg"], "final_slip_pu": sync["final_slip_pu"],
            "least_damped": ld, "dominant": dom,
            "zeta_min": None if ld is None else ld["damping_ratio"], "f_min_hz": None if ld is None else ld["freq_hz"]}


def _inprocess(law, o) -> dict:
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(o["_scenario"], law, states=o["states"], seed=0, exchange_dt=o["exchange_dt"])
    a = sim.run(o["duration"], loop).arrays()
    return _score(a, o["window"][0], o["window"][1], sim.in_synchronism)


def _one(law, point, o, run_dir: Path) -> dict:
    import numpy as np
    from lyapgrid.closed_loop import controller_assignment
    from lyapgrid.launch import LaunchOptions, description_from_options
    from lyapgrid.launch.netns import NetnsLaunch
    lo = LaunchOptions(scenario=o["_scenario"], duration=o["duration"],
                       controllers=controller_assignment(law), record=str(run_dir), exchange_dt=o["exchange_dt"],
                       mode="realtime", states=o["states"], layout=o["layout"], quiet=True, netns=True,
                       links=tuple(point["links"]), stream_qos=o["stream_qos"], overwrite=True,
                       command_timeout_s=o["command_timeout_s"])
    s = NetnsLaunch(description_from_options(lo)).run()
    sim = s.get("sim") or {}
    row = {"law": law, "point": point["label"], "where": point["where"], "delay_ms": 1e3 * point["spec"].delay,
           "jitter_ms": 1e3 * point["spec"].jitter, "loss_pct": 100 * point["spec"].loss, "status": s["status"],
           "steps": sim.get("steps"), "late_fraction": sim.get("late_fraction"),
           "n_fallback_events": sim.get("n_fallback_events"), "roundtrip_median_ms": sim.get("roundtrip_median_ms"),
           "wall_per_sim_s": sim.get("wall_per_sim_s"), "links": (s.get("links") or {}).get("directions", {})}
    npz = run_dir / "sim_trajectory.npz"
    if npz.exists():
        z = np.load(npz, allow_pickle=False)
        a = {k: z[k] for k in ("t", "X", "state_names", "H")}
        row.update(_score(a, o["window"][0], o["window"][1], sim.get("in_synchronism")))
        row["traj"] = {"t": a["t"][::5], "slip_spread": _spread(a)[::5]}
    return row


def _spread(a):
    """max - min of the 16 speeds (pu) at each sample: the oscillation the figure shows."""
    import numpy as np
    names = list(a["state_names"])
    i = names.index("omega_G01")
    w = np.asarray(a["X"])[:, i:i + 16]
    return w.max(axis=1) - w.min(axis=1)


def run(opts, progress):
    import os
    from lyapgrid.errors import UserError
    o = _opts(opts)
    if not (hasattr(os, "geteuid") and os.geteuid() == 0):
        raise UserError("study netem: needs root (it runs the graph in network namespaces)")
    try:
        points = [parse_point(p) for p in o["points"]]
    except ValueError as e:
        raise UserError(str(e)) from None
    from lyap_controller_node.registry import controller_names
    bad = [c for c in o["laws"] if c not in controller_names()]
    if bad:
        raise UserError(f"study netem: unknown controller {bad[0]!r}; known: {', '.join(controller_names())}")
    runs_dir = Path(o["out"]) / "runs"
    res = {"options": {k: v for k, v in o.items() if k not in ("out", "_scenario")},
           "points": [p["label"] for p in points],
           "reference": {}, "rows": []}
    for law in o["laws"]:
        progress(f"{law}: in-process reference")
        res["reference"][law] = _inprocess(law, o)
        for i, p in enumerate(points):
            rd = runs_dir / f"{law}_{i}"
            progress(f"{law}: real time over namespaces, {p['label']}")
            row = _one(law, p, o, rd)
            res["rows"].append(row)
            progress(f"{law} {p['label']}: {row['status']}, late {100 * (row['late_fraction'] or 0):.1f} %, "
                     f"fallbacks {row['n_fallback_events']}, synchronism {row.get('in_synchronism')}, "
                     f"least damped {_pct(row.get('zeta_min'))} at {_num(row.get('f_min_hz'))} Hz")
            if not o["keep_runs"]:
                shutil.rmtree(rd, ignore_errors=True)
    _verdicts(res)
    if not o["keep_runs"]:
        shutil.rmtree(runs_dir, ignore_errors=True)
    return res


def _verdicts(res):
    base = {r["law"]: r.get("zeta_min") for r in res["rows"] if r["point"] == "none"}
    for r in res["rows"]:
        z, z0 = r.get("zeta_min"), base.get(r["law"])
        r["loses_synchronism"] = r.get("in_synchronism") is False
        r["loses_damping"] = (z is not None and (z < 0 or (z0 is not None and z0 > 0 and z < 0.5 * z0)))


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f} %"


def _num(x, f="{:.3f}"):
    return "-" if x is None else f.format(x)


def table(res) -> tuple:
    """The study's table: (header, rows), one row per law and point (the integrator's report section)."""
    header = ["law", "link", "delay ms", "jitter ms", "loss %", "late %", "AVR fallbacks", "in synchronism",
              "least damped mode (Hz, zeta %)", "in-process (Hz, zeta %)", "loses damping", "frames dropped"]
    rows = []
    for r in res["rows"]:
        ref = res["reference"].get(r["law"], {})
        dropped = sum(v.get("dropped", 0) for v in r.get("links", {}).values())
        rows.append([r["law"], r["where"], r["delay_ms"], r["jitter_ms"], r["loss_pct"],
                     None if r.get("late_fraction") is None else 100 * r["late_fraction"], r.get("n_fallback_events"),
                     "yes" if r.get("in_synchronism") else ("no" if r.get("in_synchronism") is False else "-"),
                     f"{_num(r.get('f_min_hz'))}, {_pct(r.get('zeta_min'))}",
                     f"{_num(ref.get('f_min_hz'))}, {_pct(ref.get('zeta_min'))}",
                     "yes" if r.get("loses_damping") else "no", dropped])
    return header, rows


def render(res) -> str:
    from .common import md_table
    o = res["options"]
    header, rows = table(res)
    fault = f" (fault at {o['fault_start']:g} s)" if o.get("fault_start") is not None else ""
    head = (f"{o['scenario']}{fault}, {o['duration']:g} s per run, real time at {1 / o['exchange_dt']:.0f} Hz, laws on "
            f"{o['states']} states, {o['layout']} layout, {o['stream_qos'].replace('_', ' ')} streams, AVR fallback "
            f"after {o['command_timeout_s']:g} s; damping window {o['window'][0]:g}-{o['window'][1]:g} s; links "
            "emulated in user space (netem semantics: constant delay, uniform jitter, independent loss).")
    return head + "\n\n" + md_table(header, rows)


def COMMENT(res) -> str:
    lines = []
    for law in res["options"]["laws"]:
        rs = [r for r in res["rows"] if r["law"] == law]
        sync = [r["point"] for r in rs if r.get("loses_synchronism")]
        damp = [r["point"] for r in rs if r.get("loses_damping")]
        base = next((r for r in rs if r["point"] == "none"), None)
        b = f" (unimpaired real time: {100 * (base.get('late_fraction') or 0):.1f} % late commands, least damped " \
            f"{_pct(base.get('zeta_min'))})" if base else ""
        lines.append(f"* {law}{b}: loses synchronism at " + (", ".join(sync) if sync else "none of the points")
                     + "; loses damping at " + (", ".join(damp) if damp else "none of the points") + ".")
    return "\n".join(lines)


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    laws, points = res["options"]["laws"], res["points"]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    x = np.arange(len(points))
    w = 0.8 / max(1, len(laws))
    for j, law in enumerate(laws):
        rs = {r["point"]: r for r in res["rows"] if r["law"] == law}
        z = [100 * rs[p]["zeta_min"] if rs.get(p, {}).get("zeta_min") is not None else np.nan for p in points]
        late = [100 * (rs[p].get("late_fraction") or 0) if p in rs else np.nan for p in points]
        bars = ax.bar(x + (j - (len(laws) - 1) / 2) * w, z, w, label=law)
        ref = res["reference"].get(law, {}).get("zeta_min")
        if ref is not None:
            ax.axhline(100 * ref, color=bars.patches[0].get_facecolor(), ls="--", lw=1)
        lost = [i for i, p in enumerate(points) if rs.get(p, {}).get("loses_synchronism")]
        if lost:
            ax.plot(x[lost] + (j - (len(laws) - 1) / 2) * w, [0] * len(lost), "rx", ms=12, mew=3)
        ax2.bar(x + (j - (len(laws) - 1) / 2) * w, late, w, label=law)
    ax.axhline(0, color="k", lw=0.8)
    ax.set_ylabel("least damped mode, zeta (%)")
    ax.set_title("Damping over impaired links (dashed: in-process, no network; red x: synchronism lost)")
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    ax2.set_ylabel("late commands (%)")
    ax2.set_xticks(x)
    ax2.set_xticklabels(points, rotation=20, ha="right", fontsize=8)
    ax2.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    f = Path(out) / "netem_damping.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return [f]
