"""ANDES's open-loop eigenvalues and a bus-fault trajectory of the Kundur and WECC cases (issue 12).

ANDES reads the shipped raw file (``grid_sim_node/data/cases/``) with its own PSS/E parser and the
GENROU records of the case's dyr file, rewritten with the same simplifications our plant makes:

* saturation off (S(1.0) = 0, S(1.2) = 1: ANDES's quadratic saturation then vanishes; our reader drops
  GENROU saturation, docs/cases.md);
* no exciter (ANDES holds vf = vf0: constant field voltage), no governor (tm = tm0), no PSS: the
  dyr's other records are left out, and our plant runs with Efd and Tm held at their equilibrium;
* loads constant power in the power flow, constant impedance in the time domain (p2z = q2z = 1),
  as our plant's loads are.

GENROU has one subtransient reactance (x''q = x''d): the same equations as IEEE Model 2.2 with Flux0
(no stator transients), which tests/reference/andes/ checks on the 68-bus data.  This script imports
nothing from the project.  It writes next to itself:

* ``<case>_eig.csv``: every eigenvalue with its rotor angle/speed participation share;
* ``<case>_fault.csv``: the bus fault of ``FAULTS`` (reactive shunt, cleared without opening a line),
  rotor angles (rad) and speeds (pu deviation) on a 10 ms grid;
* ``dynamic_meta.json``: the ANDES version and every setting.

Run with the optional yardstick installed (``pip install andes``), from the repository root:

    python tests/reference/andes_cases/make_dynamic_reference.py        # about 2 min
"""
from __future__ import annotations

import csv
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

HERE = Path(__file__).resolve().parent
CASES = HERE.parents[2] / "grid_sim_node" / "data" / "cases"
sys.path.insert(0, str(HERE.parent))
from andes_eig import write_eigenvalues  # noqa: E402  (tests/reference/andes_eig.py: no project import either)
FILES = {"kundur": ("kundur/kundur.raw", "kundur/kundur_full.dyr"),
         "wecc": ("wecc/wecc.raw", "wecc/wecc_full.dyr")}
# bus, on (s), cleared (s): a three-phase fault through a small reactance (ANDES's Newton does not converge
# with a resistive fault shunt, tests/reference/andes/make_reference.py), cleared by removing the shunt
FAULTS = {"kundur": (7, 1.0, 1.1), "wecc": (2, 1.0, 1.1)}
FAULT_X = 1e-3             # pu; with 1e-5 ANDES's Newton fails at the fault instant on Kundur
T_END = 3.0
OUT_DT = 0.01
H_STEP = 0.0005
EVENT_EPS = 1e-6
GENROU_FIELDS = 14            # T'do T''do T'qo T''qo H D Xd Xq X'd X'q X''d Xl S(1.0) S(1.2)


def genrou_only(dyr: Path) -> str:
    """The GENROU records of a dyr file, saturation off; every other record left out."""
    out = []
    for rec in dyr.read_text().split("/"):
        tok = rec.replace(",", " ").split()
        if len(tok) < 3 or tok[1].strip("'").strip() != "GENROU":
            continue
        bus, mid = tok[0], tok[2]
        vals = tok[3:3 + GENROU_FIELDS]
        if len(vals) != GENROU_FIELDS:
            raise RuntimeError(f"{dyr}: GENROU record of bus {bus} has {len(vals)} parameters")
        vals[12], vals[13] = "0.0", "1.0"
        out.append(f"{bus} 'GENROU' {mid} " + " ".join(vals) + " /")
    return "\n".join(out) + "\n"


def load(andes, name, fault=None):
    raw, dyr = FILES[name]
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "genrou.dyr"
        p.write_text(genrou_only(CASES / dyr))
        ss = andes.load(str(CASES / raw), addfile=str(p), setup=False, no_output=True, default_config=True,
                        config_option=["PFlow.tol=1e-11", "PFlow.max_iter=50", "PV.pv2pq=0",
                                       "PQ.p2p=0", "PQ.p2i=0", "PQ.p2z=1", "PQ.q2q=0", "PQ.q2i=0", "PQ.q2z=1"])
    if fault is not None:
        bus, on, off = fault
        ss.add("Fault", {"idx": "F1", "bus": bus, "tf": on, "tc": off, "rf": 0.0, "xf": FAULT_X})
    ss.setup()
    ss.PFlow.run()
    if not ss.PFlow.converged:
        raise RuntimeError(f"ANDES power flow of {name} did not converge")
    return ss


