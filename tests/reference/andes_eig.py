"""The eigenvalue table both ANDES reference scripts write (``andes/make_reference.py``,
``andes_cases/make_dynamic_reference.py``); like them it imports nothing from the project."""
from __future__ import annotations

import csv
import math

import numpy as np


def write_eigenvalues(ss, path):
    """Run ANDES's eigenvalue analysis on the initialized system ``ss`` and write every eigenvalue with the
    share of rotor angle and speed states in its participation (|w_ki| |phi_ki| from ANDES's left and right
    eigenvectors ``EIG.W``, ``EIG.N``) to ``path``; returns the number of eigenvalues."""
    ss.EIG.run()
    mu = np.asarray(ss.EIG.mu)
    part = np.abs(np.asarray(ss.EIG.W)) * np.abs(np.asarray(ss.EIG.N))
    names = list(ss.dae.x_name)
    em = [k for k, n in enumerate(names) if n.split()[0] in ("delta", "omega")]
    if len(em) != 2 * ss.GENROU.n:
        raise RuntimeError(f"rotor angle/speed states not found in ANDES's state names: {names[:8]} ...")
    share = part[em].sum(axis=0) / np.maximum(part.sum(axis=0), 1e-300)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["re", "im", "freq_hz", "damping_pct", "em_share"])
        for lam, s in zip(mu, share):
            z = -lam.real / abs(lam) * 100 if abs(lam) > 0 else 0.0
            w.writerow([f"{lam.real:.12e}", f"{lam.imag:.12e}", f"{lam.imag / (2 * math.pi):.9f}", f"{z:.9f}",
                        f"{s:.6f}"])
    return len(mu)
