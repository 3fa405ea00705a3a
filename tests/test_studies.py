"""Metrics (paper eqs. 32-36) on hand-made runs, the CCT bisection, study and report commands."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from lyapgrid import metrics
from machine_models import SIXTH_STATES

N = 16


def synthetic_run(K=101, dt=0.1):
    """A run dict with every state at zero except what a test sets; t = 0..(K-1)dt."""
    t = np.arange(K) * dt
    names = [f"{s}_G{g:02d}" for s in SIXTH_STATES for g in range(1, N + 1)]
    return {"t": t, "X": np.zeros((K, len(names))), "state_names": names, "efd": np.ones((K, N)),
            "Vt": np.ones((K, N)), "H": np.full(N, 5.0)}


def col(run, state, g):
    return list(run["state_names"]).index(f"{state}_G{g:02d}")


def test_control_effort_is_sum_of_squared_efd_deviation_from_pre_step_value():
    r = synthetic_run()
    t = r["t"]
    r["efd"][t >= 5.0 - 1e-9, 3] += 0.2          # G4 Efd steps by 0.2 at t = 5 s
    ce = metrics.control_effort(r, t0=5.0, t1=10.0)
    n_samples = int(np.sum((t >= 5.0 - 1e-9) & (t <= 10.0 + 1e-9)))
    assert n_samples == 51
    assert ce == pytest.approx(n_samples * 0.04, rel=1e-12)


def test_state_deviation_coi_frame_removes_common_drift():
    r = synthetic_run()
    r["X"][:, [col(r, "omega", g) for g in range(1, N + 1)]] = 1e-3     # every machine drifts alike
    assert metrics.state_deviation(r, 5.0, 10.0, frame="coi") == pytest.approx(0.0, abs=1e-20)
    # the literal frame sees nothing either: the deviation is measured from the pre-step value
    assert metrics.state_deviation(r, 5.0, 10.0, frame="literal") == pytest.approx(0.0, abs=1e-20)
    r["X"][r["t"] >= 5.0 - 1e-9, col(r, "Eq", 2)] += 0.1
    assert metrics.state_deviation(r, 5.0, 10.0) == pytest.approx(51 * 0.01, rel=1e-12)
    with pytest.raises(ValueError, match="frame"):
        metrics.state_deviation(r, 5.0, 10.0, frame="xyz")


def test_transient_energy_is_total_variation_of_weighted_coi_slip_energy():
    r = synthetic_run()
    i1 = col(r, "omega", 1)
    r["X"][:, i1] = 1e-2 * np.sin(2 * np.pi * 0.5 * r["t"])
    M = 2.0 * r["H"]
    wc = r["X"][:, i1] * M[0] / M.sum()
    S = r["X"][:, [col(r, "omega", g) for g in range(1, N + 1)]] - wc[:, None]
    Wt = (S ** 2) @ M
    want = np.sum(np.abs(np.diff(Wt))) / M.sum()
    got = metrics.transient_energy(r, t_end=100.0)
    assert got["W_tk"] == pytest.approx(want, rel=1e-12)
    assert got["k_n"] == pytest.approx(1.0 / M.sum())


def test_voltage_regulation_percent_drop_from_pre_event_to_final_mean():
    r = synthetic_run(K=301)
    r["Vt"][r["t"] >= 2.0, 5] = 0.97               # G6 settles 3 % low after the event at 2 s
    vr = metrics.voltage_regulation(r, t_event=2.0, window=1.0, post=20.0)
    assert vr["VR"][5] == pytest.approx(3.0, rel=1e-9)
    assert vr["VR_max"] == pytest.approx(3.0, rel=1e-9)
    assert vr["VR_avg"] == pytest.approx(3.0 / N, rel=1e-9)


def test_synchronism_criterion_angle_and_residual_slip():
    r = synthetic_run()
    assert metrics.synchronism(r)["stable"]
    r["X"][-1, col(r, "delta", 3)] = math.radians(200.0)
    s = metrics.synchronism(r)
    assert not s["stable"] and s["max_angle_from_coi_deg"] > 180.0
    r = synthetic_run()
    r["X"][-1, col(r, "omega", 3)] = 5e-3
    assert not metrics.synchronism(r)["stable"]
    r["X"][-1, col(r, "omega", 3)] = np.nan
    assert not metrics.synchronism(r)["stable"]


def test_cct_bisection_brackets_the_stability_boundary():
    """Bisection to 1 ms: stable at the lower bracket end, unstable at the upper, 1 ms apart."""
    from lyapgrid.studies.cct import bisect_cct, is_stable
    res = bisect_cct(54, "PSS", tol_ms=1.0)
    lo, hi = res["bracket_ms"]
    assert 0 < hi - lo <= 1.0 + 1e-9
    assert res["cct_ms"] == pytest.approx(lo, abs=0.051)
    assert is_stable(54, "PSS", lo / 1000.0)
    assert not is_stable(54, "PSS", hi / 1000.0)


def lyapgrid(*args, check=True):
    p = subprocess.run([sys.executable, "-m", "lyapgrid", *args], capture_output=True, text=True, timeout=600)
    if check:
        assert p.returncode == 0, p.stderr[-2000:]
    return p


def test_study_cct_json_gives_cct_ms():
    p = lyapgrid("study", "cct", "--fault", "54", "--controller", "PSS", "--no-wtk", "--json")
    d = json.loads(p.stdout)
    assert d["cct_ms"] == d["cct"]["54"]["PSS"]["cct_ms"] and d["cct_ms"] > 100


def test_unknown_study_is_a_one_line_error():
    p = lyapgrid("study", "nonsense", check=False)
    assert p.returncode != 0
    err = p.stderr.strip().splitlines()
    assert err and "nonsense" in p.stderr and "Traceback" not in p.stderr


def test_report_writes_tables_beside_the_paper_and_figures(tmp_path):
    from tests.test_report import tables
    out = tmp_path / "rep"
    p = lyapgrid("report", "--out", str(out), "--studies", "compat", "dse", "--json")
    d = json.loads(p.stdout)
    text = (out / "README.md").read_text()
    assert "Table VII" in text and "paper 1%" in text and "Modelling choices" in text
    assert (out / "dse_speed_G13.png").stat().st_size > 1000 and (out / "compat_frequency.png").stat().st_size > 1000
    # every table both ways: the IEEE 421.5 ceilings (default) and the paper's ideal exciter
    assert set(d["timing_s"]) == {"compat", "dse", "compat (ideal)", "dse (ideal)"}
    saved = json.loads((out / "report.json").read_text())
    assert saved["results"]["dse"] and saved["figures"]["compat"] == ["compat_frequency.png"]
    assert saved["results_ideal"]["dse"] and saved["figures_ideal"]["compat"] == ["ideal/compat_frequency.png"]
    assert (out / "ideal" / "compat_frequency.png").stat().st_size > 1000
    assert "### with the IEEE 421.5 ceilings (default)" in text and "### with the paper's ideal exciter" in text
    # every table the report writes parses with one cell count per row; compat and its conclusion agree
    ts = tables(text)
    compat = next(rows for _, rows in ts if rows[0][0] == "law" and rows[0][1] == "final COI f (Hz)")
    by = {r[0]: r for r in compat[2:]}
    assert by["LYP1"][-1] == "yes" and by["LYPF1"][-1] == "no" and by["LYP1"][1].startswith("60.0000")
    concl = next(rows for _, rows in ts if rows[0][0] == "conclusion")
    assert concl[0] == ["conclusion", "holds with real ceilings", "reproduced with the ideal exciter", "our evidence"]
    assert len(concl) == 3 and concl[2][1] == "yes" and concl[2][2] == "yes" and "LYP1 moved" in concl[2][3]
    assert "docs/reconstruction_notes.md" in text and "../shared" not in text
