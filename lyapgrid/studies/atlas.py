"""Transient-stability atlas: the CCT of every bus fault, cleared by opening each line at the bus, per law.

The N-1 screening of transient-stability tools: for every bus of the grid and every circuit at that
bus, a three-phase fault at t = 1 s cleared by opening that circuit; for each controller (and PMU
noise seed) the CCT by ``cct.bisect_cct`` (the paper's study, the same criterion C17 and tolerance),
plus the transient energy W_tk of the same fault cleared after a reference time (``cct.wtk_run``).
A clearing that islands part of the grid (a generator's step-up transformer, the radial buses 19-20)
is not screened: the loss-of-synchronism criterion would judge the disconnected machine, not the
fault; those circuits are listed in the result (``excluded``).

Each (bus, line, controller, seed) is one *case*, one task of ``lyapgrid.execution`` (the embedded
Dask cluster, or ``--scheduler``).  Cases are appended to ``--out``/atlas.csv as they finish, one row
each with every setting and the code version, so an interrupted atlas run again with the same
``--out`` computes only the missing cases; a table made with other settings or another code version is
refused, never mixed.  When every case is in, the table is rewritten sorted, so its rows do not
depend on the order the cases finished in.
"""
from __future__ import annotations

import csv
import io
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lyapgrid.errors import UserError
from lyapgrid.execution import add_execution_arguments, engine_options, map_tasks, session
from lyapgrid.options import add_exciter_argument, exciter_choice

from .cct import FAULTS, Fault, bisect_cct, wtk_of, wtk_run
from .common import LAWS_PAPER, md_table

NAME = "atlas"
TITLE = "Transient-stability atlas: CCT of every bus fault and every clearing line, per controller"
PAPER_BUSES = tuple(FAULTS)                 # 54, 47, 60
TABLE = "atlas.csv"
OUT_HELP = ("folder for atlas.csv (one row per case, written as each finishes: the same --out resumes an "
            "interrupted atlas), atlas.md, atlas.json and the figures")
#: Columns of atlas.csv: the case, its result, how it ran, the settings (the same on every row).
CASE_COLUMNS = ("bus", "line", "circuit", "controller", "seed")
RESULT_COLUMNS = ("cct_ms", "bracket_lo_ms", "bracket_hi_ms", "simulations", "note", "W_tk", "wtk_stable")
RUN_COLUMNS = ("wall_s", "cpu_s", "worker", "finished_utc")
SETTING_COLUMNS = ("grid", "states", "tve_pct", "exciter", "governors", "tol_ms", "wtk_clear_ms", "dt_s",
                   "fault_admittance_pu", "criterion", "lyapgrid_version", "code_version")
COLUMNS = CASE_COLUMNS + RESULT_COLUMNS + RUN_COLUMNS + SETTING_COLUMNS
CRITERION = "max |delta - delta_COI| > 180 deg, or residual slip > 1e-3 pu 10 s after clearing"


def add_arguments(p):
    from lyapgrid.run_options import add_case_arguments
    add_case_arguments(p)
    p.add_argument("--controllers", nargs="+", metavar="LAW",
                   help=f"laws to screen, space- or comma-separated (default {' '.join(LAWS_PAPER)})")
    p.add_argument("--controller", action="append", metavar="LAW", help="one more law (repeatable)")
    p.add_argument("--buses", nargs="+", metavar="BUS",
                   help="fault buses, space- or comma-separated (default: every bus with a line whose "
                        "opening does not island part of the grid)")
    p.add_argument("--lines", nargs="+", metavar="A-B",
                   help="only these clearing lines (e.g. 53-54), space- or comma-separated (default every line)")
    p.add_argument("--states", choices=["true", "estimated"], default="true",
                   help="laws act on the true plant states or on the local UKF estimates (default true)")
    p.add_argument("--tve", type=float, default=0.1, help="PMU total vector error, percent (default 0.1)")
    p.add_argument("--seeds", type=int, default=1, metavar="N",
                   help="PMU noise seeds 0..N-1, one CCT each (default 1)")
    p.add_argument("--tol-ms", type=float, default=1.0, help="bisection tolerance on the fault duration, ms (default 1)")
    p.add_argument("--wtk-ms", type=float, default=180.0,
                   help="reference clearing time of the W_tk run, ms (default 180, the paper's)")
    p.add_argument("--no-wtk", action="store_true", help="skip the W_tk runs (30 s each)")
    add_exciter_argument(p)
    p.add_argument("--no-governor", action="store_true", help="hold Tm constant (no TGOV1)")
    add_execution_arguments(p)


