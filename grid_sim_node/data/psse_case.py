"""PSS/E raw + dyr records -> the project's case dict (the schema of ``ieee68_tf.json``), and back.

``case_from_psse(raw, dyr)`` reads the two files (:mod:`grid_sim_node.data.psse`) and returns the
case dict that :func:`grid_sim_node.data.grid_from_case` turns into a ``GridData``, with a
``mapping`` list: every place where a PSS/E model or datum has no exact counterpart in this project
and what was done with it (docs/cases.md lists the rules).  Nothing is dropped silently.

``psse_from_case(case)`` writes a case dict as raw (revision 33) and dyr text, so that the 68-bus
data file can be given to other tools and read back (the round trip is tested).

Network conventions (PSS/E -> case dict):
* per unit on the system base SBASE; loads, shunts and generation in MW/Mvar divided by SBASE;
* a two-winding transformer with winding ratios t1 (bus I) and t2 (bus J) and impedance Z between
  the windings is the branch I -> J with the off-nominal tap t1/t2 on bus I and impedance Z t2^2
  (the same admittance matrix: docs/cases.md); a three-winding transformer is three such branches
  to a star bus numbered after the largest bus number;
* line-end shunts (GI, BI, GJ, BJ), fixed shunts, switched shunts at their solved BINIT, the
  constant-admittance part of loads and transformer magnetizing admittances are bus shunts;
* the stored bus voltages (VM, VA) are the published solution the power flow is checked against.
"""
from __future__ import annotations

import hashlib
import math
from collections import OrderedDict
from pathlib import Path

from .psse import CaseError, read_dyr, read_raw, write_dyr_record, write_record

OPEN_LIMIT = 99.0       # |VIMAX|, |VAMAX| >= this in a PSS/E record means "no limit" (the 99/999/9999 convention)
TR_MIN = 0.01           # s: the plant integrates the transducer Vr; TR = 0 in a record becomes this lag
T_GOV_MIN = 0.01        # s: smallest governor lag (T_SV, T_CH), the plant integrates both
CLASSICAL_T0 = 1000.0   # s: open-circuit time constants of a GENCLS machine in its Model 2.2 reading
DEFAULT_ST1A = {"TR": 0.01, "KA": 200.0, "TA": 0.0, "VRMAX": 5.0, "VRMIN": -5.0, "KC": 0.0,
                "VIMAX": None, "VIMIN": None, "VAMAX": None, "VAMIN": None}   # the 68-bus G9 record


class _Notes:
    """The mapping report: (topic, note) -> machines it applies to, in first-seen order."""

    def __init__(self):
        self._d = OrderedDict()

    def add(self, topic, note, gen=None):
        gens = self._d.setdefault((topic, note), [])
        if gen is not None and gen not in gens:
            gens.append(gen)

    def report(self):
        return [{"topic": t, "note": n, "gens": g} for (t, n), g in self._d.items()]


def _open(v):
    return None if abs(v) >= OPEN_LIMIT else v


def _sha(path):
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


# ----------------------------------------------------------------------------------------- network
def _winding_ratio(rec, n, cw, baskv):
    """Winding n's ratio in pu of its bus base voltage (CW = 1 pu, 2 kV, 3 pu of NOMV)."""
    w = rec[f"windv{n}"]
    nomv = rec.get(f"nomv{n}", 0.0) or 0.0
    if w is None:
        w = nomv if cw == 2 else 1.0
        if cw == 2 and not nomv:
            w = baskv
    if cw == 1:
        return w
    if baskv <= 0:
        raise CaseError(f"transformer winding {n} data in kV (CW={cw}) at a bus without a base voltage")
    if cw == 2:
        return w / baskv
    if cw == 3:
        return w * (nomv if nomv else baskv) / baskv
    raise CaseError(f"unknown winding data code CW={cw}")


def _impedance(r, x, cz, sbase_w, sbase):
    """Winding-to-winding impedance in pu on the system base (CZ = 1 system base, 2 winding base,
    3 load loss in W and |Z| in pu on the winding base)."""
    if cz == 1:
        return complex(r, x)
    if not sbase_w or sbase_w <= 0:
        raise CaseError(f"impedance on the winding base (CZ={cz}) without its SBASE")
    if cz == 2:
        return complex(r, x) * sbase / sbase_w
    if cz == 3:
        rw = r / 1e6 / sbase_w
        xw = math.sqrt(max(x * x - rw * rw, 0.0))
        return complex(rw, xw) * sbase / sbase_w
    raise CaseError(f"unknown impedance data code CZ={cz}")


def _magnetizing(rec, sbase):
    g, b = rec["mag1"], rec["mag2"]
    if rec["cm"] == 1:
        return complex(g, b)
    sw = rec["sbase1_2"] or sbase
    gw = g / 1e6 / sw
    bw = -math.sqrt(max(b * b - gw * gw, 0.0))
    return complex(gw, bw) * sw / sbase


