"""The plant on imported cases (issue 12): against ANDES on the same PSS/E files (Kundur, 4 machines, and
WECC, 29), then the closed loop (local estimators and laws) and the commands on a case.

The stored files in tests/reference/andes_cases/ were made by ``make_dynamic_reference.py`` there (ANDES
2.0.0 reads the shipped raw file and the dyr's GENROU records with its own parser; saturation off, no
exciter, governor or PSS, constant-impedance loads).  This test never imports ANDES: it runs OUR plant on
``load_case(name)`` with the same simplifications (Efd and Tm held at their equilibrium values) and holds

* every electromechanical mode (rotor angles and speeds >= 40 % of the participation, >= 0.1 Hz),
  one-to-one, to 1e-3 Hz and 0.1 percentage point of damping (issue 12 asks 0.01 Hz and 1 point; measured
  2.4e-7 Hz / 2.2e-6 points on Kundur, 1.1e-6 Hz / 7.9e-5 points on WECC);
* the whole spectrum away from the origin, one-to-one, to 1e-3 relative (measured 6.6e-7 and 2.6e-5); what
  is left over on our side is one transducer state per machine at -1/TR (the case's own TR), which a
  constant Efd leaves decoupled (ANDES has no exciter states at all);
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
    assert len(left) == pl.n and np.allclose(np.sort(left.real), np.sort(-1.0 / pl.ex.TR), rtol=1e-6)
    assert np.abs(left.imag).max() < 1e-9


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


# ------------------------------------------------------------------------------ the closed loop on a case
def test_the_case_exciter_and_governor_data_reach_the_plant():
    """An imported case runs with its own exciters (docs/cases.md, the mapping), in the variant asked
    for, and its own governors; the 68-bus case keeps the G9 record and the typical TGOV1 on every machine."""
    from grid_sim_node.data import load_grid
    g = load_case("wecc")
    pl = Simulation(Scenario("none"), grid=g, tve_pct=0.0).plant
    assert np.array_equal(pl.ex.KA, np.broadcast_to(g.st1a.KA, (g.n_gen,)))
    assert np.array_equal(pl.ex.TA, np.broadcast_to(g.st1a.TA, (g.n_gen,)))
    assert 0 < np.count_nonzero(pl.ex.TA) < g.n_gen and "Va" in pl.state_rows     # lag on some machines only
    assert Simulation(Scenario("none"), config=CONFIG, grid=g).plant.ex.model == "ideal"
    for gen, gp in g.governors.items():                                              # and its governors
        assert (pl.gov.R[gen - 1], pl.gov.TSV[gen - 1], pl.gov.TCH[gen - 1]) == (gp.R, gp.TSV, gp.TCH)
    p68 = Simulation(Scenario("none"), grid=load_grid()).plant
    assert np.all(p68.ex.KA == 200.0) and "Va" not in p68.state_rows
    assert (p68.gov.TSV, p68.gov.TCH) == (0.2, 0.3)                                  # typical data [C5]


def test_mixed_regulator_lags_compiled_equals_the_reference():
    """Machines with and without the regulator lag in one plant: the compiled RHS against the numpy
    transcription at random off-equilibrium states, limits active and inactive."""
    g = load_case("wecc")
    for cfg in (PlantConfig(), CONFIG):
        pl = Simulation(Scenario("none"), config=cfg, grid=g, tve_pct=0.0).plant
        rng = np.random.default_rng(7)
        assert np.abs(pl.rhs(pl.X)).max() < 1e-11                                   # in equilibrium
        for _ in range(5):
            X = pl.X * (1 + 0.05 * rng.normal(size=pl.X.shape)) + 0.02 * rng.normal(size=pl.X.shape)
            a, b = pl.rhs(X), pl.rhs_reference(X)
            assert np.abs(a - b).max() <= 1e-10 * max(1.0, np.abs(b).max())


@pytest.mark.parametrize("law", ["PSS", "LYP2", "LYPF2"])
def test_closed_loop_with_estimators_on_wecc(law):
    """29 local UKFs and 29 laws on WECC's own data: a 50 ms fault at bus 2, in synchronism, settling."""
    from lyapgrid.closed_loop import ClosedLoop
    g = load_case("wecc")
    sim = Simulation(Scenario("f", fault={"bus": 2, "start": 0.5, "duration": 0.05}), grid=g)
    loop = ClosedLoop(sim, law, "estimated")
    assert len(loop.laws) == len(loop.ctx) == 29
    tr = sim.run(4.0, loop).arrays()
    assert sim.in_synchronism
    w = tr["X"][:, list(tr["state_names"]).index("omega_G01"):][:, :29]
    assert np.abs(w[-1]).max() < 2e-3 < np.abs(w).max() * 2e3             # a real swing that decays
    assert np.all(tr["efd"] <= tr["efd_hi"] + 1e-9) and np.all(tr["efd"] >= tr["efd_lo"] - 1e-9)


