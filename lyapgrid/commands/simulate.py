"""lyapgrid simulate: one in-process closed-loop run, trajectories to an .npz file and PNG plots."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ._common import add_run_arguments, resolve_run

NAME = "simulate"
HELP = "run one scenario in-process (plant + controllers [+ estimators]) and save trajectories and plots"


def add_arguments(p):
    add_run_arguments(p, default_scenario="fault54")
    p.add_argument("--out", default="runs/latest", help="output folder (trajectory.npz, summary.json, PNGs)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--continue-after-loss", action="store_true",
                   help="keep integrating after loss of synchronism (default: stop and report)")


def run(args):
    from grid_sim_node.plant import exciter_name
    from machine_models import exciter_label
    from ..closed_loop import build_run
    from ..plots import run_figures
    r = resolve_run(args)
    sim, loop = build_run(r["scenario"], controllers=r["controller"], states=r["states"], config=r["config"],
                          exchange_dt=r["exchange_dt"], tve_pct=r["tve_pct"], seed=r["seed"],
                          stop_on_loss_of_sync=not args.continue_after_loss)
    if not args.json:
        print(f"simulating '{r['scenario'].name}' for {r['duration']} s, controller {r['controller']}, "
              f"states {r['states']}, TVE {r['tve_pct']} %")
    t0 = time.perf_counter()
    traj = sim.run(r["duration"], loop, progress=not args.json)
    wall = time.perf_counter() - t0
    a = traj.arrays()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if loop.estimates_log:
        a["X_est"] = np.array(loop.estimates_log)
    np.savez_compressed(out / "trajectory.npz", **a)
    names = list(a["state_names"])
    iw = names.index("omega_G01")
    w = a["X"][:, iw:iw + 16]
    summary = {
        "scenario": r["scenario"].name, "controller": r["controller"], "states": r["states"],
        "duration_s": r["duration"], "simulated_s": float(a["t"][-1]),
        "in_synchronism": sim.in_synchronism, "lost_sync_time_s": sim.lost_sync_time,
        "max_angle_from_coi_deg": sim.max_angle_sep_deg,
        "max_speed_deviation_pu": float(np.max(np.abs(w))),
        "final_speed_deviation_pu": float(np.max(np.abs(w[-1]))),
        "max_vt_deviation_pu": float(np.max(np.abs(a["Vt"] - a["Vt"][0]))),
        "events": [{"step": k, "t": t, "event": e} for k, t, e in sim.event_log],
        "wall_s": wall, "wall_per_sim_s": wall / max(a["t"][-1], 1e-9),
        "exciter": exciter_label(r["config"].exciter), "exciter_variant": exciter_name(r["config"].exciter),
        "efd_min_pu": float(np.min(a["efd"])), "efd_max_pu": float(np.max(a["efd"])),
        "efd_within_ceiling": bool(np.all(a["efd"] <= a["efd_hi"] + 1e-9) and np.all(a["efd"] >= a["efd_lo"] - 1e-9))
        if r["config"].exciter.limits else None,
        "tve_pct": r["tve_pct"], "seed": r["seed"], "exchange_dt": sim.T, "dt": r["config"].dt,
        "output": str(out / "trajectory.npz"),
    }
    if not args.no_plots:
        summary["plots"] = [str(f) for f in run_figures(a, out, f"{r['scenario'].name}, {r['controller']}")]
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    if not args.json:
        for k, t, e in sim.event_log:
            print(f"  t = {t:7.3f} s  {e}")
        print(f"in synchronism: {sim.in_synchronism}"
              + ("" if sim.in_synchronism else f" (lost at t = {sim.lost_sync_time:.2f} s)"))
        print(f"exciter {summary['exciter']}: Efd from {summary['efd_min_pu']:.2f} to {summary['efd_max_pu']:.2f} pu")
        print(f"max speed deviation {summary['max_speed_deviation_pu']:.3e} pu, "
              f"max angle from COI {sim.max_angle_sep_deg:.1f} deg")
        print(f"wall {wall:.2f} s ({summary['wall_per_sim_s']:.4f} s per simulated s)")
        print(f"wrote {summary['output']}" + (f" and {len(summary.get('plots', []))} plots in {out}" if not args.no_plots else ""))
    return summary