def _network(raw, notes, file):
    head = raw["header"]
    sbase = head["sbase"]
    buses, bus_by_no, isolated = [], {}, set()
    area_names = {a["i"]: a["arname"] or f"AREA{a['i']}" for a in raw["areas"]}
    for b in raw["buses"]:
        if b["i"] in bus_by_no or b["i"] in isolated:
            raise CaseError(f"{file}:{b['line']}: bus {b['i']} is defined twice")
        if b["ide"] == 4:
            isolated.add(b["i"])
            notes.add("network", f"isolated bus {b['i']} (IDE 4) left out with everything at it")
            continue
        if b["ide"] not in (1, 2, 3):
            raise CaseError(f"{file}:{b['line']}: bus {b['i']}: type code IDE={b['ide']} (1, 2, 3 or 4 expected)")
        rec = {"bus": b["i"], "type": {1: "PQ", 2: "PV", 3: "slack"}[b["ide"]], "area": b["area"],
               "area_name": area_names.get(b["area"], f"AREA{b['area']}"), "zone": b["zone"],
               "name": b["name"], "base_kv": b["baskv"], "v_pf": b["vm"], "angle_pf_deg": b["va"],
               "pgen": 0.0, "qgen": 0.0, "vset": None, "pload": 0.0, "qload": 0.0,
               "gshunt": 0.0, "bshunt": 0.0, "qmax": 0.0, "qmin": 0.0}
        bus_by_no[b["i"]] = rec
        buses.append(rec)

    def bus_of(no, rec, what):
        if no in bus_by_no:
            return bus_by_no[no]
        where = f"{file}:{rec['line']}"
        if no in isolated:
            raise CaseError(f"{where}: {what} in service at isolated bus {no}")
        raise CaseError(f"{where}: {what} at bus {no}, which does not exist in the bus data")

    for ld in raw["loads"]:
        if not ld["status"]:
            continue
        b = bus_of(ld["i"], ld, f"load {ld['id']!r}")
        b["pload"] += ld["pl"] / sbase
        b["qload"] += ld["ql"] / sbase
        if ld["ip"] or ld["iq"]:
            # constant current: P = IP |V| -> constant power at the stored solution's voltage
            b["pload"] += ld["ip"] * b["v_pf"] / sbase
            b["qload"] += ld["iq"] * b["v_pf"] / sbase
            notes.add("loads", "constant-current load parts (IP, IQ) read as constant power at the stored "
                               f"voltage (bus {ld['i']})")
        if ld["yp"] or ld["yq"]:
            b["gshunt"] += ld["yp"] / sbase
            b["bshunt"] += ld["yq"] / sbase       # YQ < 0 for an inductive load: a negative susceptance
    for sh in raw["fixed_shunts"]:
        if sh["status"]:
            b = bus_of(sh["i"], sh, f"fixed shunt {sh['id']!r}")
            b["gshunt"] += sh["gl"] / sbase
            b["bshunt"] += sh["bl"] / sbase
    for sh in raw["switched_shunts"]:
        if sh["stat"]:
            b = bus_of(sh["i"], sh, "switched shunt")
            b["bshunt"] += sh["binit"] / sbase
            notes.add("shunts", f"switched shunt at bus {sh['i']} held at its solved value BINIT = "
                                f"{sh['binit']:g} Mvar (no switching)")

    branches = []

    def add_branch(fr, to, ckt, kind, z, b, tap, where):
        if z == 0:
            raise CaseError(f"{where}: branch {fr}-{to} circuit {ckt!r} has zero impedance (a jumper is not supported)")
        try:
            circuit = int(ckt)
        except ValueError:
            circuit = ckt
        branches.append({"id": len(branches), "from": fr, "to": to, "circuit": circuit, "kind": kind,
                         "r": z.real, "x": z.imag, "b": b, "tap": tap, "tap_bus": fr, "source_line": int(where.rsplit(":", 1)[1])})

    for br in raw["branches"]:
        if not br["st"]:
            continue
        i, j = br["i"], abs(br["j"])
        where = f"{file}:{br['line']}"
        bus_of(i, br, f"branch {i}-{j}")
        bus_of(j, br, f"branch {i}-{j}")
        add_branch(i, j, br["ckt"], "line", complex(br["r"], br["x"]), br["b"], 1.0, where)
        if br["gi"] or br["bi"]:
            bus_by_no[i]["gshunt"] += br["gi"]
            bus_by_no[i]["bshunt"] += br["bi"]
        if br["gj"] or br["bj"]:
            bus_by_no[j]["gshunt"] += br["gj"]
            bus_by_no[j]["bshunt"] += br["bj"]

    next_star = max([b["i"] for b in raw["buses"]] + [0]) + 1
    for xf in raw["transformers"]:
        where = f"{file}:{xf['line']}"
        i, j, k = xf["i"], abs(xf["j"]), abs(xf["k"])
        ends = [i, j] + ([k] if k else [])
        for n in ends:
            bus_of(n, xf, f"transformer {'-'.join(map(str, ends))}")
        if not xf["stat"]:
            continue
        for n in range(1, len(ends) + 1):
            if xf.get(f"ang{n}"):
                raise CaseError(f"{where}: transformer {'-'.join(map(str, ends))}: phase shift ANG{n} = "
                                f"{xf[f'ang{n}']:g} deg is not supported (no phase-shifting transformers)")
        if xf["tab1"] or xf.get("tab2") or xf.get("tab3"):
            notes.add("network", "impedance correction tables referenced by transformers are ignored "
                                 f"(transformer of line {xf['line']})")
        if xf["mag1"] or xf["mag2"]:
            y = _magnetizing(xf, sbase)
            bus_by_no[i]["gshunt"] += y.real
            bus_by_no[i]["bshunt"] += y.imag
        t = [_winding_ratio(xf, n, xf["cw"], bus_by_no[b]["base_kv"]) for n, b in enumerate(ends, 1)]
        if not k:
            z = _impedance(xf["r1_2"], xf["x1_2"], xf["cz"], xf["sbase1_2"], sbase)
            try:
                add_branch(i, j, xf["ckt"], "transformer", z * t[1] ** 2, 0.0, t[0] / t[1], where)
            except ZeroDivisionError:
                raise CaseError(f"{where}: transformer {i}-{j}: winding 2 ratio is zero") from None
            continue
        z12 = _impedance(xf["r1_2"], xf["x1_2"], xf["cz"], xf["sbase1_2"], sbase)
        z23 = _impedance(xf["r2_3"], xf["x2_3"], xf["cz"], xf["sbase2_3"], sbase)
        z31 = _impedance(xf["r3_1"], xf["x3_1"], xf["cz"], xf["sbase3_1"], sbase)
        zs = ((z12 + z31 - z23) / 2, (z12 + z23 - z31) / 2, (z23 + z31 - z12) / 2)
        star = next_star
        next_star += 1
        a = bus_by_no[i]
        rec = dict(a, bus=star, type="PQ", name=f"star {i}-{j}-{k}", v_pf=xf["vmstar"], angle_pf_deg=xf["anstar"],
                   vset=None, pgen=0.0, qgen=0.0, pload=0.0, qload=0.0, gshunt=0.0, bshunt=0.0,
                   qmax=0.0, qmin=0.0, base_kv=1.0)
        bus_by_no[star] = rec
        buses.append(rec)
        off = {2: 2, 3: 3, 4: 1}.get(xf["stat"])          # STAT 2/3/4: winding 2/3/1 out of service
        for n, (bus_no, zw) in enumerate(zip(ends, zs), 1):
            if n == off:
                continue
            add_branch(bus_no, star, xf["ckt"], "transformer", zw, 0.0, t[n - 1], where)
        notes.add("network", f"three-winding transformer {i}-{j}-{k} as three branches to star bus {star}")
    return buses, bus_by_no, branches


