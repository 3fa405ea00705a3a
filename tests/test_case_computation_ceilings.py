"""``study computation`` and ``study ceilings`` with ``--case``: the same studies on another grid (Kundur's
4 machines here), without the paper's 68-bus columns, and a bad case name as a one-line error."""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from grid_sim_node.data import load_case
from lyapgrid.errors import UserError
from lyapgrid.studies import ceilings, computation
from lyapgrid.studies.case_events import Fault, default_faults
from tests.test_report import tables

REPO = Path(__file__).resolve().parent.parent
QUIET = dict(progress=lambda *a, **k: None)


def test_computation_study_on_kundur(tmp_path):
    """The laws are timed on the 4 machines of Kundur's case (its first default fault recorded); the flop
    counts are per machine (the 68-bus table's); the table has no paper column."""
    from lyapgrid.report import run_study
    out = run_study("computation", {"case": "kundur", "controller": ["LYP1", "LYPF2"], "frames": 20, "repeat": 1,
                                    "sim_seconds": 0.5}, tmp_path, **QUIET)
    res, text = out["result"], out["text"]
    assert (res["case"], res["machines"], res["machines_timed"], res["frames"]) == ("kundur", 4, 4, 20)
    assert res["inputs_fault"] == default_faults(load_case("kundur"), 1)[0].label
    for law in ("LYP1", "LYPF2"):
        v = res["laws"][law]
        assert math.isfinite(v["us_per_step"]) and v["us_per_step"] > 0
        assert math.isfinite(v["s_per_sim_s"]) and v["s_per_sim_s"] > 0
        assert v["us_per_frame"] == pytest.approx(4 * v["us_per_step"])
        assert v["us_per_frame_16"] == pytest.approx(16 * v["us_per_step"])      # kept for scripts
        assert v["flops_per_step"] == computation.flop_count(law)["flops_per_step"]   # as on ieee68
        assert v["special_calls"] == computation.flop_count(law)["special"]
        assert not any(k.startswith("paper") for k in v)
    (_, rows), = tables(text)
    assert rows[0][0] == "law" and not any("paper" in h for h in rows[0])
    assert [r[0] for r in rows[2:]] == ["LYP1", "LYPF2"]
    assert "x 4 machines" in text and "x 16 machines" not in text and "case kundur (4 machines" in text
    assert json.loads((tmp_path / "computation.json").read_text())["machines_timed"] == 4


def test_record_inputs_default_is_the_68_bus_fault():
    """Without a grid (the benchmarks' call) the inputs are the 16 machines' of the bus-54 fault run."""
    ctxs, rec = computation.record_inputs(3)
    assert len(ctxs) == 16 and len(rec) == 3 and all(len(r) == 16 for r in rec)
    assert computation.fault_of(None) == ("fault54", "bus 54, line 53-54")
    ctxs, rec = computation.record_inputs(2, grid=load_case("kundur"))
    assert [c.gen for c in ctxs] == [1, 2, 3, 4] and all(len(r) == 4 for r in rec)


def test_ceilings_study_on_kundur(tmp_path):
    """The bisections use Kundur's first default fault; tau is against the paper's 68-bus ordering (ranks
    only); no paper row; the verdict is about kundur."""
    from lyapgrid.report import run_study
    laws = ["PSS", "LYPF2", "LYPF1"]
    out = run_study("ceilings", {"case": "kundur", "exciters": "ideal,st1a", "governors": "on", "tol_ms": 100,
                                 "controller": laws}, tmp_path, **QUIET)
    res, text = out["result"], out["text"]
    grid = load_case("kundur")
    assert (res["case"], res["machines"]) == ("kundur", 4)
    m = re.fullmatch(r"bus (\d+), line (\d+)-(\d+)", res["fault"])
    assert m and int(m[1]) in {int(b) for b in grid.bus_numbers} and int(m[1]) in (int(m[2]), int(m[3]))
    assert res["fault"] == default_faults(grid, 1)[0].label
    assert "paper" not in res and res["paper_order"] == list(ceilings.PAPER_ORDER)
    assert [(c["exciter"], c["governors"]) for c in res["combos"]] == [("ideal", True), ("st1a", True)]
    for c in res["combos"]:
        assert set(c["cct"]) == set(laws)
        for v in c["cct"].values():
            lo, hi = v["bracket_ms"]
            if v["cct_ms"] is not None:                            # bracketed to the tolerance
                assert lo == v["cct_ms"] and 0 < hi - lo <= 100 + 1e-6
            else:                                                  # censored at a bound of the search
                assert v["note"].startswith(("stable up to", "unstable already"))
        assert sorted(c["order"]) == sorted(laws)
        vals = [ceilings.ranked_value(c["cct"][x]) for x in c["order"]]
        assert vals == sorted(vals, reverse=True)
        assert c["kendall_tau"] is None or -1.0 <= c["kendall_tau"] <= 1.0
    assert any(c["kendall_tau"] is not None for c in res["combos"])
    (_, rows), = tables(text)
    assert rows[0][-1] == "tau vs paper's 68-bus ordering" and len(rows) == 2 + 2
    assert not any(r[0].startswith("paper") for r in rows)
    assert "paper's 68-bus ordering" in text and "kundur" in text.splitlines()[0]
    assert res["verdict"].startswith("On kundur (fault at ") and "Verdict: On kundur" in text
    assert "68-bus ordering" in res["verdict"]


def test_ceilings_fault_option():
    """``--fault BUS:A-B`` picks the fault on another case (checked against it); on ieee68 it is refused (the
    study is the paper's bus 54 there)."""
    kundur, ieee68 = load_case("kundur"), load_case("ieee68")
    f, label = ceilings.study_fault({"fault": "6:6-7"}, kundur)
    assert f == Fault(6, (6, 7)) and label == "bus 6, line 6-7"
    assert ceilings.study_fault({}, kundur)[0] == default_faults(kundur, 1)[0]
    assert ceilings.study_fault({}, ieee68) == (54, "bus 54, line 53-54")
    with pytest.raises(UserError, match="--fault is for another case"):
        ceilings.study_fault({"fault": "6:6-7"}, ieee68)
    with pytest.raises(Exception, match="bus 99 does not exist"):
        ceilings.study_fault({"fault": "99:99-6"}, kundur)


def test_computation_cli_on_kundur(tmp_path):
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "study", "computation", "--case", "kundur",
                        "--controller", "LYPF2", "--frames", "20", "--repeat", "1", "--sim-seconds", "0.5",
                        "--json", "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    d = json.loads(r.stdout)
    assert (d["case"], d["machines"], d["machines_timed"], d["order"]) == ("kundur", 4, 4, ["LYPF2"])
    v = d["laws"]["LYPF2"]
    assert v["us_per_step"] > 0 and v["s_per_sim_s"] > 0 and v["us_per_frame"] == pytest.approx(4 * v["us_per_step"])
    assert "paper_s_per_sim_s" not in v and (tmp_path / "computation.md").exists()


@pytest.mark.parametrize("study", ["computation", "ceilings"])
def test_unknown_case_is_a_one_line_error(tmp_path, study):
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "study", study, "--case", "nosuchgrid", "--out",
                        str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    assert "nosuchgrid" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
