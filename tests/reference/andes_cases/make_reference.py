"""ANDES's power flow of the shipped PSS/E cases: the independent reference of tests/test_cases.py.

ANDES reads the same raw + dyr files as lyapgrid (``grid_sim_node/data/cases/``) with its own PSS/E
parser and solves them with its own Newton-Raphson; this script imports nothing from the project.
It writes ``<case>_<limits>.csv`` (bus, |V| pu, angle deg) next to itself and ``meta.json``:

* ``limits = free``: reactive limits off (ANDES's default, ``PV.pv2pq = 0``);
* ``limits = qlim``: ANDES's PV-to-PQ conversion at the reactive limits (``PV.pv2pq = 1``).

Run with the optional yardstick installed (``pip install andes``; it takes a minute, most of it the
first ANDES start), from the repository root:

    python tests/reference/andes_cases/make_reference.py
"""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

HERE = Path(__file__).resolve().parent
CASES = HERE.parents[2] / "grid_sim_node" / "data" / "cases"
FILES = {"kundur": ("kundur/kundur.raw", "kundur/kundur_full.dyr"),
         "ieee14": ("ieee14/ieee14.raw", "ieee14/ieee14.dyr"),
         "wecc": ("wecc/wecc.raw", "wecc/wecc_full.dyr"),
         "npcc": ("npcc/npcc.raw", "npcc/npcc_full.dyr"),
         "ieee68-psse": ("ieee68-psse/ieee68.raw", "ieee68-psse/ieee68.dyr")}
TOL = 1e-10


def solve(andes, raw, dyr, pv2pq):
    # the options must be given before setup: set afterwards, PV.pv2pq is silently not applied
    opts = [f"PFlow.tol={TOL}", "PFlow.max_iter=50", f"PV.pv2pq={int(pv2pq)}"]
    ss = andes.load(str(CASES / raw), addfile=str(CASES / dyr), setup=False, no_output=True, default_config=True,
                    config_option=opts)
    ss.setup()
    assert ss.PV.config.pv2pq == int(pv2pq) and ss.PFlow.config.tol == TOL
    ss.PFlow.run()
    if not ss.PFlow.converged:
        raise RuntimeError(f"ANDES power flow of {raw} did not converge")
    return [(int(b), float(v), math.degrees(float(a))) for b, v, a in zip(ss.Bus.idx.v, ss.Bus.v.v, ss.Bus.a.v)], \
        int(ss.PFlow.niter)


def main():
    import andes
    andes.config_logger(stream_level=40)
    meta = {"andes_version": andes.__version__, "tol": TOL, "cases": {}}
    for name, (raw, dyr) in FILES.items():
        for tag, pv2pq in (("free", False), ("qlim", True)):
            rows, nit = solve(andes, raw, dyr, pv2pq)
            with open(HERE / f"{name}_{tag}.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["bus", "v_pu", "angle_deg"])
                for b, v, a in rows:
                    w.writerow([b, repr(v), repr(a)])
            meta["cases"][f"{name}_{tag}"] = {"raw": raw, "dyr": dyr, "pv2pq": pv2pq, "iterations": nit}
            print(f"{name} {tag}: {len(rows)} buses, {nit} iterations")
    (HERE / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")


if __name__ == "__main__":
    main()
