"""Build the IEEE 68-bus / 16-machine case in ANDES from our data file and store ANDES's results.

This is an INDEPENDENT yardstick: it reads ``grid_sim_node/data/ieee68_tf.json`` with ``json`` only
(no project import: neither our power flow, nor our machine equations, nor our network algebra are
used), builds the case with ANDES's own models, and writes plain files next to this script:

* ``pf.csv``                  ANDES power flow: bus, |V| (pu), angle (rad)
* ``eig_<case>.csv``          every eigenvalue of ANDES's state matrix with its rotor-angle/speed
                              participation share (from ANDES's participation factors)
* ``fault54_avr.csv``        bus-54 fault (on at 1.0 s, cleared at 1.18 s by opening line 53-54):
                              t, delta_Gnn (rad), omega_Gnn (pu speed deviation) on a 10 ms grid
* ``meta.json``               ANDES version, settings, what each case is

Cases (``<case>``):
* ``const_efd`` no exciter (ANDES holds vf = vf0: constant field voltage), no governor, no PSS;
* ``avr``       SEXS exciter with TA/TB = 1, K = KA, TE = TR, limits +-999: exactly our ST1A without
                limits (Tr dVr/dt = Vt - Vr, Efd = KA (Vref - Vr) has the transfer function
                Efd = KA/(1 + s Tr) (Vref - Vt) of SEXS's lag; SEXS's lead-lag with TA = TB adds one
                mode at -1/TB that is neither controllable nor observable), no governor, no PSS.

Machines: GENROU with x''q = x''d (all 16 machines of the data set) and saturation off
(S10 = 0, S12 = 1): the same equations as IEEE Model 2.2 (see README.md).  Loads: ANDES PQ,
constant power in the power flow (pq2z never acts: all voltages in [0.8, 1.2]), constant impedance in the time domain (p2z = q2z = 1).

Run (needs the optional ``yardstick`` extra: ``pip install andes``), from the repository root:

    python tests/reference/andes/make_reference.py

It takes about a minute.  The test ``tests/test_andes_reference.py`` reads the stored files; it never
imports ANDES.
"""
from __future__ import annotations

import csv
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

HERE = Path(__file__).resolve().parent
DATA = HERE.parents[2] / "grid_sim_node" / "data" / "ieee68_tf.json"
sys.path.insert(0, str(HERE.parent))
from andes_eig import write_eigenvalues  # noqa: E402  (tests/reference/andes_eig.py: no project import either)

VN_KV = 230.0          # one nominal voltage everywhere: per-unit data, so its value is immaterial
FAULT_BUS, T_FAULT, T_CLEAR = 54, 1.0, 1.18
CLEAR_LINE = (53, 54)
FAULT_X = 1e-5         # pu fault reactance (shunt admittance -1e5 j pu).  ANDES's Newton (polar voltages) does not
                       # converge with a resistive fault shunt (rf = 1e-4 or 1e-6, our default is a 1e6 pu
                       # conductance) nor with xf = 1e-6; xf = 1e-5 converges.  The test applies the same shunt.
T_END = 10.0
OUT_DT = 0.01         # stored sampling (s): our exchange interval
H_STEP = 0.0005        # ANDES implicit trapezoid, fixed step (its default is 1/30 s)
EVENT_EPS = 1e-6       # ANDES's first step after an event (System.store_switch_times eps, its default 1e-4 s):
                       # that step averages the PRE-event derivative into its trapezoid, an O(eps) error
                       # (measured with the default: 1.3e-4 rad of rotor angle by the clearing); 1e-6 s
                       # makes it negligible (README.md)
SEXS_TB = 1.0          # lead-lag TA = TB: pass-through


