"""The paper's performance indices as pure functions of a recorded run (NOTES section 6).

Every function takes plain arrays, so the same code scores in-process trajectories
(``Trajectory.arrays()``) and runs rebuilt from rosbags (``lyapgrid.bag_reader``).  A "run"
dict has at least ``t`` (K,), ``X`` (K, n) with ``state_names`` ("omega_G13", ...), ``efd``
(K, 16), ``Vt`` (K, 16) and ``H`` (16,) on the system base.

Units: omega is the per-unit speed deviation (slip), angles in rad, voltages in pu.
"""
from __future__ import annotations

import math

import numpy as np

from machine_models import SIXTH_STATES

N_GEN = 16

#: Units of the sixth-order states as recorded (plant, estimates, DSE RMSE).
STATE_UNITS = {"delta": "rad", "omega": "pu", "Ed": "pu", "Eq": "pu", "psi1d": "pu", "psi2q": "pu"}
#: Units of the indices, for every printed table.  CE and SD are sums over the 16 machines and the
#: samples of the window (100 Hz; 1501 samples for Table III's 10-25 s), not rates: SD adds rad^2
#: (COI angle) and pu^2 (COI speed, fluxes).  W_tk = k_n * total variation of sum M_i S_i^2 with
#: M_i = 2 H_i (s) and k_n = 1/sum M (1/s), so pu^2.
INDEX_UNITS = {"CE": "pu^2", "SD": "rad^2 + pu^2", "total_cost": "pu^2 + rad^2", "W_tk": "pu^2",
               "VR_avg": "%", "VR_max": "%", "final_frequency_hz": "Hz", "max_efd_drift_pu": "pu",
               "max_angle_from_coi_deg": "deg", "final_slip_pu": "pu"}


def block(run: dict, state: str) -> np.ndarray:
    """(K, n) trajectory of one state kind, e.g. ``block(run, "omega")``; n = the machines of the run's case
    (len(H); 16 for the 68-bus system)."""
    names = list(run["state_names"])
    i = names.index(f"{state}_G01")
    n = len(run["H"]) if "H" in run else N_GEN
    return np.asarray(run["X"])[:, i:i + n]


def window_mask(t, t0, t1):
    """Samples t0 <= t <= t1 (inclusive, tolerant to float rounding of the 100 Hz grid)."""
    t = np.asarray(t)
    return (t >= t0 - 1e-9) & (t <= t1 + 1e-9)


def coi(run: dict):
    """Centre-of-inertia angle (rad) and speed (pu), weights M_i = 2 H_i (system base)."""
    M = 2.0 * np.asarray(run["H"])
    d, w = block(run, "delta"), block(run, "omega")
    return d @ M / M.sum(), w @ M / M.sum()


def reference_index(t, t_ref):
    """Index of the last sample strictly before t_ref (the pre-disturbance reference, t_ref^-)."""
    t = np.asarray(t)
    k = np.nonzero(t < t_ref - 1e-9)[0]
    return int(k[-1]) if len(k) else 0


def control_effort(run: dict, t0=10.0, t1=25.0, t_ref=None) -> float:
    """CE (32): sum over machines and samples in [t0, t1] of (Efd - Efd_ref)^2.

    Efd_ref is Efd just before ``t_ref`` (default t0): for LYP1/LYP2 that is their shifted
    operating point (NOTES 6.2 [choice])."""
    t = np.asarray(run["t"])
    k0 = reference_index(t, t0 if t_ref is None else t_ref)
    m = window_mask(t, t0, t1)
    efd = np.asarray(run["efd"])
    return float(np.sum((efd[m] - efd[k0]) ** 2))


