"""Plant simulator (issue 2): power flow, equilibrium, faults, step halving, scenarios, CLI errors."""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from grid_sim_node.data import load_grid
from grid_sim_node.plant import Plant, PlantConfig
from grid_sim_node.pmu import PMU
from grid_sim_node.powerflow import solve_power_flow
from grid_sim_node.scenario import ScenarioError, load_scenario, parse_scenario
from grid_sim_node.simulation import Simulation
from lyapgrid.closed_loop import build_run
from machine_models import MachineParams, init_sixth_order, sixth_order_rhs, stator_currents_from_v

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def grid():
    return load_grid()


@pytest.fixture(scope="module")
def pf(grid):
    return solve_power_flow(grid)


def test_power_flow_reproduces_published_solution(grid, pf):
    v = np.array([b["v_pf"] for b in grid.raw["buses"]])
    a = np.array([b["angle_pf_deg"] for b in grid.raw["buses"]])
    assert np.max(np.abs(pf.vm - v)) < 1e-4
    assert np.max(np.abs(pf.va_deg - a)) < 0.01
    # slack output as published (3379.568 MW)
    assert abs(pf.S_gen[grid.bus_index(16)].real * 100 - 3379.568) < 0.1


def test_machine_data_converted_to_system_base(grid):
    g13 = grid.machines[12]  # 200 MVA machine
    raw = next(m for m in grid.raw["machines"] if m["gen"] == 13)
    assert g13.xd2 == pytest.approx(raw["xd2"] * 100 / 200)
    assert g13.H == pytest.approx(raw["H"] * 200 / 100)
    assert g13.Kd1 + g13.Kd2 == pytest.approx(1.0)


@pytest.mark.parametrize("pss", [False, True])
def test_initial_state_is_an_exact_equilibrium(grid, pf, pss):
    pl = Plant(grid, pf)
    pl.set_pss(np.array([g in grid.pss for g in range(1, 17)]) if pss else np.zeros(16, bool))
    assert np.max(np.abs(pl.rhs(pl.X))) < 1e-8
    # Norton currents reproduce the power-flow voltages at every bus
    assert np.max(np.abs(pl.bus_voltages() - pf.V)) < 1e-10


def test_notes_example_g9_initial_values(grid, pf):
    """NOTES 1.1 example for G9 (machine base 100 MVA = system base)."""
    pl = Plant(grid, pf)
    i = 8
    r = pl.row
    assert np.degrees(pl.X[0, i]) == pytest.approx(57.07, abs=0.01)
    assert pl.X[r["Ed"], i] == pytest.approx(-0.522, abs=1e-3)
    assert pl.X[r["Eq"], i] == pytest.approx(0.978, abs=1e-3)
    assert pl.X[r["psi1d"], i] == pytest.approx(0.796, abs=1e-3)
    assert pl.X[r["psi2q"], i] == pytest.approx(0.713, abs=1e-3)
    assert pl.Efd0[i] == pytest.approx(2.005, abs=1e-3)


def test_dummy_coil_keeps_equilibrium_when_subtransient_saliency():
    """With x''d != x''q the E'dc dummy coil (A7) makes the single-reactance interface exact."""
    m = MachineParams(gen=1, bus=1, mva_base=100.0, xl=0.0125, ra=0.0, xd=0.1, xd1=0.031, xd2=0.025,
                      Td10=10.2, Td20=0.05, xq=0.069, xq1=0.0416667, xq2=0.03, Tq10=1.5, Tq20=0.035,
                      H=42.0, D=0.0)
    V = 1.02 * np.exp(0.3j)
    st = init_sixth_order(m, V, 2.5 + 1.2j)
    Id, Iq, I = stator_currents_from_v(m, st["delta"], st["Ed"], st["Eq"], st["psi1d"], st["psi2q"], V, st["Edc"])
    assert I == pytest.approx(st["I"], abs=1e-12)
    d = sixth_order_rhs(m, 0.0, st["Ed"], st["Eq"], st["psi1d"], st["psi2q"], Id, Iq, st["Efd"], st["Te"],
                        st["Te"], Edc=st["Edc"])
    assert np.max(np.abs(d)) < 1e-12


