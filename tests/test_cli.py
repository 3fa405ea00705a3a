"""The command line as a new user meets it (issue 11): help on every command and option, --version,
the scenario list, one-line errors for bad values, warnings for events a run never reaches,
progress on stderr, the modes summary, set-controller's failure message, and the import layers."""
from __future__ import annotations

import argparse
import ast
import json
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable


def cli(*args, env=None, cwd=None, timeout=300):
    e = dict(os.environ, **(env or {}))
    return subprocess.run([PY, "-m", "lyapgrid", *args], capture_output=True, text=True, cwd=cwd or REPO, env=e,
                          timeout=timeout)


def one_line_error(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stdout[-500:], r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr
    lines = [l for l in r.stderr.strip().splitlines() if l.strip()]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def all_parsers():
    """(prog, parser) of the top-level parser and every (sub)command parser."""
    from lyapgrid.cli import build_parser
    out = []

    def walk(p):
        out.append((p.prog, p))
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for sp in a.choices.values():
                    walk(sp)
    walk(build_parser())
    return out


# ---------------------------------------------------------------------------- defect 1: --help
def test_help_of_every_command_and_subcommand_renders():
    ps = all_parsers()
    progs = {p for p, _ in ps}
    assert {"lyapgrid", "lyapgrid simulate", "lyapgrid study", "lyapgrid study noise", "lyapgrid scenarios",
            "lyapgrid dse", "lyapgrid study cost"} <= progs
    for prog, p in ps:
        text = p.format_help()                      # raised ValueError on a bare '%' in a help string
        assert text.startswith("usage:"), prog
    assert "2 % TVE" in dict(ps)["lyapgrid dse"].format_help()     # '%' shown literally, not '%%'
    assert "1 % Tm" in dict(ps)["lyapgrid study"].format_help()


@pytest.mark.parametrize("args", [["--help"], ["-h"], [], ["study", "--help"], ["study", "noise", "--help"]])
def test_help_from_the_shell(args):
    r = cli(*args)
    assert r.returncode in (0, 2) and "Traceback" not in r.stderr, r.stderr
    assert "usage: lyapgrid" in r.stdout
    assert ("COMMAND" in r.stdout) if len(args) <= 1 else ("options:" in r.stdout)


def test_every_option_has_a_help_text():
    missing = []
    for prog, p in all_parsers():
        for a in p._actions:
            if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
                continue
            if not (a.help and a.help.strip()):
                missing.append(f"{prog} {'/'.join(a.option_strings) or a.dest}")
    assert not missing, "options without help: " + ", ".join(missing)


def test_version_matches_the_package():
    r = cli("--version")
    want = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["version"]
    assert r.returncode == 0 and r.stdout.strip() == f"lyapgrid {want}"


# ---------------------------------------------------------------------------- scenarios
def test_scenarios_lists_every_shipped_scenario_with_its_description():
    from grid_sim_node.scenario import SCENARIO_DIR, SHIPPED
    files = {f.stem for f in SCENARIO_DIR.glob("*.toml")}
    assert files == set(SHIPPED)
    for f in SCENARIO_DIR.glob("*.toml"):
        d = tomllib.loads(f.read_text())
        assert d.get("description", "").strip() and "\n" not in d["description"], f
    r = cli("scenarios", "--json")
    assert r.returncode == 0, r.stderr
    got = {d["name"]: d for d in json.loads(r.stdout)["scenarios"]}
    assert list(got) == list(SHIPPED)
    assert all(d["description"] for d in got.values())
    # the names do not say it: an operating point and a 1 % Tm step
    for n in ("load61-50mw", "load47-70mw"):
        assert "operating point" in got[n]["events"] and "Tm +1 %" in got[n]["events"]
    assert got["fault54"]["events"].startswith("fault at bus 54, 1 s, 180 ms, opens 53-54")
    r = cli("scenarios")
    assert r.returncode == 0 and all(re.search(rf"^{re.escape(n)}\s+\S", r.stdout, re.M) for n in SHIPPED)
    r = cli("scenarios", "tm-step", "--json")
    assert json.loads(r.stdout)["scenarios"][0]["toml"]["tm_step"][0]["fraction"] == 0.01
    one_line_error(cli("scenarios", "nope"), "no scenario 'nope'")


# ---------------------------------------------------------------------------- defect 2: non-finite values
@pytest.mark.parametrize("value", ["inf", "nan", "-inf"])
def test_non_finite_duration_is_a_one_line_error(tmp_path, value):
    out = tmp_path / "run"
    opt = f"--duration={value}"
    one_line_error(cli("simulate", opt, "--out", str(out)), "--duration", "finite")
    assert not out.exists()
    rec = tmp_path / "bag"
    one_line_error(cli("launch", opt, "--record", str(rec), env={"LYAPGRID_STATE_DIR": str(tmp_path / "state")}),
                   "--duration", "finite")
    assert not rec.exists()
    one_line_error(cli("dse", opt, "--out", str(out)), "--duration", "finite")
    one_line_error(cli("study", "compat", opt, "--out", str(out)), "--duration", "finite")
    assert not out.exists()


def test_bad_values_name_the_option(tmp_path):
    out = str(tmp_path / "o")
    one_line_error(cli("simulate", "--duration", "0", "--out", out), "--duration", "> 0")
    one_line_error(cli("simulate", "--exchange-dt", "-0.01", "--duration", "1", "--out", out), "--exchange-dt")
    one_line_error(cli("simulate", "--dt", "0", "--duration", "1", "--out", out), "--dt")
    one_line_error(cli("simulate", "--fault-start", "nan", "--out", out), "--fault-start")
    one_line_error(cli("simulate", "--duration", "ten", "--out", out), "--duration", "not a number")
    one_line_error(cli("modes", "--settle", "-5", "--out", out), "--settle")
    one_line_error(cli("simulate", "--nosuchoption"), "unrecognized arguments")
    one_line_error(cli("study", "nonsense"), "invalid choice", "nonsense")
    assert not Path(out).exists()


def test_the_simulator_refuses_a_non_finite_duration():
    from grid_sim_node.scenario import ScenarioError, load_scenario
    from grid_sim_node.simulation import Simulation
    sim = Simulation(load_scenario("none"))
    for d in (float("inf"), float("nan"), 0.0, -1.0):
        with pytest.raises(ScenarioError, match="finite"):
            sim.run(d)


# ---------------------------------------------------------------------------- defect 7a: events after the end
def test_fault_after_the_end_of_the_run_is_warned(tmp_path):
    r = cli("simulate", "--fault-start", "5", "--duration", "2", "--no-plots", "--out", str(tmp_path / "r"), "--json")
    assert r.returncode == 0, r.stderr
    warn = [l for l in r.stderr.splitlines() if "warning" in l]
    assert len(warn) == 1 and "fault at bus 54 at t = 5 s" in warn[0] and "will not happen" in warn[0], r.stderr
    d = json.loads(r.stdout)
    assert d["warnings"] == [warn[0].split("warning: ", 1)[1]] and d["events"] == []
    r = cli("simulate", "--fault-duration", "3", "--duration", "2", "--no-plots", "--out", str(tmp_path / "r"))
    assert "clearing of the bus-54 fault at t = 4 s" in r.stderr and r.returncode == 0
    r = cli("simulate", "--duration", "2", "--no-plots", "--out", str(tmp_path / "r"))
    assert "warning" not in r.stderr


# ---------------------------------------------------------------------------- progress
def test_simulate_shows_progress_on_stderr_and_events_in_order(tmp_path):
    env = {"LYAPGRID_PROGRESS": "always"}
    r = cli("simulate", "--duration", "3", "--no-plots", "--out", str(tmp_path / "r"), env=env)
    assert r.returncode == 0, r.stderr
    assert "3.00/3.00 s simulated" in r.stderr and "100%" in r.stderr
    out = r.stdout.splitlines()
    i_on = next(i for i, l in enumerate(out) if "fault on at bus 54" in l)
    i_clear = next(i for i, l in enumerate(out) if "cleared" in l)
    i_end = next(i for i, l in enumerate(out) if l.startswith("in synchronism"))
    assert 0 < i_on < i_clear < i_end
    # with --json: the bar still on stderr, stdout one JSON document
    r = cli("simulate", "--duration", "1.5", "--no-plots", "--out", str(tmp_path / "r"), "--json", env=env)
    assert "1.50/1.50 s simulated" in r.stderr
    assert json.loads(r.stdout)["simulated_s"] == pytest.approx(1.5)
    # never: no bar
    r = cli("simulate", "--duration", "1", "--no-plots", "--out", str(tmp_path / "r"), env={"LYAPGRID_PROGRESS": "never"})
    assert "simulated" not in r.stderr


def test_progress_bar_follows_the_setting(monkeypatch):
    import io
    from lyapgrid import progress
    monkeypatch.setenv("LYAPGRID_PROGRESS", "auto")
    assert progress.enabled(io.StringIO()) is False         # not a terminal
    monkeypatch.setenv("LYAPGRID_PROGRESS", "always")
    buf = io.StringIO()
    b = progress.bar(2.0, "x", file=buf, seconds=True)
    b.update(2.0)
    b.close()
    assert "2.00/2.00 s simulated" in buf.getvalue()


# ---------------------------------------------------------------------------- defect 6: modes summary
def test_modes_summary_counts_what_it_lists(tmp_path):
    r = cli("modes", "--controller", "AVR", "--no-plot", "--out", str(tmp_path / "m"))
    assert r.returncode == 0, r.stderr
    m = re.search(r"oscillatory modes 0\.1-2 Hz: (\d+), of which (\d+) unstable; inter-area among them: (\d+), "
                  r"of which (\d+) unstable", r.stdout)
    assert m, r.stdout
    n, n_unst, n_ia, n_ia_unst = map(int, m.groups())
    listed = [l for l in r.stdout.splitlines() if re.match(r"^\s+\d+\.\d+ Hz\s+-?\d+\.\d+ %", l)]
    assert len(listed) == n and n > 10
    assert sum("inter-area" in l for l in listed) == n_ia == 4
    assert sum("UNSTABLE" in l for l in listed) == n_unst > 0
    assert sum("inter-area" in l and "UNSTABLE" in l for l in listed) == n_ia_unst
    u = re.search(r"unstable eigenvalues \(Re > 0, zero modes excluded\): (\d+)", r.stdout)
    assert u and int(u.group(1)) >= n_unst


# ---------------------------------------------------------------------------- defect 7d: set-controller
def test_set_controller_failure_is_printed_once(tmp_path):
    """A domain something uses but no controller node answers in: the generator's line gives the reason,
    the error line sums up (the law name is invalid, so even a graph of someone else in this domain would
    be left unchanged).  (A domain nothing uses at all is refused before any ROS call: lyapgrid.launch.runs.)"""
    import socket
    from lyapgrid.launch import domain as D
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)       # "a DDS participant" in domain 231
    sock.bind(("127.0.0.1", D.PORT_BASE + D.DOMAIN_GAIN * 231 + 11))
    try:
        r = cli("set-controller", "--gen", "7", "--type", "NOSUCHLAW", "--domain-id", "231", "--timeout", "0.5",
                env={"ROS_LOG_DIR": str(tmp_path / "roslog")})
        err = one_line_error(r, "not set on 1 of 1 generator(s) (G07)")
        lines = r.stdout.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("G07") and ("FAILED" in lines[0] or "REJECTED" in lines[0])
        reason = lines[0].split(": ", 2)[-1]
        assert reason not in err
        r = cli("set-controller", "--gen", "7", "--type", "NOSUCHLAW", "--domain-id", "231", "--timeout", "0.5",
                "--json", env={"ROS_LOG_DIR": str(tmp_path / "roslog")})
        one_line_error(r, "G07")
        assert r.stdout == ""
    finally:
        sock.close()
    r = cli("set-controller", "--gen", "7", "--type", "PSS", "--domain-id", "231", "--timeout", "30")
    one_line_error(r, "nothing runs in ROS domain 231")


