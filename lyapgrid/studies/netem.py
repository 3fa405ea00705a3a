"""Impaired links in real time: where does each law lose damping or synchronism?

Delay, jitter and loss on the PMU -> estimator link (simulator to the estimators) and the controller
-> plant link (controllers to the simulator), in real-time mode, per law, by two engines:

* ``model``: the in-process loop in virtual time behind a model of the two links
  (:mod:`lyapgrid.link_loop`: netem's constant delay, uniform jitter and independent loss per frame,
  node processing ``--compute-ms``, and the simulator's own real-time rules, deadline, latest
  command, AVR fallback and recovery).  Deterministic and seeded, independent of this machine's load,
  cheap (a 12 s run takes a few seconds; the runs go to the Dask engine): the sweep.
* ``netns``: the ROS 2 graph itself over three network namespaces (``lyapgrid launch --netns
  --link``: simulator, estimators, controllers), every frame of the impaired direction (DDS data,
  heartbeats, acknowledgements) through the user-space delay lines of :mod:`lyapgrid.launch.linkemu`
  (this machine's kernel has no ``sch_netem``); the baseline point goes through them too (idle).  It
  adds what the model leaves out: reliable DDS repairing losses (and holding later samples back
  meanwhile), the batched estimator process, and this 2-core machine's own latency.

Per law and point: synchronism (the simulator's criterion: no machine more than 180 degrees from
the centre of inertia), the damping of the electromechanical oscillation after the disturbance (the
least damped significant mode and the dominant one of ``lyapgrid.metrics.oscillation_modes``, a
matrix pencil on the 16 COI-relative speeds over ``--window``), the late fraction of the commands,
AVR fallbacks and (netns) what the delay lines measured.  A point *loses damping* where the least
damped mode's ratio falls below zero (a growing oscillation) or below half of the same law's
unimpaired run on the same engine; beside them the in-process run of the law (the ideal loop).

The fault is moved to ``--fault-start`` (2 s): in the real graph the first half second after the
start has no commands while the last links match (the generators stay on their AVR meanwhile), and
the disturbance should find the loop settled.  Needs root for ``netns``.  The default is small:
a model sweep of 5 laws x 6 points and 2 laws x 2 points on the real graph, 12 s each (about 5
minutes on 2 cores, 6-7 under load).  ``table(result)`` gives the table as (header, rows).
"""
from __future__ import annotations

import shutil
from pathlib import Path

from .common import LAWS_PAPER, available_laws

NAME = "netem"
TITLE = "Delay, jitter and loss on the PMU and command links in real time: damping and synchronism per law"
OUT_HELP = "folder for netem.md, netem.json, the figure and runs/ (the graph's run folders with --keep-runs)"
NETNS_LAWS = ("PSS", "LYPF2")
LINKS = {"pmu": [("sim", "dse")], "cmd": [("ctrl", "sim")], "both": [("sim", "dse"), ("ctrl", "sim")]}
MODEL_POINTS = ("none", "both:delay=0.005,jitter=0.00125", "both:delay=0.01,jitter=0.0025",
                "both:delay=0.025,jitter=0.00625", "both:loss=0.05", "both:loss=0.1")
