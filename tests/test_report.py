"""The report as a reader meets it (issue 11): every Markdown table well formed (cells with '|'
escaped), the compat table and the conclusions agree, evidence in words not Python lists, units on
tables and plot axes, and every document citing only files inside the repository."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
SNAPSHOT = REPO / "docs" / "report"


def tables(md: str) -> list:
    """Every Markdown table of ``md`` as (line number, [cells of each line]); code blocks skipped.
    Asserts the GitHub rules a table needs to render: a blank line before it, a delimiter row, and the
    same number of cells in every row (a '|' inside a cell must be escaped as '\\|')."""
    out, block, in_code = [], None, False
    lines = md.splitlines() + [""]
    for i, line in enumerate(lines):
        if line.startswith("```"):
            in_code = not in_code
        s = line.strip()
        if not in_code and s.startswith("|"):
            if block is None:
                assert i == 0 or not lines[i - 1].strip(), f"line {i + 1}: table not preceded by a blank line"
                block = (i + 1, [])
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", s.strip("|"))] if s.endswith("|") else None
            assert cells is not None, f"line {i + 1}: table row does not end with '|': {s}"
            block[1].append(cells)
        elif block is not None:
            out.append(block)
            block = None
    for start, rows in out:
        n = len(rows[0])
        assert len(rows) >= 2 and all(re.fullmatch(r":?-{3,}:?", c) for c in rows[1]), f"line {start}: no delimiter row"
        for j, r in enumerate(rows):
            assert len(r) == n, f"line {start + j}: {len(r)} cells, the header has {n}: {'|'.join(r)}"
    return out


def test_md_table_escapes_pipes_and_refuses_ragged_rows():
    from lyapgrid.studies.common import md_table
    t = md_table(["law", "max |dEfd| (pu)"], [["LYP1", 4.9e-4], ["a|b", None], ["x\ny", float("nan")]])
    (_, rows), = tables("\n" + t + "\n")
    assert rows[0] == ["law", "max \\|dEfd\\| (pu)"] and rows[3][0] == "a\\|b" and rows[4] == ["x y", "n/a"]
    with pytest.raises(ValueError, match="2 cells"):
        md_table(["a", "b", "c"], [[1, 2]])


def test_shipped_report_tables_are_well_formed():
    text = (SNAPSHOT / "README.md").read_text()
    ts = tables(text)
    assert len(ts) >= 15
    assert "../shared" not in text and "NOTES.md" not in text and "docs/reconstruction_notes.md" in text


@pytest.fixture(scope="module")
def saved():
    return json.loads((SNAPSHOT / "report.json").read_text())


def test_report_rendered_from_saved_results(saved):
    """Every study's tables, rendered again from the snapshot's saved results, are well formed; the
    compat table and the conclusion row say the same; the evidence is written out, not a list repr."""
    from lyapgrid.report import render_report, verdicts
    from lyapgrid.report import ORDER
    res = saved["results"]
    assert set(res) == set(ORDER)
    md = render_report(res, {}, saved["timing_s"], saved["code_version"])
    ts = tables(md)
    concl = next(rows for _, rows in ts if rows[0] == ["conclusion", "reproduced", "our evidence"])
    assert len(concl) == 2 + len(verdicts(res))
    for row in concl[2:]:
        assert "['" not in row[2] and "[" not in row[2], row
    compat = next(rows for _, rows in ts if rows[0][0] == "law" and rows[0][1] == "final COI f (Hz)")
    head = compat[0]
    assert head[3] == "max \\|speed dev\\| (pu)"
    by = {r[0]: dict(zip(head, r)) for r in compat[2:]}
    new_eq = next(h for h in head if h.startswith("new equilibrium"))
    assert by["LYP1"]["final COI f (Hz)"] == "60.000027" and by["LYP1"][new_eq] == "yes"
    assert by["LYP2"][new_eq] == "yes" and by["LYPF1"][new_eq] == "no" and by["LYPF2"][new_eq] == "no"
    row = next(r for r in concl[2:] if r[0].startswith("LYP1/LYP2 move"))
    assert row[1] == "yes" and "LYP1 moved" in row[2] and "LYP2 moved" in row[2] and "LYPF1 kept" in row[2]
    # units on the cost tables
    cost = next(rows for _, rows in ts if rows[0][:2] == ["controller", "CE (pu^2)"])
    assert cost[0][2] == "SD COI (rad^2+pu^2)"
    assert "Units: CE in pu^2, SD in rad^2 + pu^2" in md
    assert "W_tk raw (pu^2, k_n = 1/sum M)" in md and "delta (rad)" in md and "omega (pu)" in md


def test_compat_criterion_is_one_function():
    from lyapgrid.studies.compat import MOVED_TOL, moved
    base = {"max_abs_efd_shift": 0.0, "max_speed_dev_pu": 0.0}
    assert not moved(base)
    assert moved(dict(base, max_abs_efd_shift=4.9e-4))              # LYP1's real, small shift
    assert moved(dict(base, max_speed_dev_pu=2 * MOVED_TOL))
    assert not moved(dict(base, max_abs_efd_shift=7.6e-14, max_speed_dev_pu=6.2e-17))   # LYPF2: round-off


# ---------------------------------------------------------------------------- documents stand alone
def _sources():
    for pat in ("**/*.py", "**/*.md"):
        for f in REPO.glob(pat):
            if not any(p in (".git", ".venv", "__pycache__") for p in f.parts):
                yield f


def test_documents_cite_files_inside_the_repository():
    bad = []
    files = list((REPO / "docs").rglob("*.md")) + list((REPO / "lyapgrid").rglob("*.py")) + [REPO / "README.md"]
    for f in files:
        for i, line in enumerate(f.read_text().splitlines(), 1):
            if "../shared" in line or "NOTES.md" in line:
                bad.append(f"{f.relative_to(REPO)}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)


def test_every_notes_label_resolves_to_the_reconstruction_notes():
    notes = (REPO / "docs" / "reconstruction_notes.md").read_text()
    sections = set(re.findall(r"^#{2,3} (\d+(?:\.\d+)?)\.? ", notes, re.M))
    choices = set(re.findall(r"^\| (C\d+) \|", notes, re.M))
    assert choices == {f"C{i}" for i in range(1, 21)}
    assert {"0", "1.1", "1.5", "4.4", "5", "6.1", "6.2", "8"} <= sections
    missing = []
    for f in _sources():
        if f.name == "reconstruction_notes.md":
            continue
        text = f.read_text()
        for m in re.finditer(r"NOTES(?: section)? (\d+(?:\.\d+)?)", text):
            if m.group(1) not in sections:
                missing.append(f"{f.relative_to(REPO)}: NOTES {m.group(1)}")
        for m in re.finditer(r"(?:NOTES |choice |\[)(C\d+)\b", text):
            if m.group(1) not in choices:
                missing.append(f"{f.relative_to(REPO)}: {m.group(1)}")
    assert not missing, "labels not defined in docs/reconstruction_notes.md: " + ", ".join(sorted(set(missing)))


# ---------------------------------------------------------------------------- plot axes carry units
@pytest.fixture
def saved_axes(monkeypatch):
    """Axis labels and titles of every figure saved while the test runs."""
    import matplotlib
    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    seen = []
    orig = Figure.savefig

    def rec(self, fname, *a, **k):
        axes = [ax for ax in self.axes if ax.has_data()]
        xl = [ax.get_xlabel() for ax in axes if ax.get_xlabel()]     # shared x axes label only the bottom one
        for ax in axes:
            seen.append((Path(str(fname)).name, xl[-1] if xl else "", ax.get_ylabel(), ax.get_title()))
        return orig(self, fname, *a, **k)
    monkeypatch.setattr(Figure, "savefig", rec)
    return seen


UNIT = re.compile(r"\((pu|rad|Hz|s|MW|deg|1/s|%|pu\^2|[^()]*\bpu\b[^()]*)\)\s*$")


def _short_run():
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54"), "PSS", states="true")
    a = sim.run(1.5, loop).arrays()
    names = list(a["state_names"])
    x13 = np.column_stack([a["X"][:, names.index(f"{s}_G13")] for s in ("delta", "omega", "Ed", "Eq", "psi1d", "psi2q")])
    a["estimates"] = {13: {"t": a["t"], "x": x13 + 1e-3}}
    return a


def test_plot_axes_have_units_and_titles_show_law_swaps(saved_axes, tmp_path):
    from lyapgrid import bag_analysis, dse_study, plots
    from lyapgrid.studies import compat, cost, noise
    a = _short_run()
    swaps = [{"gen": 7, "controller": "LYPF1", "previous": "PSS", "effective_step": 80, "t_s": 0.8, "accepted": True},
             {"gen": 7, "controller": "NOPE", "previous": "LYPF1", "effective_step": None, "t_s": 1.0,
              "accepted": False, "reason": "unknown controller"}]
    title = bag_analysis.run_title("fault54", ["PSS"] * 16, swaps)
    assert title == "fault54, PSS; G07 PSS->LYPF1 at 0.80 s"
    files = bag_analysis.write_plots(a, tmp_path / "bag", title, marks=[(0.8, "G07 -> LYPF1")])
    assert {f.name for f in files} >= {"slips.png", "efd.png", "dse_G13.png"}
    titled = [x for x in saved_axes if x[0] in ("slips.png", "efd.png", "terminal_voltages.png")]
    assert titled and all("G07 PSS->LYPF1 at 0.80 s" in x[3] for x in titled)
    (tmp_path / "sim").mkdir()
    plots.run_figures(a, tmp_path / "sim", "fault54, PSS")
    t = np.linspace(8, 25, 50)
    cost.figures({"traj": {"PSS": {"t": t, "efd_dev": np.ones((50, 16)) * 1e-2}}}, tmp_path)
    noise.figures({"laws": ["PSS"], "tves": [0.5, 1.0], "cost": {"0.5": {"PSS": {"total": 1.0}},
                                                                 "1.0": {"PSS": {"total": 2.0}}}}, tmp_path)
    compat.figures({"order": ["LYP1"], "traj": {"LYP1": {"t": t, "freq_hz": 60 + 0 * t}}}, tmp_path)
    dse_study.plot_speed({"gens": [13], "t": a["t"], "true": np.zeros((len(a["t"]), 16, 6)),
                          "est": {"sixth": np.zeros((len(a["t"]), 1, 6))}}, 13, tmp_path / "dse.png")
    from lyapgrid.linearize import closed_loop_modes
    plots.eigen_plot(closed_loop_modes("AVR"), tmp_path / "eig.png", "AVR")
    names = {s[0] for s in saved_axes}
    assert {"slips.png", "efd.png", "dse_G13.png", "cost_control_effort.png", "noise_cost.png",
            "compat_frequency.png", "dse.png", "eig.png"} <= names
    no_unit = [s for s in saved_axes if not (UNIT.search(s[1]) and UNIT.search(s[2]))]
    assert not no_unit, f"axes without units: {no_unit}"
    dse_axes = [s for s in saved_axes if s[0] == "dse_G13.png"]
    assert [s[2] for s in dse_axes] == ["rotor angle delta (rad)", "speed deviation omega (pu)"]


def test_every_study_table_stays_well_formed_with_errors_and_extra_modes(saved):
    """A law that cannot be linearized, one with eight inter-area modes, a '|' in an error text: the
    modes tables still have one cell count per row."""
    import copy
    from lyapgrid.studies import study
    m = copy.deepcopy(saved["results"]["modes"])
    m["tm_constant"]["LYP1"] = {"error": "singular | matrix"}
    eight = m["tm_constant"]["PSS"]["table"] * 2
    m["with_governors"]["PSS"] = dict(m["with_governors"]["PSS"], table=eight)
    m["tracked"]["LYP2"] = {"error": "lost the mode"}
    text = study("modes").render(m)
    ts = tables("\n" + text)
    assert any(len(rows[0]) == 1 + 8 + 1 for _, rows in ts)        # eight mode columns where one law has eight
    assert "singular \\| matrix" in text
    for name, res in saved["results"].items():                      # and every saved study on its own
        tables("\n" + study(name).render(res))


def test_rerender_writes_the_tables_again_without_running(tmp_path):
    import shutil
    import subprocess
    import sys
    for f in ("README.md", "report.json"):
        shutil.copy(SNAPSHOT / f, tmp_path / f)
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "report", "--rerender", "--out", str(tmp_path), "--json"],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert len(d["verdicts"]) == 8
    text = (tmp_path / "README.md").read_text()
    assert len(tables(text)) >= 15 and "![compat_frequency.png](compat_frequency.png)" in text
    r = subprocess.run([sys.executable, "-m", "lyapgrid", "report", "--rerender", "--out", str(tmp_path / "none")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "report.json" in r.stderr