def eigen(andes, name):
    ss = load(andes, name)
    ss.TDS.init()
    return ss.GENROU.n, write_eigenvalues(ss, HERE / f"{name}_eig.csv")


def fault_run(andes, name):
    bus, on, off = FAULTS[name]
    ss = load(andes, name, fault=FAULTS[name])
    c = ss.TDS.config
    c.tf, c.tstep, c.fixt, c.shrinkt, c.tol, c.criteria = T_END, H_STEP, 1, 0, 1e-9, 0
    ss.TDS.init()
    x0 = ss.dae.x.copy()
    t0 = time.perf_counter()
    if not ss.TDS.run():
        raise RuntimeError(f"ANDES time-domain simulation of {name} failed")
    wall = time.perf_counter() - t0
    ts = ss.dae.ts
    ts.unpack()
    t = np.concatenate(([0.0], np.asarray(ts.t)))
    x = np.vstack((x0, np.asarray(ts.x)))
    cols = np.hstack((x[:, ss.GENROU.delta.a], x[:, ss.GENROU.omega.a] - 1.0))
    grid = np.round(np.arange(0.0, T_END + 1e-9, OUT_DT), 10)
    out = np.empty((len(grid), cols.shape[1]))
    edges = [0.0, on, off, T_END]
    for lo, hi in zip(edges[:-1], edges[1:]):        # smooth between events: a spline per segment
        m = (t >= lo - 1e-9) & (t <= hi + 1e-9)
        tt, idx = np.unique(t[m], return_index=True)
        g = (grid >= lo - 1e-9) & (grid <= hi + 1e-9)
        out[g] = CubicSpline(tt, cols[m][idx], axis=0)(grid[g])
    buses = [int(b) for b in ss.GENROU.bus.v]
    with (HERE / f"{name}_fault.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t"] + [f"delta_bus{b}" for b in buses] + [f"omega_bus{b}" for b in buses])
        for tg, row in zip(grid, out):
            w.writerow([f"{tg:.2f}"] + [f"{v:.10e}" for v in row])
    return wall


def main():
    import andes
    import andes.system.facade as facade
    orig = facade.System.store_switch_times
    facade.System.store_switch_times = lambda self, models, eps=None: orig(self, models, eps=EVENT_EPS)
    andes.config_logger(stream_level=40)
    meta = {"andes_version": andes.__version__, "files": FILES,
            "machine_model": "GENROU records of the dyr only, saturation off (S(1.0) = 0, S(1.2) = 1)",
            "exciter": "none (vf = vf0)", "governor": "none (tm = tm0)", "pss": "none",
            "loads": "PQ: constant power in the power flow (pv2pq off), constant impedance in TDS",
            "fault": {k: {"bus": b, "on_s": a, "cleared_s": c, "rf_pu": 0.0, "xf_pu": FAULT_X,
                          "cleared_by": "the fault shunt removed (no line opened)"} for k, (b, a, c) in FAULTS.items()},
            "tds": {"method": "trapezoid", "tstep_s": H_STEP, "fixt": 1, "newton_tol": 1e-9, "t_end_s": T_END,
                    "event_eps_s": EVENT_EPS},
            "cases": {}}
    for name in FILES:
        n_gen, n_eig = eigen(andes, name)
        wall = fault_run(andes, name)
        meta["cases"][name] = {"machines": n_gen, "eigenvalues": n_eig, "tds_wall_s": round(wall, 2)}
        print(f"{name}: {n_gen} machines, {n_eig} eigenvalues, fault run {wall:.1f} s", file=sys.stderr)
    (HERE / "dynamic_meta.json").write_text(json.dumps(meta, indent=1) + "\n")


if __name__ == "__main__":
    main()
