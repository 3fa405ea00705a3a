"""Modal analysis (issue 3): linearization of the sampled closed loop, eigen/participation, inter-area modes.

Numbers asserted here are what our model gives (docs/modal.md), not the paper's, where they differ.
"""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from grid_sim_node.modal import AREAS, analyze, split_name
from grid_sim_node.plant import PlantConfig

PAPER_OPEN = [0.40, 0.53, 0.61, 0.78]
NO_GOV = replace(PlantConfig(), governors=False)


@pytest.fixture(scope="module")
def lin():
    from lyapgrid.linearize import closed_loop_modes
    out = {}
    for c in ("AVR", "PSS"):
        out[c] = closed_loop_modes(c, return_map=True)
        out[c + "-nogov"] = closed_loop_modes(c, config=NO_GOV)
    return out


# ------------------------------------------------------------------ pure numpy part
def test_analyze_known_system():
    # two decoupled damped oscillators: x'' + 2 z w x' + w^2 x = 0 with named "delta"/"omega" states
    A = np.zeros((4, 4))
    for k, (w, z) in enumerate(((2 * np.pi * 0.5, 0.05), (2 * np.pi * 1.5, 0.2))):
        i = 2 * k
        A[i, i + 1] = 1.0
        A[i + 1, i] = -w * w
        A[i + 1, i + 1] = -2 * z * w
    names = ["delta_G01", "omega_G01", "delta_G14", "omega_G14"]
    r = analyze(A, names)
    assert [round(m.freq_hz, 6) for m in r.modes] == [round(0.5 * np.sqrt(1 - 0.05 ** 2), 6),
                                                        round(1.5 * np.sqrt(1 - 0.2 ** 2), 6)]
    assert np.allclose([m.damping_pct for m in r.modes], [5.0, 20.0])
    for m in r.modes:
        assert np.isclose(m.participation.sum(), 1.0)          # sum_k p_ki = 1
        assert m.npf.max() == 1.0 and m.electromechanical and not m.inter_area  # one machine per mode
    # step-map form gives the same lambda
    from scipy.linalg import expm
    r2 = analyze(expm(A * 0.01), names, step=0.01)
    assert np.allclose(sorted(r2.eigenvalues, key=lambda x: (x.real, x.imag)),
                       sorted(r.eigenvalues, key=lambda x: (x.real, x.imag)))


