"""The real-time loop over modelled links (lyapgrid/link_loop.py), the oscillation-mode estimate
(lyapgrid/metrics.py) and the netem study's pieces that need no root (lyapgrid/studies/netem.py)."""
from __future__ import annotations

import numpy as np
import pytest

from lyapgrid.launch.linkemu import LinkSpec


def _fault(start=None):
    from grid_sim_node.scenario import load_scenario
    sc = load_scenario("fault54")
    return sc.with_fault_timing(start, None) if start is not None else sc


@pytest.mark.parametrize("states", ["true", "estimated"])
def test_unimpaired_links_give_the_inprocess_loop(states):
    """No delay, no loss, processing below the deadline: step for step the in-process loop (LYPF2, whose
    command changes every step), with every command on time."""
    from lyapgrid.closed_loop import build_run
    from lyapgrid.link_loop import run_over_links
    sim, loop = build_run(_fault(), "LYPF2", states=states, seed=0)
    a = sim.run(1.5, loop).arrays()
    sim2, lc = run_over_links(_fault(), "LYPF2", 1.5, LinkSpec(), LinkSpec(), states=states, compute_s=0.002)
    b = sim2.trajectory.arrays()
    assert np.max(np.abs(a["X"] - b["X"])) < 1e-9
    s = lc.summary()
    assert s["late_fraction"] == 0 and s["n_fallback_events"] == 0 and s["frames"] == 16 * 150


def test_one_step_of_delay_applies_the_previous_command():
    """12 ms around the loop at 100 Hz: every command misses its deadline (0.9 T) and the plant runs on the
    previous step's; the first step has none (AVR, PSS off), so the trajectory leaves the in-process one."""
    from grid_sim_node.exchange import excitation_commands
    from lyapgrid.closed_loop import build_run
    from lyapgrid.link_loop import run_over_links
    sim2, lc = run_over_links(_fault(), "LYPF2", 0.3, LinkSpec(delay=0.005), LinkSpec(delay=0.005), states="true",
                              compute_s=0.002)
    s = lc.summary()
    assert s["late_fraction"] == 1.0 and s["n_missing"] == 16 and s["n_fallback_events"] == 0
    # the same plant driven by hand: at step k the command the in-process law computed at step k - 1
    sim, loop = build_run(_fault(), "LYPF2", states="true", seed=0)
    prev = None
    for _ in range(30):
        fr = sim.frame()
        sim.trajectory.append(sim)
        cmd = loop(fr, sim)
        sim.apply(prev if prev is not None else excitation_commands([None] * 16))
        prev = cmd
        sim.advance()
    sim.trajectory.append(sim)
    X = sim.trajectory.arrays()["X"]
    assert np.max(np.abs(X - sim2.trajectory.arrays()["X"][:len(X)])) < 1e-9


def test_loss_and_jitter_are_seeded_and_counted():
    from lyapgrid.link_loop import run_over_links
    runs = [run_over_links(_fault(), "PSS", 1.0, LinkSpec(delay=0.01, jitter=0.01, loss=0.1),
                           LinkSpec(loss=0.1), states="true", seed=s)[1].summary() for s in (3, 3, 4)]
    assert runs[0] == runs[1] and runs[0] != runs[2]
    s = runs[0]
    assert 0.07 < s["pmu_lost"] / s["frames"] < 0.13
    assert 0.06 < s["cmd_lost"] / (s["frames"] - s["pmu_lost"] - s["stale"]) < 0.14
    assert s["stale"] > 0                       # jitter of a whole step reorders frames; older ones are stale
    assert 0.5 < s["late_fraction"] < 1.0