NETNS_POINTS = ("none", "both:delay=0.02,jitter=0.005")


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
    from lyapgrid.execution import add_execution_arguments
    p.add_argument("--engine", choices=["model", "netns", "both"], default="both",
                   help="model: the in-process loop behind a link model (sweep); netns: the ROS 2 graph over "
                        "three network namespaces (needs root); both (default)")
    p.add_argument("--controller", action="append", metavar="LAW",
                   help=f"law(s) of the model sweep, repeat the option (default {' '.join(LAWS_PAPER)})")
    p.add_argument("--point", action="append", metavar="SPEC",
                   help="model point: none, or LINK:delay=S,jitter=S,loss=P with LINK pmu (simulator -> estimators), "
                        "cmd (controllers -> simulator) or both; repeat (default: " + ", ".join(MODEL_POINTS) + ")")
    p.add_argument("--netns-controller", action="append", metavar="LAW",
                   help=f"law(s) run on the real graph (default {' '.join(NETNS_LAWS)})")
    p.add_argument("--netns-point", action="append", metavar="SPEC",
                   help="points run on the real graph, same form (default: " + ", ".join(NETNS_POINTS) + ")")
    p.add_argument("--scenario", default="fault54", help="scenario (default fault54)")
    p.add_argument("--duration", type=float, default=12.0, help="simulated seconds per run (default 12)")
    p.add_argument("--fault-start", type=float, default=2.0, help="fault scenarios: fault start, s (default 2)")
    p.add_argument("--window", type=float, nargs=2, default=None, metavar=("T0", "T1"),
                   help="damping window, s (default: 2 s after the last event to the end of the run)")
    p.add_argument("--command-timeout", type=float, default=0.2,
                   help="s without a command before a generator falls back to its AVR (default 0.2, the graph's)")
    p.add_argument("--compute-ms", type=float, default=2.0,
                   help="model: frame in -> command out in the estimator and controller nodes, ms (default 2)")
    p.add_argument("--states", choices=["true", "estimated"], default="estimated",
                   help="laws on the UKF estimates (default) or on the true states")
    p.add_argument("--exchange-dt", type=float, default=0.01, help="exchange interval, s (default 0.01: 100 Hz)")
    p.add_argument("--stream-qos", choices=["reliable", "best-effort"], default="reliable",
                   help="netns: QoS of the per-generator streams (default reliable, the graph's default)")
    p.add_argument("--layout", choices=["grouped", "per-node"], default="grouped", help="netns: process layout")
    p.add_argument("--keep-runs", action="store_true", help="netns: keep each run's folder (bag, logs) under OUT/runs")
    add_execution_arguments(p)


def _opts(opts: dict) -> dict:
    from grid_sim_node.scenario import load_scenario
    sc = load_scenario(opts.get("scenario", "fault54"))
    fs = opts.get("fault_start", 2.0) if sc.fault else None
    sc = sc.with_fault_timing(fs, None)
    dur = float(opts.get("duration", 12.0))
    eng = opts.get("engine", "both")
    return {"engine": eng, "laws": opts.get("controller") or available_laws(LAWS_PAPER),
            "points": opts.get("point") or list(MODEL_POINTS),
            "netns_laws": opts.get("netns_controller") or list(NETNS_LAWS),
            "netns_points": opts.get("netns_point") or list(NETNS_POINTS),
            "scenario": opts.get("scenario", "fault54"), "fault_start": fs, "duration": dur, "_scenario": sc,
            "window": tuple(opts.get("window") or (sc.last_event_time + 2.0, dur)),
            "command_timeout_s": float(opts.get("command_timeout", 0.2)),
            "compute_s": 1e-3 * float(opts.get("compute_ms", 2.0)), "states": opts.get("states", "estimated"),
            "exchange_dt": float(opts.get("exchange_dt", 0.01)),
            "stream_qos": str(opts.get("stream_qos", "reliable")).replace("-", "_"),
            "layout": opts.get("layout", "grouped"), "keep_runs": bool(opts.get("keep_runs", False)),
            "out": opts.get("out", "runs/study_netem")}


def _score(a: dict, t0: float, t1: float, in_sync) -> dict:
    from lyapgrid.metrics import oscillation_damping
    run = {k: a[k] for k in ("t", "X", "state_names", "H")}
    d = oscillation_damping(run, t0, t1) if in_sync is not False else {"least_damped": None, "dominant": None}
    ld, dom = d["least_damped"], d["dominant"]
    return {"in_synchronism": None if in_sync is None else bool(in_sync), "least_damped": ld, "dominant": dom,
            "zeta_min": None if ld is None else ld["damping_ratio"], "f_min_hz": None if ld is None else ld["freq_hz"]}


def _inprocess(law, o) -> dict:
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(o["_scenario"], law, states=o["states"], seed=0, exchange_dt=o["exchange_dt"])
    a = sim.run(o["duration"], loop).arrays()
    return _score(a, o["window"][0], o["window"][1], sim.in_synchronism)


