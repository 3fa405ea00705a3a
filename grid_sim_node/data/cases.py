"""The shipped cases (``--case NAME``) and the resolution of a user's ``--case FILE.raw --dyr FILE.dyr``.

``ieee68`` is the project's own data file (``ieee68_tf.json``); the others are PSS/E raw + dyr pairs
in ``cases/<name>/``, read by :mod:`grid_sim_node.data.psse_case` every time (the reading is fast and
keeps the files the single source).  Sources and licences: ``cases/SOURCES.md``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from .psse import CaseError

CASE_DIR = Path(__file__).with_name("cases")


@dataclass(frozen=True)
class ShippedCase:
    name: str
    raw: str | None          # file names in cases/<name>/ (None: the JSON data file)
    dyr: str | None
    description: str
    source: str


SHIPPED_CASES = {c.name: c for c in (
    ShippedCase("ieee68", None, None,
                "IEEE 68-bus, 16-machine NETS-NYPS benchmark (TF numbering), the paper's system",
                "grid_sim_node/data/ieee68_tf.json (built by build_ieee68.py: GridCal/PowerWorld network and "
                "power flow, PSDC TF v3.3 machine and PSS data)"),
    ShippedCase("ieee68-psse", "ieee68.raw", "ieee68.dyr",
                "the same 68-bus case written as PSS/E raw + dyr by lyapgrid (round-trip check, a file for other tools)",
                "written from ieee68_tf.json by grid_sim_node/data/psse_case.py (python -m grid_sim_node.data.cases)"),
    ShippedCase("kundur", "kundur.raw", "kundur_full.dyr",
                "Kundur's two-area, four-machine system (modified), GENROU + EXDC2 + TGOV1",
                "ANDES 2.0.0 cases/kundur (CURENT; data from P. Kundur, Power System Stability and Control, "
                "Example 12.6)"),
    ShippedCase("ieee14", "ieee14.raw", "ieee14.dyr",
                "IEEE 14-bus system, five GENROU machines",
                "ANDES 2.0.0 cases/ieee14 (power flow by J. Conto, dynamic data by H. Cui for ANDES)"),
    ShippedCase("wecc", "wecc.raw", "wecc_full.dyr",
                "CURENT WECC 179-bus system (modified), 29 GENROU machines",
                "ANDES 2.0.0 cases/wecc (CURENT)"),
    ShippedCase("npcc", "npcc.raw", "npcc_full.dyr",
                "CURENT NPCC 140-bus, 48-machine testbed (27 GENROU, 21 GENCLS)",
                "ANDES 2.0.0 cases/npcc (CURENT; converted from PST by Bin Wang, revised by Yin Lei, 2013)"),
)}


def case_files(name: str) -> tuple[Path, Path]:
    c = SHIPPED_CASES[name]
    return CASE_DIR / name / c.raw, CASE_DIR / name / c.dyr


@lru_cache(maxsize=16)
def _read_pair(raw: str, dyr: str, name: str, source: str, stamp: tuple):
    from . import grid_from_case
    from .psse_case import case_from_psse
    return grid_from_case(case_from_psse(raw, dyr, name=name, source=source))


def resolve_case(case: str = "ieee68", dyr: str | None = None):
    """GridData of ``case``: a shipped name, a ``.raw`` file (with ``dyr``), or a JSON case file."""
    from . import load_grid
    case = str(case or "ieee68")
    if case in SHIPPED_CASES and dyr is None:
        c = SHIPPED_CASES[case]
        if c.raw is None:
            return load_grid()
        raw, dy = case_files(case)
        return _read(raw, dy, case, c.source)
    p = Path(case)
    if p.suffix.lower() == ".json":
        if dyr is not None:
            raise CaseError(f"--dyr {dyr}: a JSON case file carries its own dynamic data")
        if not p.is_file():
            raise CaseError(f"{p}: no such case file")
        try:
            raw = json.loads(p.read_text())
        except (OSError, ValueError) as e:
            raise CaseError(f"{p}: not a readable JSON case file ({e})") from None
        from . import grid_from_case
        raw.setdefault("name", p.stem)
        return grid_from_case(raw)
    if p.suffix.lower() != ".raw" and case not in SHIPPED_CASES:
        names = ", ".join(SHIPPED_CASES)
        raise CaseError(f"unknown case {case!r}: give a shipped name ({names}) or a PSS/E FILE.raw with --dyr FILE.dyr")
    if case in SHIPPED_CASES:
        raise CaseError(f"--dyr {dyr}: give it with a raw file (--case FILE.raw), not with the shipped case {case!r}")
    if dyr is None:
        raise CaseError(f"--case {case}: a PSS/E raw file needs its dynamic data too (--dyr FILE.dyr)")
    if not p.is_file():
        raise CaseError(f"{p}: no such raw file")
    if not Path(dyr).is_file():
        raise CaseError(f"{dyr}: no such dyr file")
    return _read(p, Path(dyr), p.stem, f"user files {p.name} + {Path(dyr).name}")


def _read(raw: Path, dyr: Path, name: str, source: str):
    st_r, st_d = raw.stat(), dyr.stat()
    stamp = (st_r.st_mtime_ns, st_r.st_size, st_d.st_mtime_ns, st_d.st_size)
    return _read_pair(str(raw.resolve()), str(dyr.resolve()), name, source, stamp)


def case_summary(grid) -> dict:
    """What ``lyapgrid cases`` shows of one case: counts, areas and the mapping notes."""
    c = SHIPPED_CASES.get(grid.name)
    return {"name": grid.name, "description": c.description if c else grid.raw.get("title", ""),
            "source": c.source if c else grid.raw.get("provenance", {}).get("source", ""),
            "files": ([str(p.relative_to(CASE_DIR.parents[2])) for p in case_files(grid.name)]
                      if c and c.raw else ["grid_sim_node/data/ieee68_tf.json"] if c else []),
            "buses": grid.n_bus, "branches": len(grid.raw["branches"]), "machines": grid.n_gen,
            "controllable": len(grid.controllable), "classical": len(grid.classical),
            "exciters": len(grid.exciter_gens or grid.controllable), "pss": len(grid.pss),
            "governors": len(grid.governors),
            "slack_buses": list(grid.slack_buses),
            "areas": {k: list(v) for k, v in (grid.areas or {}).items()},
            "mapping": [dict(m) for m in grid.mapping]}


def write_ieee68_psse(out_dir: Path | None = None) -> tuple[Path, Path]:
    """Write the 68-bus data file as PSS/E raw + dyr (the shipped ``ieee68-psse`` case)."""
    from . import DATA_FILE
    from .psse_case import psse_from_case
    out_dir = Path(out_dir or CASE_DIR / "ieee68-psse")
    out_dir.mkdir(parents=True, exist_ok=True)
    raw_text, dyr_text = psse_from_case(json.loads(DATA_FILE.read_text()))
    raw, dyr = out_dir / "ieee68.raw", out_dir / "ieee68.dyr"
    raw.write_text(raw_text)
    dyr.write_text(dyr_text)
    return raw, dyr


if __name__ == "__main__":
    for p in write_ieee68_psse():
        print(f"wrote {p}")