def test_simulate_and_modes_take_a_case(tmp_path):
    import subprocess
    import sys
    sc = tmp_path / "wecc-fault2.toml"
    sc.write_text('name = "wecc-fault2"\n[fault]\nbus = 2\nstart = 0.5\nduration = 0.05\n')
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "simulate", "--case", "wecc", "--scenario", str(sc),
                        "--controller", "LYPF2", "--duration", "1.5", "--no-plots", "--json", "--out",
                        str(tmp_path / "run")], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert (s["case"], s["machines"], s["in_synchronism"], s["efd_within_ceiling"]) == ("wecc", 29, True, True)
    bad = subprocess.run([sys.executable, "-m", "lyapgrid", "simulate", "--case", "kundur", "--scenario", "fault54",
                          "--duration", "1", "--no-plots", "--out", str(tmp_path / "bad")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode != 0 and "54" in bad.stderr and "Traceback" not in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    m = subprocess.run([sys.executable, "-m", "lyapgrid", "modes", "--case", "kundur", "--controller", "AVR", "--json",
                        "--no-plot", "--out", str(tmp_path / "modes")], capture_output=True, text=True, timeout=300)
    assert m.returncode == 0, m.stderr
    doc = json.loads(m.stdout)
    assert doc["case"] == "kundur" and doc["inter_area"]


def test_kundur_inter_area_mode_between_its_areas():
    """Kundur's two areas from its raw file name the inter-area mode: about 0.76 Hz, negatively damped by
    the high-gain static exciters alone (the textbook result), damped by LYPF2."""
    from lyapgrid.linearize import closed_loop_modes
    g = load_case("kundur")
    avr = closed_loop_modes("AVR", grid=g).inter_area_modes()
    assert len(avr) == 1
    m = avr[0]
    assert 0.7 < m.freq_hz < 0.8 and m.damping_pct < 0
    assert sorted(sum(m.group_areas, [])) == ["AREA1", "AREA2"]
    lypf2 = closed_loop_modes("LYPF2", grid=g).inter_area_modes()
    assert len(lypf2) == 1 and lypf2[0].damping_pct > 10


@pytest.mark.parametrize("case", ["kundur", "ieee14", "wecc", "npcc"])
def test_every_imported_case_starts_in_equilibrium(case):
    pl = Simulation(Scenario("none"), grid=load_case(case), tve_pct=0.0).plant
    assert np.abs(pl.rhs(pl.X)).max() < 1e-11


def test_machines_sharing_a_bus_split_its_generation():
    """NPCC has two machines on bus 23 and two on bus 54: together they inject the bus's solved generation,
    each its own raw PG share (before, each injected all of it and no machine was in equilibrium)."""
    from grid_sim_node.plant import machine_shares
    g = load_case("npcc")
    sim = Simulation(Scenario("none"), grid=g, tve_pct=0.0)
    gi = [g.bus_index(b) for b in g.gen_bus]
    S = machine_shares(g, sim.pf.S_gen[gi])
    for bus in (23, 54):
        idx = [i for i, b in enumerate(g.gen_bus) if b == bus]
        assert len(idx) == 2
        assert abs(S[idx].sum() - sim.pf.S_gen[g.bus_index(bus)]) < 1e-12
        pg = np.array([g.raw["machines"][i]["pg"] for i in idx])
        assert np.allclose(S[idx].real / S[idx].real.sum(), pg / pg.sum())
    o = sim.plant.outputs()
    assert np.abs(o["V"] - sim.pf.V[gi]).max() < 1e-10           # the Norton network reproduces the power flow


def test_machines_without_excitation_to_control_get_no_law():
    """NPCC: its 21 classical machines and the 3 GENROU machines without an exciter record keep the AVR,
    the 24 controllable ones run the law asked (the same set gets nodes in the ROS graph)."""
    from lyapgrid.closed_loop import ClosedLoop
    g = load_case("npcc")
    loop = ClosedLoop(Simulation(Scenario("none"), grid=g), "LYPF2", "true")
    classical = [i + 1 for i, m in enumerate(g.raw["machines"]) if m.get("classical")]
    no_exciter = [i for i in range(1, g.n_gen + 1) if i not in g.controllable and i not in classical]
    assert len(classical) == 21 and len(no_exciter) == 3
    assert list(loop.uncontrolled) == sorted(classical + no_exciter)
    assert all(loop.laws[i - 1].name == "AVR" for i in loop.uncontrolled)
    assert [i + 1 for i, law in enumerate(loop.laws) if law.name == "LYPF2"] == list(g.controllable)


def test_machines_without_records_hold_efd_and_tm():
    """NPCC: a machine without an exciter record holds Efd (24: 21 classical, 3 GENROU), one without a
    governor record holds Tm (the 21 classical), exactly, through a fault at a classical machine's own
    bus (53, G15: Vt ~ 1e-4 during the fault; this fault used to hang the crossing search); the others
    move.  The compiled RHS equals the numpy reference with the held machines in the plant."""
    from lyapgrid.closed_loop import ClosedLoop
    g = load_case("npcc")
    sim = Simulation(Scenario("f", fault={"bus": 53, "start": 0.1, "duration": 0.05}), grid=g,
                     stop_on_loss_of_sync=False)
    pl = sim.plant
    held = [i + 1 for i in np.nonzero(pl.held_efd)[0]]
    assert held == [i for i in range(1, g.n_gen + 1) if i not in g.controllable] and len(held) == 24
    assert np.isinf(pl.gov.R[[i for i in range(g.n_gen) if i + 1 not in g.governors]]).all()
    rng = np.random.default_rng(3)
    for _ in range(3):
        X = pl.X * (1 + 0.05 * rng.normal(size=pl.X.shape)) + 0.02 * rng.normal(size=pl.X.shape)
        a, b = pl.rhs(X), pl.rhs_reference(X)
        assert np.allclose(a, b, rtol=1e-10, atol=1e-10)
    loop = ClosedLoop(sim, "PSS", "true")
    tr = sim.run(1.5, loop).arrays()
    assert sim.in_synchronism and np.all(np.isfinite(tr["X"]))
    h = [i - 1 for i in held]
    assert np.array_equal(tr["efd"][:, h], np.broadcast_to(tr["efd"][0, h], tr["efd"][:, h].shape))
    assert np.isinf(tr["efd_hi"][:, h]).all() and np.isinf(tr["efd_lo"][:, h]).all()
    names = list(tr["state_names"])
    Tm = tr["X"][:, names.index("Tm_G01"):][:, :g.n_gen]
    nog = [i for i in range(g.n_gen) if i + 1 not in g.governors]
    assert np.array_equal(Tm[:, nog], np.broadcast_to(Tm[0, nog], Tm[:, nog].shape))
    assert np.ptp(tr["efd"][:, 0]) > 0.1 and np.ptp(Tm[:, 0]) > 1e-3        # controllable, governed G1 moves


def test_uncontrolled_machines_get_no_estimator():
    """NPCC on estimated states: one UKF per controllable machine (24), none for the 24 others (their AVR
    reads no estimate: NaN in the estimates log), and the loop still rides through a fault."""
    from lyapgrid.closed_loop import ClosedLoop
    g = load_case("npcc")
    sim = Simulation(Scenario("f", fault={"bus": int(g.gen_bus[0]), "start": 0.1, "duration": 0.05}), grid=g)
    loop = ClosedLoop(sim, "LYPF2", "estimated")
    assert len(loop.estimators) == len(g.controllable) == 24 and len(loop.laws) == 48
    sim.run(0.6, loop)
    E = np.array(loop.estimates_log)
    unc = [i - 1 for i in loop.uncontrolled]
    assert np.isnan(E[:, unc]).all() and np.isfinite(E[:, [i - 1 for i in g.controllable]]).all()
    assert sim.in_synchronism