# ------------------------------------------------------------------------------------- the cases
@dataclass(frozen=True)
class Settings:
    """Everything besides the case that the numbers depend on (one value per atlas table)."""
    states: str = "true"
    tve_pct: float = 0.1
    exciter: str = "st1a"
    governors: bool = True
    tol_ms: float = 1.0
    wtk_clear_ms: float | None = 180.0
    grid: str = "ieee68"              # the case (--case: a shipped name, a JSON file or a FILE.raw ...)
    dyr: str | None = None            # ... with its dyr

    def columns(self) -> dict:
        from grid_sim_node.plant import PlantConfig
        from lyapgrid import __version__, code_version
        cfg = PlantConfig()
        return {"grid": self.grid + (f"+{self.dyr}" if self.dyr else ""), "states": self.states, "tve_pct": self.tve_pct, "exciter": self.exciter,
                "governors": self.governors, "tol_ms": self.tol_ms, "wtk_clear_ms": self.wtk_clear_ms,
                "dt_s": cfg.dt, "fault_admittance_pu": cfg.fault_admittance, "criterion": CRITERION,
                "lyapgrid_version": __version__, "code_version": code_version()}


@dataclass(frozen=True)
class Case:
    """One task: a fault, a law, a noise seed, and the settings."""
    fault: Fault
    controller: str
    seed: int
    settings: Settings

    @property
    def key(self) -> tuple:
        return (self.fault.bus, _line(self.fault), self.fault.circuit, self.controller, self.seed)

    @property
    def label(self) -> str:
        return f"{self.fault.label}, {self.controller}" + (f", seed {self.seed}" if self.seed else "")


def _line(f: Fault) -> str:
    return f"{f.line[0]}-{f.line[1]}"


def grid_graph(grid=None):
    """The grid as a networkx MultiGraph: buses, one edge per circuit (key = branch id)."""
    import networkx as nx
    from grid_sim_node.data import load_grid
    grid = grid or load_grid()
    G = nx.MultiGraph()
    G.add_nodes_from(int(b) for b in grid.bus_numbers)
    for br in grid.raw["branches"]:
        G.add_edge(br["from"], br["to"], key=br["id"], circuit=br["circuit"], kind=br["kind"])
    return G


def contingencies(buses=None, grid=None):
    """(faults, excluded) for the fault ``buses`` (default all): a :class:`Fault` per circuit at each bus
    whose opening keeps the grid in one piece; the others as {"bus", "line", "circuit", "islands"}."""
    import networkx as nx
    from grid_sim_node.data import load_grid
    grid = grid or load_grid()
    G = grid_graph(grid)
    all_buses = [int(b) for b in grid.bus_numbers]
    if buses is None:
        buses = all_buses
    bad = [b for b in buses if b not in all_buses]
    if bad:
        raise UserError(f"--buses: no bus {', '.join(map(str, bad))} in the grid (buses 1..{max(all_buses)})")
    faults, excluded = [], []
    for bus in dict.fromkeys(buses):
        for br in grid.raw["branches"]:
            if bus not in (br["from"], br["to"]):
                continue
            H = G.copy()
            H.remove_edge(br["from"], br["to"], key=br["id"])
            f = Fault(bus, (br["from"], br["to"]), br["circuit"])
            if nx.is_connected(H):
                faults.append(f)
            else:
                island = min(nx.connected_components(H), key=len)
                excluded.append({"bus": bus, "line": _line(f), "circuit": br["circuit"], "islands": sorted(island)})
    return faults, excluded


