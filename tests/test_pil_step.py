"""Processor-in-the-loop of the whole controller, `mpc_step` (issue 11), on the emulated
Cortex-M4F (QEMU mps2-an386), float32, the default robot with its [estimator].

- a SIL flight's measurements (tracking from take-off, cutting_z around the saw's onset) run
  through mpc_step on the board, the estimator state evolving there, give the host float64
  mpc_step's commands (the converged controller) within 1e-2 N on every step the board's solve
  did not stop at its time-derived iteration cap (there its command is the best iterate within
  the budget: reported apart, and the run fails on them), and the host float32 build's commands
  and disturbance estimates bit for bit;
- flash <= 64 KB and RAM <= 16 KB at H = 20 with the estimator; mpc_step's call-graph stack
  bound holds and its painted stack comes near it;
- against the exact optimum of the QP the board solved (OSQP): within 1e-2 N off the cap;
- the comparison sees the estimator state: the same measurements with the estimator reset
  before every step give other commands;
- firmware of a solver without [estimator] refuses step vectors; --mode defaults and refusals;
- --mode flight: mpc_step on the board flies the plant, command for command the host float32
  build's SIL flight.

Generation uses the rho the host fixture chose (no re-tuning), as tests/test_pil.py does."""
import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from codegen.render import GenerateOptions, generate
from codegen.robot import ConfigError
from firmware_sim.pil import PilError
from firmware_sim.pil.cross import build_firmware
from firmware_sim.pil.protocol import MODE_STEP, solve_vectors
from firmware_sim.pil.qemu import run_firmware
from firmware_sim.pil.runner import resolve_mode, run_pil_experiment
from firmware_sim.pil.step import replay_steps_on_host, run_steps_on_target, step_samples
from firmware_sim.sil.scenarios import scenario
from firmware_sim.solver import load

SAMPLES = 24          # 12 tracking steps from take-off (the saturated ones), 12 of cutting_z
TOLERANCE_N = 1e-2    # issue 11: the board matches the host float64 within 1e-2 N


@pytest.fixture(scope="module")
def tuned_config(config, generated_float):
    # rho as a float32 generation tunes it (the board's, untuned here for speed; the host double
    # solver's rho is tuned for its polish, and a float32 solver's accuracy at eq (33) depends on it)
    s = generated_float.data.settings
    return config.replace("solver", rho=[s.rho_input, s.rho_state])


@pytest.fixture(scope="module", params=[10, 20])
def step_run(request, tuned_config, tmp_path_factory):
    cfg = tuned_config.replace("mpc", horizon=request.param)
    out = tmp_path_factory.mktemp(f"step_h{request.param}")
    report = run_pil_experiment(cfg, "cortex-m4f", SAMPLES, build_dir=out)
    return request.param, cfg, out, json.loads(json.dumps(report))     # as the JSON file has it


def test_board_step_matches_host(step_run):
    horizon, cfg, _, r = step_run
    assert r["mode"] == "step" and r["float"] == "float" and r["horizon"] == horizon and r["samples"] == SAMPLES
    runs = r["sample_runs"]
    assert [run["scenario"] for run in runs] == ["tracking", "cutting_z"] and runs[0]["first_step"] == 0
    saw_start = scenario("cutting_z").saw.start
    assert runs[1]["t0_s"] < saw_start < runs[1]["t0_s"] + runs[1]["steps"] * cfg.mpc.ts, "the saw's onset is flown"
    # the host float64 replay from take-off is the flight itself, bit for bit
    assert r["flight_replay"]["all_identical"] and r["flight_replay"]["runs_from_take_off"]
    # the board computes what the host's float32 build computes, estimate included
    assert r["same_precision"]["identical_commands"] and r["same_precision"]["identical_estimates"]
    assert r["same_precision"]["status_mismatches"] == 0 and r["status_mismatches_off_cap"] == 0
    its = np.array(r["per_sample"]["target_iterations"])
    assert its.max() > 0 and (its == 0).any(), "the steps must exercise ADMM and the unconstrained optimum"
    # off the cap the board is the converged host float64 within the tolerance; where its solve
    # stopped at its time-derived cap (saturated take-off steps) the command is the best iterate
    # within the budget (measured up to 3.7e-2 N from the optimum at H = 20, issue 14): the run
    # fails on those steps, and only on them
    assert r["max_abs_diff_off_cap"] <= TOLERANCE_N
    assert r["commands_over_tolerance"] == r["commands_over_tolerance_at_cap"]
    assert r["passed"] == (r["commands_over_tolerance"] == 0)
    # against the exact optimum of the QP each step solved on the board (OSQP, the offset-free QP)
    ex = r["exact_optimum"]
    assert not ex["unsolved_samples"] and ex["max_abs_diff_off_cap"] <= TOLERANCE_N
    # the estimate the board carries is the host's to float32 precision, and it is not trivially 0
    d = r["disturbance_estimate"]
    assert d["max_abs_estimate_nm"] > 5.0, "the saw's torque must be in the estimate"
    assert d["max_abs_diff_nm"] <= 1e-3 * d["max_abs_estimate_nm"]


