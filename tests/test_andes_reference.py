"""Our plant against a reference that does not come from our code: ANDES on the same data file.

The stored files in tests/reference/andes/ were made by ``tests/reference/andes/make_reference.py``
(ANDES 2.0.0: GENROU with x''q = x''d and no saturation, i.e. Model 2.2; constant-impedance loads;
no governor, no PSS; either no exciter (constant Efd) or SEXS set up as our ST1A without limits).
This test never imports ANDES: it reads the files and runs OUR plant with the same settings.

What it holds (tolerances are 10-20 times what the correct plant shows, and 25-400 times below what a
wrong damper time constant gives; measured numbers in tests/reference/andes/README.md):

* the power flow (bus voltages) to 3e-5 pu;
* the 15 electromechanical modes, with an AVR and with constant Efd, to 1e-4 1/s each;
* the whole spectrum, one-to-one, to 1e-4 relative (the only modes left over are the structural ones:
  ANDES's 16 SEXS lead-lag states at -1/TB, our 16 transducer states at -1/TR under constant Efd);
* the bus-54 fault trajectory (1 s, cleared at 1.18 s by opening line 53-54), 10 s, AVR: rotor-angle
  excursions to 1e-3 rad within 5 s and 5e-3 rad within 10 s, speeds to 3e-5 pu;
* and that each of these checks FAILS for a plant whose d-axis damper winding uses T''q0 where T''d0
  belongs (``test_damper_time_constant_swap_is_caught``), the mistake that no other simulator or modal
  test notices.
"""
from __future__ import annotations

import csv
import json
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from grid_sim_node.data import load_grid
from grid_sim_node.modal import analyze
from grid_sim_node.plant import PlantConfig, exciter_params
from grid_sim_node.powerflow import solve_power_flow
from grid_sim_node.scenario import load_scenario
from grid_sim_node.simulation import Simulation
from lyapgrid.linearize import plant_jacobian, reduce_frozen

REF = Path(__file__).parent / "reference" / "andes"
META = json.loads((REF / "meta.json").read_text())
# The ANDES cases: ideal ST1A (= SEXS with TA = TB, TE = TR, K = KA, no limits) or constant Efd; no governor.
CONFIG = PlantConfig(exciter=exciter_params("ideal"), governors=False)
# ANDES's Newton only converges with a reactive fault shunt (make_reference.py): apply the same one.
Y_FAULT = 1.0 / (1j * META["fault"]["xf_pu"])

# Tolerances; measured (tests/reference/andes/README.md) for the correct plant / with T''q0 in the d damper:
PF_TOL = 3e-5          # pu, bus voltage phasors                               3.2e-6
EM_TOL = 1e-4          # 1/s, each electromechanical eigenvalue                4.7e-6 / 3.8e-2
SPECTRUM_TOL = 1e-4    # |d lambda| / max(1, |lambda|), every eigenvalue       6.2e-6 / 0.64
ANGLE_TOL_5S = 1e-3    # rad, rotor-angle excursion delta(t) - delta(0), 0-5 s 4.9e-5 / 2.6e-2
ANGLE_TOL_10S = 5e-3   # rad, the same over 0-10 s (unstable local modes with   3.3e-4 / 0.26
                       # the AVR alone grow every difference about 7x from 5 to 10 s)
SPEED_TOL = 3e-5       # pu, rotor speed deviation, 0-10 s                     1.7e-6 / 4.0e-3
F_MIN = 0.1            # Hz, lowest swing-mode frequency counted
EM_SHARE = 0.4         # the electromechanical criterion of grid_sim_node.modal (delta/omega participation)


def _read(name):
    with (REF / name).open() as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


@lru_cache(maxsize=None)
def andes_eigs(case):
    _, a = _read(f"eig_{case}.csv")
    return a[:, 0] + 1j * a[:, 1], a[:, 4]


