"""Metrics and plots of a run recorded by ``lyapgrid launch`` (``lyapgrid analyse bags/<run>``).

The bag is read with :mod:`lyapgrid.bag_reader` (msgs_schema field names), the trajectories are
rebuilt into the same "run" dict the in-process code scores (``t``, ``X`` with ``state_names``
"omega_G13" ..., ``efd``, ``Vt``, ``H``), and the metrics are the functions of
:mod:`lyapgrid.metrics`, so a bag of a lock-step run scores exactly like the in-process run of
the same scenario (over the same samples: the bag holds the states at the exchange instants
t_0 .. t_{K-1}; the in-process trajectory has one more sample, at t_K).

Which metrics apply (:func:`scenario_metrics`, used on bags and in-process runs alike):

* every run: synchronism (NOTES C17);
* a disturbance at t_ev (fault start, load step, Tm step): control effort CE, state deviation SD
  and total cost over [t_ev, t_ev + 15 s] (Table III's 10-25 s for the Tm step);
* a fault or a load step: voltage regulation VR_avg / VR_max (event t_ev, post window 20 s
  after the fault is cleared, as the vr study); a fault: W_tk (up to 30 s, as the cct study);
* no disturbance: system frequency and Efd drift at the end (Fig. 5);
* estimates recorded (``states = estimated``): DSE RMSE per state against the recorded plant states.

A bag it cannot interpret (no metadata, a missing topic, a layout version this code does not
know) is refused with a one-line :class:`lyapgrid.errors.UserError`; a bag cut short (recorder
killed, run interrupted) is scored over what it holds and flagged ``complete: false``.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

import msgs_schema as ms
from lyapgrid import metrics as M
from lyapgrid.errors import UserError

COST_WINDOW_S = 15.0
WTK_T_END = 30.0
VR_POST_S = 20.0
REQUIRED_TOPICS = (ms.PLANT_STATE_TOPIC, ms.APPLIED_TOPIC, ms.BUS_PHASORS_TOPIC)


# ---------------------------------------------------------------------------- bag -> run dict
def load(path, repair: bool = True):
    """RunBag of ``path``; UserError with a one-line reason if it cannot be interpreted.  A bag its
    recorder never closed (a killed launcher) is first finished by ``lyapgrid.bag_repair.repair``
    (``repair=False``: read it as it is); ``b.repair_report`` says what was done."""
    from lyapgrid.bag_reader import BagError, read_bag
    p = Path(path)
    if not p.exists():
        raise UserError(f"{p}: no such run folder or bag")
    report = None
    if repair:
        from lyapgrid.bag_repair import RepairError, inspect
        from lyapgrid.bag_repair import repair as repair_bag
        try:
            if inspect(p).needs_repair:
                report = repair_bag(p)
                print(f"note: {report['bag']}: {report['was']}; repaired ({report['messages']} messages kept, "
                      f"{report['dropped_bytes']} bytes of cut-off tail dropped)", file=sys.stderr)
        except RepairError:
            pass                                 # not a bag: read_bag below says so in one line
        except Exception as e:
            raise UserError(f"{p}: the bag needs a repair that failed ({type(e).__name__}: {e})") from None
    try:
        b = read_bag(p)
    except BagError as e:
        raise UserError(str(e)) from None
    except Exception as e:                       # a corrupt file: say what, in one line
        raise UserError(f"{p}: not a readable bag ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''})") from None
    b.repair_report = report
    if not b.metadata:
        raise UserError(f"{b.bag}: no {ms.RUN_METADATA_TOPIC} message: not a lyapgrid run (or recorded without metadata)")
    for topic in REQUIRED_TOPICS:
        if not b._rows.get(topic):
            why = next((r for t, r in b.rejected if t == topic), None)
            raise UserError(f"{b.bag}: topic {topic} missing" + (f" (its messages fail the schema: {why})" if why else ""))
    return b


def _run_grid(meta: dict):
    """The case the run simulated (``case_files`` in the metadata; bags without it: the 68-bus system)."""
    from grid_sim_node.data import load_case
    from grid_sim_node.data.psse import CaseError
    files = meta.get("case_files") or {}
    try:
        return load_case(files.get("case") or "ieee68", files.get("dyr"))
    except CaseError as e:
        raise UserError(f"the bag's case ({files.get('case')}): {e}") from None


def _grid_terms(meta: dict):
    """H on the system base and generator buses; from the metadata, else rebuilt from the scenario."""
    H, gen_bus = meta.get("H_system_base"), meta.get("gen_bus")
    if H is not None and gen_bus is not None:
        return np.asarray(H, dtype=float), np.asarray(gen_bus, dtype=int)
    from grid_sim_node.node import build_simulation
    cfg = {**(meta.get("case_files") or {}),
           "scenario": meta["scenario"], "exchange_dt": meta["exchange_dt"], "tve_pct": meta.get("tve_pct", 0.1),
           "seed": meta.get("seed", 0), "plant": meta.get("plant", {}), "stop_on_loss_of_sync": True}
    sim = build_simulation(cfg)
    return np.asarray(sim.plant.p.H, dtype=float), np.asarray(sim.grid.gen_bus, dtype=int)


def run_from_bag(b) -> dict:
    """The metrics' run dict from a RunBag (samples present on plant_state, applied and bus topics)."""
    meta = b.metadata
    st, ap, bus = b.plant_state(), b.applied(), b.bus_phasors()
    steps = np.intersect1d(np.intersect1d(st["step"], ap["step"]), bus["step"])
    if steps.size == 0:
        raise UserError(f"{b.bag}: no step with plant state, applied excitation and bus phasors all recorded")
    # keep the contiguous run from the first step (a gap would corrupt sums over samples)
    gap = np.nonzero(np.diff(steps) != 1)[0]
    contiguous = gap.size == 0
    if not contiguous:
        steps = steps[:gap[0] + 1]
    i_st = np.searchsorted(st["step"], steps)
    i_ap = np.searchsorted(ap["step"], steps)
    i_bus = np.searchsorted(bus["step"], steps)
    rows = tuple(st["rows"])
    H, gen_bus = _grid_terms(meta)
    n = len(H)
    bus_numbers = np.asarray(meta.get("bus_numbers", list(range(1, ms.N_BUS + 1))))
    gi = np.array([int(np.nonzero(bus_numbers == g)[0][0]) for g in gen_bus])
    Vbus = bus["V_re"][i_bus] + 1j * bus["V_im"][i_bus]
    run = {"t": st["t"][i_st], "steps": steps, "X": st["X"][i_st].reshape(len(steps), len(rows) * n),
           "state_names": np.array([f"{r}_G{g:02d}" for r in rows for g in range(1, n + 1)]),
           "efd": ap["efd"][i_ap], "Vbus": Vbus, "Vt": np.abs(Vbus[:, gi]), "H": H, "gen_bus": gen_bus,
           "bus_numbers": bus_numbers, "fallback": ap["fallback"][i_ap], "cmd_law": ap["cmd_law"][i_ap],
           "contiguous": contiguous}
    est = {}
    for g in range(1, n + 1):
        rows_g = b._rows.get(ms.estimate_topic(g))
        if rows_g:
            e = b.estimate(g)
            est[g] = e
    run["estimates"] = est
    run["intertie_60_61_p"] = intertie_flow(run, meta)
    return run


