"""Computational requirement of the laws (Section VI-J): time and floating-point operations per step.

* ``us_per_step``: wall time of one generator's control step (``law.step(meas, est)``: input
  checks + the law + limits), timed over many steps on RECORDED inputs: the 16 machines' PMU
  frames and true states of a bus-54 fault run (180 ms, TVE 0.1 %), replayed through a fresh set
  of 16 laws; best of ``--repeat`` passes, divided by (frames x 16).  Python around compiled (numba)
  cores on one core, so this measures the interpreter more than the arithmetic.
* ``flops_per_step``: floating-point operations of one generator's step, ESTIMATED FROM THE CODE
  LINE BY LINE (not measured by hardware counters): ``FLOP_COUNTS`` lists every line item of the
  law as implemented (``lyap_controller_node/*.py``), one add/sub/mul/div/compare = 1 flop, a
  complex multiply = 6, a complex divide = 11, |z| = 3 + one sqrt; elementary functions (sqrt, sin,
  cos, atan, atan2, exp) are counted separately (``special_per_step``) and enter ``flops_per_step``
  with weight ``SPECIAL_WEIGHT`` (= 1: as one operation each, the convention of hardware flop
  counters; the per-line table lets a reader apply another weight).  The input-validity checks of
  ``ExcitationLaw.step`` (finite tests, staleness) are listed as one line item for every law.
* ``s_per_sim_s``: the whole in-process closed loop (plant RK4 + network + 16 laws, true states,
  TVE 0) per simulated second, undisturbed base case.

``--case NAME`` (or ``--case FILE.raw --dyr FILE.dyr``): the same on another grid.  The recorded run
is then the case's first default fault (``case_events.default_faults``) and the laws are timed over its
controllable machines only (the others keep their AVR and have no law); ``s_per_sim_s`` is that case's
whole loop.  The flop counts are per machine and the same on every case; the paper's seconds per
simulated second are the 68-bus system's, so its columns appear on that system only.

Paper (VI-J): every Lyapunov design uses fewer than 1e5 FLOPS; a 100 s simulation with DSEs and
controllers took 29.4, 32.8, 32.9 and 38.7 s (LYP1, LYP2, LYPF1, LYPF2) on a PC, i.e. 0.29-0.39 s per
simulated second; LYPF2 ran in real time on an OP5600 core.
"""
from __future__ import annotations

import time

import numpy as np

NAME = "computation"
TITLE = "Computation per control step: microseconds and floating-point operations (Section VI-J)"
LAWS = ("LYP1", "LYP2", "LYPF1", "LYPF2")
PAPER_S_PER_100S = {"LYP1": 29.4, "LYP2": 32.8, "LYPF1": 32.9, "LYPF2": 38.7}
PAPER_FLOPS_BOUND = 1e5
SPECIAL_WEIGHT = 1

# (line item, arithmetic flops, elementary-function calls); the code they count is quoted.
_GUARDS = ("ExcitationLaw.step input checks (4 + 6 isfinite, |V| >= 1e-3, staleness)", 16, 1)
_ROT2 = ("rotor_frame x2: X * (cos d - j sin d), 2 complex multiplies", 12, 4)
_DER2 = ("deriv_step x2: (xf + N Ts u)/(1 + N Ts), N (u - xf)", 14, 0)
_VIRT = ("virtual_input: dP = Re(V I*) - Pe0 scaled, dw, dVt = |V| - Vt0, v = -k.y", 18, 1)
_EQR = ("Eq choice R: |V + j xq I|", 7, 1)
_VHAT = ("conditioning.model_voltage: V_hat = (Kd1 E'q + Kd2 psi1d + j(Kq1 E'd - Kq2 psi2q)) e^(j d) - (Ra + j x''d) I",
         20, 2)   # the default signal path of every Lyapunov law (SignalConfig voltage='model')