def build(andes, raw: dict, avr: bool, fault: bool):
    ss = andes.System(no_output=True, default_config=True,
                      config={"PQ": {"p2p": 0.0, "p2i": 0.0, "p2z": 1.0, "q2q": 0.0, "q2i": 0.0, "q2z": 1.0}})
    buses = raw["buses"]
    for b in buses:
        ss.add("Bus", {"idx": b["bus"], "name": f"B{b['bus']}", "Vn": VN_KV,
                       "v0": b["vset"] if b["type"] != "PQ" else 1.0, "a0": 0.0})
    for br in raw["branches"]:
        # ANDES puts the off-nominal tap on bus1: orient every branch with its tap side first.
        a, c = br["from"], br["to"]
        if br["tap_bus"] == br["to"]:
            a, c = c, a
        assert br["kind"] == "line" or br["b"] == 0.0, "a transformer with charging: ANDES divides b/2 by tap^2"
        ss.add("Line", {"idx": f"L{br['id']}", "bus1": a, "bus2": c, "Vn1": VN_KV, "Vn2": VN_KV,
                        "r": br["r"], "x": br["x"], "b": br["b"], "tap": br["tap"],
                        "trans": 1 if br["kind"] == "transformer" else 0})
    for b in buses:
        if b["pload"] or b["qload"]:
            ss.add("PQ", {"idx": f"PQ{b['bus']}", "bus": b["bus"], "Vn": VN_KV, "p0": b["pload"], "q0": b["qload"]})
        if b["gshunt"] or b["bshunt"]:
            ss.add("Shunt", {"idx": f"SH{b['bus']}", "bus": b["bus"], "Vn": VN_KV, "g": b["gshunt"], "b": b["bshunt"]})
    gen_of_bus = {m["bus"]: m for m in raw["machines"]}
    for b in buses:
        if b["type"] == "PQ":
            continue
        rec = {"idx": f"SG{b['bus']}", "bus": b["bus"], "Vn": VN_KV, "p0": b["pgen"], "v0": b["vset"],
               "Sn": gen_of_bus[b["bus"]]["mva_base"]}
        if b["type"] == "slack":
            rec["a0"] = 0.0
            ss.add("Slack", rec)
        else:
            ss.add("PV", rec)
    for m in raw["machines"]:
        g = m["gen"]
        ss.add("GENROU", {
            "idx": f"G{g}", "bus": m["bus"], "gen": f"SG{m['bus']}", "Sn": m["mva_base"], "Vn": VN_KV, "fn": raw["freq_hz"],
            "M": 2.0 * m["H"], "D": m["D"], "ra": m["ra"], "xl": m["xl"],
            "xd": m["xd"], "xd1": m["xd1"], "xd2": m["xd2"], "xq": m["xq"], "xq1": m["xq1"], "xq2": m["xq2"],
            "Td10": m["Td10"], "Td20": m["Td20"], "Tq10": m["Tq10"], "Tq20": m["Tq20"],
            "S10": 0.0, "S12": 1.0})
        if avr:
            st = raw["st1a"]
            ss.add("SEXS", {"idx": f"EX{g}", "syn": f"G{g}", "TATB": 1.0, "TB": SEXS_TB, "K": st["KA"],
                            "TE": st["TR"], "EMIN": -999.0, "EMAX": 999.0})
    if fault:
        ss.add("Fault", {"idx": "F54", "bus": FAULT_BUS, "tf": T_FAULT, "tc": T_CLEAR, "rf": 0.0, "xf": FAULT_X})
        line = [br for br in raw["branches"] if {br["from"], br["to"]} == set(CLEAR_LINE) and br["circuit"] == 1]
        ss.add("Toggle", {"idx": "T5354", "model": "Line", "dev": f"L{line[0]['id']}", "t": T_CLEAR})
    ss.setup()
    return ss


def gen_names(ss):
    return [f"G{int(str(i)[1:]):02d}" for i in ss.GENROU.idx.v]


def run_pf(ss):
    ss.PFlow.config.tol = 1e-11
    ok = ss.PFlow.run()
    if not ok:
        raise RuntimeError("ANDES power flow did not converge")
    # ANDES's pq2z (a load turns constant-impedance outside [vmin, vmax] = [0.8, 1.2] pu in the power flow)
    # stays at its default: it never acts here, which this checks.
    v = np.asarray(ss.Bus.v.v)
    if not np.all((v > 0.8) & (v < 1.2)):
        raise RuntimeError("a power-flow voltage is outside [0.8, 1.2] pu: ANDES's pq2z would act")


def eigen(andes, raw, avr, out: Path):
    ss = build(andes, raw, avr=avr, fault=False)
    run_pf(ss)
    ss.TDS.init()
    return ss, write_eigenvalues(ss, out)


