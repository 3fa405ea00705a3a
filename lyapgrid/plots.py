"""Matplotlib figures of a run (Agg backend, PNG files)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _slips(a):
    names = list(a["state_names"])
    i0 = names.index("omega_G01")
    M = 2 * np.asarray(a["H"], dtype=float)
    w = a["X"][:, i0:i0 + len(M)]
    return w - (w @ M / M.sum())[:, None]


def mark(ax, marks):
    """Vertical dotted lines at (t, label) marks (law swaps), labelled at the top of the axes."""
    for t, label in marks or ():
        ax.axvline(t, color="0.3", ls=":", lw=1.0)
        ax.annotate(label, (t, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -10),
                    textcoords="offset points", fontsize=7, color="0.3")


def run_figures(a: dict, out: Path, title: str, marks=()) -> list:
    """Slips of all machines (COI), terminal voltages of G1, G8, G13, and the 60-61 intertie flow (68-bus case).
    ``marks``: (t, label) vertical lines, e.g. mid-run law swaps."""
    out = Path(out)
    files = []
    t = a["t"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    s = _slips(a)
    n = s.shape[1]
    for i in range(n):
        ax.plot(t, s[:, i], lw=0.9, label=f"G{i + 1}")
    mark(ax, marks)
    ax.set_xlabel("time (s)"); ax.set_ylabel("slip from COI (pu)"); ax.set_title(f"Machine slips - {title}", fontsize=9)
    if n <= 32:
        ax.legend(ncol=8, fontsize=6, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout(); f = out / "slips.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    fig, ax = plt.subplots(figsize=(8, 4))
    for g in ((1, 8, 13) if n >= 13 else sorted({1, (n + 1) // 2, n})):   # another case: first, middle, last
        ax.plot(t, a["Vt"][:, g - 1], label=f"G{g}")
    mark(ax, marks)
    ax.set_xlabel("time (s)"); ax.set_ylabel("terminal voltage (pu)")
    ax.set_title(f"Terminal voltages - {title}", fontsize=9)
    ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout(); f = out / "terminal_voltages.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    if not np.any(a["intertie_60_61_p"]):          # a case without the 68-bus system's 60-61 intertie
        return files
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, 100 * a["intertie_60_61_p"])
    mark(ax, marks)
    ax.set_xlabel("time (s)"); ax.set_ylabel("P 60->61 (MW)"); ax.set_title(f"Intertie 60-61 flow - {title}", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout(); f = out / "intertie_60_61.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    return files


def eigen_plot(res, path: Path, title: str):
    """Eigenvalues of a ModalResult near the imaginary axis (real part 1/s, frequency Hz), inter-area
    modes circled and labelled with their damping, 5 % and 10 % damping lines."""
    zero = {z["index"] for z in res.zero_modes}
    lam = np.array([l for i, l in enumerate(res.eigenvalues) if i not in zero and np.isfinite(l)])
    fig, ax = plt.subplots(figsize=(7.5, 5.5))
    sel = (lam.real > -6) & (np.abs(lam.imag) < 2 * np.pi * 2.2)
    ax.plot(lam.real[sel], lam.imag[sel] / (2 * np.pi), "x", color="0.4", ms=5, label="eigenvalues")
    ia = res.inter_area_modes()
    if ia:
        ax.plot([m.eigenvalue.real for m in ia], [m.eigenvalue.imag / (2 * np.pi) for m in ia], "o",
                mfc="none", mec="crimson", ms=10, mew=1.8, label="inter-area modes")
        for j, m in enumerate(ia, 1):
            ax.annotate(f"M{j} {m.damping_pct:.1f}%", (m.eigenvalue.real, m.eigenvalue.imag / (2 * np.pi)),
                        textcoords="offset points", xytext=(6, 4), fontsize=8, color="crimson")
    fmax = 2.2
    for z, ls in ((0.05, "--"), (0.10, ":")):
        w = np.linspace(0, 2 * np.pi * fmax, 10)
        sig = -z / np.sqrt(1 - z * z) * w
        ax.plot(sig, w / (2 * np.pi), ls, color="tab:blue", lw=1, label=f"{100 * z:.0f} % damping")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlim(-6, max(1.0, 1.1 * lam.real[sel].max() if sel.any() else 1.0))
    ax.set_ylim(0, fmax)
    ax.set_xlabel("real part (1/s)")
    ax.set_ylabel("frequency (Hz)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
