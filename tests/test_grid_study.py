"""``lyapgrid study grid`` (issue 12): the five controllers' modes and bus-fault CCTs on an imported case."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import networkx as nx
import pytest

from grid_sim_node.data import load_case
from grid_sim_node.scenario import ScenarioError
from lyapgrid.errors import UserError
from lyapgrid.studies import grid as gs
from lyapgrid.studies.cct import Fault

REPO = Path(__file__).resolve().parent.parent


def lyapgrid(*args, timeout=300):
    """``python -m lyapgrid ARGS`` from the repository, output captured."""
    return subprocess.run([sys.executable, "-m", "lyapgrid", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, cwd=REPO)


def test_default_faults_open_a_line_that_leaves_the_network_connected():
    g = load_case("wecc")
    faults = gs.default_faults(g)
    assert len(faults) == 2 and len({f.bus for f in faults}) == 2
    G = nx.MultiGraph()
    G.add_nodes_from(int(b) for b in g.bus_numbers)
    for b in g.raw["branches"]:
        G.add_edge(b["from"], b["to"], key=b["id"])
    big = sorted(range(g.n_gen), key=lambda i: -float(g.machine_stack.mva_base[i]))[:4]
    near = {int(g.gen_bus[i]) for i in big}
    near |= {b["to"] if b["from"] in near else b["from"] for b in g.raw["branches"]
             if b["kind"] == "transformer" and (b["from"] in near or b["to"] in near)}
    for f in faults:
        assert f.bus in f.line and f.bus in near            # at (or behind the transformer of) a large machine
        line = next(b for b in g.raw["branches"] if {b["from"], b["to"]} == set(f.line) and b["kind"] == "line")
        H = G.copy()
        H.remove_edge(line["from"], line["to"], key=line["id"])
        assert nx.is_connected(H)


def test_study_on_kundur_gives_modes_and_bracketed_ccts():
    res = gs.run({"case": "kundur", "controller": ["PSS", "LYPF2"], "fault": ["6:5-6"], "tol_ms": 100.0},
                 lambda m: None)
    assert (res["case"], res["machines"]) == ("kundur", 4)
    assert set(res["modes"]) == {"AVR", "PSS", "LYPF2"}
    ia = res["modes"]["LYPF2"]["inter_area"]
    assert len(ia) == 1 and ia[0]["damping_pct"] > 10 and sorted(sum(ia[0]["groups"], [])) == ["AREA1", "AREA2"]
    assert res["modes"]["LYPF2"]["unstable_eigenvalues"] == 0
    cct = res["cct"]["bus 6, line 5-6"]
    assert cct["LYPF2"]["cct_ms"] is not None and cct["LYPF2"]["cct_ms"] > cct["PSS"]["cct_ms"]
    text = gs.render(res)
    from tests.test_report import tables
    assert len(tables("\n" + text + "\n")) == 2
    assert "Stable at the operating point of kundur: PSS, LYPF2" in gs.COMMENT(res)


def test_a_fault_the_case_does_not_have_is_a_one_line_error():
    with pytest.raises(UserError, match="BUS:A-B"):
        gs.parse_fault("6-5")
    with pytest.raises(ScenarioError):
        gs.run({"case": "kundur", "controller": ["PSS"], "fault": ["999:5-6"], "no_modes": True}, lambda m: None)
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "study", "grid", "--case", "kundur", "--fault", "999:5-6",
                        "--no-modes", "--out", "/tmp/lyapgrid-grid-bad"], capture_output=True, text=True, timeout=300,
                       cwd=REPO)
    assert r.returncode != 0 and "999" in r.stderr and "Traceback" not in r.stderr


def test_grid_study_from_the_command_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "study", "grid", "--case", "kundur", "--controller", "LYPF2",
                        "--fault", "6:5-6", "--tol-ms", "100", "--no-modes", "--json", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    res = doc.get("result", doc)
    assert res["cct"]["bus 6, line 5-6"]["LYPF2"]["cct_ms"] is not None
    assert (tmp_path / "grid.md").exists()


def test_fault_objects_name_their_case_buses():
    assert Fault(6, (5, 6)).label == "bus 6, line 5-6"


def test_cost_study_on_another_case(tmp_path):
    """``study cost --case kundur``: the 1 % Tm step on Kundur's 4 machines, sums over those 4, no paper
    columns (Table III is the 68-bus system's); the estimated run costs more than the ideal one."""
    from lyapgrid.report import run_study
    out = run_study("cost", {"case": "kundur", "controller": ["PSS", "LYPF2"], "states": "estimated", "tve": 0.1}, tmp_path, progress=lambda *a, **k: None)
    res, text = out["result"], out["text"]
    assert (res["case"], res["machines"]) == ("kundur", 4)
    for law in ("PSS", "LYPF2"):
        c, ideal = res["cost"][law], res["cost_ideal"][law]
        assert c["in_synchronism"] and c["total"] > 0 and c["total"] >= ideal["total"] * 0.999
    assert "paper" not in text.split("\n\n")[1]               # the table has no paper column
    assert "sum over the 4 machines" in text and "case kundur (4 machines)" in text
    with pytest.raises(Exception, match="unknown case 'nosuch'"):
        run_study("cost", {"case": "nosuch", "controller": ["PSS"]}, tmp_path,
                  progress=lambda *a, **k: None)


def test_dse_command_on_another_case(tmp_path):
    """``lyapgrid dse --case kundur``: the default machine (the first controllable one of the largest area)
    tracked through the case's default bus fault; a machine the case does not have is a one-line error."""
    from lyapgrid.dse_study import default_generator, default_scenario
    g = load_case("kundur")
    assert default_generator(g) == 1 and default_generator(None) == 13
    sc = default_scenario(g)
    assert sc.fault["bus"] in set(int(b) for b in g.bus_numbers) and default_scenario(None) == "fault54"
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "dse", "--case", "kundur", "--duration", "3", "--no-table",
                        "--json", "--out", str(tmp_path / "dse")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert (s["case"], s["generator"], s["scenario"]) == ("kundur", 1, sc.name)
    assert s["rmse"]["sixth"]["omega"] < 1e-3 and s["rmse"]["sixth"]["delta"] < 0.05
    assert Path(s["plot"]).exists()
    bad = subprocess.run([sys.executable, "-m", "lyapgrid", "dse", "--case", "kundur", "--generator", "13",
                          "--out", str(tmp_path / "bad")], capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "controllable machine of kundur (1..4), got 13" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


def test_noise_study_on_another_case(tmp_path):
    """``study noise --case kundur``: LYPF2's cost grows with the TVE on Kundur's 4 machines too; no paper column."""
    from lyapgrid.report import run_study
    out = run_study("noise", {"case": "kundur", "controller": ["LYPF2"], "tve": [0.5, 2.0]}, tmp_path,
                    progress=lambda *a, **k: None)
    res, text = out["result"], out["text"]
    assert (res["case"], res["machines"]) == ("kundur", 4)
    assert res["cost"]["2.0"]["LYPF2"]["total"] > res["cost"]["0.5"]["LYPF2"]["total"] > 0
    assert "total paper" not in text and "sum over the 4 machines" in text and "on kundur" in text


def test_dse_study_on_another_case(tmp_path):
    """``study dse --case kundur``: Table VII's runs for Kundur's default machine, no paper columns."""
    from lyapgrid.report import run_study
    out = run_study("dse", {"case": "kundur"}, tmp_path, progress=lambda *a, **k: None)
    res, text = out["result"], out["text"]
    assert (res["case"], res["generator"]) == ("kundur", 1) and set(res["table"]) == {"1.0", "1.5", "2.0"}
    assert res["table"]["1.0"]["sixth"]["omega"] < res["table"]["1.0"]["third"]["omega"]
    assert "paper" not in text.split("```")[1] and "On kundur" in text
    with pytest.raises(UserError, match="not a controllable machine of kundur"):
        run_study("dse", {"case": "kundur", "generator": 9}, tmp_path, progress=lambda *a, **k: None)


def test_atlas_on_another_case(tmp_path):
    """``study atlas --case kundur --buses 7``: every line at Kundur's bus 7 whose opening keeps the network
    connected, the grid named in every row of atlas.csv, no paper buses, the network picture of Kundur."""
    import csv
    from lyapgrid.report import run_study
    from lyapgrid.studies.atlas import contingencies
    faults, _ = contingencies([7], load_case("kundur"))
    opts = {"case": "kundur", "buses": ["7"], "controllers": ["LYPF2"], "tol_ms": 16.0, "no_wtk": True,
            "out": str(tmp_path / "atlas")}
    out = run_study("atlas", opts, tmp_path / "atlas", progress=lambda *a, **k: None)
    res, text = out["result"], out["text"]
    assert len(res["cases"]) == len(faults) > 0 and res["paper_buses"] == [] and res["settings"]["grid"] == "kundur"
    assert all(r["cct_ms"] is not None and r["cct_ms"] > 100 for r in res["cases"])
    rows = list(csv.DictReader(open(tmp_path / "atlas" / "atlas.csv")))
    assert len(rows) == len(faults) and {r["grid"] for r in rows} == {"kundur"}
    assert text.startswith(f"{len(faults)} cases on 1 bus: case kundur, ")
    assert (tmp_path / "atlas" / "atlas_network.png").exists()
    with pytest.raises(UserError, match="no bus 54"):
        run_study("atlas", {**opts, "buses": ["54"], "out": None}, tmp_path / "x", progress=lambda *a, **k: None)


def test_compat_study_on_another_case(tmp_path):
    """``study compat --case kundur``: the sixth-order laws keep Kundur's equilibrium, the third-order ones
    move it (the paper's Fig. 5 finding, on another grid); one Efd shift per machine of the case."""
    from lyapgrid.report import run_study
    out = run_study("compat", {"case": "kundur", "duration": 3.0}, tmp_path, progress=lambda *a, **k: None)
    res = out["result"]
    assert res["case"] == "kundur" and all(len(v["efd_shift"]) == 4 for v in res["laws"].values())
    assert res["moved"] == {"LYP1": True, "LYP2": True, "LYPF1": False, "LYPF2": False}
    assert "Undisturbed base case of kundur" in out["text"]


def test_grid_study_on_a_case_without_areas_names_modes_by_coherent_areas(tmp_path):
    """A JSON case (Kundur's data) without area records: the AVR loop's coherent areas (G1, G2 / G3, G4)
    name the inter-area mode of every law of the table."""
    from lyapgrid.report import run_study
    g = load_case("kundur")
    f = tmp_path / "kundur_no_areas.json"
    f.write_text(json.dumps({**g.raw, "areas": {}, "name": "kundur_no_areas"}))
    out = run_study("grid", {"case": str(f), "controller": ["PSS", "LYPF2"], "no_cct": True}, tmp_path / "o",
                    progress=lambda *a, **k: None)
    res = out["result"]
    assert res["areas"] == {"C1": [1, 2], "C2": [3, 4]} and "coherency" in res["areas_from"]
    for law in ("AVR", "PSS", "LYPF2"):
        ia = res["modes"][law]["inter_area"]
        assert len(ia) == 1 and sorted(map(sorted, ia[0]["groups"])) == [["C1"], ["C2"]], (law, ia)
    assert "coherency" in out["text"] and "C1 G1, G2" in out["text"]


def test_cct_study_on_another_case(tmp_path):
    """``study cct --case kundur``: three faults chosen on Kundur's topology, W_tk of the first, the
    ideal-exciter variant of the first, no paper rows or paper-scaled W_tk; a paper bus number there
    is refused with the way to name a fault."""
    from lyapgrid.report import run_study
    from lyapgrid.studies.case_events import default_faults
    out = run_study("cct", {"case": "kundur", "controller": ["PSS", "LYPF2"], "tol_ms": 100.0,
                            "limits_variant": True}, tmp_path, progress=lambda *a, **k: None)
    res, text = out["result"], out["text"]
    want = [f.label for f in default_faults(load_case("kundur"), 3)]
    assert (res["case"], res["machines"]) == ("kundur", 4) and list(res["cct"]) == want
    assert res["wtk_fault"] == want[0] and list(res["cct_limits_variant"]) == [want[0]]
    lf2 = [res["cct"][f]["LYPF2"]["cct_ms"] for f in want]
    assert all(v is not None and v > 50 for v in lf2)
    w = res["wtk"]
    assert w["LYPF2"]["W_tk_raw"] > 0 and w["PSS"]["ratio_to_pss"] == 1.0 and "W_tk_paper_scale" not in w["LYPF2"]
    from tests.test_report import tables
    tabs = tables("\n" + text + "\n")
    assert len(tabs) == 3 and not any("paper" in " ".join(row) for _, rows in tabs for row in rows)
    assert "The paper's ordering on the 68-bus system" in text
    assert len(out["figures"]) == 2 and all(Path(f).exists() for f in out["figures"])
    with pytest.raises(UserError, match="BUS:A-B"):
        run_study("cct", {"case": "kundur", "fault": ["54"], "controller": ["PSS"]}, tmp_path,
                  progress=lambda *a, **k: None)
    with pytest.raises(ScenarioError, match="999"):
        run_study("cct", {"case": "kundur", "fault": ["999:5-6"], "controller": ["PSS"]}, tmp_path,
                  progress=lambda *a, **k: None)


def test_cct_study_cli_takes_case_and_any_fault(tmp_path):
    r = lyapgrid("study", "cct", "--case", "kundur", "--fault", "6:5-6", "--controller", "LYPF2", "--tol-ms", "100",
                 "--no-wtk", "--json", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    res = res.get("result", res)
    assert res["cct_ms"] is not None and res["cct_ms"] > 50 and res["case"] == "kundur"
    r = lyapgrid("study", "cct", "--fault", "12", "--controller", "PSS", "--out", tmp_path, timeout=120)
    assert r.returncode != 0 and "buses 47, 54, 60" in r.stderr and "Traceback" not in r.stderr


def test_modes_study_on_another_case(tmp_path):
    """``study modes --case kundur``: Kundur's one inter-area mode in every table, tracked from the open
    loop to LYPF2, named by Kundur's own areas; no paper rows; the PSS caveat (no PSS records)."""
    from lyapgrid.report import run_study
    from tests.test_report import tables
    out = run_study("modes", {"case": "kundur", "controller": ["AVR", "LYPF2"]}, tmp_path,
                    progress=lambda *a, **k: None)
    res, text = out["result"], out["text"]
    assert (res["case"], res["machines"], res["areas_from"]) == ("kundur", 4, "the case's area records")
    avr = res["tm_constant"]["AVR"]["table"]
    assert len(avr) == 1 and 0.6 < avr[0]["freq_hz"] < 0.8              # Kundur's inter-area mode
    tr = res["tracked"]["LYPF2"]
    assert len(tr["final"]) == 1 and tr["final"][0]["damping_pct"] > avr[0]["damping_pct"] + 5
    assert abs(tr["start"][0]["freq_hz"] - avr[0]["freq_hz"]) < 1e-6
    tabs = tables("\n" + text + "\n")
    assert len(tabs) == 4 and not any("paper" in " ".join(r) for _, rows in tabs for r in rows)
    assert "no paper rows" in text and len(out["figures"]) == 2


def test_modes_study_cli_on_a_case_without_areas(tmp_path):
    """The command line on a JSON case without areas: the coherent areas of the AVR loop name the modes."""
    g = load_case("kundur")
    f = tmp_path / "kundur_no_areas.json"
    f.write_text(json.dumps({**g.raw, "areas": {}, "name": "kundur_no_areas"}))
    r = lyapgrid("study", "modes", "--case", f, "--controller", "AVR", "--controller", "LYPF2", "--no-track",
                 "--json", "--out", tmp_path / "o")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    res = res.get("result", res)
    assert res["areas"] == {"C1": [1, 2], "C2": [3, 4]} and res["areas_coherent"] and res["case_source"] == str(f)
    assert len(res["tm_constant"]["LYPF2"]["table"]) == 1 and (tmp_path / "o" / "eigenvalues_LYPF2.png").exists()


def test_report_on_another_case(tmp_path):
    """``lyapgrid report --case kundur``: the case's section and mapping notes instead of the 68-bus
    choices, the paper's CCT conclusion asked of Kundur's first fault, no paper column in any table,
    ``study grid`` left out; re-rendered from report.json it is the same report."""
    from lyapgrid.report import rerender_report, write_report
    from lyapgrid.studies.case_events import default_faults
    from tests.test_report import tables
    laws = ["PSS", "LYP1", "LYP2", "LYPF1", "LYPF2"]
    summary = write_report(tmp_path, studies=["cct", "grid"], progress=lambda m: None, exciters=("st1a",),
                           opts_by_study={"cct": {"controller": laws, "tol_ms": 100.0, "no_wtk": True}},
                           case="kundur")
    first = default_faults(load_case("kundur"), 1)[0].label
    assert summary["case"] == "kundur" and list(summary["timing_s"]) == ["cct"]
    (claim, ok, ev), = [(v["claim"], v["reproduced"], v["evidence"]) for v in summary["verdicts"]]
    assert claim == f"CCT ordering LYP1 > LYPF2 > LYPF1 > PSS > LYP2 ({first})" and ok in (True, False)
    assert all(f"{c} " in ev for c in laws)
    text = (tmp_path / "README.md").read_text()
    assert text.startswith("# lyapgrid report: Lyapunov excitation control of case kundur (4 machines)")
    assert "do they hold on kundur?" in text and "EXDC2" in text and "TF v3.3" not in text
    tabs = tables(text)
    assert len(tabs) >= 3 and not any("paper" in h.lower() for _, rows in tabs for h in rows[0])
    rerender_report(tmp_path)
    assert (tmp_path / "README.md").read_text().split("\n")[0] == text.split("\n")[0]


def test_report_command_takes_case(tmp_path):
    r = lyapgrid("report", "--case", "kundur", "--studies", "compat", "--exciters", "st1a", "--controllers",
                 "LYP1,LYPF2", "--json", "--out", tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    (v,) = doc["verdicts"]
    assert v["reproduced"] is True and "LYP1 moved" in v["evidence"] and "LYPF2 kept" in v["evidence"]
    saved = json.loads((tmp_path / "report.json").read_text())
    assert saved["case"] == "kundur" and saved["results"]["compat"]["case"] == "kundur"


def test_simulate_and_scenarios_on_another_case(tmp_path):
    """``simulate --case kundur`` without a scenario runs the fault at its largest machine (and says so)
    instead of refusing the 68-bus fault54; ``--fault BUS:A-B`` names any fault; ``scenarios --case``
    says which shipped scenarios apply and lists the case's own faults and loads."""
    cli = lyapgrid
    r = cli("simulate", "--case", "kundur", "--duration", "1.5", "--json", "--out", str(tmp_path / "a"))
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["scenario"] == "fault5-line5-6" and "no --scenario on case kundur" in r.stderr
    r = cli("simulate", "--case", "kundur", "--fault", "9:8-9", "--fault-duration", "0.05", "--duration", "1.5",
            "--json", "--out", str(tmp_path / "b"))
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["scenario"] == "fault9-line8-9" and doc["in_synchronism"] and "no --scenario" not in r.stderr
    for bad, why in ((("--fault", "99:8-9"), "bus 99 does not exist"), (("--fault", "9:8-9", "--scenario", "none"),
                                                                        "not both"), (("--fault", "9-8"), "BUS:A-B")):
        r = cli("simulate", "--case", "kundur", *bad, "--out", str(tmp_path / "c"))
        assert r.returncode != 0 and why in r.stderr and "Traceback" not in r.stderr
    r = cli("scenarios", "--case", "kundur", "--json")
    doc = json.loads(r.stdout)
    applies = {d["name"]: d["applies"] for d in doc["scenarios"]}
    assert applies["tm-step"] and applies["none"] and not applies["fault54"] and not applies["load-step"]
    assert doc["case_faults"] == ["5:5-6", "6:5-6", "9:8-9"] and doc["case_loads"] == [8, 7]
    r = cli("scenarios", "--json")
    assert all(d["applies"] for d in json.loads(r.stdout)["scenarios"])


def test_default_faults_and_figures_prefer_the_machines_the_laws_act_on():
    """NPCC's two largest machines (G31, G36) are classical equivalents that no law controls: its default
    faults and figure machines are at its largest controllable machines instead (a fault at G31 would
    give every law the same CCT)."""
    from lyapgrid.studies.case_events import default_faults, largest_machines
    g = load_case("npcc")
    ctl = set(g.controllable)
    assert 31 not in ctl and 36 not in ctl
    shown = largest_machines(g, 3)
    assert shown == [18, 28, 7] and set(shown) <= ctl
    near = {int(g.gen_bus[i - 1]) for i in ctl}
    near |= {b["to"] if b["from"] in near else b["from"] for b in g.raw["branches"]
             if b["kind"] == "transformer" and (b["from"] in near or b["to"] in near)}
    faults = default_faults(g, 3)
    assert len(faults) == 3 and all(f.bus in near for f in faults)
    assert faults[0].bus == int(g.gen_bus[17])          # at G18, the largest controllable machine