# ----------------------------------------------------------------------------------------- dynamics
def _machine(gen, g, dyn, sbase, notes, dfile):
    """Model 2.2 record of one generator from its GENROU / GENSAL / GENCLS record (machine base)."""
    c, model = dyn["con"], dyn["model"]
    mbase = g["mbase"] if g["mbase"] else sbase
    rec = {"gen": gen, "bus": g["i"], "mva_base": mbase, "ra": g["zr"], "D": c["D"], "H": c["H"],
           "model": model, "psse_id": g["id"], "dyr_line": dyn["line"]}
    where = f"{dfile}:{dyn['line']}"
    if c["H"] <= 0:
        raise CaseError(f"{where}: {model} of bus {g['i']} id {g['id']!r}: inertia H must be > 0, got {c['H']:g}")
    if g["zr"]:
        notes.add(model, "armature resistance Ra taken from the generator's ZSORCE R (ZR)", gen)
    if model == "GENROU":
        rec.update(xd=c["Xd"], xq=c["Xq"], xd1=c["Xd1"], xq1=c["Xq1"], xd2=c["Xd2"], xq2=c["Xd2"], xl=c["Xl"],
                   Td10=c["Tdo1"], Td20=c["Tdo2"], Tq10=c["Tqo1"], Tq20=c["Tqo2"])
        notes.add("GENROU", "read as IEEE Model 2.2 (x''q = x''d); exact but for the magnetic saturation "
                            "S(1.0), S(1.2), which is ignored", gen)
    elif model == "GENSAL":
        rec.update(xd=c["Xd"], xq=c["Xq"], xd1=c["Xd1"], xq1=c["Xq"], xd2=c["Xd2"], xq2=c["Xd2"], xl=c["Xl"],
                   Td10=c["Tdo1"], Td20=c["Tdo2"], Tq10=1.0, Tq20=c["Tqo2"])
        notes.add("GENSAL", "salient pole as Model 2.2 with its q-axis reading: no q-axis transient winding "
                            "(x'q = xq, so E'd stays 0; T'q0 = 1 s is immaterial), the one q-axis winding is "
                            "Model 2.2's subtransient psi2q with T''q0 and x''q = x''d; saturation ignored", gen)
    elif model == "GENCLS":
        x = g["zx"]
        if x <= 0:
            raise CaseError(f"{where}: GENCLS of bus {g['i']} id {g['id']!r} needs x'd > 0 from the generator's "
                            f"ZSORCE X (ZX), got {x:g}")
        rec.update(xd=x, xq=x, xd1=x, xq1=x, xd2=x, xq2=x, xl=0.0, Td10=CLASSICAL_T0, Td20=0.05,
                   Tq10=CLASSICAL_T0, Tq20=0.035, classical=True)
        notes.add("GENCLS", "classical machine (constant voltage behind x'd = ZSORCE X) as a stiff Model 2.2: "
                            f"every reactance equal to x'd, xl = 0 and T'd0 = T'q0 = {CLASSICAL_T0:g} s, so the "
                            "internal voltage stays at its initial value; no exciter, no governor, no estimator "
                            "or controller", gen)
    _check_reactances(rec, where)
    return rec


