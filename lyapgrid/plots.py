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
    w = a["X"][:, i0:i0 + 16]
    M = 2 * a["H"]
    return w - (w @ M / M.sum())[:, None]


def run_figures(a: dict, out: Path, title: str) -> list:
    """Slips of all machines (COI), terminal voltages of G1, G8, G13, and the 60-61 intertie flow."""
    out = Path(out)
    files = []
    t = a["t"]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    s = _slips(a)
    for i in range(16):
        ax.plot(t, s[:, i], lw=0.9, label=f"G{i + 1}")
    ax.set_xlabel("time (s)"); ax.set_ylabel("slip from COI (pu)"); ax.set_title(f"Machine slips - {title}")
    ax.legend(ncol=8, fontsize=6, loc="upper right"); ax.grid(alpha=0.3)
    fig.tight_layout(); f = out / "slips.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    fig, ax = plt.subplots(figsize=(8, 4))
    for g in (1, 8, 13):
        ax.plot(t, a["Vt"][:, g - 1], label=f"G{g}")
    ax.set_xlabel("time (s)"); ax.set_ylabel("terminal voltage (pu)"); ax.set_title(f"Terminal voltages - {title}")
    ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout(); f = out / "terminal_voltages.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, 100 * a["intertie_60_61_p"])
    ax.set_xlabel("time (s)"); ax.set_ylabel("P 60->61 (MW)"); ax.set_title(f"Intertie 60-61 flow - {title}")
    ax.grid(alpha=0.3)
    fig.tight_layout(); f = out / "intertie_60_61.png"; fig.savefig(f, dpi=110); plt.close(fig); files.append(f)
    return files