def _names(values) -> list:
    out = []
    for v in values or []:
        out += [x.strip() for x in str(v).split(",") if x.strip()]
    return out


def _only_lines(faults, excluded, lines):
    want = set()
    for ln in lines:
        a, sep, b = ln.partition("-")
        if not (sep and a.strip().isdigit() and b.strip().isdigit()):
            raise UserError(f"--lines: {ln!r} is not a line A-B (e.g. 53-54)")
        want.add(frozenset((int(a), int(b))))
    have = {frozenset(f.line) for f in faults} | {frozenset(map(int, e["line"].split("-"))) for e in excluded}
    missing = [ln for ln, w in zip(lines, [frozenset(map(int, x.split("-"))) for x in lines]) if w not in have]
    if missing:
        raise UserError(f"--lines: no line {', '.join(missing)} at the fault buses")
    if not faults:
        return faults, excluded
    return ([f for f in faults if frozenset(f.line) in want],
            [e for e in excluded if frozenset(map(int, e["line"].split("-"))) in want])


def parse_opts(opts):
    """(faults, excluded, controllers, seeds, settings) from a study's options, every value checked."""
    from lyap_controller_node.registry import controller_names
    known = controller_names()
    laws = list(dict.fromkeys(_names(opts.get("controllers")) + _names(opts.get("controller"))))
    if not laws:
        laws = [c for c in LAWS_PAPER if c in known]
    bad = [c for c in laws if c not in known]
    if bad:
        raise UserError(f"--controllers: unknown controller {', '.join(repr(c) for c in bad)}; "
                        f"known: {', '.join(known)}")
    buses = None
    if opts.get("buses"):
        buses = []
        for b in _names(opts.get("buses")):
            try:
                buses.append(int(b))
            except ValueError:
                raise UserError(f"--buses: {b!r} is not a bus number") from None
    seeds = opts.get("seeds", 1)
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise UserError(f"--seeds must be a whole number >= 1, got {seeds!r}")
    tol = float(opts.get("tol_ms", 1.0))
    tve = float(opts.get("tve", 0.1))
    wtk = None if opts.get("no_wtk") else float(opts.get("wtk_ms", 180.0))
    for name, v, lo in (("--tol-ms", tol, 0.0), ("--wtk-ms", wtk, 0.0)):
        if v is not None and not (math.isfinite(v) and v > lo):
            raise UserError(f"{name} must be a finite number > 0, got {v:g}")
    if not (math.isfinite(tve) and tve >= 0):
        raise UserError(f"--tve must be a finite number >= 0, got {tve:g}")
    from grid_sim_node.data import imported_case
    case, dyr = opts.get("case") or "ieee68", opts.get("dyr")
    faults, excluded = contingencies(buses, imported_case(case, dyr))
    if opts.get("lines"):
        faults, excluded = _only_lines(faults, excluded, _names(opts.get("lines")))
    if buses is not None:
        empty = [b for b in buses if not any(f.bus == b for f in faults)]
        if len(empty) == len(set(buses)):
            raise UserError(f"--buses: opening any line at bus {', '.join(map(str, empty))} islands part of the "
                            "grid (a generator's step-up transformer or a radial bus): nothing to screen")
    states = opts.get("states", "true")
    if states not in ("true", "estimated"):
        raise UserError(f"--states must be 'true' or 'estimated', got {states!r}")
    st = Settings(states=states, tve_pct=tve, exciter=exciter_choice(opts),
                  governors=not opts.get("no_governor", False), tol_ms=tol, wtk_clear_ms=wtk, grid=case, dyr=dyr)
    return faults, excluded, laws, list(range(seeds)), st