def _check_reactances(m, where):
    eps = 1e-12
    if not (m["xl"] < m["xd2"] - eps or m["model"] == "GENCLS"):
        raise CaseError(f"{where}: {m['model']} of bus {m['bus']}: leakage reactance Xl = {m['xl']:g} must be below "
                        f"x''d = {m['xd2']:g}")
    for a, b in (("xd2", "xd1"), ("xd1", "xd"), ("xq2", "xq1"), ("xq1", "xq")):
        if m[a] > m[b] + eps:
            raise CaseError(f"{where}: {m['model']} of bus {m['bus']}: {a} = {m[a]:g} exceeds {b} = {m[b]:g}")
    for t in ("Td10", "Td20", "Tq10", "Tq20"):
        if m[t] <= 0:
            raise CaseError(f"{where}: {m['model']} of bus {m['bus']}: time constant {t} must be > 0, got {m[t]:g}")


def _exciter(gen, dyn, notes):
    """ST1A record of one machine from its exciter record; models without an ST1A reading become the
    default ST1A (the 68-bus G9 data), named in the mapping report."""
    c, model = dyn["con"], dyn["model"]
    ex = dict(DEFAULT_ST1A)
    if model in ("EXST1", "ESST1A"):
        ex.update(TR=c["TR"], KA=c["KA"], TA=c["TA"], VRMAX=c["VRMAX"], VRMIN=c["VRMIN"], KC=c["KC"],
                  VIMAX=_open(c["VIMAX"]), VIMIN=_open(c["VIMIN"]))
        if model == "ESST1A":
            ex.update(VAMAX=_open(c["VAMAX"]), VAMIN=_open(c["VAMIN"]))
        notes.add(model, f"{model} as the project's ST1A (IEEE 421.5: Vt VRMIN <= Efd <= Vt VRMAX - KC Ifd)", gen)
        pairs = [("TC", "TB")] + ([("TC1", "TB1")] if model == "ESST1A" else [])
        for tc, tb in pairs:
            if c[tc] != c[tb] and (c[tc] or c[tb]):
                notes.add(model, f"lead-lag (1 + s {tc})/(1 + s {tb}) dropped (the regulator has no lead-lag)", gen)
        if c["KF"]:
            notes.add(model, "rate feedback KF s/(1 + s TF) dropped", gen)
        if model == "ESST1A":
            if c["KLR"]:
                notes.add(model, "field current limiter KLR, ILR dropped", gen)
            if dyn["icon"]["VOS"] == 2:
                notes.add(model, "stabilizer input after the lead-lag (VOS = 2) taken at the voltage reference", gen)
            if dyn["icon"]["UEL"]:
                notes.add(model, "under-excitation limiter input (UEL) ignored", gen)
        lims = ("VIMAX", "VIMIN") + (("VAMAX", "VAMIN") if model == "ESST1A" else ())
        if any(abs(c[k]) >= OPEN_LIMIT for k in lims):
            notes.add(model, f"limits of magnitude >= {OPEN_LIMIT:g} read as no limit", gen)
    elif model == "SEXS":
        ex.update(KA=c["K"], TA=c["TE"], VRMAX=c["EMAX"], VRMIN=c["EMIN"])
        notes.add("SEXS", "SEXS as ST1A: K -> KA, TE -> regulator lag TA, EMIN/EMAX -> Vt-scaled ceilings "
                          f"VRMIN/VRMAX, transducer TR = {TR_MIN:g} s added", gen)
        if c["TA_TB"] != 1.0:
            notes.add("SEXS", "lead-lag TA/TB dropped", gen)
    else:
        notes.add(model, f"{model} has no counterpart: replaced by the default ST1A (KA = 200, TR = 0.01 s, TA = 0, "
                         "ceilings +/-5 Vt: the 68-bus G9 record); the machine's excitation dynamics are not the "
                         "source's", gen)
    if ex["TR"] <= 0:
        ex["TR"] = TR_MIN
        if model in ("EXST1", "ESST1A"):
            notes.add(model, f"TR = 0: a transducer lag TR = {TR_MIN:g} s added (the plant's Vr state)", gen)
    if ex["TA"] < 0:
        ex["TA"] = 0.0
    ex.update(gen=gen, source=model, dyr_line=dyn["line"])
    return ex