FLOP_COUNTS = {
    "LYP1": [
        _VHAT,
        _GUARDS, _ROT2, _DER2,
        ("Vt = |V|", 3, 1),
        _VIRT, _EQR,
        ("Vq guard max(Vq, 0.1)", 1, 0),
        ("Efd = Eq + T'd0 [(Vt v + Vd x'q dIq)/Vq - x'd dId]", 9, 0),
    ],
    "LYP2": [
        _VHAT,
        _GUARDS,
        ("x1 = delta - delta0, x2 = w_s omega, x3 = Re(V I*) - Pm0", 9, 0),
        ("errors: z2 = x2 + q1 z1, u2 = -(q2 z2 + z1 + (a1 + q1) x2)/a2, z3 = x3 - u2", 10, 0),
        ("eta = [1, sabs(x2), sabs(x3)] (sabs: sqrt(x^2 + eps^2) - eps)", 8, 2),
        ("s = (beta . eta) z3", 6, 0),
        ("u = -a2 z2 - q3 z3 - theta.xi - rho1 atan(rho2 s) beta.eta", 17, 1),
        ("theta += g xi z3", 7, 0),
        ("beta = (beta + g sabs(eta z3))/(1 + g alpha)", 26, 3),
        _ROT2, _EQR,
        ("Efd = Eq + T'd0 u/Iq0", 3, 0),
    ],
    "LYPF1": [
        _VHAT,
        _GUARDS, _ROT2, _DER2,
        ("dE'd/dt (A3*)", 11, 0),
        ("dpsi1d/dt (A5)", 5, 0),
        ("dpsi2q/dt (A6*)", 6, 0),
        ("F_q = dE'q/dt without Efd (A4)", 11, 0),
        ("Vt = |V|", 3, 1),
        _VIRT,
        ("dVd = Kq1 dE'd - Kq2 dpsi2q - x''q dIq", 5, 0),
        ("Vq guard", 1, 0),
        ("Efd = (T'd0/Kd1)[(Vt v - Vd dVd)/Vq - Kd2 dpsi1d - x''d dId] - T'd0 F_q", 12, 0),
    ],
    "LYPF2": [
        _VHAT,
        _GUARDS,
        ("Vr replica lag a y + (1 - a) Vt, Vt = |V|", 7, 1),
        ("load angle: delta - delta0 - wrap(angle V - theta0); V at theta0", 8, 3),
        ("x~ (7 deviations)", 7, 0),
        ("mu' = -g4 P[3].x~, P[3, j] = w_j gamma[k(3, j)] (7 products, 7-term dot)", 22, 0),
        ("rho = (xd - x'd) Kd1 cos(delta - theta)/(x''d KA), mu'' = -rho dVt", 13, 2),
        ("washout of mu' + mu''", 7, 0),
        ("f(x~): x = x0 + x~, E'' (Model 2.2), I = (E'' - V)/(j x''d), Id, Iq", 51, 6),
        ("f(x~): Te = Re(V I*) + ra |I|^2, Efd = KA (Vref - Vr), 7 state rates (A1)-(A6*), Tr", 78, 3),
        ("varrho = dM/dx (f + g mu'): 28 x (2 mul + 1 add), + g4 mu'", 86, 0),
        ("e = varrho.gamma + x~.x~ + mu'^2", 71, 0),
        ("den = (varrho.varrho + alpha2)^2", 57, 0),
        ("gamma -= (Ts alpha1 e/den) varrho (28 entries)", 59, 0),
        ("projection ||gamma|| <= gamma_max", 56, 1),
    ],
}


def flop_count(law: str) -> dict:
    items = FLOP_COUNTS[law]
    arith = sum(a for _, a, _ in items)
    special = sum(s for _, _, s in items)
    return {"arithmetic": arith, "special": special, "flops_per_step": arith + SPECIAL_WEIGHT * special,
            "items": [{"item": n, "arith": a, "special": s} for n, a, s in items]}


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--controller", action="append", metavar="LAW",
                   help="law(s) to time, repeat the option for several (default LYP1 LYP2 LYPF1 LYPF2)")
    p.add_argument("--frames", type=int, default=300, help="recorded frames replayed per pass (default 300)")
    p.add_argument("--repeat", type=int, default=3, help="timing passes, best taken (default 3)")
    p.add_argument("--sim-seconds", type=float, default=5.0,
                   help="simulated seconds of the closed-loop timing run per law (default 5)")


def fault_of(grid=None):
    """(scenario, label) of the recorded run: the bus-54 fault on the 68-bus system, the case's first
    default fault elsewhere."""
    from .case_events import default_scenario
    sc = default_scenario(grid)
    if isinstance(sc, str):
        return sc, "bus 54, line 53-54"
    f = sc.fault                                 # the label from the scenario, not a second search
    return sc, f"bus {f['bus']}, line {f['open_line'][0]}-{f['open_line'][1]}"