def test_modal_is_pure_numpy():
    code = ("import sys, grid_sim_node.modal; "
            "bad=[m for m in sys.modules if m.split('.')[0] in ('lyapgrid','lyap_controller_node','dse_node')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


# ------------------------------------------------------------------ step map vs continuous Jacobian
@pytest.mark.parametrize("ctrl", ["AVR", "PSS"])
def test_step_map_equals_continuous_jacobian(lin, ctrl):
    from lyapgrid.linearize import continuous_plant_modes
    res, sm, _ = lin[ctrl]
    cont = continuous_plant_modes(ctrl)
    assert res.meta["repeatability"] == 0.0
    assert res.meta["stationarity"]["stationary"]
    em = [m for m in res.oscillatory_modes(0.1, 2.0) if m.electromechanical]
    assert len(em) >= 10
    for m in em:
        d = np.min(np.abs(cont.eigenvalues - m.eigenvalue))
        assert d < 1e-3 * max(1.0, abs(m.eigenvalue)), (m.freq_hz, d)
    assert len(cont.inter_area_modes()) == len(res.inter_area_modes())


def test_zero_eigenvalue_reported_and_excluded(lin):
    for key in ("AVR", "PSS"):
        res = lin[key][0]
        assert len(res.zero_modes) == 1
        z = res.zero_modes[0]
        assert z["abs"] < 1e-6 and z["angle_share"] > 0.99 and z["common_shift"] > 0.99
        assert all(m.index != z["index"] for m in res.modes)
        # with governors the speed-drift eigenvalue has moved: it is the coherent governor (system
        # frequency) mode, all machines in phase, not an inter-area mode
        gov = [m for m in res.oscillatory_modes(0.1, 0.3) if m.electromechanical]
        assert len(gov) == 1 and not gov[0].inter_area and gov[0].groups[1] == []
        assert gov[0].damping_pct > 50
    # without governors (D = 0, constant-Z loads): the double zero (angle + uniform speed)
    for key in ("AVR-nogov", "PSS-nogov"):
        res = lin[key]
        assert len(res.zero_modes) == 2
        assert all(z["abs"] < 1e-3 for z in res.zero_modes)
        assert all(m.freq_hz > 0.1 for m in res.oscillatory_modes(0.1, 2.0))


# ------------------------------------------------------------------ what the system shows
def test_open_loop_inter_area_modes(lin):
    res = lin["AVR"][0]
    ia = res.inter_area_modes()
    assert len(ia) == 4
    f = [m.freq_hz for m in ia]
    z = [m.damping_pct for m in ia]
    assert all(0.3 <= x <= 0.8 for x in f)
    assert min(z) < 0 and sum(x < 3.0 for x in z) >= 2          # unstable / poorly damped
    # our values (docs/modal.md): with TGOV1 modes 1 and 3 sit 0.06 and 0.11 Hz above the paper's
    assert np.allclose(f, [0.462, 0.582, 0.716, 0.798], atol=0.005)
    near = [abs(a - b) <= 0.06 for a, b in zip(f, PAPER_OPEN)]
    assert near == [False, True, False, True]
    assert res.unstable_counts()["unstable_inter_area"] == 1
    # without governor dynamics (Tm constant) all four are within 0.06 Hz of the paper's
    f0 = [m.freq_hz for m in lin["AVR-nogov"].inter_area_modes()]
    assert len(f0) == 4 and all(abs(a - b) <= 0.06 for a, b in zip(f0, PAPER_OPEN))


def _match(ref_modes, modes):
    """Pair modes by the areas swinging against each other (same sides), then nearest eigenvalue."""
    out = []
    for r in ref_modes:
        key = {frozenset(r.group_areas[0]), frozenset(r.group_areas[1])}
        cand = [m for m in modes if {frozenset(m.group_areas[0]), frozenset(m.group_areas[1])} & key]
        out.append(min(cand, key=lambda m: abs(m.eigenvalue - r.eigenvalue)))
    return out


def test_pss_raises_damping_and_leaves_g13_g16_modes(lin):
    ol = lin["AVR"][0].inter_area_modes()
    ps = lin["PSS"][0].inter_area_modes()
    assert len(ps) == 4
    assert lin["PSS"][0].unstable_counts()["unstable_eigenvalues"] == 0
    matched = _match(ol, ps)
    assert len({m.index for m in matched}) == 4
    for a, b in zip(ol, matched):
        assert b.damping_pct >= a.damping_pct - 0.1
    poor = [m for m in ps if m.damping_pct < 5.0]
    good = [m for m in ps if m.damping_pct >= 10.0]
    assert len(poor) == 2 and len(good) == 2
    for m in poor:
        # G16 vs G14 (0.58 Hz) and G15 vs G14/G16 (0.80 Hz): only the unstabilized equivalents swing
        p = np.abs(m.participation)
        gens = np.array([split_name(n)[1] or 0 for n in m.state_names])
        assert p[gens >= 13].sum() / p.sum() > 0.85
        assert all(split_name(n)[1] >= 13 for n, _ in m.top(5))
        assert set(m.group_areas[0] + m.group_areas[1]) >= {"G14", "G16"}
    for m in good:  # the modes where G1-G12 swing: the PSS reaches them
        p = np.abs(m.participation)
        gens = np.array([split_name(n)[1] or 0 for n in m.state_names])
        assert p[(gens >= 1) & (gens <= 12)].sum() / p.sum() > 0.4


# ------------------------------------------------------------------ self-consistency with the time simulation
def matrix_pencil(y, dt, order=24):
    N = len(y)
    L = N // 3
    Y = np.array([y[i:i + L + 1] for i in range(N - L)])
    V = np.linalg.svd(Y, full_matrices=False)[2][:order].conj().T
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:])
    return np.log(z.astype(complex)) / dt


def pulse_fit(controller, mode, amp=0.003, dur=0.1, t_end=12.0, decim=5):
    """Tm pulse (+amp on the leading machine of one side, -amp on the other's) for dur s; fit the
    area-COI speed difference of the two sides from 0.5 s after the pulse by the matrix pencil.
    The pulse is small enough, and the fit window short enough, that no exciter reaches its ceiling
    (checked): the linearization is the one inside the limits.  (The AVR-only loop has unstable local
    modes; with the 421.5 ceilings their growth ends at the ceiling after about 14 s of this pulse.)"""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("none"), controllers=controller, tve_pct=0.0, stop_on_loss_of_sync=False)
    pl = sim.plant
    s = mode.speed_shape
    a = max(mode.groups[0], key=lambda g: abs(s[g]))
    b = max(mode.groups[1], key=lambda g: abs(s[g]))
    mask = np.zeros(16)
    mask[a - 1], mask[b - 1] = 1.0, -1.0
    M = 2 * pl.p.H
    sides = [np.array([g - 1 for ar in side for g in AREAS[ar]]) for side in mode.group_areas]
    ys = []
    for k in range(int(round(t_end / sim.T))):
        pl.tm_dist = amp * pl.Te0 * mask if k * sim.T < dur - 1e-9 else np.zeros(16)
        w = pl.X[1]
        ys.append(sum(sg * M[i] @ w[i] / M[i].sum() for sg, i in zip((1, -1), sides)))
        sim.apply(loop(sim.frame(), sim))
        lo, hi = pl.efd_ceiling(pl.X)
        e = pl.efd(pl.X)
        assert np.all((e < hi) & (e > lo)), "the pulse drove an exciter to its ceiling"
        sim.advance()
    y = np.array(ys)[int(round((dur + 0.5) / sim.T))::decim]
    lam = matrix_pencil(y, sim.T * decim)
    j = np.argmin(np.abs(lam - mode.eigenvalue))
    return lam[j]


