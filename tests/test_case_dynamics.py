"""The plant on imported cases (issue 12) against ANDES on the same PSS/E files: Kundur (4 machines) and
WECC (29 machines).

The stored files in tests/reference/andes_cases/ were made by ``make_dynamic_reference.py`` there (ANDES
2.0.0 reads the shipped raw file and the dyr's GENROU records with its own parser; saturation off, no
exciter, governor or PSS, constant-impedance loads).  This test never imports ANDES: it runs OUR plant on
``load_case(name)`` with the same simplifications (Efd and Tm held at their equilibrium values) and holds

* every electromechanical mode (rotor angles and speeds >= 40 % of the participation, >= 0.1 Hz),
  one-to-one, to 1e-3 Hz and 0.1 percentage point of damping (issue 12 asks 0.01 Hz and 1 point; measured
  2.4e-7 Hz / 2.2e-6 points on Kundur, 1.1e-6 Hz / 7.9e-5 points on WECC);
* the whole spectrum away from the origin, one-to-one, to 1e-3 relative (measured 6.6e-7 and 2.6e-5); what
  is left over on our side is one transducer state per machine at -1/TR, which a constant Efd leaves
  decoupled (ANDES has no exciter states at all);
* a three-phase bus fault (Kundur bus 7, WECC bus 2; 1.0-1.1 s through the reference's reactance, cleared
  by removing it) over 3 s: rotor-angle excursions to 1e-3 rad (issue 12 asks 1e-2; measured 5.4e-6 and
  2.4e-5 rad), speeds to 1e-5 pu.
"""
from __future__ import annotations

import csv
import json
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from grid_sim_node.data import load_case
from grid_sim_node.modal import analyze
from grid_sim_node.plant import PlantConfig, exciter_params
from grid_sim_node.scenario import Scenario
from grid_sim_node.simulation import Simulation
from lyapgrid.linearize import plant_jacobian, reduce_frozen

REF = Path(__file__).parent / "reference" / "andes_cases"
META = json.loads((REF / "dynamic_meta.json").read_text())
CONFIG = PlantConfig(exciter=exciter_params("ideal"), governors=False)
CASES = ("kundur", "wecc")
EM_SHARE, F_MIN = 0.4, 0.1
FREQ_TOL_HZ, DAMPING_TOL_PP, SPECTRUM_TOL = 1e-3, 0.1, 1e-3
ANGLE_TOL, SPEED_TOL = 1e-3, 1e-5


def _read(name):
    with (REF / name).open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def _const_efd(sim):
    pl = sim.plant
    pl.set_excitation(efd_direct=np.ones(pl.n, dtype=bool), efd_cmd=pl.Efd0)
    return pl


@lru_cache(maxsize=None)
def our_modes(case):
    grid = load_case(case)
    pl = _const_efd(Simulation(Scenario("none"), config=CONFIG, tve_pct=0.0, grid=grid))
    Ar, names, _ = reduce_frozen(plant_jacobian(pl), pl.state_names, unit_row_is=0.0)
    return analyze(Ar, names, inertia=2.0 * pl.p.H, em_share=EM_SHARE, areas={"all": tuple(range(1, pl.n + 1))}), pl


def _match(a, b):
    C = np.abs(a[:, None] - b[None, :])
    i, j = linear_sum_assignment(C)
    return i, j


def test_reference_describes_its_settings():
    assert META["andes_version"].startswith("2.")
    assert set(META["cases"]) == set(CASES)
    for case in CASES:
        assert META["cases"][case]["machines"] == load_case(case).n_gen


@pytest.mark.parametrize("case", CASES)
def test_electromechanical_modes_match_andes(case):
    res, pl = our_modes(case)
    _, a = _read(f"{case}_eig.csv")
    lam, share = a[:, 0] + 1j * a[:, 1], a[:, 4]
    theirs = lam[(share >= EM_SHARE) & (lam.imag >= 2 * np.pi * F_MIN)]
    ours = np.array([m.eigenvalue for m in res.modes if m.electromechanical and m.freq_hz >= F_MIN])
    assert len(ours) == len(theirs) == pl.n - 1            # n machines: n - 1 swing modes
    i, j = _match(ours, theirs)
    o, t = ours[i], theirs[j]
    df = np.abs(o.imag - t.imag) / (2 * np.pi)
    dz = np.abs(-o.real / np.abs(o) - (-t.real / np.abs(t))) * 100
    assert df.max() < FREQ_TOL_HZ, f"{case}: a swing mode's frequency differs by {df.max():.2e} Hz"
    assert dz.max() < DAMPING_TOL_PP, f"{case}: a swing mode's damping differs by {dz.max():.2e} points"


@pytest.mark.parametrize("case", CASES)
def test_whole_spectrum_matches_andes(case):
    res, pl = our_modes(case)
    _, a = _read(f"{case}_eig.csv")
    lam = a[:, 0] + 1j * a[:, 1]
    o, t = res.eigenvalues[np.abs(res.eigenvalues) > 1e-3], lam[np.abs(lam) > 1e-3]
    i, j = _match(o, t)
    rel = np.abs(o[i] - t[j]) / np.maximum(1.0, np.abs(o[i]))
    assert rel.max() < SPECTRUM_TOL, f"{case}: an eigenvalue differs from ANDES's by {rel.max():.2e} (relative)"
    assert len(np.delete(t, j)) == 0
    left = np.delete(o, i)                                   # the decoupled transducers, one per machine
    assert len(left) == pl.n and np.allclose(left, -1.0 / CONFIG.exciter.TR, rtol=1e-6)


@pytest.mark.parametrize("case", CASES)
def test_bus_fault_trajectory_matches_andes(case):
    f = META["fault"][case]
    grid = load_case(case)
    sc = Scenario("andes-fault", fault={"bus": f["bus"], "start": f["on_s"], "duration": f["cleared_s"] - f["on_s"]})
    sim = Simulation(sc, config=CONFIG, tve_pct=0.0, grid=grid, stop_on_loss_of_sync=False)
    pl = _const_efd(sim)
    on = [e for e in sim.events if e.label.startswith("fault on")]
    assert len(on) == 1 and on[0].time == f["on_s"]
    y = 1.0 / (1j * f["xf_pu"])                              # the reference's fault shunt
    on[0].apply = lambda s: s.plant.set_topology(s.plant.topology.with_fault(f["bus"], y))
    tr = sim.run(META["tds"]["t_end_s"]).arrays()
    X = tr["X"].reshape(len(tr["t"]), len(pl.state_rows), pl.n)
    d, w = X[:, pl.row["delta"]], X[:, pl.row["omega"]]
    h, a = _read(f"{case}_fault.csv")
    n = pl.n
    assert h[1:1 + n] == [f"delta_bus{b}" for b in grid.gen_bus]
    assert np.allclose(a[:, 0], tr["t"], atol=1e-9)
    da, wa = a[:, 1:1 + n], a[:, 1 + n:1 + 2 * n]
    swing = np.abs(da - da[0]).max()
    assert swing > 0.1                                       # a real disturbance
    ang = np.abs((d - d[0]) - (da - da[0])).max()
    assert ang < ANGLE_TOL, f"{case}: a rotor angle differs from ANDES's by {ang:.2e} rad"
    assert np.abs(w - wa).max() < SPEED_TOL