def _point_row(law, engine, point) -> dict:
    sp = point["spec"]
    return {"law": law, "engine": engine, "point": point["label"], "where": point["where"],
            "delay_ms": 1e3 * sp.delay, "jitter_ms": 1e3 * sp.jitter, "loss_pct": 100 * sp.loss}


def _model_runs(o, points, progress):
    from lyapgrid.execution import map_tasks
    from lyapgrid.link_loop import execute
    specs, meta = [], []
    for law in o["laws"]:
        for p in points:
            sp = p["spec"]
            pmu = cmd = {"delay": 0.0, "jitter": 0.0, "loss": 0.0}
            s = {"delay": sp.delay, "jitter": sp.jitter, "loss": sp.loss}
            if p["where"] in ("pmu", "both"):
                pmu = s
            if p["where"] in ("cmd", "both"):
                cmd = s
            specs.append({"scenario": o["_scenario"], "law": law, "duration": o["duration"], "pmu": pmu, "cmd": cmd,
                          "states": o["states"], "compute_s": o["compute_s"], "seed": 0,
                          "command_timeout_s": o["command_timeout_s"], "exchange_dt": o["exchange_dt"]})
            meta.append((law, p))
    outs = map_tasks(execute, specs, progress=progress, unit="runs", name="netem model",
                     scheduler=o.get("scheduler"), n_workers=o.get("n_workers"),
                     label=lambda s, r: f"{s['law']} pmu {s['pmu']} cmd {s['cmd']}")
    rows = []
    for (law, p), r in zip(meta, outs):
        row = _point_row(law, "model", p)
        row.update({k: r[k] for k in ("late_fraction", "n_fallback_events", "fallback_fraction", "pmu_lost",
                                      "cmd_lost", "stale")}, status="ok")
        row.update(_score(r, o["window"][0], o["window"][1], r["in_synchronism"]))
        row["traj"] = {"t": r["t"][::5], "slip_spread": _spread(r)[::5]}
        rows.append(row)
    return rows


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
    row = _point_row(law, "netns", point)
    row.update({"status": s["status"], "steps": sim.get("steps"), "late_fraction": sim.get("late_fraction"),
                "n_fallback_events": sim.get("n_fallback_events"), "roundtrip_median_ms": sim.get("roundtrip_median_ms"),
                "wall_per_sim_s": sim.get("wall_per_sim_s"), "links": (s.get("links") or {}).get("directions", {})})
    npz = run_dir / "sim_trajectory.npz"
    if npz.exists():
        z = np.load(npz, allow_pickle=False)
        a = {k: z[k] for k in ("t", "X", "state_names", "H")}
        if "fallback" in z.files and len(z["fallback"]):
            row["fallback_fraction"] = float(np.mean(z["fallback"]))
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
    from lyapgrid.execution import engine_options
    o = _opts(opts)
    o.update(engine_options(opts))
    try:
        points = [parse_point(p) for p in o["points"]]
        npoints = [parse_point(p) for p in o["netns_points"]]
    except ValueError as e:
        raise UserError(str(e)) from None
    from lyap_controller_node.registry import controller_names
    bad = [c for c in o["laws"] + o["netns_laws"] if c not in controller_names()]
    if bad:
        raise UserError(f"study netem: unknown controller {bad[0]!r}; known: {', '.join(controller_names())}")
    netns = o["engine"] in ("netns", "both")
    if netns and not (hasattr(os, "geteuid") and os.geteuid() == 0):
        raise UserError("study netem: the netns engine needs root (network namespaces); --engine model runs without")
    res = {"options": {k: v for k, v in o.items() if k not in ("out", "_scenario")},
           "points": [p["label"] for p in points], "netns_points": [p["label"] for p in npoints],
           "reference": {}, "rows": []}
    for law in dict.fromkeys(o["laws"] + (o["netns_laws"] if netns else [])):
        progress(f"{law}: in-process reference")
        res["reference"][law] = _inprocess(law, o)
    if o["engine"] in ("model", "both"):
        progress(f"model: {len(o['laws'])} laws x {len(points)} points")
        res["rows"] += _model_runs(o, points, progress)
    if netns:
        runs_dir = Path(o["out"]) / "runs"
        for law in o["netns_laws"]:
            for i, p in enumerate(npoints):
                rd = runs_dir / f"{law}_{i}"
                progress(f"{law}: the graph over namespaces, {p['label']}")
                row = _one(law, p, o, rd)
                res["rows"].append(row)
                progress(f"{law} {p['label']}: {row['status']}, late {100 * (row['late_fraction'] or 0):.1f} %, "
                         f"fallbacks {row['n_fallback_events']}, synchronism {row.get('in_synchronism')}, "
                         f"least damped {_pct(row.get('zeta_min'))} at {_num(row.get('f_min_hz'))} Hz")
                if not o["keep_runs"]:
                    shutil.rmtree(rd, ignore_errors=True)
        if not o["keep_runs"]:
            shutil.rmtree(runs_dir, ignore_errors=True)
    _verdicts(res)
    return res


