"""lyapgrid modes: small-signal analysis of the sampled closed loop (paper VI-D, Tables I-II, Figs. 6-7)."""
from __future__ import annotations

NAME = "modes"
HELP = ("linearize the closed loop (one-exchange-step map), eigenvalues, damping, participation factors, "
        "inter-area modes; Table I/II form, eigenvalue plot and JSON")



def add_arguments(p):
    from ._common import add_plant_arguments
    p.add_argument("--controller", default="PSS",
                   help="law for every generator (AVR = open loop, PSS, or any registered law) or 16 comma-separated names")
    p.add_argument("--scenario", default="none", help="operating point (scenario name or TOML; its events are ignored)")
    p.add_argument("--band", type=float, nargs=2, default=(0.1, 1.0), metavar=("FMIN", "FMAX"),
                   help="inter-area frequency band, Hz (default 0.1 1.0)")
    p.add_argument("--fmax", type=float, default=2.0, help="list oscillatory modes from 0.1 Hz up to this, Hz (default 2)")
    p.add_argument("--settle", type=float, default=None,
                   help="run the base case this many seconds first and linearize at the final state "
                        "(LYP1/LYP2 shifted equilibrium)")
    add_plant_arguments(p, exchange_dt_default=0.01)
    from ._common import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--top", type=int, default=5, help="participation factors listed per mode (default 5)")
    p.add_argument("--out", default="runs/modes", help="output folder (modes.json, eigenvalues.png)")
    p.add_argument("--no-plot", action="store_true", help="write no eigenvalue plot")


def run(args):
    from ..errors import UserError
    from ..linearize import LinearizationError, closed_loop_modes, write_modes
    from ._common import check_positive, plant_config
    if args.band[0] < 0 or args.band[1] <= args.band[0]:
        raise UserError(f"--band must be 0 <= FMIN < FMAX, got {args.band[0]} {args.band[1]}")
    check_positive(args.exchange_dt, "--exchange-dt")
    check_positive(args.fmax, "--fmax")
    if args.settle is not None:
        check_positive(args.settle, "--settle")
    controller = args.controller
    if "," in controller:
        controller = [c.strip() for c in controller.split(",")]
    from grid_sim_node.data import imported_case
    grid = imported_case(args.case, args.dyr)                 # another case: its areas name the inter-area modes
    try:
        res = closed_loop_modes(controller, args.scenario, band=tuple(args.band), config=plant_config(args),
                                exchange_dt=args.exchange_dt, settle=args.settle, grid=grid)
    except LinearizationError as e:
        raise UserError(str(e)) from None
    doc = write_modes(res, args.out, fmax=args.fmax, top=args.top, plot=not args.no_plot)
    if not args.json:
        _print(res, doc, args)
    return doc


def _print(res, doc, args):
    from ..linearize import PAPER_TABLE_I
    m = res.meta
    label = doc["label"]
    st = m["stationarity"]
    print(f"modal analysis: case {m.get('case', 'ieee68')}, controller {label}, operating point '{m['scenario']}', "
          f"{len(res.state_names)} states (+{len(m['frozen_states'])} constant states removed), "
          f"step map T = {m['exchange_dt']} s")
    print(f"linearization point: {'stationary' if st['stationary'] else 'NOT stationary'} "
          f"(max rate {st['max_rate']:.1e}, common angle drift {st['common_drift']:.1e} rad/s"
          + (f", after {st['settle_s']:.0f} s settle" if st["settle_s"] else "") + ")")
    if m.get("warning"):
        print("WARNING: " + m["warning"])
    for z in res.zero_modes:
        print(f"zero eigenvalue (excluded): {z['eigenvalue'][0]:+.2e} 1/s  {z['explanation']}")
    print()
    print(res.format_tables(args.top))
    if label in PAPER_TABLE_I and m.get("case", "ieee68") == "ieee68":
        print("paper Table I " + label + " (damping % / Hz): "
              + "  ".join(f"{z:.2f}/{f:.2f}" for z, f in PAPER_TABLE_I[label]))
    u = res.unstable_counts()
    listed = res.oscillatory_modes(0.1, args.fmax)
    ia = [md for md in listed if md.inter_area]
    print()
    print(f"unstable eigenvalues (Re > 0, zero modes excluded): {u['unstable_eigenvalues']} "
          f"({u['unstable_oscillatory_pairs']} oscillatory pairs, {u['unstable_real']} real)")
    print(f"oscillatory modes 0.1-{args.fmax:g} Hz: {len(listed)}, of which {sum(md.unstable for md in listed)} "
          f"unstable; inter-area among them: {len(ia)}, of which {sum(md.unstable for md in ia)} unstable")
    for md in listed:
        tag = "inter-area" if md.inter_area else ("electromech." if md.electromechanical else "")
        print(f"  {md.freq_hz:6.3f} Hz {md.damping_pct:7.2f} %  {tag:<12s} {'UNSTABLE' if md.unstable else '':<8s} top: "
              + ", ".join(f"{n} {v:.2f}" for n, v in md.top(3)))
    t = m["timing_s"]
    print(f"linearization + eigen + participation {t['linearize_eigen_total']:.2f} s")
    print(f"wrote {doc['output']}" + (f" and {doc['plot']}" if "plot" in doc else ""))