# ---------------------------------------------------------------------------- structure
# every module of lyapgrid below the command line (the launcher included: its options come from
# lyapgrid/run_options.py, below the commands)
UPPER = ("lyapgrid/cli.py", "lyapgrid/__main__.py")
LOWER = [str(f.relative_to(REPO)) for f in sorted((REPO / "lyapgrid").rglob("*.py"))
         if "commands" not in f.parts and str(f.relative_to(REPO)) not in UPPER]


def _imports(path: Path, package: str):
    """Absolute names of every module ``path`` imports (relative imports resolved)."""
    tree = ast.parse(path.read_text())
    rel = path.relative_to(REPO).with_suffix("")
    parts = list(rel.parts)
    pkg = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            out += [a.name for a in n.names]
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                base = pkg[:len(pkg) - (n.level - 1)]
                mod = ".".join(base + ([n.module] if n.module else []))
            else:
                mod = n.module or ""
            out.append(mod)
            out += [f"{mod}.{a.name}" for a in n.names]
    return out


def _py(paths):
    for p in paths:
        p = REPO / p
        yield from (sorted(p.rglob("*.py")) if p.is_dir() else [p])


def test_import_directions():
    """Commands parse, print and call the layers below; nothing below imports them back."""
    bad = []
    for f in _py(LOWER):
        for m in _imports(f, "lyapgrid"):
            if m == "lyapgrid.cli" or m.startswith("lyapgrid.cli.") or m == "lyapgrid.commands" \
                    or m.startswith("lyapgrid.commands."):
                bad.append(f"{f.relative_to(REPO)} imports {m}")
    project = ("machine_models", "msgs_schema", "grid_sim_node", "dse_node", "lyap_controller_node", "lyapgrid")
    for f in _py(["msgs_schema", "machine_models", "dse_node", "lyap_controller_node", "grid_sim_node"]):
        pkg = f.relative_to(REPO).parts[0]
        for m in _imports(f, ""):
            top = m.split(".")[0]
            if m.startswith(("lyapgrid.commands", "lyapgrid.cli")):
                bad.append(f"{f.relative_to(REPO)} imports {m}")
            if pkg == "msgs_schema" and top == "lyapgrid":
                bad.append(f"{f.relative_to(REPO)} imports {m}")
            if pkg == "machine_models" and top in project and top != "machine_models":
                bad.append(f"{f.relative_to(REPO)} imports {m}")
    assert not bad, "\n".join(bad)


def test_one_json_converter():
    """One numpy -> JSON converter (msgs_schema.jsonable), used by messages, --json and the studies."""
    defs = []
    for f in _py(["lyapgrid", "msgs_schema", "grid_sim_node", "dse_node", "lyap_controller_node"]):
        for n in ast.walk(ast.parse(f.read_text())):
            if isinstance(n, ast.FunctionDef):
                src = ast.unparse(n)
                if "np.ndarray" in src and "tolist()" in src and "np.floating" in src:
                    defs.append(f"{f.relative_to(REPO)}:{n.name}")
    assert defs == ["msgs_schema/strings.py:jsonable"], defs