def _pss(gen, dyn, notes):
    """Speed-input PSS record (K, Tw, two lead-lags, limits) from IEEEST / ST2CUT, or None."""
    c, model = dyn["con"], dyn["model"]
    names = {1: "rotor speed", 2: "bus frequency", 3: "electrical power", 4: "accelerating power",
             5: "bus voltage", 6: "bus voltage derivative"}
    if model == "IEEEST":
        sig, k_in = dyn["icon"]["J"], 1.0
        stages = [(c["T1"], c["T2"]), (c["T3"], c["T4"])]
        extra = None
        if any(c[a] for a in ("A1", "A2", "A3", "A4", "A5", "A6")):
            notes.add(model, "torsional filter A1-A6 dropped", gen)
        wash_num, wash_den, gain = c["T5"], c["T6"], c["KS"]
    else:  # ST2CUT: two inputs, each K/(1 + s T); one speed input is kept
        ins = [(dyn["icon"]["M1"], c["K1"], c["T1"]), (dyn["icon"]["M2"], c["K2"], c["T2"])]
        live = [(m, k, t) for m, k, t in ins if m and k]
        if not live:
            notes.add(model, "stabilizer with zero input gains (K1 = K2 = 0 or no input): no PSS", gen)
            return None
        speed = [x for x in live if x[0] in (1, 2)]
        if not speed:
            notes.add(model, f"input {names.get(live[0][0], live[0][0])} is not available to the project's "
                             "speed-input PSS: no PSS", gen)
            return None
        sig, k_in, t_in = speed[0]
        if len(live) > 1:
            other = [x for x in live if x is not speed[0]][0]
            notes.add(model, f"second input ({names.get(other[0], other[0])}) dropped", gen)
        if t_in:
            notes.add(model, "input transducer lag dropped", gen)
        stages = [(c["T5"], c["T6"]), (c["T7"], c["T8"])]
        extra = (c["T9"], c["T10"])
        wash_num, wash_den, gain = c["T3"], c["T4"], 1.0
    if sig not in (1, 2):
        notes.add(model, f"input {names.get(sig, sig)} is not available to the project's speed-input PSS: no PSS", gen)
        return None
    if sig == 2:
        notes.add(model, "bus-frequency input read as rotor speed", gen)
    if wash_den <= 0:
        notes.add(model, "no washout (T = 0): no PSS (the project's PSS needs a washout)", gen)
        return None
    K = gain * k_in * wash_num / wash_den                 # washout T5 s/(1 + s T6) = (T5/T6) sT6/(1 + sT6)
    if K == 0:
        notes.add(model, "zero gain: no PSS", gen)
        return None
    lead = []
    for num, den in stages:
        if den <= 0:
            if num:
                notes.add(model, "a pure lead (denominator time constant 0) dropped", gen)
            num, den = 1.0, 1.0                          # (1 + s)/(1 + s): unity
        lead.append((num, den))
    rec = {"gen": gen, "K": K, "Tw": wash_den, "T1": lead[0][0], "T2": lead[0][1], "T3": lead[1][0],
           "T4": lead[1][1], "Vs_max": c["LSMAX"], "Vs_min": c["LSMIN"], "source": model, "dyr_line": dyn["line"]}
    if extra is not None and extra[1] > 0 and extra[0] != extra[1]:
        rec["T5"], rec["T6"] = extra
        notes.add(model, "third lead-lag T9/T10 kept in the data as T5/T6 but not used: the project's PSS has "
                         "two lead-lags (as for the 68-bus data)", gen)
    if c["VCU"] or c["VCL"]:
        notes.add(model, "terminal-voltage cutoff VCU/VCL dropped", gen)
    notes.add(model, f"{model} as the project's speed-input PSS K sTw/(1+sTw) (1+sT1)/(1+sT2) (1+sT3)/(1+sT4)", gen)
    return rec


def _governor(gen, dyn, mbase, sbase, notes):
    """TGOV1 record (droop on the system base, T_SV, T_CH) of one machine."""
    c, model = dyn["con"], dyn["model"]
    if model == "TGOV1":
        R, tsv = c["R"], c["T1"]
        t2, t3 = c["T2"], c["T3"]
        tch = t3 - t2
        if t2:
            notes.add("TGOV1", "turbine lead-lag (1 + s T2)/(1 + s T3) read as the lag T_CH = T3 - T2 (the same "
                               "mean delay)", gen)
        if tch < T_GOV_MIN:
            notes.add("TGOV1", f"T3 - T2 = {tch:g} s (T2 >= T3: no net turbine lag): T_CH = {T_GOV_MIN:g} s (the plant "
                               "integrates the lag)", gen)
            tch = T_GOV_MIN
        if c["Dt"]:
            notes.add("TGOV1", "turbine damping Dt dropped", gen)
        notes.add("TGOV1", "valve limits VMAX/VMIN dropped (the project's TGOV1 has none)", gen)
    else:  # IEEEG1
        if c["K"] <= 0:
            notes.add("IEEEG1", "zero governor gain K: no governor", gen)
            return None
        R, tsv = 1.0 / c["K"], c["T3"]
        ks = [c["K1"], c["K3"], c["K5"], c["K7"]]
        delays, acc = [], 0.0
        for T in (c["T4"], c["T5"], c["T6"], c["T7"]):
            acc += T
            delays.append(acc)
        share = sum(ks)
        tch = sum(k * d for k, d in zip(ks, delays)) / share if share > 0 else c["T4"]
        notes.add("IEEEG1", "IEEEG1 as the TGOV1 equivalent: R = 1/K, T_SV = T3 (servo), T_CH = the mean delay of "
                            "the turbine stages sum(K_i * (T4 + ... + T_i)) / sum(K_i) (reheat as one lag); lead-lag "
                            "T1/T2, rate and position limits UO/UC/PMAX/PMIN dropped", gen)
        if abs(share - 1.0) > 1e-6:
            notes.add("IEEEG1", "stage fractions K1+K3+K5+K7 != 1: the TGOV1 equivalent has unit gain", gen)
        if any(c[k] for k in ("K2", "K4", "K6", "K8")):
            notes.add("IEEEG1", "low-pressure shaft fractions K2, K4, K6, K8 dropped", gen)
    if R <= 0:
        notes.add(model, "droop R <= 0: no governor", gen)
        return None
    if tsv < T_GOV_MIN or tch < T_GOV_MIN:
        notes.add(model, f"a governor time constant below {T_GOV_MIN:g} s raised to it (the plant integrates both "
                         "lags)", gen)
        tsv, tch = max(tsv, T_GOV_MIN), max(tch, T_GOV_MIN)
    return {"gen": gen, "R": R * sbase / mbase, "R_machine_base": R, "TSV": tsv, "TCH": tch, "source": model,
            "dyr_line": dyn["line"]}