@pytest.mark.parametrize("controller", ["AVR", "PSS"])
def test_undisturbed_run_stays_at_equilibrium(controller):
    sim, loop = build_run(load_scenario("none"), controller, tve_pct=0.0)
    a = sim.run(20.0, loop).arrays()
    names = list(a["state_names"])
    iw = names.index("omega_G01")
    assert np.max(np.abs(a["X"][:, iw:iw + 16])) < 1e-7
    assert np.max(np.abs(a["Vt"] - a["Vt"][0])) < 1e-6
    assert np.max(np.abs(np.abs(a["Vbus"]) - np.abs(a["Vbus"][0]))) < 1e-6


def test_fault54_with_pss_simulates_20s_in_synchronism():
    sim, loop = build_run(load_scenario("fault54"), "PSS")
    a = sim.run(20.0, loop).arrays()
    assert sim.in_synchronism
    assert a["t"][-1] == pytest.approx(20.0)
    assert np.all(np.isfinite(a["X"]))
    labels = [e for _, _, e in sim.event_log]
    assert labels == ["fault on at bus 54", "fault at bus 54 cleared, line 53-54 opened"]
    # 53-54 carried ~304 MW NETS->NYPS; after it opens the 60-61 intertie takes more
    assert a["intertie_60_61_p"][0] == pytest.approx(3.734, abs=0.01)
    assert a["intertie_60_61_p"][-1] > a["intertie_60_61_p"][0] + 1.5
    # one factorization per topology: pre-fault, faulted, post-fault
    assert sim.plant.net.factorizations == 3


def test_short_fault_stays_long_fault_loses_synchronism():
    short = load_scenario("fault54").with_fault_timing(duration=0.05)
    sim, loop = build_run(short, "PSS")
    sim.run(8.0, loop)
    assert sim.in_synchronism
    long = load_scenario("fault54").with_fault_timing(duration=1.0)
    sim, loop = build_run(long, "PSS")
    a = sim.run(8.0, loop).arrays()
    assert not sim.in_synchronism
    assert sim.max_angle_sep_deg > 180
    assert sim.lost_sync_time < 8.0
    assert a["t"][-1] < 8.0           # stopped at detection, no garbage integrated afterwards
    assert np.all(np.isfinite(a["X"]))


@pytest.mark.parametrize("exciter", ["ideal", "st1a"])
def test_step_halving_converges(exciter):
    """RK4: halving h from 5 ms to 2.5 ms changes the fault54 trajectory by < 1e-3 in any state
    and < 1e-5 rad in any rotor angle (measured, ideal exciter: 1.9e-4 and 2.0e-6 against a 1.25 ms
    reference).  With the 421.5 ceilings the field voltage's slope jumps at every limit crossing; the
    located crossings keep the same accuracy (measured 9e-5 and 9e-7 against 0.625 ms; without them
    3e-3 rad in the rotor angles, first-to-second order)."""
    from grid_sim_node.plant import exciter_params
    runs = {}
    for dt in (0.005, 0.0025):
        sim, loop = build_run(load_scenario("fault54"), "PSS", config=PlantConfig(dt=dt, exciter=exciter_params(exciter)),
                              tve_pct=0.0)
        runs[dt] = sim.run(3.0, loop).arrays()
    if exciter == "st1a":       # the ceilings really act in this run
        a = runs[0.005]
        assert np.mean((a["efd"] >= a["efd_hi"] - 1e-9) | (a["efd"] <= a["efd_lo"] + 1e-9)) > 0.01
    d = np.abs(runs[0.005]["X"] - runs[0.0025]["X"])
    assert d.max() < 1e-3
    assert d[:, :16].max() < 1e-5
    assert np.abs(runs[0.005]["Vt"] - runs[0.0025]["Vt"]).max() < 1e-4