def test_matrix_pencil_finds_the_linearized_modes():
    """After a small disturbance (load step, PSS) the modes of the trajectory are the linearized loop's:
    every inter-area mode of `lyapgrid modes` is found within 0.005 Hz and 0.5 % of damping."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    from lyapgrid.linearize import closed_loop_modes
    from lyapgrid.metrics import oscillation_damping, oscillation_modes
    sim, loop = build_run(load_scenario("load-step"), "PSS", states="true", seed=0)
    a = sim.run(20.0, loop).arrays()
    found = oscillation_modes(a, 1.5, 20.0)
    lin = closed_loop_modes("PSS")
    inter = lin.inter_area_modes()
    assert len(inter) == 4
    for m in inter:
        near = [d for d in found if abs(d["freq_hz"] - m.freq_hz) < 0.005]
        assert near, f"{m.freq_hz:.3f} Hz not found in {[round(d['freq_hz'], 3) for d in found]}"
        assert abs(100 * near[0]["damping_ratio"] - m.damping_pct) < 0.5, (m.freq_hz, m.damping_pct, near[0])
    d = oscillation_damping(a, 1.5, 20.0)
    assert abs(d["least_damped"]["freq_hz"] - 0.580) < 0.005 and abs(d["least_damped"]["damping_ratio"] - 0.0476) < 0.005


def test_matrix_pencil_on_a_known_signal():
    t = np.arange(0, 12, 0.01)
    rng = np.random.default_rng(1)
    w = np.zeros((len(t), 16))
    for c in range(16):
        for f, z, a in ((0.4, 0.05, 1e-3), (1.1, 0.12, 5e-4)):
            wn = 2 * np.pi * f / np.sqrt(1 - z * z)
            w[:, c] += a * rng.normal() * np.exp(-z * wn * t) * np.cos(2 * np.pi * f * t + rng.uniform(0, 6))
    w += 1e-6 * rng.normal(size=w.shape)
    run = {"t": t, "X": np.hstack([np.zeros_like(w), w]), "H": np.ones(16),
           "state_names": [f"{r}_G{g:02d}" for r in ("delta", "omega") for g in range(1, 17)]}
    from lyapgrid.metrics import oscillation_modes
    m = oscillation_modes(run, 1.0, 11.0)
    assert [round(d["freq_hz"], 3) for d in m[:2]] == [0.4, 1.1]
    assert abs(m[0]["damping_ratio"] - 0.05) < 1e-3 and abs(m[1]["damping_ratio"] - 0.12) < 1e-3


def test_netem_points_and_table():
    from lyapgrid.studies import netem
    p = netem.parse_point("cmd:delay=0.02,jitter=0.005")
    assert p["links"] == ["ctrl:sim:delay=0.02,jitter=0.005,loss=0.0", "sim:dse:delay=0"]
    assert netem.parse_point("none")["links"] == ["sim:dse:delay=0", "ctrl:sim:delay=0"]
    for bad in ("wan:delay=0.01", "pmu:delay=-1", "pmu:speed=3", "both:delay=0.01,jitter=0.02"):
        with pytest.raises(ValueError):
            netem.parse_point(bad)


def test_netem_model_engine_runs_small(tmp_path):
    """The model engine end to end on a tiny grid (no root): a one-step delay keeps PSS (an analog
    stabilizer the network only switches on) as it is; the table, the comment and the figure."""
    from lyapgrid.report import run_study
    out = run_study("netem", {"engine": "model", "controller": ["PSS"], "point": ["none", "both:delay=0.01"],
                              "duration": 4.0, "fault_start": 1.0, "workers": 1}, tmp_path, progress=lambda m: None)
    rows = out["result"]["rows"]
    assert [r["point"] for r in rows] == ["none", "both:delay=0.01"]
    assert rows[0]["late_fraction"] == 0 and rows[1]["late_fraction"] == 1.0
    assert all(r["in_synchronism"] for r in rows)
    assert rows[0]["zeta_min"] == pytest.approx(rows[1]["zeta_min"], abs=1e-3)
    assert "| model | PSS | both | 10 |" in out["text"] and out["figures"] and (tmp_path / "netem_damping.png").exists()
    from lyapgrid.studies import netem
    header, trs = netem.table(out["result"])
    assert len(trs) == 2 and len(header) == len(trs[0])
