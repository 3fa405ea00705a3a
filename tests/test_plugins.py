"""Plugin laws and estimators (docs/plugins.md): discovery by entry point, the DEMO example package run
in-process and through the command line, containment of misbehaving plugins, broken entry points
reported with their package.  The ROS side (lock-step equality, live swap) is tests/test_plugins_ros.py."""
from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from .plugin_util import BAD_PACKAGE, BROKEN_PACKAGE, PY, REPO, env_with, on_path
from lyap_controller_node.contain import MAX_KEPT_ERRORS


def _cli(args, *sites, timeout=600):
    return subprocess.run([PY, "-m", "lyapgrid", *args], env=env_with(*sites), cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def _run(controllers, duration=0.3, states="true", estimator=None):
    from grid_sim_node.scenario import load_scenario
    from lyapgrid.closed_loop import build_run
    sim, loop = build_run(load_scenario("fault54"), controllers, states=states, estimator=estimator)
    return sim.run(duration, loop).arrays(), loop


# ---------------------------------------------------------------------------- discovery and codes
def test_without_plugins_only_the_builtins_exist():
    from msgs_schema import plugins
    plugins.reset()
    from lyap_controller_node.registry import LAWS, controller_names
    import msgs_schema as ms
    assert controller_names() == tuple(LAWS)
    assert ms.law_codes() == ("?",) + tuple(LAWS)


def test_demo_is_discovered_with_a_code_after_the_builtins(demo_site, bad_site):
    import msgs_schema as ms
    from lyap_controller_node.registry import LAWS, controller_names
    with on_path(demo_site, bad_site):
        names = controller_names()
        # built-ins in their order, then the usable plugins sorted by name (the broken ones have no code)
        assert names == tuple(LAWS) + ("BADSTEP", "DEMO", "NANLAW", "RAISER", "SHAPE", "SLOW")
        assert ms.law_codes() == ("?",) + names
        assert ms.law_code("DEMO") == len(LAWS) + 2
    with on_path(demo_site):
        assert controller_names()[-1] == "DEMO" and ms.law_code("DEMO") == len(LAWS) + 1


# ---------------------------------------------------------------------------- DEMO in-process and on the CLI
def test_demo_law_acts_through_vss_and_follows_the_interface(demo_site):
    from lyapgrid.closed_loop import controller_assignment
    with on_path(demo_site):
        a, loop = _run("DEMO", duration=1.6)
        law = loop.laws[0]
        assert law.name == "DEMO" and law.output == "vss" and law.state_names == ("washout", "leadlag")
        assert loop.plugin_errors() == []
        z = law.get_state()
        assert z.shape == (2,) and np.all(np.isfinite(z)) and np.any(z != 0)       # the fault moved its states
        b, loop_avr = _run(controller_assignment({"default": "AVR"}), duration=1.6)
        assert np.max(np.abs(a["X"][-1] - b["X"][-1])) > 1e-4      # DEMO is not the AVR


def test_simulate_with_demo_json(demo_site, tmp_path):
    r = _cli(["simulate", "--controller", "DEMO", "--json", "--duration", "2", "--no-plots",
              "--out", str(tmp_path / "run")], demo_site)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["controller"] == "DEMO" and s["in_synchronism"] and s["plugin_errors"] == []
    assert s["simulated_s"] == pytest.approx(2.0)
    assert (tmp_path / "run" / "trajectory.npz").exists()


def test_modes_with_demo_lists_its_modes(demo_site, tmp_path):
    r = _cli(["modes", "--controller", "DEMO", "--json", "--out", str(tmp_path / "modes")], demo_site)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["controller"] == "DEMO" and d["unstable"]["unstable_eigenvalues"] == 0
    assert len(d["inter_area"]) >= 3 and all(m["damping_pct"] > 5 for m in d["inter_area"])
    # the law's own states are part of the linearized loop
    tops = {n for m in d["modes"] for n, _ in m["top_npf"]}
    assert any(n.startswith(("washout_G", "leadlag_G")) for n in tops)


def test_unknown_and_broken_controller_names_are_one_line_errors(bad_site, tmp_path):
    r = _cli(["simulate", "--controller", "BROKEN", "--duration", "0.1", "--no-plots", "--out", str(tmp_path)],
             bad_site)
    err = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(err) == 1 and "Traceback" not in r.stderr, r.stderr
    assert BROKEN_PACKAGE in err[0] and "numpy_that_is_not_installed_xyz" in err[0]


# ---------------------------------------------------------------------------- broken entry points
def test_plugins_listing_names_broken_entry_points_with_their_package(demo_site, bad_site):
    r = _cli(["plugins", "--json"], demo_site, bad_site)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    d = json.loads(r.stdout)
    by = {(p["group"], p["name"]): p for p in d["plugins"]}
    assert by[("lyapgrid.controllers", "DEMO")]["ok"] and by[("lyapgrid.controllers", "DEMO")]["package"] == "lyapgrid-demo-law"
    br = by[("lyapgrid.controllers", "BROKEN")]
    assert not br["ok"] and br["package"] == BROKEN_PACKAGE and "ModuleNotFoundError" in br["error"]
    assert not by[("lyapgrid.controllers", "NOTALAW")]["ok"] and "not a subclass" in by[("lyapgrid.controllers", "NOTALAW")]["error"]
    assert not by[("lyapgrid.controllers", "PSS")]["ok"] and "built-in" in by[("lyapgrid.controllers", "PSS")]["error"]
    assert by[("lyapgrid.estimators", "BADEST")]["ok"]
    assert {p["name"] for p in d["broken"]} == {"BROKEN", "NOTALAW", "PSS"}
    assert "DEMO" in d["controllers"] and "BROKEN" not in d["controllers"] and "BADEST" in d["estimators"]
    assert d["law_codes"].index("DEMO") == by[("lyapgrid.controllers", "DEMO")]["law_code"]
    text = _cli(["plugins"], demo_site, bad_site)
    assert text.returncode == 0 and "BROKEN" in text.stdout and BROKEN_PACKAGE in text.stdout


def test_version_names_broken_plugins_without_a_traceback(bad_site):
    r = _cli(["--version"], bad_site)
    assert r.returncode == 0 and "Traceback" not in r.stdout + r.stderr, r.stderr
    assert r.stdout.startswith("lyapgrid ")
    assert f"broken plugin BROKEN of package {BROKEN_PACKAGE} 0.2.0" in r.stdout
    assert f"of package {BAD_PACKAGE}" in r.stdout
    plain = _cli(["--version"])
    assert plain.returncode == 0 and plain.stdout.strip().startswith("lyapgrid ") and len(plain.stdout.splitlines()) == 1


# ---------------------------------------------------------------------------- containment
@pytest.mark.parametrize("name, what", [("RAISER", "raised RuntimeError: the plugin's own bug"),
                                        ("NANLAW", "non-finite command"),
                                        ("SHAPE", "shape (2,), expected one float"),
                                        ("SLOW", "longer than its budget of 10.0 ms"),
                                        ("BADSTEP", "returned a tuple, not a LocalCommand")])
def test_misbehaving_plugin_law_falls_back_to_the_avr(bad_site, name, what, capfd):
    """Failing every step, the plugin's generator runs exactly as with its AVR; the run goes on to its end,
    the error names the plugin and its package, and the law's state is what it was before each failed step."""
    with on_path(bad_site):
        spec = {"default": "PSS", "per_generator": {5: name}}
        a, loop = _run(spec)
        ref, _ = _run({"default": "PSS", "per_generator": {5: "AVR"}})
    errs = loop.plugin_errors()
    assert a["t"][-1] == pytest.approx(0.3), errs
    assert np.array_equal(a["X"], ref["X"]), (np.max(np.abs(a["X"] - ref["X"])), errs)
    assert len(errs) == 1 and errs[0]["gen"] == 5 and errs[0]["controller"] == name, errs
    assert errs[0]["package"] == BAD_PACKAGE and errs[0]["n_errors"] == 30, errs
    assert what in errs[0]["first"] and f"plugin law {name} ({BAD_PACKAGE} 0.0.1) on G05" in errs[0]["first"]
    law = loop.laws[4]
    # the reason of the last failed step (a SLOW step's reason holds its own measured time, so it is not the
    # kept first-MAX_KEPT_ERRORS list's last entry)
    assert law.last_fallback_reason.startswith(f"plugin law {name} ({BAD_PACKAGE} 0.0.1) on G05")
    assert what in law.last_fallback_reason
    assert [s for s, _ in law.errors] == sorted(s for s, _ in law.errors) and len(law.errors) == min(30, MAX_KEPT_ERRORS)
    if law.state_names:
        assert np.array_equal(law.get_state(), [0.0])
    err = capfd.readouterr().err.strip().splitlines()
    assert len([l for l in err if f"plugin law {name} (" in l]) == 1, err      # reported once, then counted


def test_plugin_law_that_cannot_be_built_is_refused_naming_it(bad_site):
    from lyap_controller_node.contain import PluginLawError
    from lyap_controller_node.registry import make_law, UnknownControllerError
    from lyapgrid.closed_loop import local_contexts
    from grid_sim_node.scenario import load_scenario
    from grid_sim_node.simulation import Simulation
    with on_path(bad_site):
        ctx = local_contexts(Simulation(load_scenario("none")))[0]
        with pytest.raises(PluginLawError, match=r"plugin law RAISER \(lyapgrid-bad-plugins 0.0.1\) cannot be built"):
            make_law("RAISER", ctx, no_such_option=1)
        with pytest.raises(UnknownControllerError, match="broken plugin of package lyapgrid-broken-import"):
            make_law("BROKEN", ctx)


def test_misbehaving_plugin_estimator_marks_estimates_invalid(bad_site, tmp_path):
    """An estimator that raises: every estimate invalid, every law on its AVR, the run to its end."""
    with on_path(bad_site):
        a, loop = _run("LYPF2", states="estimated", estimator="BADEST")
        ref, _ = _run("AVR")
    assert np.array_equal(a["X"], ref["X"])
    errs = loop.plugin_errors()
    assert len(errs) == 16 and all(e["estimator"] == "BADEST" and e["package"] == BAD_PACKAGE for e in errs)
    assert "estimator diverged on purpose" in errs[0]["first"]
    r = _cli(["simulate", "--states", "estimated", "--estimator", "NOSUCH", "--duration", "0.1", "--no-plots",
              "--out", str(tmp_path)], bad_site)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "error: --estimator: unknown estimator 'NOSUCH'" in r.stderr.strip().splitlines()[-1]


def test_report_compares_a_plugin_law_beside_the_papers(demo_site, tmp_path):
    """``lyapgrid report --controllers PSS,DEMO``: the plugin's rows beside PSS in the same tables."""
    out = tmp_path / "report"
    r = _cli(["report", "--studies", "modes", "--controllers", "PSS,DEMO", "--exciters", "st1a", "--out", str(out),
              "--json"], demo_site, timeout=900)
    assert r.returncode == 0, r.stderr
    text = (out / "README.md").read_text()
    rows = {l.split("|")[1].strip(): l for l in text.splitlines() if l.startswith("| PSS ours") or l.startswith("| DEMO ours")}
    assert set(rows) == {"PSS ours", "DEMO ours"}
    assert (out / "eigenvalues_DEMO.png").exists()
    saved = json.loads((out / "report.json").read_text())
    assert "DEMO" in json.dumps(saved["results"]["modes"])
    bad = _cli(["report", "--studies", "modes", "--controllers", "PSS,NOSUCH", "--out", str(tmp_path / "x")], demo_site)
    assert bad.returncode == 2 and "unknown controller 'NOSUCH'" in bad.stderr and "Traceback" not in bad.stderr