def intertie_flow(run: dict, meta: dict) -> np.ndarray:
    """Active power 60 -> 61 (pu) from the recorded bus phasors, lines opened by the scenario excluded
    after they open (for the plots)."""
    from grid_sim_node.network import branch_flow
    from grid_sim_node.simulation import INTERTIE
    grid = _run_grid(meta)
    sc = meta.get("scenario", {})
    opened = []                                      # (time, (a, b), circuit)
    f = sc.get("fault")
    if f and "open_line" in f:
        opened.append((f["start"] + f["duration"], tuple(sorted(f["open_line"])), f.get("circuit", 1)))
    for e in sc.get("line_trip", []):
        opened.append((e["time"], tuple(sorted(e["line"])), e.get("circuit", 1)))
    t = run["t"]
    p = np.zeros(len(t))
    for br in grid.branches_between(*INTERTIE):
        on = np.ones(len(t), dtype=bool)
        for t_open, line, circ in opened:
            if line == INTERTIE and circ == br["circuit"]:
                on &= t <= t_open + 1e-9
        p += np.where(on, branch_flow(grid, run["Vbus"], br).real, 0.0)
    return p


# ---------------------------------------------------------------------------- which metrics apply
def disturbance(scenario: dict):
    """(kind, t_event, t_after) of a scenario dict's first disturbance, or (None, None, None)."""
    cands = []
    f = scenario.get("fault")
    if f:
        cands.append(("fault", float(f["start"]), float(f["start"]) + float(f["duration"])))
    for e in scenario.get("load_step", []):
        cands.append(("load_step", float(e["time"]), float(e["time"])))
    for e in scenario.get("tm_step", []):
        cands.append(("tm_step", float(e["time"]), float(e["time"])))
    for e in scenario.get("line_trip", []):
        cands.append(("line_trip", float(e["time"]), float(e["time"])))
    if not cands:
        return None, None, None
    return min(cands, key=lambda c: c[1])