def test_events_inside_an_exchange_interval_fire_at_their_time():
    sc = load_scenario("fault54").with_fault_timing(start=1.0033, duration=0.1071)
    sim, loop = build_run(sc, "PSS", tve_pct=0.0)
    sim.run(1.2, loop)
    times = [t for _, t, _ in sim.event_log]
    assert times == pytest.approx([1.0033, 1.1104])


def test_load_and_tm_steps_change_the_plant():
    sim, loop = build_run(load_scenario("load-step"), "PSS", tve_pct=0.0)
    y0 = sim.plant.net.y_load.copy()
    sim.run(1.1, loop)
    k61 = sim.grid.bus_index(61)
    assert sim.plant.net.y_load[k61] == pytest.approx(1.10 * y0[k61])
    sc = parse_scenario({"tm_step": [{"time": 0.05, "fraction": 0.01, "gens": "all"}]}, "tm")
    sim, loop = build_run(sc, "PSS", tve_pct=0.0)
    sim.run(0.1, loop)
    assert np.allclose(sim.plant.tm_dist, 0.01 * sim.plant.Te0)


def test_operating_point_scenarios_resolve_power_flow():
    base = Simulation(load_scenario("none"))
    op = Simulation(load_scenario("load61-50mw"))
    ps = lambda s: s.pf.S_gen[s.grid.bus_index(16)].real
    assert ps(op) - ps(base) == pytest.approx(0.5, abs=0.02)  # slack picks up the 50 MW (plus losses)
    assert np.max(np.abs(op.plant.rhs(op.plant.X))) < 1e-8


def test_pmu_tve_noise_is_seeded_and_scaled():
    V = np.full(20000, 1.0 + 0.2j)
    a = PMU(1.0, seed=3).measure(0, 0.0, V, V)
    b = PMU(1.0, seed=3).measure(0, 0.0, V, V)
    assert np.array_equal(a.V, b.V)
    tve = np.abs(a.V - V) / np.abs(V)
    assert np.mean(tve > 0.01) == pytest.approx(np.exp(-4.5), abs=0.004)
    with pytest.raises(ValueError):
        PMU(-1.0)


@pytest.mark.parametrize("data, needle", [
    ({"fault": {"bus": 54, "start": 1.0, "duration": 0.1, "colour": 1}}, "unknown key 'colour'"),
    ({"fault": {"bus": 99, "start": 1.0, "duration": 0.1}}, "bus 99 does not exist"),
    ({"fault": {"bus": 54, "start": 1.0, "duration": 0.1, "open_line": [53, 60]}}, "no line 53-60"),
    ({"fault": {"bus": 54, "start": -1.0, "duration": 0.1}}, "start must be >= 0"),
    ({"fault": {"bus": 54, "start": 1.0}}, "needs 'duration'"),
    ({"load_step": [{"time": 1.0, "bus": 61}]}, "needs pct or p_mw"),
    ({"tm_step": [{"time": "soon", "fraction": 0.01}]}, "time must be a finite number"),
    ({"frobnicate": 1}, "unknown key 'frobnicate' in top level"),
    ({"fault": {"bus": 47, "start": 1.0, "duration": 0.1, "open_line": [47, 48], "circuit": 3}}, "no circuit 3"),
])
def test_bad_scenarios_give_one_line_errors(grid, data, needle):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data, "bad", grid=grid)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "lyapgrid", *args], capture_output=True, text=True, cwd=ROOT)