def state_deviation(run: dict, t0=10.0, t1=25.0, t_ref=None, frame="coi") -> float:
    """SD (33): sum over machines and samples of ||x_i - x_i,ref||^2, x = (delta, omega, E'd, E'q, psi1d, psi2q).

    frame "coi" [NOTES C18 default]: delta and omega referenced to the centre of inertia (the
    common drift under a persistent frequency offset is removed); "literal": absolute delta in rad
    and omega in rad/s, as a diagnostic."""
    t = np.asarray(run["t"])
    k0 = reference_index(t, t0 if t_ref is None else t_ref)
    m = window_mask(t, t0, t1)
    parts = {s: block(run, s) for s in SIXTH_STATES}
    if frame == "coi":
        dc, wc = coi(run)
        parts["delta"] = parts["delta"] - dc[:, None]
        parts["omega"] = parts["omega"] - wc[:, None]
    elif frame == "literal":
        parts["omega"] = parts["omega"] * (2 * math.pi * 60.0)
    else:
        raise ValueError(f"unknown SD frame {frame!r} (coi or literal)")
    return float(sum(np.sum((x[m] - x[k0]) ** 2) for x in parts.values()))


def cost(run: dict, t0=10.0, t1=25.0, t_ref=None, frame="coi") -> dict:
    ce = control_effort(run, t0, t1, t_ref)
    sd = state_deviation(run, t0, t1, t_ref, frame)
    return {"CE": ce, "SD": sd, "total": ce + sd}


def transient_energy(run: dict, t_end=30.0, k_n=None) -> dict:
    """W_tk (34)-(35): k_n * total variation of W_t = sum_i M_i S_i^2, S_i = omega_i - omega_COI (pu).

    M_i = 2 H_i on the system base; k_n defaults to 1/sum(M) [NOTES C19].  Returns the raw value
    and k_n so that ratios (the meaningful part) can be formed by the caller."""
    t = np.asarray(run["t"])
    M = 2.0 * np.asarray(run["H"])
    _, wc = coi(run)
    S = block(run, "omega") - wc[:, None]
    Wt = (S ** 2) @ M
    m = t <= t_end + 1e-9
    kn = 1.0 / M.sum() if k_n is None else k_n
    return {"W_tk": float(kn * np.sum(np.abs(np.diff(Wt[m])))), "k_n": kn}


def voltage_regulation(run: dict, t_event: float, window=1.0, post=20.0) -> dict:
    """VR (36): VR_i = 100 (Vt_i0 - Vt_i,inf)/Vt_i0, Vt_i0 just before the event, Vt_i,inf the mean
    over the last ``window`` s of a ``post``-second post-event window [NOTES C20]."""
    t = np.asarray(run["t"])
    Vt = np.asarray(run["Vt"])
    k0 = reference_index(t, t_event)
    t_stop = min(t_event + post, t[-1])
    m = window_mask(t, t_stop - window, t_stop)
    v0 = Vt[k0]
    vinf = Vt[m].mean(axis=0)
    vr = 100.0 * (v0 - vinf) / v0
    return {"VR": vr, "VR_avg": float(np.mean(np.abs(vr))), "VR_max": float(np.max(np.abs(vr)))}


def rmse(estimate: np.ndarray, truth: np.ndarray, axis=0) -> np.ndarray:
    """Root-mean-square error along time."""
    e = np.asarray(estimate) - np.asarray(truth)
    return np.sqrt(np.mean(e ** 2, axis=axis))


def synchronism(run: dict, slip_tol=1e-3) -> dict:
    """Loss-of-synchronism criterion [NOTES C17]: some |delta_i - delta_COI| > 180 deg at any time,
    or a residual max |omega_i - omega_COI| > ``slip_tol`` pu at the end of the run."""
    dc, wc = coi(run)
    sep = np.abs(block(run, "delta") - dc[:, None])
    finite = np.all(np.isfinite(np.asarray(run["X"])))
    max_sep = float(np.degrees(np.max(sep))) if finite else math.inf
    resid = float(np.max(np.abs(block(run, "omega")[-1] - wc[-1]))) if finite else math.inf
    return {"stable": bool(finite and max_sep <= 180.0 and resid <= slip_tol),
            "max_angle_from_coi_deg": max_sep, "final_slip_pu": resid}


def new_steady_state(run: dict, window=2.0) -> dict:
    """System frequency (Hz) and Efd at the end of an undisturbed run (NOTES 1.5, Fig. 5)."""
    t = np.asarray(run["t"])
    m = t >= t[-1] - window
    _, wc = coi(run)
    efd = np.asarray(run["efd"])
    return {"freq_hz": float(60.0 * (1.0 + wc[m].mean())),
            "efd_shift": (efd[m].mean(axis=0) - efd[0]).tolist()}