def _verdicts(res):
    base = {(r["law"], r["engine"]): r.get("zeta_min") for r in res["rows"] if r["point"] == "none"}
    for r in res["rows"]:
        z, z0 = r.get("zeta_min"), base.get((r["law"], r["engine"]))
        r["loses_synchronism"] = r.get("in_synchronism") is False
        r["loses_damping"] = bool(r["loses_synchronism"] or (z is not None and (z < 0 or (z0 is not None and z0 > 0
                                                                                          and z < 0.5 * z0))))


def _pct(x):
    return "-" if x is None else f"{100 * x:.1f} %"


def _num(x, f="{:.3f}"):
    return "-" if x is None else f.format(x)


def table(res) -> tuple:
    """The study's table: (header, rows), one row per engine, law and point (the integrator's report section)."""
    header = ["engine", "law", "link", "delay ms", "jitter ms", "loss %", "late %", "on AVR %", "in synchronism",
              "least damped mode (Hz, zeta %)", "in-process (Hz, zeta %)", "loses damping"]
    rows = []
    for r in res["rows"]:
        ref = res["reference"].get(r["law"], {})
        rows.append([r["engine"], r["law"], r["where"], r["delay_ms"], r["jitter_ms"], r["loss_pct"],
                     None if r.get("late_fraction") is None else 100 * r["late_fraction"],
                     None if r.get("fallback_fraction") is None else 100 * r["fallback_fraction"],
                     "yes" if r.get("in_synchronism") else ("no" if r.get("in_synchronism") is False else "-"),
                     f"{_num(r.get('f_min_hz'))}, {_pct(r.get('zeta_min'))}",
                     f"{_num(ref.get('f_min_hz'))}, {_pct(ref.get('zeta_min'))}",
                     "yes" if r.get("loses_damping") else "no"])
    return header, rows


def render(res) -> str:
    from .common import md_table
    o = res["options"]
    header, rows = table(res)
    fault = f" (fault at {o['fault_start']:g} s)" if o.get("fault_start") is not None else ""
    head = (f"{o['scenario']}{fault}, {o['duration']:g} s per run, real time at {1 / o['exchange_dt']:.0f} Hz, laws on "
            f"{o['states']} states, AVR fallback after {o['command_timeout_s']:g} s; damping window "
            f"{o['window'][0]:g}-{o['window'][1]:g} s.  model: the in-process loop behind the link model, node "
            f"processing {1e3 * o['compute_s']:g} ms; netns: the ROS 2 graph over three namespaces ({o['layout']} "
            f"layout, {o['stream_qos'].replace('_', ' ')} streams), links emulated in user space.  Link values are "
            "per impaired direction (both: the two links, so twice the delay around the loop).")
    return head + "\n\n" + md_table(header, rows)


