"""lyapgrid modes: small-signal analysis of the sampled closed loop (paper VI-D, Tables I-II, Figs. 6-7)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

NAME = "modes"
HELP = ("linearize the closed loop (one-exchange-step map), eigenvalues, damping, participation factors, "
        "inter-area modes; Table I/II form, eigenvalue plot and JSON")

PAPER_TABLE_I = {
    "AVR": [(-0.44, 0.40), (0.94, 0.53), (-3.86, 0.61), (3.32, 0.78)],
    "PSS": [(15.72, 0.35), (14.78, 0.52), (4.69, 0.54), (3.50, 0.77)],
    "LYP1": [(83.17, 0.06), (35.35, 0.10), (32.59, 0.14), (26.26, 0.24)],
    "LYP2": [(99.48, 0.09), (99.90, 0.10), (32.13, 0.66)],
    "LYPF1": [(83.17, 0.06), (37.66, 0.10), (33.53, 0.14), (27.60, 0.24)],
    "LYPF2": [(36.01, 0.31), (20.21, 0.49), (24.58, 0.52), (19.63, 0.73)],
}


def add_arguments(p):
    p.add_argument("--controller", default="PSS",
                   help="law for every generator (AVR = open loop, PSS, or any registered law) or 16 comma-separated names")
    p.add_argument("--scenario", default="none", help="operating point (scenario name or TOML; its events are ignored)")
    p.add_argument("--band", type=float, nargs=2, default=(0.1, 1.0), metavar=("FMIN", "FMAX"),
                   help="inter-area frequency band, Hz (default 0.1 1.0)")
    p.add_argument("--fmax", type=float, default=2.0, help="list oscillatory modes from 0.1 Hz up to this (default 2)")
    p.add_argument("--settle", type=float, default=None,
                   help="run the base case this many seconds first and linearize at the final state "
                        "(LYP1/LYP2 shifted equilibrium)")
    p.add_argument("--exchange-dt", type=float, default=0.01, help="exchange interval, s (default 0.01)")
    p.add_argument("--dt", type=float, default=0.005, help="RK4 step, s (default 0.005)")
    p.add_argument("--no-governor", action="store_true", help="hold Tm constant (no TGOV1)")
    p.add_argument("--top", type=int, default=5, help="participation factors listed per mode (default 5)")
    p.add_argument("--out", default="runs/modes", help="output folder (modes.json, eigenvalues.png)")
    p.add_argument("--no-plot", action="store_true")


def eigen_plot(res, path: Path, title: str):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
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


def run(args):
    from dataclasses import replace

    from grid_sim_node.plant import PlantConfig

    from ..cli import UserError
    from ..linearize import LinearizationError, closed_loop_modes
    if args.band[0] < 0 or args.band[1] <= args.band[0]:
        raise UserError(f"--band must be 0 <= FMIN < FMAX, got {args.band[0]} {args.band[1]}")
    if not (args.dt > 0 and args.exchange_dt > 0):
        raise UserError("--dt and --exchange-dt must be positive")
    if args.settle is not None and not (args.settle > 0):
        raise UserError(f"--settle must be positive, got {args.settle}")
    controller = args.controller
    if "," in controller:
        controller = [c.strip() for c in controller.split(",")]
    cfg = replace(PlantConfig(), dt=args.dt, governors=not args.no_governor)
    try:
        res = closed_loop_modes(controller, args.scenario, band=tuple(args.band), config=cfg,
                                exchange_dt=args.exchange_dt, settle=args.settle)
    except LinearizationError as e:
        raise UserError(str(e)) from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    label = controller if isinstance(controller, str) else "mixed"
    doc = res.to_dict(0.1, args.fmax, args.top)
    doc["table"] = [{k: v for k, v in r.items() if k != "top_npf_short"} for r in res.table_rows(args.top)]
    if isinstance(controller, str) and controller in PAPER_TABLE_I:
        doc["paper_table_I"] = [{"damping_pct": z, "freq_hz": f} for z, f in PAPER_TABLE_I[controller]]
    full = dict(doc, all_eigenvalues=res.all_eigenvalues_dict(), state_names=list(res.state_names))
    (out / "modes.json").write_text(json.dumps(full, indent=1, default=_j))
    doc["output"] = str(out / "modes.json")
    if not args.no_plot:
        doc["plot"] = str(eigen_plot(res, out / "eigenvalues.png", f"closed-loop eigenvalues, {label}"))
    if not args.json:
        _print(res, doc, label, args)
    return doc


def _j(o):
    from lyapgrid.cli import _jsonable
    return _jsonable(o)


def _print(res, doc, label, args):
    m = res.meta
    st = m["stationarity"]
    print(f"modal analysis: controller {label}, operating point '{m['scenario']}', "
          f"{len(res.state_names)} states (+{len(m['frozen_states'])} constant states removed), "
          f"step map T = {m['exchange_dt']} s")
    print(f"linearization point: {'stationary' if st['stationary'] else 'NOT stationary'} "
          f"(max rate {st['max_rate']:.1e}, common angle drift {st['common_drift']:.1e} rad/s"
          + (f", after {st['settle_s']:.0f} s settle" if st["settle_s"] else "") + ")")
    if m.get("warning"):
        print("WARNING: " + m["warning"])
    for z in res.zero_modes:
        print(f"zero eigenvalue (excluded): {z['eigenvalue'][0]:+.2e}  {z['explanation']}")
    print()
    print(res.format_tables(args.top))
    if isinstance(label, str) and label in PAPER_TABLE_I:
        print("paper Table I " + label + ": " + "  ".join(f"{z:.2f}/{f:.2f}" for z, f in PAPER_TABLE_I[label]))
    u = res.unstable_counts()
    print()
    print(f"unstable: {u['unstable_eigenvalues']} eigenvalues ({u['unstable_oscillatory_pairs']} oscillatory pairs, "
          f"{u['unstable_real']} real); {u['unstable_modes_0p1_2hz']} modes in 0.1-2 Hz; "
          f"{u['unstable_inter_area']} inter-area")
    print(f"oscillatory modes 0.1-{args.fmax:g} Hz ({len(doc['modes'])}):")
    for md in res.oscillatory_modes(0.1, args.fmax):
        tag = "inter-area" if md.inter_area else ("electromech." if md.electromechanical else "")
        print(f"  {md.freq_hz:6.3f} Hz {md.damping_pct:7.2f} %  {tag:<12s} top: "
              + ", ".join(f"{n} {v:.2f}" for n, v in md.top(3)))
    t = m["timing_s"]
    print(f"linearization + eigen + participation {t['linearize_eigen_total']:.2f} s")
    print(f"wrote {doc['output']}" + (f" and {doc['plot']}" if "plot" in doc else ""))