@pytest.mark.parametrize("ctrl", ["AVR", "PSS"])
def test_pulse_response_matches_eigenvalues(lin, ctrl):
    res = lin[ctrl][0]
    for m in res.inter_area_modes():
        lam = pulse_fit(ctrl, m)
        f = lam.imag / (2 * np.pi)
        z = -100 * lam.real / abs(lam)
        assert abs(f / m.freq_hz - 1) < 0.02, (ctrl, m.freq_hz, f)
        assert abs(z - m.damping_pct) < 0.5, (ctrl, m.damping_pct, z)


# ------------------------------------------------------------------ API details
def test_settle_option_and_stationarity():
    from lyapgrid.linearize import closed_loop_modes
    res = closed_loop_modes("AVR", settle=1.0)
    st = res.meta["stationarity"]
    assert st["settle_s"] >= 1.0 and st["stationary"]
    assert [round(m.freq_hz, 3) for m in res.inter_area_modes()] == [0.462, 0.582, 0.716, 0.798]


def test_table_rows_and_dict(lin):
    res = lin["PSS"][0]
    rows = res.table_rows()
    assert [r["mode"] for r in rows] == [1, 2, 3, 4]
    assert all(len(r["top_npf"]) == 5 and r["top_npf"][0][1] == 1.0 for r in rows)
    d = res.to_dict()
    assert all(0.1 <= m["freq_hz"] <= 2.0 for m in d["modes"])
    assert sum(m["inter_area"] for m in d["modes"]) == 4
    json.dumps(d)


def test_cli_modes(tmp_path):
    out = tmp_path / "m"
    r = subprocess.run([sys.executable, "-m", "lyapgrid.cli", "modes", "--controller", "PSS", "--json",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert {"freq_hz", "damping_pct", "eigenvalue", "inter_area", "groups"} <= set(d["modes"][0])
    assert sum(m["inter_area"] for m in d["modes"]) == 4
    assert (out / "eigenvalues.png").stat().st_size > 10000
    full = json.loads((out / "modes.json").read_text())
    assert len(full["all_eigenvalues"]) == full["n_states"]
    r = subprocess.run([sys.executable, "-m", "lyapgrid.cli", "modes", "--controller", "NOPE", "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown controller" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "lyapgrid.cli", "modes", "--band", "1", "0.5", "--out", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--band" in r.stderr


def test_coherent_areas_group_machines_that_swing_together():
    from grid_sim_node.modal import coherent_areas
    # two slow modes: machines 1-3 vs 4-6 on the first, 4-5 vs 6 on the second
    S = np.array([[1.0, 0.0], [0.9, 0.05], [0.95, -0.05], [-0.8, 0.6], [-0.85, 0.55], [-0.7, -0.9]])
    assert coherent_areas(S[:, :1], [1, 2, 3, 4, 5, 6]) == {"C1": (1, 2, 3), "C2": (4, 5, 6)}
    assert coherent_areas(np.zeros((6, 0)), [1, 2, 3, 4, 5, 6]) == {"C1": (1, 2, 3, 4, 5, 6)}
    a = coherent_areas(S, [1, 2, 3, 4, 5, 6])                  # at most ceil(sqrt(3)) = 2 groups of 6
    assert a == {"C1": (1, 2, 3), "C2": (4, 5, 6)}
    assert coherent_areas(np.tile(S, (4, 1)), list(range(1, 25))) == {   # 24 machines: up to 4 groups
        "C1": tuple(g for g in range(1, 25) if (g - 1) % 6 < 3),
        "C2": tuple(g for g in range(1, 25) if (g - 1) % 6 in (3, 4)),
        "C3": tuple(g for g in range(1, 25) if (g - 1) % 6 == 5)}


def test_a_case_without_areas_gets_them_from_its_slow_modes():
    """Kundur with its two areas merged into one: slow coherency finds them again (G1, G2 vs G3, G4) and the
    inter-area mode is the one the case's own areas name."""
    from dataclasses import replace
    from grid_sim_node.data import load_case
    from lyapgrid.linearize import closed_loop_modes
    g = load_case("kundur")
    one = replace(g, areas={"ALL": (1, 2, 3, 4)})
    own, coh = closed_loop_modes("AVR", grid=g), closed_loop_modes("AVR", grid=one)
    assert coh.meta["areas"] == {"C1": [1, 2], "C2": [3, 4]} and "coherency" in coh.meta["areas_from"]
    assert "areas" not in own.meta
    a, b = own.inter_area_modes(), coh.inter_area_modes()
    assert len(a) == len(b) == 1 and abs(a[0].eigenvalue - b[0].eigenvalue) < 1e-12
    assert sorted(map(sorted, b[0].groups)) == [[1, 2], [3, 4]]