def run_case(case: Case) -> dict:
    """One case: the CCT by bisection and the W_tk of the reference clearing time (a pure function of
    ``case``; ``wall_s`` and ``worker`` say how it ran)."""
    import socket
    t0, c0 = time.perf_counter(), time.process_time()
    s = case.settings
    r = bisect_cct(case.fault, case.controller, s.states, s.exciter, case.seed, tol_ms=s.tol_ms,
                   governors=s.governors, tve_pct=s.tve_pct, case=s.grid, dyr=s.dyr)
    lo, hi = r["bracket_ms"]
    row = {"bus": case.fault.bus, "line": _line(case.fault), "circuit": case.fault.circuit,
           "controller": case.controller, "seed": case.seed, "cct_ms": r["cct_ms"],
           "bracket_lo_ms": float(lo), "bracket_hi_ms": float(hi), "simulations": r["simulations"],
           "note": r.get("note", ""), "W_tk": None, "wtk_stable": None}
    if s.wtk_clear_ms is not None:
        w = wtk_of(wtk_run(case.fault, case.controller, s.states, s.exciter, s.governors, case.seed,
                           clear_s=s.wtk_clear_ms / 1000.0, tve_pct=s.tve_pct, case=s.grid, dyr=s.dyr))
        row.update(W_tk=w["W_tk_raw"], wtk_stable=w["stable"])
    row.update(wall_s=time.perf_counter() - t0, cpu_s=time.process_time() - c0,
               worker=f"{socket.gethostname()}:{os.getpid()}")
    return row


# ----------------------------------------------------------------------------------- the table file
def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)                    # shortest text that reads back to the same double
    return str(v)


def _value(col, text):
    if text == "":
        return None if col != "note" else ""
    if col in ("bus", "circuit", "seed", "simulations"):
        return int(text)
    if col in ("governors", "wtk_stable"):
        return text == "true"
    if col in ("cct_ms", "bracket_lo_ms", "bracket_hi_ms", "W_tk", "wall_s", "cpu_s", "tve_pct", "tol_ms",
               "wtk_clear_ms", "dt_s", "fault_admittance_pu"):
        return float(text)
    return text


class Table:
    """``DIR/atlas.csv``: one row per finished case, appended and flushed as each finishes."""

    def __init__(self, folder):
        self.folder = Path(folder)
        self.path = self.folder / TABLE
        self._lock = None

    def lock(self):
        import fcntl
        self.folder.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.folder / ".atlas.lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._lock.close()
            self._lock = None
            raise UserError(f"another atlas run is writing {self.folder} (it holds {self.folder}/.atlas.lock)") from None

    def unlock(self):
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def read(self) -> list:
        """The rows already in the table (a last line cut short by a kill is dropped, and cut from the file)."""
        if not self.path.exists():
            return []
        text = self.path.read_text()
        if text and not text.endswith("\n"):
            text = text[:text.rfind("\n") + 1]
            self.path.write_text(text)
        rows = list(csv.reader(io.StringIO(text)))
        if not rows:
            return []
        if tuple(rows[0]) != COLUMNS:
            raise UserError(f"{self.path}: not an atlas table of this lyapgrid (its columns differ); "
                            "use another --out or remove the file")
        out = []
        for n, r in enumerate(rows[1:], start=2):
            if len(r) != len(COLUMNS):
                raise UserError(f"{self.path}, line {n}: {len(r)} cells, expected {len(COLUMNS)}")
            out.append({c: _value(c, v) for c, v in zip(COLUMNS, r)})
        return out

    def append(self, row: dict):
        new = not self.path.exists() or self.path.stat().st_size == 0
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        if new:
            w.writerow(COLUMNS)
        w.writerow([_cell(row.get(c)) for c in COLUMNS])
        with open(self.path, "a") as f:
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())

    def rewrite_sorted(self, rows):
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(COLUMNS)
        for r in sorted(rows, key=_sort_key):
            w.writerow([_cell(r.get(c)) for c in COLUMNS])
        tmp = self.path.with_suffix(".csv.tmp")
        tmp.write_text(buf.getvalue())
        os.replace(tmp, self.path)


def _sort_key(r):
    a, b = (int(x) for x in str(r["line"]).split("-"))
    return (int(r["bus"]), a, b, int(r["circuit"]), str(r["controller"]), int(r["seed"]))


def _row_key(r) -> tuple:
    return (int(r["bus"]), str(r["line"]), int(r["circuit"]), str(r["controller"]), int(r["seed"]))