def scenario_metrics(run: dict, scenario: dict) -> dict:
    """Metrics by name that apply to ``scenario`` (a Scenario.to_dict()), from ``run``.

    The same function scores bags (:func:`run_from_bag`) and in-process trajectories
    (``Trajectory.arrays()``)."""
    t = np.asarray(run["t"])
    out = {}
    syn = M.synchronism(run)
    out["in_synchronism"] = syn["stable"]
    out["max_angle_from_coi_deg"] = syn["max_angle_from_coi_deg"]
    out["final_slip_pu"] = syn["final_slip_pu"]
    kind, t_ev, t_after = disturbance(scenario)
    out["disturbance"] = kind
    if kind is None:
        ss = M.new_steady_state(run)
        out["final_frequency_hz"] = ss["freq_hz"]
        out["max_efd_drift_pu"] = float(np.max(np.abs(ss["efd_shift"])))
        return out
    out["t_event"] = t_ev
    if t[-1] <= t_ev:
        out["note"] = f"the run ends at {t[-1]:.2f} s, before the {kind} at {t_ev:g} s: no cost, VR or W_tk"
        return out
    if t[-1] > t_ev:
        t1 = t_ev + COST_WINDOW_S
        c = M.cost(run, t_ev, t1)
        out.update(CE=c["CE"], SD=c["SD"], total_cost=c["total"], cost_window=[t_ev, min(t1, float(t[-1]))])
    if kind in ("fault", "load_step") and t[-1] > t_after:
        v = M.voltage_regulation(run, t_event=t_ev, post=VR_POST_S + (t_after - t_ev))
        out.update(VR_avg=v["VR_avg"], VR_max=v["VR_max"])
    if kind == "fault":
        w = M.transient_energy(run, t_end=WTK_T_END)
        out.update(W_tk=w["W_tk"], W_tk_k_n=w["k_n"])
    return out


def _estimated_generators(meta: dict):
    """Generators whose DSE node ran a filter (None: all); a mixed run relays the others' true states."""
    models = meta.get("dse_models")
    return None if not models else [g for g, m in enumerate(models, 1) if m != "true"]


def dse_rmse(run: dict, gens=None) -> dict:
    """RMSE of the recorded estimates against the recorded plant states, per state (mean over the
    generators) and per generator; steps where both are recorded (``gens``: only these generators)."""
    est = run.get("estimates") or {}
    if gens is not None:
        est = {g: e for g, e in est.items() if g in gens}
    if not est:
        return {}
    names = list(run["state_names"])
    steps = np.asarray(run["steps"])
    per_gen = {}
    for g, e in sorted(est.items()):
        valid = e["valid"] > 0.5
        common, ie, ir = np.intersect1d(e["step"][valid], steps, return_indices=True)
        if common.size == 0:
            continue
        xe = e["x"][valid][ie]
        truth = np.column_stack([np.asarray(run["X"])[ir, names.index(f"{s}_G{g:02d}")] for s in ms.SIXTH_STATES])
        per_gen[g] = dict(zip(ms.SIXTH_STATES, M.rmse(xe, truth).tolist()))
    if not per_gen:
        return {}
    mean = {s: float(np.mean([v[s] for v in per_gen.values()])) for s in ms.SIXTH_STATES}
    return {"per_state": mean, "per_generator": {f"G{g:02d}": v for g, v in per_gen.items()}}