# ----------------------------------------------------------------------------------------- the case
def case_from_psse(raw_path, dyr_path, name: str | None = None, source: str = "") -> dict:
    """The case dict of a raw + dyr pair (``ieee68_tf.json`` schema, format_version 2)."""
    raw_path, dyr_path = Path(raw_path), Path(dyr_path)
    raw = read_raw(raw_path)
    dyr = read_dyr(dyr_path)
    notes = _Notes()
    head = raw["header"]
    sbase = head["sbase"]
    buses, bus_by_no, branches = _network(raw, notes, raw_path)

    # generators: one machine each, numbered 1..N in file order
    gens = []
    seen = {}
    for g in raw["generators"]:
        key = (g["i"], g["id"])
        if key in seen:
            raise CaseError(f"{raw_path}:{g['line']}: generator {g['id']!r} at bus {g['i']} is defined twice "
                            f"(first on line {seen[key]})")
        seen[key] = g["line"]
        if g["i"] not in bus_by_no:
            raise CaseError(f"{raw_path}:{g['line']}: generator {g['id']!r} at bus {g['i']}, which does not exist "
                            "in the bus data")
        if not g["stat"]:
            notes.add("generators", f"out-of-service generator {g['id']!r} at bus {g['i']} left out")
            continue
        b = bus_by_no[g["i"]]
        if b["type"] == "PQ":
            raise CaseError(f"{raw_path}:{g['line']}: in-service generator {g['id']!r} at bus {g['i']}, a load bus "
                            "(IDE 1): make the bus type 2 or the generator out of service")
        if g["ireg"] and g["ireg"] != g["i"]:
            notes.add("generators", f"remote voltage control (IREG = {g['ireg']}) of the generator at bus {g['i']} "
                                    "read as control of its own terminal")
        if g["rt"] or g["xt"] or g["gtap"] != 1.0:
            notes.add("generators", "step-up transformer data in generator records (RT, XT, GTAP) ignored, as the "
                                    "PSS/E power flow does")
        gens.append(g)
    by_bus = {}
    for g in gens:
        by_bus.setdefault(g["i"], []).append(g)
    for no, b in bus_by_no.items():
        gs = by_bus.get(no, [])
        if b["type"] == "PV" and not gs:
            b["type"] = "PQ"
            notes.add("network", f"bus {no} of type 2 without an in-service generator read as a load bus")
        for g in gs:
            b["pgen"] += g["pg"] / sbase
            b["qgen"] += g["qg"] / sbase
            b["qmax"] += g["qt"] / sbase
            b["qmin"] += g["qb"] / sbase
        if gs:
            b["vset"] = gs[0]["vs"]
            if any(abs(g["vs"] - b["vset"]) > 1e-9 for g in gs):
                notes.add("generators", f"generators at bus {no} with different set points VS: the first one's "
                                        f"({b['vset']:g} pu) is used")
    if not any(b["type"] == "slack" for b in buses):
        raise CaseError(f"{raw_path}: no swing bus (IDE 3) in the bus data")

    # dynamics, matched to the generators by (bus, id)
    by_key = {(g["i"], g["id"]): k + 1 for k, g in enumerate(gens)}
    dyn_of = {}
    for d in dyr:
        if d["kind"] == "foreign":
            notes.add("dyr", f"record {d['model']!r} of another tool (not a PSS/E model, dyr line {d['line']}) ignored")
            continue
        key = (d["bus"], d["id"])
        where = f"{dyr_path}:{d['line']}"
        if key not in by_key:
            if d["bus"] not in bus_by_no:
                raise CaseError(f"{where}: {d['model']} record for bus {d['bus']}, which does not exist in {raw_path.name}")
            if key in seen:
                notes.add("dyr", f"{d['model']} of the out-of-service generator {d['id']!r} at bus {d['bus']} ignored")
                continue
            raise CaseError(f"{where}: {d['model']} record for generator {d['id']!r} at bus {d['bus']}: "
                            f"no such generator in {raw_path.name}")
        slot = dyn_of.setdefault(by_key[key], {})
        if d["kind"] in slot:
            raise CaseError(f"{where}: second {d['kind']} model ({d['model']}) for generator {d['id']!r} at bus "
                            f"{d['bus']} (the first is {slot[d['kind']]['model']} on line {slot[d['kind']]['line']})")
        slot[d["kind"]] = d

    machines, exciters, pss, governors = [], [], [], []
    for k, g in enumerate(gens, 1):
        dyn = dyn_of.get(k, {})
        if "machine" not in dyn:
            raise CaseError(f"{raw_path}:{g['line']}: generator {g['id']!r} at bus {g['i']} has no machine model "
                            f"(GENROU, GENSAL or GENCLS) in {dyr_path.name}")
        m = _machine(k, g, dyn["machine"], sbase, notes, dyr_path)
        m["pg"], m["qg"] = g["pg"] / sbase, g["qg"] / sbase
        machines.append(m)
        classical = m.get("classical", False)
        for kind in ("exciter", "pss", "governor"):
            if kind in dyn and classical:
                notes.add("GENCLS", f"{dyn[kind]['model']} of a classical machine ignored", k)
                del dyn[kind]
        if "exciter" in dyn:
            exciters.append(_exciter(k, dyn["exciter"], notes))
        elif not classical:
            notes.add("exciters", "no exciter record: constant field voltage, no estimator or controller", k)
        if "pss" in dyn:
            if "exciter" not in dyn:
                notes.add(dyn["pss"]["model"], "PSS of a machine without an exciter ignored", k)
            else:
                p = _pss(k, dyn["pss"], notes)
                if p:
                    pss.append(p)
        if "governor" in dyn:
            gv = _governor(k, dyn["governor"], m["mva_base"], sbase, notes)
            if gv:
                governors.append(gv)
        elif not classical:
            notes.add("governors", "no governor record: constant mechanical torque", k)

    areas = OrderedDict()
    for m in machines:
        areas.setdefault(bus_by_no[m["bus"]]["area_name"], []).append(m["gen"])
    title = " / ".join(t for t in head["titles"] if t) or raw_path.stem
    return {
        "title": title,
        "format_version": 2,
        "name": name or raw_path.stem,
        "provenance": {"raw": raw_path.name, "raw_sha256": _sha(raw_path), "dyr": dyr_path.name,
                       "dyr_sha256": _sha(dyr_path), "psse_revision": head["rev"], "source": source,
                       "reader": "grid_sim_node/data/psse.py, grid_sim_node/data/psse_case.py"},
        "base_mva": sbase,
        "freq_hz": head["basfrq"],
        "q_limits": True,
        "buses": buses,
        "branches": branches,
        "machines": machines,
        "st1a": dict(DEFAULT_ST1A),
        "exciters": exciters,
        "pss": pss,
        "governors": governors,
        "areas": {k: v for k, v in areas.items()},
        "mapping": notes.report(),
    }