def oscillation_modes(run: dict, t0: float, t1: float, fmin=0.1, fmax=2.5, fs=20.0, rel_tol=1e-3,
                      max_order=40, max_zeta=0.6) -> list:
    """Electromechanical modes in a window of a run, by the matrix pencil method on the 16 machines'
    speeds relative to the centre of inertia (all channels share the modes; the COI removes the common
    frequency drift of the governors).  The signals are resampled to ``fs`` Hz (0.1-2.5 Hz modes), the
    pencil parameter is a third of the samples, the model order the singular values above ``rel_tol``
    of the largest.  Kept: the oscillatory modes, ``fmin <= f <= fmax`` and damping ratio below
    ``max_zeta`` (more damped ones are not oscillations one watches, and their amplitudes are
    ill-conditioned: fitted with them, a fast decay and its neighbours cancel at huge amplitudes).
    Their complex amplitudes are fitted together by least squares.  Returns them sorted by
    amplitude (largest first): ``freq_hz``, ``damping_ratio`` (-sigma/|s|), ``sigma`` (1/s; > 0 grows),
    ``amplitude`` (norm over the channels of the mode's amplitude at t0, pu).  Checked against the
    linearized loop's modes in ``tests/test_link_loop.py`` (small disturbance, PSS)."""
    t = np.asarray(run["t"], dtype=float)
    m = window_mask(t, t0, t1)
    _, wc = coi(run)
    y = block(run, "omega")[m] - wc[m][:, None]
    tw = t[m]
    if len(tw) < 20 or not np.all(np.isfinite(y)):
        return []
    step = max(1, int(round(1.0 / (fs * np.median(np.diff(tw))))))
    y = y[::step]
    dt = float(np.median(np.diff(tw[::step])))
    y = y - y.mean(axis=0)
    N = len(y)
    L = N // 3
    H = np.vstack([np.lib.stride_tricks.sliding_window_view(y[:, c], L + 1) for c in range(y.shape[1])])
    _, S, Vh = np.linalg.svd(H, full_matrices=False)
    M = int(min(max_order, np.sum(S > rel_tol * S[0])))
    if M < 2:
        return []
    V = Vh[:M].T
    z = np.linalg.eigvals(np.linalg.pinv(V[:-1]) @ V[1:])
    z = z[np.abs(z) > 1e-9]
    s = np.log(z) / dt
    f = s.imag / (2 * np.pi)
    zeta = -s.real / np.abs(s)
    keep = (f >= fmin) & (f <= fmax) & (zeta < max_zeta)
    if not keep.any():
        return []
    zk = np.concatenate([z[keep], np.conj(z[keep])])           # each oscillation with its conjugate
    Z = zk[None, :] ** np.arange(N)[:, None]
    B, *_ = np.linalg.lstsq(Z, y.astype(complex), rcond=None)
    amp = 2.0 * np.linalg.norm(B[:keep.sum()], axis=1)
    out = [{"freq_hz": float(fi), "damping_ratio": float(zi), "sigma": float(si.real), "amplitude": float(ai)}
           for fi, zi, si, ai in zip(f[keep], zeta[keep], s[keep], amp)]
    return sorted(out, key=lambda d: -d["amplitude"])


def oscillation_damping(run: dict, t0: float, t1: float, significant=0.1, **kw) -> dict:
    """The dominant mode (largest amplitude) and the least damped significant mode (amplitude at least
    ``significant`` of the dominant one) of :func:`oscillation_modes`; None entries when no oscillatory
    mode is found (every oscillation damped beyond ``max_zeta``)."""
    modes = oscillation_modes(run, t0, t1, **kw)
    if not modes:
        return {"dominant": None, "least_damped": None, "n_modes": 0}
    big = [d for d in modes if d["amplitude"] >= significant * modes[0]["amplitude"]]
    return {"dominant": modes[0], "least_damped": min(big, key=lambda d: d["damping_ratio"]), "n_modes": len(modes)}