# ---------------------------------------------------------------------------- fallbacks and law swaps
def _intervals(flags, t, dt):
    """(start_s, end_s, n_steps) of the runs of True in ``flags`` (end = start of the first step back)."""
    out = []
    f = np.asarray(flags, dtype=bool)
    k = 0
    while k < len(f):
        if f[k]:
            j = k
            while j < len(f) and f[j]:
                j += 1
            out.append((float(t[k]), float(t[j]) if j < len(f) else float(t[-1]) + dt, j - k, j == len(f)))
            k = j
        else:
            k += 1
    return out


def fallbacks(b, run: dict, dt: float) -> list:
    """Every time a generator ran on its AVR instead of its law, in time order: ``simulator`` (no valid
    command reached the simulator in time; its reason from /grid/events) or ``law`` (the law itself
    commanded the AVR: missing, invalid or stale estimate, bad frame)."""
    t = np.asarray(run["t"])
    out = []
    sim_fb = np.asarray(run["fallback"]) > 0.5
    reasons = {}
    for e in b.events_of("fallback"):
        reasons.setdefault(int(e.get("gen", 0)), []).append((float(e.get("t", 0.0)), e.get("reason", "")))
    for i in range(sim_fb.shape[1] if sim_fb.ndim == 2 else 0):
        for t0, t1, n, to_end in _intervals(sim_fb[:, i], t, dt):
            why = [r for te, r in reasons.get(i + 1, []) if te <= t0 + dt + 1e-9]
            out.append({"gen": i + 1, "kind": "simulator", "from_s": t0, "to_s": None if to_end else t1, "steps": n,
                        "reason": why[-1] if why else "no command in time"})
    steps = np.asarray(run["steps"])
    for g in range(1, sim_fb.shape[1] + 1 if sim_fb.ndim == 2 else 1):
        if not b._rows.get(ms.excitation_topic(g)):
            continue
        ex = b.excitation(g)
        common, ie, ir = np.intersect1d(ex["step"], steps, return_indices=True)
        flags = np.zeros(len(steps), dtype=bool)
        flags[ir] = ex["fallback"][ie] > 0.5
        for t0, t1, n, to_end in _intervals(flags, t, dt):
            out.append({"gen": g, "kind": "law", "from_s": t0, "to_s": None if to_end else t1, "steps": n,
                        "reason": "the law commanded its AVR (missing, invalid or stale estimate, or a bad frame)"})
    return sorted(out, key=lambda f: (f["from_s"], f["gen"]))


def law_swaps(b, dt: float) -> list:
    """Controller changes made on the running graph (``lyapgrid set-controller``), accepted and rejected,
    in time order; ``t_s`` is when the new law took effect (its first step)."""
    out = []
    for d in b.controller_types:
        if d.get("reason") == "parameter":
            k = d.get("effective_step")
            out.append({"gen": d.get("gen"), "controller": d.get("controller"), "previous": d.get("previous"),
                        "effective_step": k, "t_s": None if k is None else float(k) * dt, "accepted": True})
    for e in b.events_of("controller_rejected"):
        out.append({"gen": e.get("gen"), "controller": e.get("requested"), "previous": e.get("kept"),
                    "effective_step": None, "t_s": float(e.get("t", 0.0)), "accepted": False,
                    "reason": e.get("reason")})
    return sorted(out, key=lambda s: (s["t_s"] if s["t_s"] is not None else 0.0, s["gen"] or 0))


def run_title(scenario_name, controllers, swaps=()) -> str:
    """Plot title: scenario, the initial law(s) and every accepted mid-run swap."""
    title = f"{scenario_name or '?'}, {_ctrl_label(controllers)}"
    acc = [s for s in swaps if s["accepted"]]
    if acc:
        title += "; " + ", ".join(f"G{s['gen']:02d} {s['previous']}->{s['controller']} at {s['t_s']:.2f} s" for s in acc[:3])
        if len(acc) > 3:
            title += f" (+{len(acc) - 3} more swaps)"
    return title


