"""The mpcgen command line as a user runs it: generate, simulate and check."""
import json
import subprocess
import sys

import pytest

from codegen.cli import main
from codegen.robot import load_robot


def test_generate_writes_a_complete_folder(tmp_path, capsys):
    out = tmp_path / "solver"
    assert main(["generate", "--out", str(out), "--prefix", "att", "--float", "float"]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["att.mk", "att_config.h", "att_context.json", "att_data.c", "att_data.h", "att_example.c", "att_problem.json",
         "att_solver.c",
         "att_solver.h"])
    assert "typedef float att_float;" in (out / "att_config.h").read_text()
    assert "wrote 9 files" in capsys.readouterr().out


def test_simulate_reports_the_closed_loop(tmp_path):
    report = tmp_path / "sim.json"
    assert main(["simulate", "--seconds", "1.5", "--json", str(report)]) == 0
    m = json.loads(report.read_text())
    assert m["steps"] == 150
    assert set(m["rms_error_deg"]) == {"roll", "pitch", "yaw"}
    assert m["status_counts"] == {"solved": 150}
    assert m["input_bound_violation"] == 0.0
    assert m["osqp_max_abs_diff"] <= 1e-2
    # take-off from rest saturates the rotors (ADMM runs, the worst step is there); after 0.5 s no
    # bound is active and every step takes the exact unconstrained path (0 iterations; README)
    its = m["iterations"]
    assert 0 < its["max_first_0_5s"] == its["max"] < load_robot().solver.max_iter
    assert its["median_after_0_5s"] == 0 and its["median"] == 0
    # microseconds per step: a solver call through cffi cannot take under 0.1 us (seconds reported as us
    # would); the statistics are ordered
    t = m["solver_call_us"]
    assert 0.1 < t["median"] <= t["p99"] <= t["max"] < float("inf")


def test_simulate_flies_the_latency_it_identified(tmp_path, capsys):
    """The shipped robot file's latency band: a plant measuring one step late is flown with one step
    of delay compensation (the nominal is 0), and the user is told so."""
    report = tmp_path / "sim.json"
    assert main(["simulate", "--seconds", "1.5", "--noise", "--delay-steps", "1", "--no-osqp",
                 "--json", str(report)]) == 0
    assert json.loads(report.read_text())["latency_flown_steps"] == 1
    assert "latency: mpc_step flew 1 step(s) at the end (the plant's measurement delay: 1)" in capsys.readouterr().out


def test_check_against_osqp(tmp_path):
    report = tmp_path / "check.json"
    assert main(["check", "--samples", "12", "--json", str(report)]) == 0
    m = json.loads(report.read_text())
    assert m["max_abs_diff"] <= 1e-2
    assert m["active_fraction"] >= 0.2
    assert m["max_iterations"] > 0


@pytest.mark.parametrize("argv, fragment", [
    (["simulate", "--seconds", "0", "--json", "x.json"], "--seconds 0"),
    (["simulate", "--x0", "30,0", "--json", "x.json"], "--x0 30,0"),
    (["simulate", "--scenario", "nope", "--json", "x.json"], "unknown scenario"),
    (["generate", "--horizon", "0", "--out", "x"], "--horizon"),
    (["check", "--samples", "0", "--json", "x.json"], "--samples 0"),
])
def test_cli_errors_are_one_line(tmp_path, monkeypatch, capsys, argv, fragment):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mpcgen: error:") and fragment in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "codegen.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "generate" in out.stdout and "simulate" in out.stdout
