"""Closed-loop trajectories held against a stored reference made by the code before the single source.

tests/reference/trajectories/fault54.npz was written by ``python -m tests.test_trajectory_reference
--make-reference`` at the commit recorded in the file (``commit``), before the device equations were
moved into one compiled source (issue 14): the plant's folded matrices, the four UKF process-model
forms and the laws' inline copies.  Every later form of those equations must reproduce it.

Each run is the shipped bus-54 fault (1 s, cleared at 1.18 s by opening line 53-54), 2 s simulated,
default exciter (ST1A with IEEE 421.5 ceilings), PMU 0.1 % TVE, seed 0, and one law on every machine:
AVR, PSS, LYP1, LYP2, LYPF1, LYPF2, with true states and with estimated states (a UKF per generator),
plus two exciter variants (the regulator lag TA > 0 with a KC term, and the paper's ideal exciter).
Stored every 10th exchange frame (0.1 s): the plant state (every row), the field voltages and, with
estimated states, the estimates.  Tolerance 1e-10, absolute, on every state in its own unit (estimated
rotor angles modulo 2 pi); the two outputs of the exciter's regulator, Efd and the lag state VA, are KA
(= 200) times a voltage (Vref + Vss - Vr), so they are held to KA x 1e-10: a rounding difference of 1e-13
pu in the transducer state Vr (the size the equations reach after the fault when summed in another
order) is 2e-11 pu of Efd (measured up to 1.2e-10 pu of VA with the regulator lag).
"""
from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

if __name__ == "__main__":
    # the BLAS threading of the test run (tests/conftest.py): threaded kernels may sum in another order
    for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

REF = Path(__file__).parent / "reference" / "trajectories" / "fault54.npz"
DURATION = 2.0
EVERY = 10                      # frames between stored samples
TOL = 1e-10
KA = 200.0                      # the ST1A gain of every run (ST1AParams default)
LAWS = ("AVR", "PSS", "LYP1", "LYP2", "LYPF1", "LYPF2")
# name: (law, states, exciter variant)
RUNS = {f"{law}-{st}": (law, st, "st1a") for law in LAWS for st in ("true", "estimated")}
RUNS["PSS-true-lag-kc"] = ("PSS", "true", "lag-kc")
RUNS["LYPF1-true-lag-kc"] = ("LYPF1", "true", "lag-kc")
RUNS["LYPF2-true-ideal"] = ("LYPF2", "true", "ideal")


def _config(variant):
    from grid_sim_node.plant import PlantConfig, exciter_params
    from machine_models import ST1AParams
    if variant == "st1a":
        return PlantConfig()
    if variant == "ideal":
        return PlantConfig(exciter=exciter_params("ideal"))
    if variant == "lag-kc":      # regulator lag and its non-windup limits, the field-current term of the ceiling
        return PlantConfig(exciter=replace(ST1AParams(), TA=0.02, KC=0.1, VAMAX=6.0, VAMIN=-4.0, VRMAX=4.5))
    raise ValueError(variant)


def run(name):
    """One stored run: dict of the sampled arrays."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    law, states, variant = RUNS[name]
    sim, loop = build_run(load_scenario("fault54"), law, states=states, config=_config(variant),
                          stop_on_loss_of_sync=False)
    traj = sim.run(DURATION, loop)
    a = traj.arrays()
    out = {"X": a["X"][::EVERY], "efd": a["efd"][::EVERY], "t": a["t"][::EVERY],
           "at_ceiling": np.sum(np.isclose(a["efd"], a["efd_hi"], rtol=0, atol=1e-12)
                                | np.isclose(a["efd"], a["efd_lo"], rtol=0, atol=1e-12), axis=0)}
    if loop.estimates_log:
        out["X_est"] = np.array(loop.estimates_log)[::EVERY]
    return out


def make_reference():
    rev = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                         cwd=Path(__file__).parent).stdout.strip()
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                           cwd=Path(__file__).parent).stdout.strip()
    out = {"commit": np.array(rev + ("+dirty" if dirty else "")), "runs": np.array(list(RUNS))}
    for name in RUNS:
        r = run(name)
        for k, v in r.items():
            out[f"{name}/{k}"] = v
        print(f"{name}: {len(r['t'])} samples, max |omega| {np.abs(r['X'][:, 16:32]).max():.4f}", file=sys.stderr)
    REF.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REF, **out)
    print(f"wrote {REF} ({REF.stat().st_size / 1024:.0f} kB)", file=sys.stderr)


def _row_names(n):
    """The plant's state names (Plant.state_names) for a state vector of length n (with or without VA)."""
    from grid_sim_node.plant import PlantConfig
    from grid_sim_node.simulation import Simulation
    from grid_sim_node.scenario import load_scenario
    for variant in ("st1a", "lag-kc"):
        names = Simulation(load_scenario("none"), config=_config(variant)).plant.state_names
        if len(names) == n:
            return np.char.array(names)
    raise ValueError(n)


@pytest.fixture(scope="module")
def stored():
    with np.load(REF) as z:
        return {k: z[k] for k in z.files}


@pytest.mark.parametrize("name", list(RUNS))
def test_trajectory_equals_stored_reference(stored, name):
    r = run(name)
    for k, v in r.items():
        ref = stored[f"{name}/{k}"]
        assert v.shape == ref.shape, (name, k, v.shape, ref.shape)
        d = np.abs(v - ref)           # plant angles are not wrapped: compared as they are
        if k == "X_est":   # estimated angles are wrapped to [-pi, pi)
            d[:, :, 0] = np.abs((v[:, :, 0] - ref[:, :, 0] + np.pi) % (2 * np.pi) - np.pi)
        tol = np.full(d.shape[1:], TOL)
        if k == "efd":
            tol[:] = KA * TOL
        if k == "X":
            tol[_row_names(len(tol)).startswith("Va_")] = KA * TOL
        assert np.all(np.isfinite(v)), (name, k)
        assert np.all(d <= tol), (name, k, float(d.max()), float((d / tol).max()))


def test_reference_runs_exercise_the_ceiling(stored):
    """The stored runs put exciters on their ceilings (``at_ceiling``: frames per machine with Efd on a
    bound), so the limited branches are held by the comparison too."""
    hit = [n for n in RUNS if RUNS[n][2] != "ideal" and stored[f"{n}/at_ceiling"].sum() > 0]
    assert len(hit) >= 8, hit


if __name__ == "__main__":
    if "--make-reference" in sys.argv:
        make_reference()
    else:
        print(__doc__)