# ---------------------------------------------------------------------------- plots
def write_plots(run: dict, out: Path, title: str, marks=()) -> list:
    """Slips, terminal voltages, intertie flow (lyapgrid.plots), Efd and the DSE of one generator.
    ``marks``: (t, label) vertical lines (law swaps)."""
    from lyapgrid import plots
    from lyapgrid.metrics import STATE_UNITS
    import matplotlib.pyplot as plt
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = plots.run_figures(run, out, title, marks=marks)
    t = run["t"]
    fig, ax = plt.subplots(figsize=(8, 4))
    for i in range(run["efd"].shape[1]):
        ax.plot(t, run["efd"][:, i], lw=0.8, label=f"G{i + 1}")
    plots.mark(ax, marks)
    ax.set_xlabel("time (s)"); ax.set_ylabel("Efd (pu)"); ax.set_title(f"Field voltage - {title}", fontsize=9)
    ax.legend(ncol=8, fontsize=6); ax.grid(alpha=0.3)
    fig.tight_layout(); f = out / "efd.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    est = run.get("estimates") or {}
    if est:
        names = list(run["state_names"])
        g = 13 if 13 in est else sorted(est)[0]
        e = est[g]
        labels = {"delta": "rotor angle delta", "omega": "speed deviation omega"}
        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        for ax, s in zip(axes, ("delta", "omega")):
            ax.plot(t, np.asarray(run["X"])[:, names.index(f"{s}_G{g:02d}")], label="true", lw=1.2)
            ax.plot(e["t"], e["x"][:, ms.SIXTH_STATES.index(s)], "--", label="estimate", lw=1.0)
            plots.mark(ax, marks)
            ax.set_ylabel(f"{labels[s]} ({STATE_UNITS[s]})"); ax.grid(alpha=0.3); ax.legend(fontsize=8)
        axes[-1].set_xlabel("time (s)"); axes[0].set_title(f"G{g} estimate vs true - {title}", fontsize=9)
        fig.tight_layout(); f = out / f"dse_G{g:02d}.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    return files


# ---------------------------------------------------------------------------- the whole analysis
def analyse(path, plots_dir=None, plots: bool = True) -> dict:
    b = load(path)
    meta = b.metadata
    run = run_from_bag(b)
    sc = meta.get("scenario", {})
    dt = float(meta.get("exchange_dt", 0.01))
    n_expected = meta.get("n_steps") or int(round(float(meta.get("duration", 0)) / dt))
    K = len(run["t"])
    complete = bool(b.finished and K >= n_expected and run["contiguous"])
    # the bag holds the states at t_0 .. t_{K-1}: K steps simulate K * dt seconds (what launch reports)
    res = {"bag": str(b.bag), "scenario": sc.get("name"), "controllers": meta.get("controllers"),
           "states": meta.get("states"), "mode": meta.get("mode"), "layout": meta.get("layout"),
           "seed": meta.get("seed"), "code_version": meta.get("code_version"),
           "steps": K, "steps_expected": n_expected, "simulated_s": K * dt,
           "states_recorded_s": [float(run["t"][0]), float(run["t"][-1])] if K else [],
           "complete": complete, "finished_event": b.finished, "metadata_yaml": b.complete_metadata,
           "run_id": meta.get("run_id"), "repaired": b.repair_report,
           "metrics": scenario_metrics(run, sc), "metric_units": dict(M.INDEX_UNITS, dse_rmse=M.STATE_UNITS)}
    r = dse_rmse(run, _estimated_generators(meta)) if meta.get("states", "estimated") != "true" else {}
    if r:
        res["metrics"]["dse_rmse"] = r["per_state"]
        res["dse_rmse_per_generator"] = r["per_generator"]
    ev = {}
    for e in b.events:
        ev[e.get("kind", "?")] = ev.get(e.get("kind", "?"), 0) + 1
    res["events"] = ev
    res["fallback_steps"] = int(np.sum(np.asarray(run["fallback"]) > 0.5))
    res["fallbacks"] = fallbacks(b, run, dt)
    swaps = law_swaps(b, dt)
    res["switches"] = [{k: s[k] for k in ("gen", "controller", "previous", "effective_step", "t_s")}
                       for s in swaps if s["accepted"]]
    res["rejected_switches"] = [s for s in swaps if not s["accepted"]]
    st = b._rows.get(ms.STEP_STATS_TOPIC)
    if st:
        s = b.step_stats()
        rt = s["roundtrip"]
        res["roundtrip_median_ms"] = 1e3 * float(np.median(rt))
        res["roundtrip_p99_ms"] = 1e3 * float(np.percentile(rt, 99))
        res["wall_per_sim_s"] = float(s["wall"][-1] / max(s["t"][-1] + dt, 1e-9))
    res["rejected_in_bag"] = len(b.rejected)
    if plots:
        out = Path(plots_dir) if plots_dir else (b.bag.parent / "analysis" if b.bag.name == "bag" else b.bag / "analysis")
        marks = [(s["t_s"], f"G{s['gen']:02d} -> {s['controller']}") for s in swaps if s["accepted"]]
        res["plots"] = [str(f) for f in write_plots(run, out, run_title(sc.get("name"), meta.get("controllers"), swaps),
                                                    marks=marks)]
    return res


