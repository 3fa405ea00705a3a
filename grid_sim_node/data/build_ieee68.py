"""Build the project's IEEE 68-bus data file from the shared reference compilation.

Run once (``python -m grid_sim_node.data.build_ieee68 PATH/TO/ieee68.json``); the output
``ieee68_tf.json`` is committed, so users and CI never need the reference folder.

What is kept and why:
* TF / Pal numbering (generators on buses 1..16), as the paper uses it.
* The S2 (PowerWorld RAW) network and published power-flow solution; off-nominal ratios
  on the generator side (``tap_side_bus_tf_raw``), which reproduces that solution.
* Every circuit separately (the double circuits 30-61, 36-61 and 47-48 as two entries), so
  a fault clearing can open one circuit of 47-48.
* Model 2.2 machine data (S3, TF v3.3) on each machine's own MVA base exactly as the
  source gives them, with ``mva_base``; the loader (``grid_sim_node.data``) converts them
  to the 100 MVA system base once.
* PSS data of the TF set (G1..G12).  Exciters: ST1A with G9's data is applied to all 16
  machines as a modelling choice (no source gives ST1A on all machines).
"""
from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

OUT = Path(__file__).with_name("ieee68_tf.json")


def build(src_path: str) -> dict:
    raw_text = Path(src_path).read_text()
    src = json.loads(raw_text)
    buses = []
    for b in src["buses"]:
        buses.append({
            "bus": b["bus"], "type": b["type"], "area": b["area"], "area_name": b["area_name"],
            "v_pf": b["V_pu"], "angle_pf_deg": b["angle_deg"],
            "pgen": b["Pgen_pu"], "qgen": b["Qgen_pu"], "vset": b["Vset_pu"],
            "pload": b["Pload_pu"], "qload": b["Qload_pu"],
            "gshunt": b["Gshunt_pu"], "bshunt": b["Bshunt_pu"],
        })
    branches = []
    for k, br in enumerate(src["branches"]):
        tap_bus = br.get("tap_side_bus_tf_raw", br["from"]) if br["kind"] == "transformer" else br["from"]
        branches.append({
            "id": k, "from": br["from"], "to": br["to"], "circuit": br["circuit"],
            "kind": br["kind"], "r": br["r_pu"], "x": br["x_pu"], "b": br["b_pu"],
            "tap": br["tap"], "tap_bus": tap_bus,
        })
    keys = ["gen", "bus", "mva_base", "xl", "ra", "xd", "xd1", "xd2", "Td10", "Td20",
            "xq", "xq1", "xq2", "Tq10", "Tq20", "H", "D"]
    machines = [{k: m[k] for k in keys} for m in src["machines"]["data"]]
    st1a = next(e for e in src["exciters"]["tf_v33_via_psdc"]["data"] if e["model"] == "ST1A")
    pss = []
    for p in src["pss"]["tf_v33_via_psdc"]["data"]:
        pss.append({k: p[k] for k in ["gen", "K", "Tw", "T1", "T2", "T3", "T4", "T5", "T6",
                                      "Vs_max", "Vs_min"]})
    return {
        "title": "IEEE 68-bus 16-machine NETS-NYPS benchmark (TF numbering), lyapgrid data file",
        "format_version": 1,
        "provenance": {
            "built_from": "shared/reference/ieee68/ieee68.json (schema %s)" % src.get("schema_version"),
            "source_sha256": hashlib.sha256(raw_text.encode()).hexdigest(),
            "network_and_power_flow": "S2: GridCal 'NETS-NYPS 68 Bus System.raw' (PowerWorld v20), TF numbering",
            "machines": "S3: PSDC d_case68.m 'Original dynamic data' (Singh & Pal TF v3.3 layout); machine base",
            "exciter": "ST1A of G9 (TF v3.3): TR=0.01 s, KA=200, TA=0, VRMAX/VRMIN=+/-5 (IEEE 421.5 ceiling Vt*VRMAX); applied to all 16 machines [choice]",
            "pss": "TF v3.3 PSS data (S3), G1..G12",
            "builder": "grid_sim_node/data/build_ieee68.py",
        },
        "base_mva": src["system"]["base_mva"],
        "freq_hz": src["system"]["frequency_hz"],
        "buses": buses,
        "branches": branches,
        "machines": machines,
        "st1a": {"TR": st1a["TR"], "KA": st1a["KA"], "VRMAX": st1a["VRmax"], "VRMIN": st1a["VRmin"],
                 "TA": st1a.get("TA_column", 0.0)},
        "pss": pss,
        "areas": {"NETS": list(range(1, 10)), "NYPS": [10, 11, 12, 13], "AREA3": [14], "AREA4": [15], "AREA5": [16]},
    }


if __name__ == "__main__":
    data = build(sys.argv[1] if len(sys.argv) > 1 else "../shared/reference/ieee68/ieee68.json")
    OUT.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {OUT}")