# ----------------------------------------------------------------------------------------- writing
def _title(text: str, width: int = 60) -> str:
    """A title line of at most ``width`` characters (PSS/E's), cut at a word."""
    text = " ".join(text.replace(",", " ").split())
    if len(text) <= width:
        return text
    return text[:width].rsplit(" ", 1)[0]


def psse_from_case(case: dict) -> tuple[str, str]:
    """(raw text, dyr text) of a case dict: PSS/E revision 33, every machine GENROU, every exciter EXST1
    (the ST1A data), every PSS ST2CUT (speed input, washout, three lead-lags), governors TGOV1.

    Machines must have x''q = x''d (GENROU's assumption); transformers are written with their tap
    on winding 1 (bus I = the tap bus) and winding 2 at 1 pu."""
    sb = case["base_mva"]
    lines = [write_record([0, sb, 33, 0, 1, case["freq_hz"]]) + " / PSS(R)E-33 RAW written by lyapgrid",
             _title(case["title"]), "lyapgrid case export"]
    buses = case["buses"]
    machines = case["machines"]
    for b in buses:
        ide = {"PQ": 1, "PV": 2, "slack": 3}[b["type"]]
        lines.append(write_record([b["bus"], str(b.get("name") or f"B{b['bus']}")[:12], b.get("base_kv", 100.0) or 100.0,
                                   ide, b["area"], b.get("zone", 1), 1, b["v_pf"], b["angle_pf_deg"],
                                   1.1, 0.9, 1.1, 0.9]))
    lines.append("0 / END OF BUS DATA, BEGIN LOAD DATA")
    for b in buses:
        if b["pload"] or b["qload"]:
            lines.append(write_record([b["bus"], "1", 1, b["area"], b.get("zone", 1), b["pload"] * sb,
                                       b["qload"] * sb, 0, 0, 0, 0, 1, 1, 0]))
    lines.append("0 / END OF LOAD DATA, BEGIN FIXED SHUNT DATA")
    for b in buses:
        if b["gshunt"] or b["bshunt"]:
            lines.append(write_record([b["bus"], "1", 1, b["gshunt"] * sb, b["bshunt"] * sb]))
    lines.append("0 / END OF FIXED SHUNT DATA, BEGIN GENERATOR DATA")
    by_bus = {b["bus"]: b for b in buses}
    per_bus = {}
    for m in machines:
        per_bus.setdefault(m["bus"], []).append(m)
    for m in machines:
        b = by_bus[m["bus"]]
        share = 1.0 / len(per_bus[m["bus"]])
        pg = m.get("pg", b["pgen"] * share)
        qg = m.get("qg", b["qgen"] * share)
        qt = b["qmax"] * share if "qmax" in b else 9999.0 / sb
        qb = b["qmin"] * share if "qmin" in b else -9999.0 / sb
        lines.append(write_record([m["bus"], str(m.get("psse_id", "1")), pg * sb, qg * sb, qt * sb, qb * sb,
                                   b["vset"], 0, m["mva_base"], m["ra"], m["xd2"], 0, 0, 1, 1, 100,
                                   9999, -9999, 1, 1]))
    lines.append("0 / END OF GENERATOR DATA, BEGIN BRANCH DATA")
    for br in case["branches"]:
        if br["kind"] == "line" and br["tap"] == 1.0:
            lines.append(write_record([br["from"], br["to"], str(br["circuit"]), br["r"], br["x"], br["b"],
                                       0, 0, 0, 0, 0, 0, 0, 1, 1, 0, 1, 1]))
    lines.append("0 / END OF BRANCH DATA, BEGIN TRANSFORMER DATA")
    for br in case["branches"]:
        if br["kind"] == "line" and br["tap"] == 1.0:
            continue
        if br["b"]:
            raise ValueError(f"branch {br['id']}: a transformer with line charging cannot be written as PSS/E data")
        i, j = (br["from"], br["to"]) if br["tap_bus"] == br["from"] else (br["to"], br["from"])
        lines.append(write_record([i, j, 0, str(br["circuit"]), 1, 1, 1, 0, 0, 2, "", 1, 1, 1]))
        lines.append(write_record([br["r"], br["x"], sb]))
        lines.append(write_record([br["tap"], 0, 0, 0, 0, 0, 0, 0, 1.1, 0.9, 1.1, 0.9, 33, 0, 0, 0, 0]))
        lines.append(write_record([1.0, 0]))
    lines.append("0 / END OF TRANSFORMER DATA, BEGIN AREA DATA")
    area_names = {}
    for b in buses:
        area_names.setdefault(b["area"], b.get("area_name", f"AREA{b['area']}"))
    for a, nm in sorted(area_names.items()):
        lines.append(write_record([a, 0, 0, 10, nm[:12]]))
    for title in ("AREA DATA, BEGIN TWO-TERMINAL DC DATA", "TWO-TERMINAL DC DATA, BEGIN VSC DC LINE DATA",
                  "VSC DC LINE DATA, BEGIN IMPEDANCE CORRECTION DATA",
                  "IMPEDANCE CORRECTION DATA, BEGIN MULTI-TERMINAL DC DATA",
                  "MULTI-TERMINAL DC DATA, BEGIN MULTI-SECTION LINE DATA", "MULTI-SECTION LINE DATA, BEGIN ZONE DATA"):
        lines.append(f"0 / END OF {title}")
    zones = sorted({b.get("zone", 1) for b in buses})
    for z in zones:
        lines.append(write_record([z, f"ZONE{z}"]))
    for title in ("ZONE DATA, BEGIN INTER-AREA TRANSFER DATA", "INTER-AREA TRANSFER DATA, BEGIN OWNER DATA"):
        lines.append(f"0 / END OF {title}")
    lines.append(write_record([1, "OWNER1"]))
    for title in ("OWNER DATA, BEGIN FACTS DEVICE DATA", "FACTS DEVICE DATA, BEGIN SWITCHED SHUNT DATA",
                  "SWITCHED SHUNT DATA, BEGIN GNE DATA", "GNE DATA, BEGIN INDUCTION MACHINE DATA",
                  "INDUCTION MACHINE DATA"):
        lines.append(f"0 / END OF {title}")
    lines.append("Q")
    raw_text = "\n".join(lines) + "\n"

    dyr = []
    exc = {e["gen"]: e for e in case.get("exciters", [])}
    default_ex = case["st1a"]
    pss = {p["gen"]: p for p in case.get("pss", [])}
    gov = {g["gen"]: g for g in case.get("governors", [])}
    for m in machines:
        bus, gid = m["bus"], str(m.get("psse_id", "1"))
        if abs(m["xd2"] - m["xq2"]) > 1e-12:
            raise ValueError(f"G{m['gen']}: x''q != x''d cannot be written as GENROU")
        if m.get("classical"):
            dyr.append(write_dyr_record(bus, "GENCLS", gid, cons=[m["H"], m["D"]]))
            continue
        dyr.append(write_dyr_record(bus, "GENROU", gid, cons=[m["Td10"], m["Td20"], m["Tq10"], m["Tq20"], m["H"],
                                                               m["D"], m["xd"], m["xq"], m["xd1"], m["xq1"],
                                                               m["xd2"], m["xl"], 0.0, 0.0]))
        if case.get("exciters") is not None and case.get("format_version", 1) >= 2 and m["gen"] not in exc:
            ex = None
        else:
            ex = exc.get(m["gen"], default_ex)
        if ex is not None:
            lim = lambda v, s: 999.0 * s if v is None or not math.isfinite(v) else v  # noqa: E731
            dyr.append(write_dyr_record(bus, "EXST1", gid, cons=[
                ex["TR"], lim(ex.get("VIMAX"), 1), lim(ex.get("VIMIN"), -1), 0.0, 0.0, ex["KA"], ex.get("TA", 0.0),
                ex["VRMAX"], ex["VRMIN"], ex.get("KC", 0.0), 0.0, 1.0]))
        if m["gen"] in pss:
            p = pss[m["gen"]]
            t9, t10 = p.get("T5", 0.0), p.get("T6", 0.0)
            dyr.append(write_dyr_record(bus, "ST2CUT", gid, icons=[1, 0, 0, 0], cons=[
                p["K"], 0.0, 0.0, 0.0, p["Tw"], p["Tw"], p["T1"], p["T2"], p["T3"], p["T4"], t9, t10,
                p["Vs_max"], p["Vs_min"], 0.0, 0.0]))
        if m["gen"] in gov:
            gv = gov[m["gen"]]
            dyr.append(write_dyr_record(bus, "TGOV1", gid, cons=[gv["R"] * m["mva_base"] / sb, gv["TSV"], 1.0, 0.0,
                                                                  0.0, gv["TCH"], 0.0]))
    return raw_text, "\n".join(dyr) + "\n"