def _ctrl_label(ctrls):
    if not ctrls:
        return "?"
    u = sorted(set(ctrls))
    return u[0] if len(u) == 1 else ",".join(ctrls)


def format_table(res: dict) -> str:
    from lyapgrid.metrics import INDEX_UNITS, STATE_UNITS
    m = res["metrics"]
    lines = [f"run   {res['bag']}",
             f"      scenario {res['scenario']}, controllers {_ctrl_label(res['controllers'])} at the start, "
             f"states {res['states']}, {res['mode']} ({res['layout']}), seed {res['seed']}, code {res['code_version']}",
             f"      {res['steps']} of {res['steps_expected']} steps ({res['simulated_s']:.2f} s simulated)"
             + ("" if res["complete"] else "  ** CUT SHORT: metrics over the recorded part **")]
    rows = [("note", m["note"])] if "note" in m else []
    rows += [("in synchronism", str(m["in_synchronism"])),
             ("max angle from COI (deg)", f"{m['max_angle_from_coi_deg']:.2f}"),
             ("final slip (pu)", f"{m['final_slip_pu']:.3e}")]
    u = INDEX_UNITS
    labels = {"CE": f"control effort CE ({u['CE']})", "SD": f"state deviation SD ({u['SD']}, COI)",
              "total_cost": f"total cost CE+SD ({u['total_cost']})", "VR_avg": "VR_avg (%)", "VR_max": "VR_max (%)",
              "W_tk": f"W_tk ({u['W_tk']}, k_n = 1/sum M)", "final_frequency_hz": "final frequency (Hz)",
              "max_efd_drift_pu": "max Efd drift (pu)"}
    for k, lab in labels.items():
        if k in m:
            rows.append((lab, f"{m[k]:.6g}"))
    if "cost_window" in m:
        rows.append(("cost window (s)", f"{m['cost_window'][0]:g} - {m['cost_window'][1]:g} (sums over 16 machines "
                                        "and the samples at the exchange rate)"))
    if "dse_rmse" in m:
        rows.append(("DSE RMSE (mean over gens)", ", ".join(f"{s} {v:.2e} {STATE_UNITS.get(s, '')}".rstrip()
                                                            for s, v in m["dse_rmse"].items())))
    if "roundtrip_median_ms" in res:
        rows.append(("round trip median / p99 (ms)", f"{res['roundtrip_median_ms']:.2f} / {res['roundtrip_p99_ms']:.2f}"))
        rows.append(("wall s per simulated s", f"{res['wall_per_sim_s']:.3f}"))
    rows.append(("fallback generator-steps", str(res["fallback_steps"])))
    for f in res.get("fallbacks", []):
        until = f"until {f['to_s']:.2f} s" if f["to_s"] is not None else "to the end"
        who = "simulator: " if f["kind"] == "simulator" else "law: "
        rows.append((f"  G{f['gen']:02d} on its AVR", f"from {f['from_s']:.2f} s {until} ({f['steps']} steps; "
                                                     f"{who}{f['reason']})"))
    for s in res["switches"]:
        rows.append((f"law swap G{s['gen']:02d}", f"{s['previous']} -> {s['controller']} at t = {s['t_s']:.2f} s "
                                                  f"(step {s['effective_step']})"))
    for s in res.get("rejected_switches", []):
        rows.append((f"rejected swap G{s['gen']:02d}", f"{s['controller']} at t = {s['t_s']:.2f} s, kept "
                                                       f"{s['previous']}: {s.get('reason')}"))
    if res["events"]:
        rows.append(("events", ", ".join(f"{k} {v}" for k, v in sorted(res["events"].items()))))
    w = max(len(r[0]) for r in rows)
    lines.append("")
    lines += [f"  {a:<{w}}  {b}" for a, b in rows]
    if res.get("plots"):
        lines.append(f"\nplots: {len(res['plots'])} PNG in {Path(res['plots'][0]).parent}")
    return "\n".join(lines)