def record_inputs(frames=300, tve_pct=0.1, seed=0, grid=None):
    """PMU frames and true-state estimates of the controllable machines (all 16 of the 68-bus system,
    the default) over the fault run of :func:`fault_of` (t = 0.5 s on); returns (their contexts, frames)."""
    from grid_sim_node.scenario import Scenario, load_scenario
    from lyapgrid.closed_loop import build_run
    from machine_models.signals import LocalEstimate, LocalMeasurement
    sc, _ = fault_of(grid)
    sim, loop = build_run(sc if isinstance(sc, Scenario) else load_scenario(sc), controllers="LYPF2",
                          states="true", tve_pct=tve_pct, seed=seed, stop_on_loss_of_sync=False, grid=grid)
    idx = [g - 1 for g in sim.grid.controllable]   # the laws exist for the controllable machines only
    rec = []
    k_start = int(round(0.5 / sim.T))
    while len(rec) < frames:
        fr = sim.frame()
        if sim.k >= k_start:
            row = []
            for i in idx:
                e = loop.true_estimate(i, fr.step, fr.t)
                row.append((LocalMeasurement(fr.step, fr.t, complex(fr.V[i]), complex(fr.I[i])), e))
            rec.append(row)
        sim.apply(loop(fr, sim))
        sim.advance()
    return [loop.ctx[i] for i in idx], rec


def time_law(law_name, ctxs, rec, repeat=3) -> float:
    """Best-of-``repeat`` microseconds per generator step over the recorded inputs."""
    from lyap_controller_node.registry import make_law
    best = float("inf")
    for _ in range(repeat):
        laws = [make_law(law_name, c) for c in ctxs]
        t0 = time.perf_counter()
        for row in rec:
            for law, (m, e) in zip(laws, row):
                law.step(m, e)
        best = min(best, time.perf_counter() - t0)
    return 1e6 * best / (len(rec) * len(ctxs))


def closed_loop_speed(law, sim_seconds=5.0, grid=None) -> float:
    """Wall seconds per simulated second of the undisturbed closed loop of ``grid`` (default the 68-bus system)."""
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("none", grid), controllers=law, states="true", tve_pct=0.0, grid=grid)
    t0 = time.perf_counter()
    sim.run(sim_seconds, loop, record=False)
    return (time.perf_counter() - t0) / sim_seconds


def closed_loop_breakdown(law, states="estimated", sim_seconds=5.0, scenario=None, tve_pct=0.1, grid=None) -> dict:
    """Wall seconds per simulated second of the in-process loop and where they go: ``plant`` (the
    integration over each exchange interval, events, synchronism check), ``frame`` (network solution
    and PMU noise at the frame instant), ``record`` (trajectory sample), ``estimators`` (the bank's
    update of all 16 UKFs), ``laws`` (the 16 laws and the loop's per-generator glue).  Measured with
    perf_counter around each part of :meth:`Simulation.run`'s loop (same order, same work).  ``grid``: the
    case (default the 68-bus system); ``scenario`` (a name or a Scenario): default :func:`fault_of` it."""
    from grid_sim_node.scenario import Scenario, load_scenario
    from lyapgrid.closed_loop import build_run
    sc = fault_of(grid)[0] if scenario is None else scenario
    sc = sc if isinstance(sc, Scenario) else load_scenario(sc, grid)
    sim, loop = build_run(sc, controllers=law, states=states, tve_pct=tve_pct, grid=grid)
    acc = dict(plant=0.0, frame=0.0, record=0.0, estimators=0.0, laws=0.0)
    bank = loop.bank
    if bank is not None:
        update = bank.update

        def timed_update(*a, **k):
            t = time.perf_counter()
            out = update(*a, **k)
            acc["estimators"] += time.perf_counter() - t
            return out
        bank.update = timed_update
    pc = time.perf_counter
    n = int(round(sim_seconds / sim.T))
    t_all = pc()
    for _ in range(n):
        t0 = pc()
        fr = sim.frame()
        t1 = pc()
        sim.trajectory.append(sim)
        t2 = pc()
        cmd = loop(fr, sim)
        t3 = pc()
        sim.apply(cmd)
        sim.advance()
        t4 = pc()
        acc["frame"] += t1 - t0
        acc["record"] += t2 - t1
        acc["laws"] += t3 - t2
        acc["plant"] += t4 - t3
        if not sim.in_synchronism:
            break
    total = pc() - t_all
    acc["laws"] -= acc["estimators"]
    simulated = sim.k * sim.T
    out = {k: v / simulated for k, v in acc.items()}
    out.update(total=total / simulated, simulated_s=simulated, in_synchronism=sim.in_synchronism,
               law=law, states=states)
    return out