def damper_swapped(grid):
    """The grid with T''d0 := T''q0 on every machine.  T''d0 enters only the d-axis damper equation
    (Td20 dpsi1d/dt = E'q + (x'd - xl) Id - psi1d; not the initialization), so this is exactly the plant
    with T''q0 written where T''d0 belongs."""
    p = grid.machine_stack
    assert not np.allclose(p.Td20, p.Tq20)
    return replace(grid, machine_stack=replace(p, Td20=p.Tq20),
                   machines=tuple(replace(m, Td20=m.Tq20) for m in grid.machines))


def our_modes(const_efd: bool, grid):
    """Continuous plant Jacobian (network eliminated) at the power-flow equilibrium."""
    sim = Simulation(load_scenario("none"), config=CONFIG, tve_pct=0.0, grid=grid)
    pl = sim.plant
    if const_efd:
        pl.set_excitation(efd_direct=np.ones(pl.n, dtype=bool), efd_cmd=pl.Efd0)
    A = plant_jacobian(pl)
    Ar, names, _ = reduce_frozen(A, pl.state_names, unit_row_is=0.0)
    return analyze(Ar, names, inertia=2.0 * pl.p.H, em_share=EM_SHARE)


def our_fault(grid):
    """The shipped bus-54 fault scenario with ANDES's fault shunt; rotor angles and speeds (16 machines)."""
    sim = Simulation(load_scenario("fault54"), config=CONFIG, tve_pct=0.0, grid=grid, stop_on_loss_of_sync=False)
    on = [e for e in sim.events if e.label.startswith("fault on")]
    assert len(on) == 1 and on[0].time == META["fault"]["on_s"]
    on[0].apply = lambda s: s.plant.set_topology(s.plant.topology.with_fault(META["fault"]["bus"], Y_FAULT))
    tr = sim.run(META["tds"]["t_end_s"]).arrays()
    X = tr["X"].reshape(len(tr["t"]), len(sim.plant.state_rows), sim.plant.n)
    return tr["t"], X[:, sim.plant.row["delta"]], X[:, sim.plant.row["omega"]]


def em_mode_error(res, case):
    """Largest distance from one of our electromechanical modes to its partner among ANDES's
    electromechanical modes (one-to-one), and the two counts.  Electromechanical on both sides: rotor
    angles and speeds carry >= 40 % of the participation, oscillating at >= 0.1 Hz (which leaves out the
    numerical splits of the double zero and of the near-real pair at -0.1 1/s under constant Efd)."""
    lam_a, share = andes_eigs(case)
    a = lam_a[(share >= EM_SHARE) & (lam_a.imag >= 2 * np.pi * F_MIN)]
    o = np.array([m.eigenvalue for m in res.modes if m.electromechanical and m.freq_hz >= F_MIN])
    C = np.abs(o[:, None] - a[None, :])
    i, j = linear_sum_assignment(C)
    return float(C[i, j].max()), len(o), len(a)


def spectrum_error(res, case):
    """One-to-one match of every eigenvalue away from the origin (the angle reference and, without governors
    and damping, the uniform-speed mode are a double zero; its numerical split is meaningless).  Returns the
    largest relative error and the eigenvalues each side has left over."""
    lam_a, _ = andes_eigs(case)
    o = res.eigenvalues[np.abs(res.eigenvalues) > 1e-3]
    a = lam_a[np.abs(lam_a) > 1e-3]
    C = np.abs(o[:, None] - a[None, :])
    i, j = linear_sum_assignment(C)
    rel = C[i, j] / np.maximum(1.0, np.abs(o[i]))
    left_o = np.delete(o, i)
    left_a = np.delete(a, j)
    return float(rel.max()), left_o, left_a


def fault_errors(t, d, w):
    """Largest rotor-angle excursion difference over 0-5 s and 0-10 s, largest speed difference, and
    ANDES's largest angle excursion (the size of the disturbance)."""
    h, a = _read("fault54_avr.csv")
    assert h[1] == "delta_G01" and h[17] == "omega_G01"
    assert np.allclose(a[:, 0], t, atol=1e-9), "time grids differ"
    da, wa = a[:, 1:17], a[:, 17:33]
    ang = np.abs((d - d[0]) - (da - da[0])).max(axis=1)
    spd = np.abs(w - wa).max()
    return float(ang[t <= 5.0 + 1e-9].max()), float(ang.max()), float(spd), float(np.abs(da - da[0]).max())