def test_cli_bad_input_is_one_line_not_traceback(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[fault]\nbus = 54\nstart = 1.0\nduration = 0.1\nopen_line = [53, 99]\n")
    for args in (["simulate", "--scenario", str(bad)], ["simulate", "--scenario", "nope"],
                 ["simulate", "--controller", "FOO", "--duration", "0.1"],
                 ["simulate", "--scenario", "none", "--fault-duration", "0.1"],
                 ["simulate", "--duration", "-3"]):
        r = _cli(*args, "--out", str(tmp_path / "o"))
        assert r.returncode == 2, (args, r.stderr)
        assert "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    notoml = tmp_path / "x.toml"
    notoml.write_text("this is = = not toml")
    r = _cli("simulate", "--scenario", str(notoml))
    assert r.returncode == 2 and "not valid TOML" in r.stderr


def test_cli_powerflow_and_simulate_json(tmp_path):
    r = _cli("powerflow", "--json")
    d = json.loads(r.stdout)
    assert len(d["buses"]) == 68 and {"bus", "v_pu", "angle_deg"} <= set(d["buses"][0])
    r = _cli("simulate", "--scenario", "fault54", "--duration", "3", "--controller", "PSS",
             "--out", str(tmp_path / "run"), "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["in_synchronism"] is True and d["max_speed_deviation_pu"] > 1e-4
    z = np.load(d["output"])
    assert z["X"].shape[1] == len(z["state_names"])
    for f in ("slips.png", "terminal_voltages.png", "intertie_60_61.png"):
        assert (tmp_path / "run" / f).stat().st_size > 1000


def test_compiled_rhs_equals_independent_reference(grid, pf):
    """The plant's compiled RHS (machine_models' device functions per machine) against ``rhs_reference``,
    the independent numpy transcription of the notes, with PSS switches, direct-Efd commands and every
    exciter variant."""
    from machine_models.pss import pss_output
    pl = Plant(grid, pf)
    rng = np.random.default_rng(1)
    for on in (np.zeros(16, bool), np.arange(16) < 12, np.arange(16) % 3 == 0):
        pl.set_pss(on)
        pl.tm_dist = rng.normal(size=16) * 0.01
        pl.set_excitation(vss=rng.normal(size=16) * 0.01, efd_direct=np.arange(16) % 4 == 0,
                          efd_cmd=rng.normal(size=16) + 2)
        X = pl.X0 + rng.normal(size=pl.X.shape) * 0.01
        assert np.max(np.abs(pl.rhs(X) - pl.rhs_reference(X))) < 1e-11
        r = pl.row
        ref_vss = pss_output(pl.pss, X[1], X[r["ps1"]], X[r["ps2"]], X[r["ps3"]])
        assert np.max(np.abs(pl.pss_output(X) - np.where(on, ref_vss, 0.0))) < 1e-12
    # the direct-Efd mask assigned as an attribute (not through set_excitation): the RHS follows it
    pl.efd_direct = np.arange(16) % 5 == 1
    X = pl.X0 + rng.normal(size=pl.X.shape) * 0.01
    assert np.max(np.abs(pl.rhs(X) - pl.rhs_reference(X))) < 1e-11
    # with the 421.5 limits, the PSS output limits or a regulator lag; the reference forms Efd with its own
    # numpy clips.  Commands large enough that some machines sit at a ceiling, some not.
    from dataclasses import replace
    from grid_sim_node.plant import PlantConfig, exciter_params
    for cfg in (PlantConfig(), PlantConfig(exciter=exciter_params("st1a-path")), PlantConfig(pss_limits=True),
                PlantConfig(exciter=replace(exciter_params("st1a"), KC=0.04, VIMAX=0.02, VIMIN=-0.03)),
                PlantConfig(exciter=replace(exciter_params("st1a"), TA=0.02, VAMAX=4.0, VAMIN=-3.0))):
        pl = Plant(grid, pf, cfg)
        pl.set_pss(np.arange(16) < 12)
        pl.set_excitation(vss=rng.normal(size=16) * 0.02, efd_direct=np.arange(16) % 4 == 0,
                          efd_cmd=rng.normal(size=16) * 6 + 2)
        X = pl.X0 + rng.normal(size=pl.X.shape) * 0.01
        if pl.regulator_lag:
            X[pl.row["Va"]] = pl.X0[pl.row["Va"]] + rng.normal(size=16) * 3
        lo, hi = pl.efd_ceiling(X)
        e = pl.efd(X)
        at = (np.abs(e - hi) < 1e-12) | (np.abs(e - lo) < 1e-12)
        assert 0 < at.sum() < 16 or not pl.ex.limits
        ref = pl.rhs_reference(X)
        assert np.max(np.abs(pl.rhs(X) - ref) / np.maximum(1.0, np.abs(ref))) < 1e-11