def check_settings(rows, want: dict, path):
    """Every stored row must have been computed with ``want`` (the settings and the code version)."""
    for r in rows:
        for c in SETTING_COLUMNS:
            if _cell(r.get(c)) != _cell(want[c]):
                raise UserError(f"{path} holds an atlas computed with {c} = {_cell(r.get(c))!r}, this run has "
                                f"{_cell(want[c])!r}: resume only with the same settings and code, or use another --out")


# ------------------------------------------------------------------------------------------ the study
def run(opts, progress):
    faults, excluded, laws, seeds, st = parse_opts(opts)
    eng = engine_options(opts)
    cases = [Case(f, c, s, st) for f in faults for c in laws for s in seeds]
    want = st.columns()
    table = Table(opts["out"]) if opts.get("out") else None
    stored = {}
    t0 = time.perf_counter()
    if table is not None:
        table.lock()
    try:
        if table is not None:
            rows = table.read()
            check_settings(rows, want, table.path)
            for r in rows:
                stored.setdefault(_row_key(r), r)
        todo = [c for c in cases if c.key not in stored]

        def keep(i, row, status):
            row = {**row, **want, "finished_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            stored[_row_key(row)] = row
            if table is not None:
                table.append(row)

        with session(**eng) as engine:
            if todo and not engine.inline_for(len(todo)):
                engine.start(len(todo))          # a scheduler that cannot be reached fails here, before any line
            progress(f"{len(cases)} cases ({_n(len(faults), 'fault')} x {_n(len(laws), 'law')} x {_n(len(seeds), 'seed')})"
                     + (f", {len(cases) - len(todo)} already in {table.path}" if table is not None and stored else "")
                     + f"; computing {len(todo)} on {engine.describe(len(todo))}")
            try:
                map_tasks(run_case, todo, on_result=keep, progress=progress, unit="cases", name="atlas",
                          label=lambda c, r: c.label + ("" if r is None else f": {_cct_text(r)}"), **eng)
            except KeyboardInterrupt:
                if table is not None:
                    progress(f"interrupted: {sum(c.key in stored for c in cases)} of {len(cases)} cases are in {table.path}; "
                             "the same command resumes")
                raise
        if table is not None:
            table.rewrite_sorted(list(stored.values()))
    finally:
        if table is not None:
            table.unlock()
    records = [_record(stored[c.key]) for c in cases]
    computed = [stored[c.key] for c in todo]
    res = {"settings": {**asdict(st), **{k: want[k] for k in ("dt_s", "fault_admittance_pu", "criterion",
                                                              "lyapgrid_version", "code_version")}},
           "controllers": laws, "seeds": seeds, "buses": sorted({f.bus for f in faults}),
           "paper_buses": list(PAPER_BUSES) if st.grid == "ieee68" and not st.dyr else [],
           "cases": records, "excluded": excluded,
           "computed": len(todo), "resumed": len(cases) - len(todo),
           "table": str(table.path) if table is not None else None,
           "wall_s": time.perf_counter() - t0,
           "case_wall_s_mean": float(np.mean([r["wall_s"] for r in computed])) if computed else None,
           "case_cpu_s_mean": float(np.mean([r["cpu_s"] for r in computed])) if computed else None}
    res["summary"] = summary(res)
    return res


def _ms(v):
    """A CCT statistic over ranked values for a table: censored bounds as text ('< 50', '> 1200')."""
    if v is None:
        return None
    if v <= 0.0:
        return "< 50"
    if v >= 1200.0:
        return f"> {v:g}"
    return round(v, 1)


def _cct_cell(r):
    if r["cct_ms"] is not None:
        return r["cct_ms"]
    if math.isinf(r["bracket_hi_ms"]):
        return f"> {r['bracket_lo_ms']:g}"
    return f"< {r['bracket_hi_ms']:g}"


def _n(k, word) -> str:
    return f"{k} {word}{'s' if k != 1 else ''}"


def _cct_text(r) -> str:
    if r["cct_ms"] is not None:
        return f"{r['cct_ms']:g} ms ({r['simulations']} runs)"
    return r.get("note") or "no bracket"


def _record(row) -> dict:
    return {c: row.get(c) for c in CASE_COLUMNS + RESULT_COLUMNS + ("wall_s", "cpu_s", "worker")}


# ------------------------------------------------------------------------------------ what it shows
def ranked(r) -> float:
    """The CCT for ranking and colouring: the bisected value, or the bound of a censored case
    (stable up to 1.2 s counts 1200 ms, unstable already at 50 ms counts 0)."""
    from .ceilings import ranked_value
    return ranked_value({"cct_ms": r["cct_ms"], "bracket_ms": [r["bracket_lo_ms"], r["bracket_hi_ms"]]})


def per_bus(res) -> dict:
    """{law: {bus: (worst CCT over the lines and seeds at the bus, that record)}}."""
    out = {c: {} for c in res["controllers"]}
    for r in res["cases"]:
        v = ranked(r)
        cur = out[r["controller"]].get(r["bus"])
        if cur is None or v < cur[0]:
            out[r["controller"]][r["bus"]] = (v, r)
    return out


def summary(res) -> dict:
    out = {}
    for c in res["controllers"]:
        rs = [r for r in res["cases"] if r["controller"] == c]
        v = np.array([ranked(r) for r in rs])
        fin = [r for r in rs if r["cct_ms"] is not None]
        worst = min(rs, key=ranked) if rs else None
        w = [r["W_tk"] for r in rs if r["W_tk"] is not None and r["wtk_stable"]]
        out[c] = {"cases": len(rs), "bracketed": len(fin),
                  "stable_to_bound": sum(1 for r in rs if r["cct_ms"] is None and math.isinf(r["bracket_hi_ms"])),
                  "unstable_at_lower": sum(1 for r in rs if r["cct_ms"] is None and not math.isinf(r["bracket_hi_ms"])),
                  "median_ms": float(np.median(v)) if len(v) else None,
                  "p10_ms": float(np.percentile(v, 10)) if len(v) else None,
                  "min_ms": float(v.min()) if len(v) else None, "max_ms": float(v.max()) if len(v) else None,
                  "worst": None if worst is None else f"bus {worst['bus']}, line {worst['line']}"
                  + (f" c{worst['circuit']}" if worst["circuit"] != 1 else ""),
                  "wtk_stable_cases": len(w), "wtk_median": float(np.median(w)) if w else None}
    return out


def _settings_line(res) -> str:
    s = res["settings"]
    grid = s.get("grid", "ieee68")
    return ((f"case {grid}" + (f" + {s['dyr']}" if s.get("dyr") else "") + ", " if grid != "ieee68" else "")
            + f"states {s['states']}, TVE {s['tve_pct']:g} %, seeds {len(res['seeds'])}, exciter {s['exciter']}, "
            f"{'TGOV1' if s['governors'] else 'Tm constant'}, bisection to {s['tol_ms']:g} ms, W_tk "
            + (f"of the {s['wtk_clear_ms']:g} ms clearing" if s["wtk_clear_ms"] else "not computed")
            + f", code {s['code_version']}")


def render(res) -> str:
    laws = res["controllers"]
    sm = res["summary"]
    head = ["", "cases", "bracketed", "stable to 1.2 s", "unstable at 50 ms", "median CCT (ms)",
            "10th pct (ms)", "min (ms)", "worst case", "max (ms)", "median W_tk (pu^2, stable cases)"]
    rows = [[c, sm[c]["cases"], sm[c]["bracketed"], sm[c]["stable_to_bound"], sm[c]["unstable_at_lower"],
             _ms(sm[c]["median_ms"]), _ms(sm[c]["p10_ms"]), _ms(sm[c]["min_ms"]), sm[c]["worst"], _ms(sm[c]["max_ms"]),
             sm[c]["wtk_median"]] for c in laws]
    nb = len(res["buses"])
    txt = [f"{len(res['cases'])} cases on {nb} bus{'es' if nb != 1 else ''}: {_settings_line(res)}; censored CCTs "
           "(no bracket) counted at their bound.", "", md_table(head, rows)]
    pb = per_bus(res)
    brow = []
    for b in res["buses"]:
        cells = []
        for c in laws:
            v = pb[c].get(b)
            cells.append(None if v is None else _cct_cell(v[1]))
        worst = min((r for r in res["cases"] if r["bus"] == b), key=ranked)
        brow.append([f"{b}" + (" (paper)" if b in res["paper_buses"] else ""),
                     worst["line"] + (f" c{worst['circuit']}" if worst["circuit"] != 1 else "")] + cells)
    txt += ["", "Worst clearing line per bus: per law the CCT (ms) of the line with the shortest CCT at that bus "
            "(over seeds: the shortest); '> T': stable up to the search bound, '< 50': unstable at the shortest "
            "fault tried", "", md_table(["bus", "weakest line (any law)"] + laws, brow)]
    if res["excluded"]:
        ex = {}
        for e in res["excluded"]:
            ex.setdefault(e["line"] + (f" c{e['circuit']}" if e["circuit"] != 1 else ""), e["islands"])
        txt += ["", f"Not screened ({len(res['excluded'])} fault/line pairs): opening "
                + "; ".join(f"{ln} islands bus{'es' if len(isl) > 1 else ''} {', '.join(map(str, isl))}"
                            for ln, isl in ex.items()) + "."]
    return "\n".join(txt)


def COMMENT(res) -> str:
    sm = res["summary"]
    laws = [c for c in res["controllers"] if sm[c]["median_ms"] is not None]
    if not laws:
        return ""
    order = sorted(laws, key=lambda c: sm[c]["median_ms"], reverse=True)
    out = [f"Median CCT over the {len(res['cases']) // max(1, len(res['controllers']))} cases per law: "
           + ", ".join(f"{c} {_ms(sm[c]['median_ms'])} ms" for c in order) + "."]
    out.append("Weakest case per law: " + ", ".join(f"{c} {sm[c]['worst']} ({_ms(sm[c]['min_ms'])} ms)" for c in order) + ".")
    paper = [b for b in res["paper_buses"] if b in res["buses"]]
    if paper:
        pb = per_bus(res)
        for c in order:
            vals = sorted(v for v, _ in pb[c].values())
            ranks = {b: 1 + sum(1 for x in vals if x < pb[c][b][0]) for b in paper if b in pb[c]}
            out.append(f"{c}: the paper's buses rank " + ", ".join(f"{b} {k}/{len(vals)}" for b, k in ranks.items())
                       + " from the weakest.")
    return " ".join(out)


def _layout(G):
    import networkx as nx
    return nx.kamada_kawai_layout(nx.Graph(G))


def figures(res, out):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import networkx as nx
    from grid_sim_node.data import load_case
    out = Path(out)
    laws = res["controllers"]
    if not res["cases"]:
        return []
    st = res.get("settings", {})
    grid = load_case(st.get("grid") or "ieee68", st.get("dyr"))
    G = nx.Graph(grid_graph(grid))
    pos = _layout(G)
    gens = {int(b) for b in grid.gen_bus}
    pb = per_bus(res)
    bracketed = [r["cct_ms"] for r in res["cases"] if r["cct_ms"] is not None]
    top = max(ranked(r) for r in res["cases"])
    vmax = 50.0 * math.ceil(max(bracketed) / 50.0) if bracketed else max(top, 1.0)
    cmap = plt.get_cmap("RdYlGn")
    ncol = min(3, len(laws))
    nrow = math.ceil(len(laws) / ncol)
    fig, axs = plt.subplots(nrow, ncol, figsize=(4.6 * ncol + 1.2, 4.4 * nrow + 0.6), squeeze=False)
    for ax, c in zip(axs.flat, laws):
        nx.draw_networkx_edges(G, pos, ax=ax, edge_color="0.65", width=0.8)
        for shape, group in (("o", [b for b in G if b not in gens]), ("s", [b for b in G if b in gens])):
            done = [b for b in group if b in pb[c]]
            rest = [b for b in group if b not in pb[c]]
            nx.draw_networkx_nodes(G, pos, nodelist=rest, node_color="0.88", node_shape=shape, node_size=55,
                                   ax=ax, edgecolors="0.6", linewidths=0.5)
            if done:
                nx.draw_networkx_nodes(G, pos, nodelist=done, node_color=[min(pb[c][b][0], vmax) for b in done],
                                       cmap=cmap, vmin=0.0, vmax=vmax, node_shape=shape, node_size=150, ax=ax,
                                       edgecolors="0.25", linewidths=0.6)
        paper = [b for b in res["paper_buses"] if b in G]
        nx.draw_networkx_nodes(G, pos, nodelist=paper, node_color="none", edgecolors="black", linewidths=1.8,
                               node_size=380, ax=ax)
        nx.draw_networkx_labels(G, pos, labels={b: str(b) for b in G}, font_size=5.5, ax=ax)
        ax.set_title(c, fontsize=11, fontweight="bold")
        ax.set_axis_off()
        ax.margins(0.03)
    for ax in list(axs.flat)[len(laws):]:
        ax.set_axis_off()
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0.0, vmax))
    fig.colorbar(sm, ax=axs.ravel().tolist(), shrink=0.6, extend="max" if top > vmax else "neither",
                 label="CCT (ms) of the weakest line at the bus")
    rings = (f"rings: the paper's buses {', '.join(map(str, res['paper_buses']))}; " if res["paper_buses"] else
             f"{grid.name}; ")
    fig.suptitle(f"Transient-stability atlas, {len(res['cases'])} cases: CCT per bus ({rings}squares: generator "
                 "buses; grey: not screened)", fontsize=10)
    f1 = out / "atlas_network.png"
    fig.savefig(f1, dpi=110, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.4 * len(laws) + 2), 4.8))
    rng = np.random.default_rng(0)                 # jitter of the strip plot only
    high = vmax + 60.0                             # the band of faults survived up to the search bound
    for k, c in enumerate(laws):
        rs = [r for r in res["cases"] if r["controller"] == c]
        fin = [r for r in rs if r["cct_ms"] is not None]
        if fin:
            ax.boxplot([[r["cct_ms"] for r in fin]], positions=[k], widths=0.5, showfliers=False)
        for r in rs:
            x = k + 0.3 * (rng.random() - 0.5)
            paper = (r["bus"], r["line"], r["circuit"]) in {(b, FAULTS[b][1], 1) for b in FAULTS}
            if r["cct_ms"] is not None:
                y, m, col, sz = r["cct_ms"], "o", "C0", 14
            elif math.isinf(r["bracket_hi_ms"]):
                y, m, col, sz = high, "^", "C2", 26
            else:
                y, m, col, sz = 20.0, "v", "C3", 26
            ax.scatter([x], [y], marker="*" if paper else m, s=90 if paper else sz, color="C3" if paper else col,
                       alpha=0.9 if paper else 0.6, zorder=3)
    ax.axhspan(high - 30, high + 30, color="0.93", zorder=0)
    ax.axhspan(0, 40, color="0.93", zorder=0)
    ax.text(-0.55, high + 22, "stable up to the search bound (1.2 s)", ha="left", va="center", fontsize=7)
    ax.text(-0.55, 33, "unstable already at 50 ms", ha="left", va="center", fontsize=7)
    from matplotlib.lines import Line2D
    ax.legend(handles=[Line2D([], [], marker="o", ls="", color="C0", label="bisected case (box: their quartiles)"),
                       Line2D([], [], marker="*", ls="", color="C3", ms=10, label="the paper's three faults")],
              fontsize=7, loc="upper left", bbox_to_anchor=(0.0, (high - 35) / (high + 40)))
    ax.set_xticks(range(len(laws)), laws)
    ax.set_xlim(-0.6, len(laws) - 0.4)
    ax.set_ylim(0, high + 40)
    ax.set_ylabel("CCT (ms)")
    ax.set_title(f"CCT of every screened fault and clearing line ({len(res['cases'])} cases)")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    f2 = out / "atlas_cct_distribution.png"
    fig.savefig(f2, dpi=110)
    plt.close(fig)
    return [f1, f2]