@pytest.fixture(scope="module")
def grid():
    return load_grid()


def test_reference_files_describe_their_settings():
    assert META["andes_version"].startswith("2.")
    assert META["fault"]["bus"] == 54 and META["fault"]["cleared_s"] == pytest.approx(1.18)
    sc = load_scenario("fault54")
    assert (sc.fault["bus"], sc.fault["start"], sc.fault["start"] + sc.fault["duration"], sc.fault["open_line"]) == \
        (54, META["fault"]["on_s"], pytest.approx(META["fault"]["cleared_s"]), [53, 54])


def test_power_flow_matches_andes(grid):
    _, a = _read("pf.csv")
    pf = solve_power_flow(grid)
    assert list(a[:, 0].astype(int)) == list(grid.bus_numbers)
    assert np.abs(pf.V - a[:, 1] * np.exp(1j * a[:, 2])).max() < PF_TOL


@pytest.mark.parametrize("case", ["avr", "const_efd"])
def test_electromechanical_modes_match_andes(grid, case):
    res = our_modes(case == "const_efd", grid)
    err, n_ours, n_andes = em_mode_error(res, case)
    assert n_ours == n_andes == grid.n_gen - 1          # 16 machines: 15 swing modes, one-to-one
    assert err < EM_TOL, f"{case}: an electromechanical mode is {err:.2e} 1/s from ANDES's"


@pytest.mark.parametrize("case,extra_ours,extra_andes", [("avr", None, -1.0 / META["sexs_tb_s"]),
                                                          ("const_efd", -1.0 / CONFIG.exciter.TR, None)])
def test_whole_spectrum_matches_andes(grid, case, extra_ours, extra_andes):
    res = our_modes(case == "const_efd", grid)
    rel, left_o, left_a = spectrum_error(res, case)
    assert rel < SPECTRUM_TOL, f"{case}: an eigenvalue differs from ANDES's by {rel:.2e} (relative)"
    # what is left over is structural: 16 decoupled first-order states on one side only
    for left, extra in ((left_o, extra_ours), (left_a, extra_andes)):
        if extra is None:
            assert left.size == 0
        else:
            assert left.size == grid.n_gen and np.allclose(left, extra, rtol=1e-6, atol=1e-6)


def test_fault54_trajectory_matches_andes(grid):
    ang5, ang10, spd, swing = fault_errors(*our_fault(grid))
    assert swing > 1.0                                   # a real disturbance: rotor angles move by radians
    assert ang5 < ANGLE_TOL_5S, f"rotor angle differs from ANDES by {ang5:.2e} rad within 5 s"
    assert ang10 < ANGLE_TOL_10S, f"rotor angle differs from ANDES by {ang10:.2e} rad within 10 s"
    assert spd < SPEED_TOL, f"rotor speed differs from ANDES by {spd:.2e} pu"


def test_damper_time_constant_swap_is_caught(grid):
    bad = damper_swapped(grid)
    for case in ("avr", "const_efd"):
        res = our_modes(case == "const_efd", bad)
        err, _, _ = em_mode_error(res, case)
        rel, _, _ = spectrum_error(res, case)
        assert err > 10 * EM_TOL, f"{case}: swapped damper constant not seen by the EM modes ({err:.2e})"
        assert rel > 10 * SPECTRUM_TOL
    ang5, ang10, spd, _ = fault_errors(*our_fault(bad))
    assert ang5 > 10 * ANGLE_TOL_5S and ang10 > 10 * ANGLE_TOL_10S and spd > 10 * SPEED_TOL


def test_andes_is_not_imported():
    """The comparison reads stored files only: CI has no ANDES."""
    import sys
    assert not any(m == "andes" or m.startswith("andes.") for m in sys.modules)