def COMMENT(res) -> str:
    lines = []
    for eng in ("model", "netns"):
        laws = dict.fromkeys(r["law"] for r in res["rows"] if r["engine"] == eng)
        for law in laws:
            rs = [r for r in res["rows"] if r["law"] == law and r["engine"] == eng]
            name = (lambda p: "the unimpaired run" if p == "none" else p)
            sync = [name(r["point"]) for r in rs if r.get("loses_synchronism")]
            damp = [name(r["point"]) for r in rs if r.get("loses_damping") and not r.get("loses_synchronism")]
            base = next((r for r in rs if r["point"] == "none"), None)
            b = (f" (unimpaired: {100 * (base.get('late_fraction') or 0):.1f} % late commands, least damped "
                 f"{_pct(base.get('zeta_min'))})") if base else ""
            if res["reference"].get(law, {}).get("in_synchronism") is False:
                lines.append(f"* {eng}, {law}: loses synchronism in process already (no network): this fault is "
                             "beyond the law's critical clearing time; the points say nothing about the links.")
                continue
            lines.append(f"* {eng}, {law}{b}: loses synchronism at " + (", ".join(sync) or "none of the points")
                         + "; loses damping (in synchronism) at " + (", ".join(damp) or "none of the points") + ".")
    return "\n".join(lines)


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    model = [r for r in res["rows"] if r["engine"] == "model"]
    netns = [r for r in res["rows"] if r["engine"] == "netns"]
    panels = [p for p in ("delay", "loss", "netns") if (p == "netns" and netns) or (p != "netns" and model)]
    if not panels:
        return []
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), squeeze=False)
    for ax, panel in zip(axes[0], panels):
        if panel in ("delay", "loss"):
            key = "delay_ms" if panel == "delay" else "loss_pct"
            for law in dict.fromkeys(r["law"] for r in model):
                rs = sorted((r for r in model if r["law"] == law and (r["point"] == "none" or
                             (r[key] > 0 and (r["loss_pct"] == 0 if panel == "delay" else r["delay_ms"] == 0)))),
                            key=lambda r: r[key])
                if len(rs) < 2:
                    continue
                x = [r[key] * (2 if panel == "delay" and r["where"] == "both" else 1) for r in rs]
                z = [100 * r["zeta_min"] if r.get("zeta_min") is not None else np.nan for r in rs]
                ln, = ax.plot(x, z, "o-", label=law)
                lost = [xi for xi, r in zip(x, rs) if r.get("loses_synchronism")]
                if lost:                        # staggered so that several laws' marks stay visible
                    j = list(dict.fromkeys(r["law"] for r in model)).index(law)
                    ax.plot(lost, [-1.0 - 1.2 * j] * len(lost), "x", color=ln.get_color(), ms=9, mew=2.5)
            ax.set_xlabel("delay around the loop, ms (both links)" if panel == "delay" else "loss per link, %")
            ax.set_title(f"model: {panel} (x: synchronism lost)")
        else:
            points = res["netns_points"]
            laws = list(dict.fromkeys(r["law"] for r in netns))
            xs = np.arange(len(points))
            w = 0.8 / max(1, len(laws))
            for j, law in enumerate(laws):
                by = {r["point"]: r for r in netns if r["law"] == law}
                z = [100 * by[p]["zeta_min"] if by.get(p, {}).get("zeta_min") is not None else np.nan for p in points]
                bars = ax.bar(xs + (j - (len(laws) - 1) / 2) * w, z, w, label=law)
                for i, p in enumerate(points):
                    r = by.get(p)
                    if r is not None:
                        top = z[i] if z[i] == z[i] and z[i] > 0 else 0.0
                        ax.annotate(f"{100 * (r.get('late_fraction') or 0):.0f} % late" +
                                    (", sync lost" if r.get("loses_synchronism") else ""),
                                    (xs[i] + (j - (len(laws) - 1) / 2) * w, top), rotation=90, fontsize=7,
                                    xytext=(0, 3), textcoords="offset points", ha="center", va="bottom",
                                    color="k")
            ax.set_xticks(xs)
            ax.set_xticklabels(points, rotation=15, ha="right", fontsize=7)
            ax.set_title("the graph over namespaces")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_ylabel("least damped mode, zeta (%)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "no points of this kind", transform=ax.transAxes, ha="center", color="0.5")
    fig.suptitle("Damping and synchronism over impaired links (fault at bus 54, real time)", fontsize=10)
    fig.tight_layout()
    f = Path(out) / "netem_damping.png"
    fig.savefig(f, dpi=110)
    plt.close(fig)
    return [f]
