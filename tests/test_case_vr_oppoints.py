"""``study vr`` and ``study oppoints`` on another case (``--case``): the events and operating points come
from lyapgrid/studies/case_events.py, the tables have no paper column there, and the 68-bus system keeps
the paper's events, labels and columns.  The runs go in this process (LYAPGRID_WORKERS=1): a few short
Kundur runs, no cluster to start."""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from grid_sim_node.data import load_case
from lyapgrid.studies import case_events, oppoints, vr
from tests.test_report import SNAPSHOT, tables

REPO = Path(__file__).resolve().parent.parent
QUIET = dict(progress=lambda *a, **k: None)


@pytest.fixture
def one_worker(monkeypatch):
    monkeypatch.setenv("LYAPGRID_WORKERS", "1")


@pytest.fixture(scope="module")
def kundur():
    return load_case("kundur")


def _expected_vr_events(grid):
    f1, f2 = case_events.default_faults(grid, 2)
    b1, b2 = case_events.largest_loads(grid, 2)
    return [f"I fault {f1.label}", f"II fault {f2.label}", f"III load +10 % {b1}, +7 % {b2}"]


def _headers(text):
    return [rows[0] for _, rows in tables("\n" + text)]


def test_vr_on_kundur_uses_its_buses_and_has_no_paper_column(tmp_path, one_worker, kundur):
    from lyapgrid.report import run_study
    out = run_study("vr", {"case": "kundur", "controller": ["PSS", "LYPF2"], "fault_duration": 0.05}, tmp_path, **QUIET)
    res, text = out["result"], out["text"]
    events = _expected_vr_events(kundur)
    assert events == ["I fault bus 5, line 5-6", "II fault bus 6, line 5-6", "III load +10 % 8, +7 % 7"]
    assert (res["case"], res["machines"], res["events"]) == ("kundur", 4, events)
    assert res["machines_shown"] == case_events.largest_machines(kundur, 3)
    for ev in events:
        assert set(res["vr"][ev]) == {"PSS", "LYPF2"}
        for v in res["vr"][ev].values():
            assert v["in_synchronism"] is True
            assert math.isfinite(v["VR_avg"]) and math.isfinite(v["VR_max"]) and v["VR_max"] >= abs(v["VR_avg"]) * 0.999
    (head,) = _headers(text)
    assert head == ["event", "controller", "VR_avg (%)", "VR_max (%)", "stable"]
    assert "Paper: LYP2" not in text and "68-bus system's" in text
    fig = Path(out["figures"][0])
    assert fig.name == "vr_voltages.png" and fig.stat().st_size > 1000


def test_oppoints_on_kundur_three_points_finite_costs_no_paper_column(tmp_path, one_worker, kundur):
    from lyapgrid.report import run_study
    out = run_study("oppoints", {"case": "kundur", "controller": ["PSS", "LYPF2"], "states": "true"}, tmp_path, **QUIET)
    res, text = out["result"], out["text"]
    b1, b2 = case_events.largest_loads(kundur, 2)
    cases = ["I base", f"II +50 MW bus {b1}", f"III +70 MW bus {b2}"]
    assert (res["case"], res["machines"], res["cases"], res["laws"]) == ("kundur", 4, cases, ["PSS", "LYPF2"])
    for lab in cases:
        for law in res["laws"]:
            c = res["cost"][lab][law]
            assert c["in_synchronism"] and math.isfinite(c["total"]) and c["total"] > 0
            assert math.isfinite(res["change_pct"][lab][law])
        assert res["change_pct"]["I base"] == {"PSS": 0.0, "LYPF2": 0.0}
    # the added load moves the operating point: the cost is not the base case's
    assert res["cost"][cases[1]]["LYPF2"]["total"] != res["cost"]["I base"]["LYPF2"]["total"]
    (head,) = _headers(text)
    assert "total paper" not in head and head[-1] == "change vs base (%)"
    assert "sum over the 4 machines" in text and "paper: at most" not in text


def test_vr_command_line_json_on_kundur(tmp_path, kundur):
    env = {**os.environ, "LYAPGRID_WORKERS": "1"}
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "study", "vr", "--case", "kundur", "--controller", "PSS",
                        "--fault-duration", "0.05", "--json", "--out", str(tmp_path)],
                       cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert (d["case"], d["machines"], d["laws"]) == ("kundur", 4, ["PSS"])
    assert d["events"] == _expected_vr_events(kundur)
    assert all(d["vr"][ev]["PSS"]["in_synchronism"] and math.isfinite(d["vr"][ev]["PSS"]["VR_avg"]) for ev in d["events"])
    assert "traj" not in d and Path(d["figures"][0]).exists()
    assert json.loads((tmp_path / "vr.json").read_text())["events"] == d["events"]


@pytest.mark.parametrize("name", ["vr", "oppoints"])
def test_unknown_case_is_one_line_error(tmp_path, name):
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "study", name, "--case", "nosuch-grid", "--out", str(tmp_path)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0 and "nosuch-grid" in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_events_on_the_paper_grid_and_on_small_cases(monkeypatch, kundur):
    """No runs: the 68-bus system keeps the paper's events; a case with fewer faults or loads runs what it has;
    one with none is a one-line UserError."""
    from lyapgrid.errors import UserError
    from lyapgrid.studies.cost import cost_specs
    g68 = load_case("ieee68")
    assert [(e[0], e[1], e[3]) for e in vr.study_events(g68)] == [(lab, sc, sc.startswith("fault")) for lab, sc, _ in vr.EVENTS]
    assert oppoints.case_points(g68) == list(oppoints.CASES) and vr.shown_machines(g68) == [1, 8, 13]
    # a Scenario object in cost_specs: its name in the tag
    _, sc = oppoints.case_points(kundur)[1]
    assert cost_specs(["PSS"], scenario=sc, case="kundur")[0].tag == "load8-50mw PSS TVE 0.1 kundur"
    one_fault = case_events.default_faults(kundur, 1)
    monkeypatch.setattr(case_events, "default_faults", lambda grid, count=2: one_fault)
    monkeypatch.setattr(case_events, "largest_loads", lambda grid, count=2: [8])
    assert [e[0] for e in vr.study_events(kundur)] == ["I fault bus 5, line 5-6", "III load +10 % 8"]
    assert [p[0] for p in oppoints.case_points(kundur)] == ["I base", "II +50 MW bus 8"]
    monkeypatch.setattr(case_events, "default_faults", lambda grid, count=2: [])
    monkeypatch.setattr(case_events, "largest_loads", lambda grid, count=2: [])
    with pytest.raises(UserError, match="case kundur has no bus fault"):
        vr.study_events(kundur)
    with pytest.raises(UserError, match="case kundur has no load"):
        oppoints.case_points(kundur)


def test_saved_68_bus_results_keep_the_paper_columns():
    """Results saved before --case have no "case" key: they are the 68-bus system's, with the paper's columns."""
    res = json.loads((SNAPSHOT / "report.json").read_text())["results"]
    assert "case" not in res["vr"] and "case" not in res["oppoints"]
    assert "VR_avg paper" in _headers(vr.render(res["vr"]))[0] and "Paper: LYP2" in vr.COMMENT(res["vr"])
    assert _headers(oppoints.render(res["oppoints"]))[0][-1] == "total paper"
    assert "paper: at most 3.3 %" in oppoints.COMMENT(res["oppoints"])