def run(opts, progress):
    from .common import available_laws
    from .cost import on_paper_grid, study_case
    laws = opts.get("controller") or available_laws(LAWS)
    frames, repeat = int(opts.get("frames", 300) or 300), int(opts.get("repeat", 3) or 3)
    sim_s = float(opts.get("sim_seconds", 5.0) or 5.0)
    case, dyr, grid = study_case(opts)
    ctxs, rec = record_inputs(frames, grid=grid)
    n = len(ctxs)
    progress(f"recorded {len(rec)} frames x {n} machines")
    res = {"laws": {}, "order": list(laws), "frames": len(rec), "repeat": repeat,
           "flop_method": "estimated from the code line by line (FLOP_COUNTS), elementary functions weighted "
                          f"{SPECIAL_WEIGHT}", "exchange_rate_hz": 100.0,
           "paper": {"flops_bound": PAPER_FLOPS_BOUND, "s_per_100_s": PAPER_S_PER_100S},
           "case": grid.name, "machines": grid.n_gen, "machines_timed": n, "inputs_fault": fault_of(grid)[1]}
    paper = on_paper_grid(res)
    for law in laws:
        us = time_law(law, ctxs, rec, repeat)
        fc = flop_count(law) if law in FLOP_COUNTS else {"flops_per_step": None, "arithmetic": None,
                                                          "special": None, "items": []}
        sps = closed_loop_speed(law, sim_s, grid=grid)
        res["laws"][law] = {"us_per_step": us, "us_per_frame_16": 16 * us, "us_per_frame": n * us,
                            "flops_per_step": fc["flops_per_step"], "arithmetic_flops": fc["arithmetic"],
                            "special_calls": fc["special"],
                            "flops_per_s_at_100hz": None if fc["flops_per_step"] is None else 100.0 * fc["flops_per_step"],
                            "s_per_sim_s": sps, "flop_items": fc["items"]}
        if paper:
            res["laws"][law]["paper_s_per_sim_s"] = PAPER_S_PER_100S.get(law, float("nan")) / 100.0
        progress(f"{law}: {us:.1f} us/step, {fc['flops_per_step']} flops/step, {sps:.3f} s per simulated s")
    base = res["laws"].get("LYP1", {}).get("s_per_sim_s")
    if base:
        for law, v in res["laws"].items():
            v["closed_loop_ratio_to_LYP1"] = v["s_per_sim_s"] / base
            if paper:
                v["paper_ratio_to_LYP1"] = PAPER_S_PER_100S.get(law, float("nan")) / PAPER_S_PER_100S["LYP1"]
    return res


def render(res) -> str:
    from .common import md_table
    from .cost import on_paper_grid
    paper = on_paper_grid(res)
    rows = []
    for law in res["order"]:
        v = res["laws"][law]
        rows.append([law, v["us_per_step"], v["flops_per_step"], v["special_calls"], v["flops_per_s_at_100hz"],
                     v["s_per_sim_s"], v.get("closed_loop_ratio_to_LYP1", "")]
                    + ([v["paper_s_per_sim_s"], v.get("paper_ratio_to_LYP1", "")] if paper else []))
    t = md_table(["law", "us per step (1 machine)", "flops per step", "of which elem. functions",
                  "flops/s at 100 Hz", "closed loop s per sim s (true states)", "ratio to LYP1"]
                 + (["paper s per sim s (with DSE)", "paper ratio"] if paper else []), rows)
    n = res.get("machines_timed", 16)
    if paper:
        return (f"{t}\n\nTiming: {res['frames']} recorded frames x {n} machines, best of {res['repeat']}.  "
                f"FLOPs: {res['flop_method']}.\n"
                "paper: all Lyapunov designs below 1e5 FLOPS; 0.29-0.39 s per simulated second on a PC (with DSEs).")
    return (f"case {res['case']} ({res['machines']} machines, {n} with a law); recorded inputs: the fault at "
            f"{res['inputs_fault']}\n\n{t}\n\nTiming: {res['frames']} recorded frames x {n} machines, best of "
            f"{res['repeat']}.  FLOPs: {res['flop_method']} (per machine, the same on every case).\n"
            "paper: all Lyapunov designs below 1e5 FLOPS per machine; its seconds per simulated second are the "
            "68-bus system's (no paper column here).")


def figures(res, out):
    return []