def test_memory_at_h20_with_the_estimator(step_run):
    horizon, _, _, r = step_run
    if horizon != 20:
        pytest.skip("issue 11's memory bar is at H = 20")
    assert r["flash_bytes"] <= 64 * 1024 and r["ram_bytes"] <= 16 * 1024
    chain = r["size_report"]["step_stack_chain"]
    assert chain[0]["function"] == "mpc_step" and r["stack_bytes"] == r["size_report"]["step_stack_bytes"]
    assert r["stack_bytes"] == sum(c["frame_bytes"] for c in chain) >= r["size_report"]["stack_bytes"]
    # the painted stack of the flown mpc_step calls: within the call-graph bound, and near it
    assert 0.9 * r["stack_bytes"] <= r["stack_measured_bytes"] <= r["stack_bytes"] <= 1024
    assert 0 < r["instructions"]["median"] <= r["instructions"]["max"]


def test_commands_depend_on_the_estimator_state_on_the_board(step_run):
    """The same measurements with the solver and estimator reset before every step (what a
    firmware that lost its state would do) give commands far from the host's: the comparison
    above would catch it."""
    horizon, cfg, out, _ = step_run
    if horizon != 10:
        pytest.skip("one horizon is enough")
    build = build_firmware(out / "solver", out / "build")
    with load(out / "solver") as flown:
        samples = step_samples(cfg, flown.problem, flown.solver, SAMPLES)
        host, d_host = replay_steps_on_host(flown.solver, samples)
    carried, d_carried = run_steps_on_target(build, samples)
    assert np.array_equal(carried.record.u, host.u) and np.array_equal(d_carried, d_host)
    forgetful, d_forgetful = run_steps_on_target(build, replace(samples, reset=np.ones(len(samples), dtype=bool)))
    assert np.abs(d_forgetful - d_host).max() > 1.0                    # N m: the saw's estimate is lost
    assert np.abs(forgetful.record.u - host.u).max() > 100 * TOLERANCE_N


def test_firmware_without_estimator_refuses_step_vectors(tuned_config, tmp_path):
    plain = tuned_config.replace("estimator", enabled=False, feedforward=False, max_delay_steps="nominal")
    g = generate(plain, tmp_path / "solver", GenerateOptions(target="cortex-m4f", prefix="mpc"))
    build = build_firmware(g.out_dir, tmp_path / "build")
    assert build.layout.nd == 0
    layout = replace(build.layout, nd=3)
    vectors = solve_vectors(layout, np.zeros((1, 6)), np.zeros((1, build.layout.horizon, 6)), np.ones(1, bool),
                            mode=MODE_STEP)
    with pytest.raises(PilError, match=r"exit status 11 .*step mode, but the solver has no mpc_step"):
        run_firmware(build.elf, build.machine, vectors, layout, 1, timeout_s=30, step=True)
    # the flight's pipes too: QEMU's exit is seen, not waited for
    from types import SimpleNamespace
    from firmware_sim.pil.board_loop import BoardController
    with pytest.raises(PilError, match=r"exit status 11 .* during the flight: .*no mpc_step"):
        with BoardController(replace(build, layout=layout), 3, SimpleNamespace(delay_steps=0, Ed=None), timeout_s=30):
            pass


def test_mode_defaults_and_refusals(tuned_config):
    plain = tuned_config.replace("estimator", enabled=False, feedforward=False, max_delay_steps="nominal")
    assert resolve_mode(None, tuned_config) == "step" and resolve_mode("solve", tuned_config) == "solve"
    assert resolve_mode(None, plain) == "solve"
    with pytest.raises(ConfigError, match="--mode step: the robot file's \\[estimator\\] is not enabled"):
        resolve_mode("step", plain)
    robot = Path(__file__).parent / "robots" / "light_agile.toml"           # no [estimator]
    proc = subprocess.run([sys.executable, "-m", "codegen.cli", "pil", "--robot", str(robot), "--mode", "step",
                           "--json", "unused.json"], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip().splitlines() == [
        "mpcgen: error: --mode step: the robot file's [estimator] is not enabled, so the solver has no mpc_step: "
        "enable it or use --mode solve"]


def test_board_flies_the_plant(tuned_config, tmp_path):
    """--mode flight: mpc_step on the board flies the nonlinear plant through the saw's onset; the
    flight is the host float32 build's SIL flight command for command and estimate for estimate
    (the plant is deterministic, so any difference on the board would show), stays in the
    envelope and in bounds, and the painted stack of mpc_step holds its call-graph bound."""
    from firmware_sim.pil.runner import summary
    r = run_pil_experiment(tuned_config, "cortex-m4f", 260, build_dir=tmp_path, scenario="cutting_z", mode="flight")
    r = json.loads(json.dumps(r))
    f = r["flights"]["cutting_z"]
    assert r["mode"] == "flight" and f["steps"] == 260 and r["sample_runs"][0]["steps"] == 260
    assert f["identical_to_host_same_precision"] and f["estimates_identical_to_host_same_precision"]
    assert not f["board"]["diverged"] and f["board"]["input_bound_violation"] == 0
    assert f["iterations"]["max"] > 0 and f["instructions"]["median"] > 0
    assert 0.9 * r["stack_bytes"] <= r["stack_measured_bytes"] <= r["stack_bytes"] <= 1024
    # (the RMS beside the host float64 flight's is reported, not checked here)
    assert "mpc_step flying the plant" in summary(r)