def fault_run(andes, raw, avr, out_path: Path):
    ss = build(andes, raw, avr=avr, fault=True)
    run_pf(ss)
    ss.TDS.config.tf = T_END
    ss.TDS.config.tstep = H_STEP
    ss.TDS.config.fixt = 1
    ss.TDS.config.shrinkt = 0
    ss.TDS.config.tol = 1e-9
    ss.TDS.config.criteria = 0
    ss.TDS.init()
    x0 = ss.dae.x.copy()    # t = 0 (ANDES's series starts at the first step)
    t0 = time.perf_counter()
    ok = ss.TDS.run()
    wall = time.perf_counter() - t0
    if not ok:
        raise RuntimeError("ANDES time-domain simulation failed")
    ts = ss.dae.ts
    ts.unpack()
    t = np.concatenate(([0.0], np.asarray(ts.t)))
    x = np.vstack((x0, np.asarray(ts.x)))
    d = x[:, ss.GENROU.delta.a]
    w = x[:, ss.GENROU.omega.a] - 1.0
    # ANDES shortens its step at each event and then grows it back (x1.1 per step), so its samples leave
    # the 10 ms grid after the fault: resample each event-free segment with a cubic spline (delta and omega
    # are smooth between events; ANDES lands exactly on the event instants).
    grid = np.round(np.arange(0.0, T_END + 1e-9, OUT_DT), 10)
    cols = np.hstack((d, w))
    out = np.empty((len(grid), cols.shape[1]))
    edges = [0.0, T_FAULT, T_CLEAR, T_END]
    for lo, hi in zip(edges[:-1], edges[1:]):
        for te in (lo, hi):
            if not np.any(np.abs(t - te) < 1e-9):
                raise RuntimeError(f"ANDES output has no sample at the segment edge t = {te}")
        m = (t >= lo - 1e-9) & (t <= hi + 1e-9)
        tt, idx = np.unique(t[m], return_index=True)      # an event instant may be stored twice
        cc = cols[m][idx]
        g = (grid >= lo - 1e-9) & (grid <= hi + 1e-9)
        out[g] = CubicSpline(tt, cc, axis=0)(grid[g])
    names = gen_names(ss)
    with out_path.open("w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["t"] + [f"delta_{n}" for n in names] + [f"omega_{n}" for n in names])
        for tg, row in zip(grid, out):
            wr.writerow([f"{tg:.2f}"] + [f"{v:.10e}" for v in row])
    return ss, wall


def main(argv=None):
    global H_STEP, HERE
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", type=float, default=H_STEP, help="ANDES time step (s), default %(default)s")
    ap.add_argument("--out", type=Path, default=HERE, help="output folder (default: next to this script)")
    ap.add_argument("--event-eps", type=float, default=EVENT_EPS,
                    help="ANDES's first step after an event (s), default %(default)s; 1e-4 is ANDES's own default")
    args = ap.parse_args(argv)
    H_STEP, HERE = args.step, args.out
    import andes.system.facade as facade
    orig = facade.System.store_switch_times
    facade.System.store_switch_times = lambda self, models, eps=None: orig(self, models, eps=args.event_eps)
    HERE.mkdir(parents=True, exist_ok=True)
    import andes
    andes.config_logger(stream_level=40)
    raw = json.loads(DATA.read_text())
    meta = {"andes_version": andes.__version__, "event_eps_s": args.event_eps, "data_file": "grid_sim_node/data/ieee68_tf.json",
            "machine_model": "GENROU, x''q = x''d, saturation off (S10 = 0, S12 = 1), Flux0 (no stator transients), D = 0",
            "loads": "PQ: constant power in the power flow (pq2z inactive: every voltage inside [0.8, 1.2] pu), constant impedance in TDS (p2z = q2z = 1)",
            "governors": "none (tm = tm0)", "pss": "none",
            "cases": {"const_efd": "no exciter: vf = vf0",
                      "avr": f"SEXS K = KA = {raw['st1a']['KA']}, TE = TR = {raw['st1a']['TR']} s, TA/TB = 1, "
                             f"TB = {SEXS_TB} s, EMIN/EMAX = -+999 (= ST1A without limits)"},
            "sexs_tb_s": SEXS_TB,
            "fault": {"bus": FAULT_BUS, "on_s": T_FAULT, "cleared_s": T_CLEAR, "rf_pu": 0.0, "xf_pu": FAULT_X,
                      "cleared_by": "Toggle of line 53-54 circuit 1 at the clearing time"},
            "tds": {"method": "trapezoid", "tstep_s": H_STEP, "fixt": 1, "newton_tol": 1e-9, "pflow_tol": 1e-11, "t_end_s": T_END},
            "angle_reference": "Slack bus 16 angle 0 in the power flow; delta in ANDES's synchronous frame"}
    ss, _ = eigen(andes, raw, avr=False, out=HERE / "eig_const_efd.csv")
    with (HERE / "pf.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["bus", "v_pu", "a_rad"])
        for i, v, a in zip(ss.Bus.idx.v, ss.Bus.v.v, ss.Bus.a.v):
            w.writerow([i, f"{v:.12e}", f"{a:.12e}"])
    eigen(andes, raw, avr=True, out=HERE / "eig_avr.csv")
    # Fault trajectory with the AVR only: without an exciter the system has an aperiodic unstable mode
    # (+0.104 1/s, eig_const_efd.csv), so a constant-Efd trajectory leaves synchronism whatever the fault.
    print("ANDES time-domain simulation, bus-54 fault, AVR ...", file=sys.stderr)
    _, meta["tds"]["wall_s"] = fault_run(andes, raw, avr=True, out_path=HERE / "fault54_avr.csv")
    (HERE / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    print("wrote", ", ".join(sorted(p.name for p in HERE.glob("*.csv"))), file=sys.stderr)


if __name__ == "__main__":
    main()
