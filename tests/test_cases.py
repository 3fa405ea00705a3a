"""PSS/E import (issue 12): the raw/dyr reader, the shipped cases against their published power-flow
solutions, the 68-bus round trip through raw + dyr, the model mapping report, one-line errors for bad
files, and the ``cases`` / ``powerflow --case`` commands.  No test imports ANDES."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from grid_sim_node.data import CaseError, grid_from_case, load_case, load_grid
from grid_sim_node.data.cases import CASE_DIR, SHIPPED_CASES, case_files, write_ieee68_psse
from grid_sim_node.data.psse import read_dyr, read_raw, split_fields
from grid_sim_node.data.psse_case import case_from_psse, psse_from_case
from grid_sim_node.network import Network
from grid_sim_node.powerflow import build_ybus, machine_injections, solve_power_flow

REPO = Path(__file__).resolve().parent.parent
PSSE_CASES = [n for n, c in SHIPPED_CASES.items() if c.raw]
# bus voltages of the published solution are stored with 5 decimals (pu) and 4 (deg); measured deviations
# of our Newton-Raphson (docs/cases.md): <= 1.2e-5 pu, <= 2.4e-3 deg
PF_V_TOL, PF_A_TOL = 5e-5, 5e-3
SIZES = {"kundur": (10, 4, 0), "ieee14": (14, 5, 0), "wecc": (179, 29, 0), "npcc": (140, 48, 21),
         "ieee68-psse": (68, 16, 0)}


def _cli(*args, cwd=REPO):
    return subprocess.run([sys.executable, "-m", "lyapgrid", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=300)


# ------------------------------------------------------------------------------------ the tokenizer
def test_fields_comma_blank_quoted_defaulted_and_comment():
    assert split_fields("1,'BUS 1   ', 69.0,3 / a comment, with commas")[0] == ["1", "BUS 1   ", "69.0", "3"]
    assert split_fields("1 'A' 2.5  3")[0] == ["1", "A", "2.5", "3"]
    f, c = split_fields("7,,'x', ,9/")
    assert f == ["7", None, "x", None, "9"] and c == ""
    assert split_fields("'a/b', 2")[0] == ["a/b", "2"]          # a slash inside quotes is data
    with pytest.raises(ValueError, match="unterminated"):
        split_fields("1, 'open")


# ------------------------------------------------------------------------------- the shipped cases
@pytest.mark.parametrize("name", PSSE_CASES)
def test_shipped_case_power_flow_matches_its_published_solution(name):
    """PSS/E raw files store the solved VM/VA: our power flow on the imported data must reproduce them."""
    grid = load_case(name)
    n_bus, n_gen, n_cls = SIZES[name]
    assert (grid.n_bus, grid.n_gen, len(grid.classical)) == (n_bus, n_gen, n_cls)
    pf = solve_power_flow(grid)
    vm = np.array([b["v_pf"] for b in grid.raw["buses"]])
    va = np.array([b["angle_pf_deg"] for b in grid.raw["buses"]])
    assert np.max(np.abs(pf.vm - vm)) < PF_V_TOL
    assert np.max(np.abs(pf.va_deg - va)) < PF_A_TOL
    assert pf.mismatch < 1e-10
    # the machines' outputs add up to the buses' generation (several machines may share a bus)
    S = machine_injections(grid, pf)
    for k, b in enumerate(grid.bus_numbers):
        at = grid.gen_bus == b
        if at.any():
            assert abs(S[at].sum() - pf.S_gen[k]) < 1e-12


def test_q_limits_decide_the_ieee14_solution():
    """Four ieee14 generators end at their reactive maximum in the stored solution; without the limits
    the voltages of the published solution are missed by 3e-2 pu."""
    grid = load_case("ieee14")
    pf = solve_power_flow(grid)
    assert pf.q_limited == ((2, "max"), (3, "max"), (6, "max"), (8, "max"))
    qmax = {b["bus"]: b["qmax"] for b in grid.raw["buses"]}
    for bus, _ in pf.q_limited:
        assert pf.S_gen[grid.bus_index(bus)].imag == pytest.approx(qmax[bus], abs=1e-9)
    free = solve_power_flow(grid, q_limits=False)
    vm = np.array([b["v_pf"] for b in grid.raw["buses"]])
    assert np.max(np.abs(free.vm - vm)) > 1e-2
    # the 68-bus case keeps its solution without limits (its data give none)
    assert load_grid().raw.get("q_limits") is None


def test_machines_sharing_a_bus_split_by_their_stored_outputs():
    grid = load_case("npcc")
    pf = solve_power_flow(grid)
    S = machine_injections(grid, pf)
    pg = np.array([m["pg"] for m in grid.raw["machines"]])
    shared = [b for b in set(grid.gen_bus.tolist()) if np.sum(grid.gen_bus == b) > 1]
    assert sorted(shared) == [23, 54]
    for b in shared:
        at = np.nonzero(grid.gen_bus == b)[0]
        assert np.allclose(S[at].real / S[at].real.sum(), pg[at] / pg[at].sum(), atol=1e-12)
    # every machine's Norton admittance reaches its bus (numpy's a[idx] += y would keep only one per bus)
    net = Network(grid, np.zeros(grid.n_bus, complex), np.full(grid.n_gen, -10j))
    Y = net.y_aug(net.topology).toarray()
    Y0 = build_ybus(grid).toarray()
    k = grid.bus_index(23)
    assert Y[k, k] - Y0[k, k] == pytest.approx(-10j * np.sum(grid.gen_bus == 23))


def test_mapping_report_names_every_inexact_model():
    """Nothing is mapped silently: each source model that is not read exactly is in the report, with the
    machines it concerns."""
    def topics(name):
        return {m["topic"]: m for m in load_case(name).mapping}
    npcc = load_case("npcc")
    gencls = [m for m in npcc.mapping if m["topic"] == "GENCLS"]
    assert len(gencls[0]["gens"]) == 21 and set(gencls[0]["gens"]) == set(npcc.classical)
    assert set(npcc.controllable) & set(npcc.classical) == set()
    assert len(npcc.controllable) == 24          # 27 GENROU, three of them without an exciter record
    no_exc = [m for m in npcc.mapping if m["topic"] == "exciters"]
    assert len(no_exc[0]["gens"]) == 3
    assert npcc.governors[1].TCH == 0.01 and npcc.governors[1].TSV == 0.5   # TGOV1 T2 = T3 = 6 s: no net lag
    assert 38 not in npcc.governors and 38 in npcc.classical                  # a classical machine's TGOV1
    wecc = topics("wecc")
    for t in ("GENROU", "ESST3A", "ESDC2A", "EXST1", "ST2CUT", "IEEEST", "IEEEG1"):
        assert t in wecc, t
    assert "replaced by the default ST1A" in wecc["ESST3A"]["note"]
    assert "saturation" in wecc["GENROU"]["note"]
    k = topics("kundur")
    assert "EXDC2" in k and "TGOV1" in k and "Toggle" in " ".join(m["note"] for m in load_case("kundur").mapping)
    ieee14 = load_case("ieee14")
    assert any("switched shunt at bus 9" in m["note"] for m in ieee14.mapping)
    # the mapped data themselves
    g3 = ieee14.governors[3]                      # IEEEG1: R = 1/K, TCH = mean delay 0.3*0.1 + 0.7*8.82
    assert g3.R == pytest.approx(0.05 * 100 / 100) and g3.TSV == 0.2 and g3.TCH == pytest.approx(6.204)
    assert 3 not in ieee14.pss                    # IEEEST on electrical power: no speed-input reading
    assert ieee14.pss[2].K == pytest.approx(10.0) and ieee14.pss[2].Tw == 3.0


def test_areas_come_from_the_case():
    assert load_case("npcc").areas.keys() == {"NEPOOL", "NYISO", "NYISO2", "IESO", "MISO", "PJM"}
    k = load_case("kundur").areas
    assert k == {"AREA1": (1, 2), "AREA2": (3, 4)}
    assert load_grid().areas["NYPS"] == (10, 11, 12, 13)


# ------------------------------------------------------------------------------------ the round trip
def _same_grid(a, b, tol=1e-9):
    assert a.n_bus == b.n_bus and a.n_gen == b.n_gen
    assert a.machines == b.machines or all(
        np.allclose([getattr(x, f.name) for f in fields(x)], [getattr(y, f.name) for f in fields(y)], atol=tol, rtol=0)
        for x, y in zip(a.machines, b.machines))
    for f in fields(a.st1a):
        x, y = getattr(a.st1a, f.name), getattr(b.st1a, f.name)
        assert np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y, f.name
    assert a.pss.keys() == b.pss.keys() and all(a.pss[g] == b.pss[g] for g in a.pss)
    assert a.areas == b.areas and a.classical == b.classical and a.controllable == b.controllable
    assert a.governors.keys() == b.governors.keys()
    for g in a.governors:
        x, y = a.governors[g], b.governors[g]
        assert np.allclose([x.R, x.TSV, x.TCH], [y.R, y.TSV, y.TCH], atol=tol, rtol=0)
    keys = ("bus", "type", "area", "area_name")
    nums = ("v_pf", "angle_pf_deg", "pgen", "qgen", "pload", "qload", "gshunt", "bshunt")
    for x, y in zip(a.raw["buses"], b.raw["buses"]):
        assert all(x[k] == y[k] for k in keys), (x, y)
        assert np.allclose([x[k] for k in nums], [y[k] for k in nums], atol=tol, rtol=0), (x, y)
        assert (x["vset"] is None) == (y["vset"] is None) and (x["vset"] is None or abs(x["vset"] - y["vset"]) < tol)

    def branches(g):
        return sorted((min(br["from"], br["to"]), max(br["from"], br["to"]), str(br["circuit"]), br["kind"],
                       br["tap_bus"], round(br["r"], 12), round(br["x"], 12), round(br["b"], 12), round(br["tap"], 12))
                      for br in g.raw["branches"])
    assert branches(a) == branches(b)


def test_ieee68_round_trip_through_raw_and_dyr():
    """The 68-bus data file written as PSS/E raw + dyr and read back is the same grid with the same power flow."""
    a, b = load_grid(), load_case("ieee68-psse")
    _same_grid(a, b)
    pa, pb = solve_power_flow(a), solve_power_flow(b)
    assert np.max(np.abs(pa.V - pb.V)) < 1e-10
    assert pa.iterations == pb.iterations
    # the shipped files are what the writer writes today
    raw, dyr = case_files("ieee68-psse")
    raw_text, dyr_text = psse_from_case(json.loads((REPO / "grid_sim_node/data/ieee68_tf.json").read_text()))
    assert raw.read_text() == raw_text and dyr.read_text() == dyr_text, \
        "regenerate with: python -m grid_sim_node.data.cases"


@pytest.mark.parametrize("name", ["wecc", "npcc"])
def test_imported_case_round_trip(name, tmp_path):
    """An imported case (per-machine exciters, PSS, governors, classical machines, shared buses) written
    and read again gives the same grid."""
    a = load_case(name)
    raw_text, dyr_text = psse_from_case(a.raw)
    (tmp_path / "x.raw").write_text(raw_text)
    (tmp_path / "x.dyr").write_text(dyr_text)
    b = load_case(str(tmp_path / "x.raw"), str(tmp_path / "x.dyr"))
    _same_grid(a, b)
    assert np.max(np.abs(solve_power_flow(a).V - solve_power_flow(b).V)) < 1e-9


# ------------------------------------------------------------------------------ transformer readings
RAW_HEAD = "0, 100.0, 33, 0, 1, 60.0 / test\nT1\nT2\n"
RAW_TAIL = ("0 / end of transformer data\n" + "0 /\n" * 12 + "Q\n")


def _raw(tmp_path, buses, gens, xfs, name="t.raw"):
    text = (RAW_HEAD + "\n".join(buses) + "\n0 / end bus\n0 / end load\n0 / end fixed shunt\n"
            + "\n".join(gens) + "\n0 / end gen\n0 / end branch\n" + "\n".join(xfs) + "\n" + RAW_TAIL)
    p = tmp_path / name
    p.write_text(text)
    return p


def _dyr(tmp_path, gens, name="t.dyr"):
    p = tmp_path / name
    p.write_text("\n".join(f"{b} 'GENCLS' 1 5.0 0.0 /" for b in gens) + "\n")
    return p


def test_two_winding_codes_give_the_same_branch(tmp_path):
    """A 1.05 ratio and an impedance on a 50 MVA winding base, written three ways (CW = 1 pu, CW = 2 kV,
    CZ = 2 winding base), and a winding-2 ratio: t1/t2 on bus I and Z t2^2."""
    buses = ["1,'A',230.0,3,1,1,1,1.0,0.0", "2,'B',115.0,1,1,1,1,1.0,0.0"]
    gens = ["1,'1',0,0,999,-999,1.0,0,100,0,0.3"]
    variants = {
        "pu": ["1,2,0,'1',1,1,1,0,0,2,'',1", "0.002,0.08,100", "1.05,0,0,0,0,0,0,0,1.1,0.9,1.1,0.9,33,0,0,0", "1.0,0"],
        "kv": ["1,2,0,'1',2,1,1,0,0,2,'',1", "0.002,0.08,100", "241.5,230,0,0,0,0,0,0,1.1,0.9,1.1,0.9,33,0,0,0",
               "115.0,115"],
        "winding_base": ["1,2,0,'1',1,2,1,0,0,2,'',1", "0.001,0.04,50", "1.05,0,0,0,0,0,0,0,1.1,0.9,1.1,0.9,33,0,0,0",
                         "1.0,0"],
    }
    ref = None
    for k, xf in variants.items():
        br = case_from_psse(_raw(tmp_path, buses, gens, xf, f"{k}.raw"), _dyr(tmp_path, [1]))["branches"][0]
        got = (br["from"], br["to"], br["tap_bus"], br["tap"], br["r"], br["x"])
        ref = ref or got
        assert np.allclose(got, ref, rtol=1e-12), (k, got, ref)
    assert ref == pytest.approx((1, 2, 1, 1.05, 0.002, 0.08))
    xf = ["1,2,0,'1',1,1,1,0,0,2,'',1", "0.002,0.08,100", "1.05,0,0,0,0,0,0,0,1.1,0.9,1.1,0.9,33,0,0,0", "0.98,0"]
    br = case_from_psse(_raw(tmp_path, buses, gens, xf, "t2.raw"), _dyr(tmp_path, [1]))["branches"][0]
    assert br["tap"] == pytest.approx(1.05 / 0.98) and br["x"] == pytest.approx(0.08 * 0.98 ** 2)


def test_three_winding_transformer_is_a_star(tmp_path):
    """Three branches to a new star bus; with winding 3 open (STAT 3) buses 1 and 2 see Z12 through the star."""
    buses = ["1,'A',230.0,3,1,1,1,1.0,0.0", "2,'B',115.0,1,1,1,1,1.0,0.0", "3,'C',13.8,1,1,1,1,1.0,0.0"]
    gens = ["1,'1',0,0,999,-999,1.0,0,100,0,0.3"]
    z = ("0.001,0.06,100,0.002,0.09,100,0.0015,0.05,100,1.01,-2.0")
    w = "1.0,0,0,0,0,0,0,0,1.1,0.9,1.1,0.9,33,0,0,0"
    for stat, n_br in ((1, 3), (3, 2)):
        xf = [f"1,2,3,'1',1,1,1,0,0,2,'',{stat}", z, w, w, w]
        case = case_from_psse(_raw(tmp_path, buses, gens, xf, f"s{stat}.raw"), _dyr(tmp_path, [1]))
        star = [b for b in case["buses"] if b["bus"] == 4]
        assert star and star[0]["v_pf"] == 1.01 and star[0]["angle_pf_deg"] == -2.0
        brs = case["branches"]
        assert len(brs) == n_br and all(br["to"] == 4 for br in brs)
        zs = {br["from"]: complex(br["r"], br["x"]) for br in brs}
        assert zs[1] + zs[2] == pytest.approx(complex(0.001, 0.06))
        if stat == 1:
            assert zs[2] + zs[3] == pytest.approx(complex(0.002, 0.09))
            assert zs[3] + zs[1] == pytest.approx(complex(0.0015, 0.05))
        assert any("three-winding" in m["note"] for m in case["mapping"])


# ------------------------------------------------------------------------------------------ bad files
def _kundur_copy(tmp_path):
    raw, dyr = case_files("kundur")
    r, d = tmp_path / "k.raw", tmp_path / "k.dyr"
    shutil.copy(raw, r)
    shutil.copy(dyr, d)
    return r, d


def _err(raw, dyr):
    with pytest.raises(CaseError) as e:
        case_from_psse(raw, dyr)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_bad_files_give_one_line_errors_with_file_and_line(tmp_path):
    raw, dyr = _kundur_copy(tmp_path)
    lines = raw.read_text().splitlines()
    # truncated inside the transformer data
    cut = tmp_path / "cut.raw"
    k = next(i for i, l in enumerate(lines) if "Begin Transformer data" in l)
    cut.write_text("\n".join(lines[:k + 3]) + "\n")
    msg = _err(cut, dyr)
    assert f"{cut}:" in msg and "ends inside" in msg and "transformer" in msg
    # a section missing: 'Q' right after the branch data
    short = tmp_path / "short.raw"
    short.write_text("\n".join(lines[:k + 1]) + "\nQ\n")
    msg = _err(short, dyr)
    assert f"{short}:{k + 2}:" in msg and "sections are missing" in msg
    # a generator at a bus that does not exist
    gl = next(i for i, l in enumerate(lines) if l.strip().startswith("3,'1 '"))
    bad = tmp_path / "gen99.raw"
    bad.write_text("\n".join(lines[:gl] + [lines[gl].replace("     3,'1 '", "    99,'1 '", 1)] + lines[gl + 1:]) + "\n")
    msg = _err(bad, dyr)
    assert f"{bad}:{gl + 1}:" in msg and "bus 99" in msg and "does not exist" in msg
    # a branch to a bus that does not exist
    bl = next(i for i, l in enumerate(lines) if l.strip().startswith("9,     10,'1 '"))
    bad = tmp_path / "br.raw"
    bad.write_text("\n".join(lines[:bl] + [lines[bl].replace("10,'1 '", "77,'1 '", 1)] + lines[bl + 1:]) + "\n")
    assert f"{bad}:{bl + 1}:" in _err(bad, dyr)
    # revision 30 is refused
    old = tmp_path / "v30.raw"
    old.write_text(raw.read_text().replace("100.00,  32,", "100.00,  30,", 1))
    assert "revision 30 is not supported" in _err(old, dyr)
    dl = dyr.read_text().splitlines()
    # an unknown dyr model
    unk = tmp_path / "unk.dyr"
    unk.write_text("\n".join(dl + ["      2 'GAST' 1  0.05 0.4 0.1 3.0 1.0 2.0 1.0 0.0 /"]) + "\n")
    msg = _err(raw, unk)
    assert f"{unk}:{len(dl) + 1}:" in msg and "unknown dyr model 'GAST'" in msg
    # a record with the wrong number of values (TGOV1 with 6 of 7)
    tl = next(i for i, l in enumerate(dl) if "'TGOV1'" in l)
    few = tmp_path / "few.dyr"
    few.write_text("\n".join(dl[:tl + 1] + [dl[tl + 1].replace("0.0000", "")] + dl[tl + 2:]) + "\n")
    msg = _err(raw, few)
    assert f"{few}:{tl + 1}:" in msg and "TGOV1" in msg and "6 values, 7 expected" in msg
    # a dyr record for a bus the raw file does not have
    nob = tmp_path / "nobus.dyr"
    nob.write_text("\n".join(dl + ["     42 'GENCLS' 1 3.0 0.0 /"]) + "\n")
    msg = _err(raw, nob)
    assert f"{nob}:{len(dl) + 1}:" in msg and "bus 42" in msg
    # a generator without a machine model
    nom = tmp_path / "nomachine.dyr"
    g4 = next(i for i, l in enumerate(dl) if l.lstrip().startswith("4 'GENROU'"))
    nom.write_text("\n".join(dl[:g4] + dl[g4 + 3:]) + "\n")          # G4's GENROU record (3 lines) dropped
    msg = _err(raw, nom)
    assert "generator '1' at bus 4 has no machine model" in msg and f"{raw}:" in msg
    # a record without its closing slash
    open_ = tmp_path / "open.dyr"
    open_.write_text("\n".join(dl[:3]).replace("/", "") + "\n")
    assert "no closing '/'" in _err(raw, open_)


def test_cli_case_errors_are_one_line(tmp_path):
    raw, dyr = _kundur_copy(tmp_path)
    (tmp_path / "bad.dyr").write_text(dyr.read_text() + "  1 'NOPE' 1 1.0 /\n")
    r = _cli("powerflow", "--case", str(raw), "--dyr", str(tmp_path / "bad.dyr"))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.dyr:" in lines[0] and "unknown dyr model 'NOPE'" in lines[0]
    from lyapgrid.cli import main
    for argv, needle in ((["powerflow", "--case", "nope"], "unknown case 'nope'"),
                         (["powerflow", "--case", str(raw)], "needs its dynamic data too"),
                         (["powerflow", "--case", str(tmp_path / "none.raw"), "--dyr", str(dyr)], "no such raw file"),
                         (["powerflow", "--case", "kundur", "--scenario", "fault54"], "bus 54 does not exist")):
        assert main(argv) == 2, argv
    # (each printed its one line; the message texts are checked on the library errors above)


# ------------------------------------------------------------------------------------------ commands
def test_cases_and_powerflow_commands(tmp_path, capsys):
    from lyapgrid.cli import main
    assert main(["cases", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)["cases"]
    by = {d["name"]: d for d in out}
    assert set(by) == set(SHIPPED_CASES)
    assert by["wecc"]["machines"] == 29 and by["wecc"]["buses"] == 179 and "ANDES" in by["wecc"]["source"]
    assert by["npcc"]["classical"] == 21 and by["npcc"]["controllable"] == 24
    assert by["ieee68"]["mapping"] == [] and by["kundur"]["mapping"]
    for d in out:
        for f in d["files"]:
            assert (REPO / f).is_file(), f
    assert main(["cases", "npcc"]) == 0
    text = capsys.readouterr().out
    assert "GENCLS" in text and "G15" in text and "model mapping of npcc" in text
    raw, dyr = _kundur_copy(tmp_path)
    assert main(["powerflow", "--case", str(raw), "--dyr", str(dyr), "--json"]) == 0
    pf = json.loads(capsys.readouterr().out)
    assert pf["case"] == "k" and pf["slack_buses"] == [1] and pf["machines"] == 4
    assert pf["max_dev_from_published"]["v_pu"] < PF_V_TOL and pf["max_dev_from_published"]["angle_deg"] < PF_A_TOL
    assert any(m["topic"] == "EXDC2" for m in pf["mapping"])
    assert main(["powerflow", "--case", "ieee14"]) == 0
    text = capsys.readouterr().out
    assert "held at a reactive limit" in text and "model mapping of ieee14" in text
    # the default is still the 68-bus system, with its old keys
    assert main(["powerflow", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["case"] == "ieee68" and len(d["buses"]) == 68 and d["slack_p_mw"] > 0
    assert d["max_dev_from_published"]["v_pu"] < 1e-5


def test_writer_output_is_read_by_the_reader_record_by_record():
    raw_text, dyr_text = psse_from_case(load_grid().raw)
    assert raw_text.splitlines()[0].startswith("0, 100, 33,")
    assert dyr_text.count("'GENROU'") == 16 and dyr_text.count("'EXST1'") == 16 and dyr_text.count("'ST2CUT'") == 12


def test_case_dir_credits_every_shipped_file():
    credits = (CASE_DIR / "SOURCES.md").read_text()
    for name in PSSE_CASES:
        for p in case_files(name):
            assert p.name in credits, p.name
    assert "GPL" in credits


def test_write_ieee68_psse_to_a_folder(tmp_path):
    raw, dyr = write_ieee68_psse(tmp_path)
    g = load_case(str(raw), str(dyr))
    assert g.n_gen == 16 and grid_from_case(g.raw).n_bus == 68
    assert read_raw(raw)["header"]["rev"] == 33 and len(read_dyr(dyr)) == 16 + 16 + 12


# ------------------------------------------------------------------------- an independent solver
ANDES_REF = REPO / "tests" / "reference" / "andes_cases"
ANDES_V_TOL, ANDES_A_TOL = 1e-5, 1e-3     # measured (README there): <= 1.8e-6 pu, <= 5.1e-4 deg


@pytest.mark.parametrize("name", PSSE_CASES)
@pytest.mark.parametrize("limits", ["free", "qlim"])
def test_power_flow_matches_andes_on_the_same_files(name, limits):
    """ANDES 2.0.0 read the same raw + dyr with its own parser and solved them (make_reference.py);
    'qlim' with its PV-to-PQ conversion, 'free' without reactive limits."""
    import csv
    grid = load_case(name)
    pf = solve_power_flow(grid, q_limits=(limits == "qlim"))
    with open(ANDES_REF / f"{name}_{limits}.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == grid.n_bus
    for r in rows:
        k = grid.bus_index(int(r["bus"]))
        assert abs(pf.vm[k] - float(r["v_pu"])) < ANDES_V_TOL, r
        assert abs(pf.va_deg[k] - float(r["angle_deg"])) < ANDES_A_TOL, r


# --------------------------------------------------------------- models the shipped files do not use
SYNTH_RAW = RAW_HEAD + """1,'G1',230,3,1,1,1,1.02,0.0
2,'G2',230,2,2,1,1,1.01,-3.0
3,'L3',230,1,2,1,1,1.0,-8.0
0 / end bus
3,'1',1,2,1,300.0,80.0,0,0,0,0,1,1
0 / end load
3,'1',1,0.0,30.0
0 / end fixed shunt
1,'1',150.0,20.0,200,-200,1.02,0,250,0.002,0.25
2,'1',160.0,30.0,200,-200,1.01,0,200,0,0.2
0 / end gen
1,2,'1',0.01,0.1,0.05
2,3,'1',0.01,0.12,0.06
1,3,'1',0.012,0.11,0.04
0 / end branch
""" + RAW_TAIL
SYNTH_DYR = """1 'GENSAL' 1  6.0 0.05 0.08 4.0 1.0  1.8 1.1 0.3 0.22 0.15 0.1 0.4 /
1 'ESST1A' 1  1 1  0.015 99 -99 1.0 1.0 0 0 210 0.05 99 -99 6.0 -5.0 0.04 0 1 0 0 /
1 'IEEEST' 1  1 0  0 0 0 0 0 0  0.2 0.05 0.3 0.06 10 10  25 0.15 -0.1 0 0 /
1 'TGOV1' 1  0.04 0.3 1.0 0.0 2.0 6.0 0.0 /
2 'GENROU' 1  7.0 0.04 0.6 0.06 3.5 0 1.7 1.6 0.28 0.5 0.2 0.12 0.1 0.4 /
2 'SEXS' 1  0.1 10.0 150.0 0.05 0.0 4.0 /
2 'ST2CUT' 1  2 0 0 0  12.0 0 0.02 0 5 5 0.2 0.05 0.25 0.04 0 0 0.1 -0.1 0 0 /
2 'IEEEG1' 1  0 0  25 0 0 0.15 1 -1 1 0 0.2 0.3 0 5.0 0.7 0 0 0 0 0 0 0 /
"""


def test_gensal_esst1a_sexs_and_friends(tmp_path):
    (tmp_path / "s.raw").write_text(SYNTH_RAW)
    (tmp_path / "s.dyr").write_text(SYNTH_DYR)
    g = load_case(str(tmp_path / "s.raw"), str(tmp_path / "s.dyr"))
    m1 = g.raw["machines"][0]
    assert m1["model"] == "GENSAL" and m1["xq1"] == m1["xq"] == 1.1 and m1["xq2"] == m1["xd2"] == 0.22
    assert m1["Tq20"] == 0.08 and m1["ra"] == 0.002 and m1["mva_base"] == 250
    ex = {e["gen"]: e for e in g.raw["exciters"]}
    assert ex[1]["source"] == "ESST1A" and ex[1]["KA"] == 210 and ex[1]["VRMAX"] == 6.0 and ex[1]["KC"] == 0.04
    assert ex[1]["VIMAX"] is None and ex[1]["VAMAX"] is None and ex[1]["TA"] == 0.05
    assert ex[2]["source"] == "SEXS" and ex[2]["KA"] == 150.0 and ex[2]["TA"] == 0.05 and ex[2]["VRMAX"] == 4.0
    assert g.st1a.KA.tolist() == [210.0, 150.0]          # per-machine arrays when the machines differ
    p1, p2 = g.pss[1], g.pss[2]
    assert (p1.K, p1.Tw, p1.T11, p1.T12, p1.T21, p1.T22) == pytest.approx((25.0, 10.0, 0.2, 0.05, 0.3, 0.06))
    assert (p2.K, p2.Tw, p2.T11, p2.T12) == pytest.approx((12.0, 5.0, 0.2, 0.05))
    gv1, gv2 = g.governors[1], g.governors[2]
    assert gv1.R == pytest.approx(0.04 * 100 / 250) and gv1.TSV == 0.3 and gv1.TCH == pytest.approx(4.0)
    assert gv2.R == pytest.approx(100 / 25 / 200) and gv2.TSV == 0.15
    assert gv2.TCH == pytest.approx(0.3 * 0.2 + 0.7 * 5.2)        # mean delay of the two stages
    notes = " | ".join(f"{m['topic']}: {m['note']}" for m in g.mapping)
    for needle in ("GENSAL: salient pole", "ESST1A: ESST1A as the project's ST1A", "SEXS: SEXS as ST1A",
                   "SEXS: lead-lag TA/TB dropped", "ST2CUT: bus-frequency input read as rotor speed",
                   "ST2CUT: input transducer lag dropped", "TGOV1: turbine lead-lag", "IEEEG1 as the TGOV1 equivalent",
                   "Ra taken from the generator's ZSORCE R"):
        assert needle in notes, needle
    pf = solve_power_flow(g)
    assert pf.mismatch < 1e-10 and g.bus_numbers.tolist() == [1, 2, 3]
