"""Every generator error of issue 6 through `mpcgen generate` (codegen.cli.main): exit status 2,
one line on stderr naming the file, the field and the reason, no traceback, and nothing written
into the output folder (an existing one keeps exactly its contents; a new one is not created).

Each case edits one line of the shipped robot file; the README's error table lists these cases."""
from __future__ import annotations

import os
import re
import resource
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main
from codegen.condense import build_problem, problem_from_config
from codegen.render import GENERATOR_MEMORY_LIMIT, GenerateOptions, build, generator_memory_estimate, memory_estimate
from codegen.robot import ConfigError, default_robot_path, load_robot
from codegen.targets import get_target

SHIPPED = default_robot_path().read_text()


def edited(**lines: str) -> str:
    """The shipped robot file with the line of each key replaced by ``key = value``."""
    text = SHIPPED
    for key, value in lines.items():
        text, n = re.subn(rf"^{key} = .*$", f"{key} = {value}", text, count=1, flags=re.M)
        assert n == 1, key
    return text


def snapshot(folder: Path) -> dict[str, bytes] | None:
    """Every file below folder (hidden ones too) with its bytes; None if it does not exist."""
    if not folder.exists():
        return None
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else b"<dir>" for p in sorted(folder.rglob("*"))}


def generate_fails(capsys, args: list[str], out: Path) -> str:
    """Run `mpcgen generate ARGS --out OUT`, check the one-line error and return it."""
    before = snapshot(out)
    rc = main(["generate", *args, "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 2, captured
    assert "Traceback" not in captured.err and captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("mpcgen: error: ")
    assert snapshot(out) == before, "the failed run wrote into the output folder"
    return lines[0]


# (case id, robot file text or None for the shipped file, extra CLI arguments, fragments the
#  message must contain: file, field, reason)
CASES = [
    ("not_toml", "this is [not toml\n", [], ["bad.toml", "not valid TOML", "line 1"]),
    ("not_toml_binary", b"\xff\xfe\x00robot", [], ["bad.toml", "not valid TOML"]),
    ("unknown_key", SHIPPED.replace("\nmass =", "\nmasss ="), [], ["bad.toml", "robot.masss", "unknown key",
                                                                    "did you mean 'mass'"]),
    ("unknown_section", SHIPPED.replace("[solver]", "[solvers]"), [],
     ["bad.toml", "unknown section [solvers]", "did you mean 'solver'"]),
    ("wrong_type_string", edited(mass='"heavy"'), [], ["bad.toml", "robot.mass", "expected a finite number", "'heavy'"]),
    ("wrong_type_float_for_int", edited(horizon="2.5"), [], ["bad.toml", "mpc.horizon", "expected an integer", "2.5"]),
    ("wrong_type_scalar_for_list", edited(inertia="0.46"), [], ["bad.toml", "robot.inertia", "expected a list of 3"]),
    ("wrong_type_nan", edited(ts="nan"), [], ["bad.toml", "mpc.ts", "expected a finite number", "nan"]),
    ("mass_zero", edited(mass="0.0"), [], ["bad.toml", "robot.mass", "must be positive"]),
    ("mass_negative", edited(mass="-15.97"), [], ["bad.toml", "robot.mass", "must be positive"]),
    ("inertia_zero", edited(inertia="[0.46, 0.0, 7.08]"), [], ["bad.toml", "robot.inertia", "must be positive"]),
    ("arm_length_zero", edited(arm_length="0.0"), [], ["bad.toml", "robot.arm_length", "must be positive"]),
    ("booster_arm_negative", edited(booster_arm="-0.25"), [], ["bad.toml", "robot.booster_arm", "must be positive"]),
    ("ts_zero", edited(ts="0.0"), [], ["bad.toml", "mpc.ts", "must be positive"]),
    ("ts_flag_negative", None, ["--ts", "-0.01"], ["--ts", "must be positive"]),
    ("horizon_zero", edited(horizon="0"), [], ["bad.toml", "mpc.horizon", "must be positive"]),
    ("horizon_flag_negative", None, ["--horizon", "-3"], ["--horizon", "must be positive"]),
    ("lift_bounds_reversed", edited(lift_force="[80.0, 0.0]"), [],
     ["bad.toml", "robot.lift_force", "lower bound 80.0", "upper bound 0.0"]),
    ("booster_bounds_reversed", edited(booster_force="[30.0, -30.0]"), [],
     ["bad.toml", "robot.booster_force", "lower bound 30.0", "upper bound -30.0"]),
    ("hover_infeasible_weak_rotors", edited(lift_force="[0.0, 30.0]"), [],
     ["bad.toml", "robot.lift_force", "hover infeasible", "38.97 N per lift rotor", "[0.0, 30.0]"]),
    ("hover_infeasible_heavy_robot", edited(mass="40.0"), [],
     ["bad.toml", "robot.lift_force", "hover infeasible", "97.60 N per lift rotor"]),
    ("hover_infeasible_boosters", edited(booster_force="[5.0, 30.0]"), [],
     ["bad.toml", "robot.booster_force", "hover infeasible", "0 N from each booster", "[5.0, 30.0]"]),
    ("input_weight_singular", edited(input_weight="[0.01, 0.01, 0.0, 0.01, 0.01, 0.01]"), [],
     ["bad.toml", "mpc.input_weight", "positive definite", "smallest eigenvalue 0"]),
    ("input_weight_negative", edited(input_weight="[0.01, 0.01, 0.01, -0.01, 0.01, 0.01]"), [],
     ["bad.toml", "mpc.input_weight", "positive definite", "smallest eigenvalue -0.01"]),
    ("stage_weight_not_psd", edited(stage_weight="[2000.0, -1.0, 20000.0, 20.0, 20.0, 200.0]"), [],
     ["bad.toml", "mpc.stage_weight", "positive semidefinite", "smallest eigenvalue -1"]),
    ("terminal_weight_not_psd", edited(terminal_weight="[1.0, 1.0, -2.0, 1.0, 1.0, 1.0]"), [],
     ["bad.toml", "mpc.terminal_weight", "positive semidefinite", "smallest eigenvalue -2"]),
    # km = 0: no rotor reaction torque, and yaw torque comes only from it (eq 6)
    ("not_stabilisable_no_reaction_torque", edited(km="0.0"), [],
     ["bad.toml: robot: (A, B) is not stabilisable", "yaw_rate", "eigenvalue 1,", "robot.km"]),
    ("horizon_too_large_for_target", edited(horizon="2000"), ["--target", "cortex-m4f"],
     ["bad.toml", "mpc.horizon", "horizon 2000 too large for target cortex-m4f", "solver needs about",
      "the target has"]),
    ("horizon_over_host_maximum", None, ["--horizon", "20000"],
     ["pruning_robot.toml: mpc.horizon: horizon 20000 above the maximum 1000 of target host",
      "codegen/targets.toml max_horizon"]),
    ("generation_needs_too_much_memory", None, ["--horizon", "900"],
     ["pruning_robot.toml: mpc.horizon: horizon 900 too large to generate: the generator would need about 5.4 GiB",
      "the limit is 4 GiB"]),
    ("weights_overflow_float32", edited(terminal_weight="[1e27, 1e27, 1e27, 1.0, 1.0, 1.0]"), ["--float", "float"],
     ["bad.toml", "mpc.terminal_weight", "too large for a float solver", "--float double"]),
    ("latency_band_below_nominal", edited(delay_steps="2", max_delay_steps="1"), [],
     ["bad.toml", "estimator.max_delay_steps", "1, must lie in [delay_steps = 2, 20]"]),
    ("latency_band_over_20", edited(max_delay_steps="21"), [],
     ["bad.toml", "estimator.max_delay_steps", "21, must lie in [delay_steps = 0, 20]"]),
    ("latency_band_unknown_word", edited(max_delay_steps='"auto"'), [],
     ["bad.toml", "estimator.max_delay_steps", 'expected "nominal" or an integer', "'auto'"]),
    ("latency_band_without_estimator", edited(enabled="false", feedforward="false"), [],
     ["bad.toml", "estimator.max_delay_steps", "needs estimator.enabled = true"]),
    ("target_unknown", None, ["--target", "cortex-m5"],
     ["--target cortex-m5", "unknown target", "did you mean 'cortex-m7'"]),
]


@pytest.mark.parametrize("existing_out", [False, True], ids=["new_out", "existing_out"])
@pytest.mark.parametrize("case, text, args, fragments", CASES, ids=[c[0] for c in CASES])
def test_generate_rejects_bad_input(tmp_path, capsys, case, text, args, fragments, existing_out):
    robot_args = []
    if text is not None:
        robot = tmp_path / "bad.toml"
        robot.write_bytes(text if isinstance(text, bytes) else text.encode())
        robot_args = ["--robot", str(robot)]
    out = tmp_path / "solver"
    if existing_out:
        out.mkdir()
        (out / "mpc_config.h").write_text("/* an earlier generation */\n")
    message = generate_fails(capsys, robot_args + args, out)
    for fragment in fragments:
        assert fragment in message, (fragment, message)


def test_missing_robot_file(tmp_path, capsys):
    message = generate_fails(capsys, ["--robot", str(tmp_path / "nope.toml")], tmp_path / "solver")
    assert "nope.toml: robot file not found" in message


def _smallest_horizon_that_does_not_fit(target, double: bool) -> tuple[int, str, int, int]:
    """(H, memory, bytes needed, bytes the board has) for the first horizon over the board's
    flash or RAM (the generator checks flash first)."""
    config = load_robot()
    for horizon in range(20, 5000, 20):
        prob = problem_from_config(config.replace("mpc", horizon=horizon))
        need = memory_estimate(prob, double, config.solver.rho_levels)
        for key, memory, have in (("flash_bytes", "flash", target.flash_bytes), ("ram_bytes", "RAM", target.ram_bytes)):
            if need[key] > have:
                return horizon, memory, need[key], have
    raise AssertionError("no horizon up to 5000 exceeds the board")


@pytest.mark.parametrize("target, double", [("cortex-m4f", False), ("cortex-m7", True)])
def test_horizon_message_says_the_size_it_would_need(tmp_path, capsys, target, double):
    """The smallest horizon (in steps of 20) that does not fit is refused before any offline work,
    and the message gives the estimate for that horizon and what the board has."""
    board = get_target(target)
    horizon, memory, need, have = _smallest_horizon_that_does_not_fit(board, double)
    fits = problem_from_config(load_robot().replace("mpc", horizon=horizon - 20))
    assert all(v <= h for v, h in zip(memory_estimate(fits, double).values(), (board.flash_bytes, board.ram_bytes)))
    message = generate_fails(capsys, ["--horizon", str(horizon), "--target", target], tmp_path / "solver")
    assert (f"pruning_robot.toml: mpc.horizon: horizon {horizon} too large for target {target}: the "
            f"{'double' if double else 'float'} solver needs about {need} bytes of {memory}, the target has {have}") in message


def test_output_below_a_regular_file(tmp_path, capsys):
    """Root ignores permission bits, but nobody can create a folder inside a regular file."""
    blocker = tmp_path / "notes.txt"
    blocker.write_text("a file, not a folder\n")
    message = generate_fails(capsys, [], blocker / "solver")
    assert "output folder not writable" in message and "notes.txt is a file, not a folder" in message
    assert blocker.read_text() == "a file, not a folder\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_output_is_an_existing_file(tmp_path, capsys):
    blocker = tmp_path / "solver"
    blocker.write_text("keep me\n")
    message = generate_fails(capsys, [], blocker)
    assert "exists and is not a folder" in message and blocker.read_text() == "keep me\n"


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_output_under_proc(capsys):
    """/proc refuses new folders even to root."""
    message = generate_fails(capsys, [], Path("/proc/mpcgen-test-out"))
    assert "--out /proc/mpcgen-test-out: output folder not writable: cannot create a folder in /proc" in message
    assert not Path("/proc/mpcgen-test-out").exists()


def _limit_file_size(limit: int):
    def apply():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)    # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return apply


def test_failure_while_writing_leaves_the_folder_as_it_was(tmp_path, capsys):
    """A write that fails half-way (a file-size limit between the sizes of the generated files, as
    a full disk would) leaves an earlier generation untouched: no file replaced, no temp file
    left; and a new folder is not created at all.  (rho fixed: no tuning, the test stays fast.)"""
    robot = tmp_path / "fixed_rho.toml"
    robot.write_text(edited(rho="[0.1, 30.0]", horizon="3"))
    out = tmp_path / "solver"
    assert main(["generate", "--robot", str(robot), "--float", "float", "--out", str(out)]) == 0
    capsys.readouterr()
    before = snapshot(out)
    limit = int(1.1 * len(before["mpc_data.c"]))   # the double data file is ~1.5x the float one
    code = "import sys; from codegen.cli import main; sys.exit(main(sys.argv[1:]))"
    for target in (out, tmp_path / "new" / "solver"):
        done = subprocess.run([sys.executable, "-c", code, "generate", "--robot", str(robot), "--float", "double",
                               "--out", str(target)], capture_output=True, text=True,
                              preexec_fn=_limit_file_size(limit), env={**os.environ, "PYTHONDONTWRITEBYTECODE": "1"})
        assert done.returncode == 2, done
        assert done.stderr.strip().splitlines() == [
            f"mpcgen: error: --out {target}: output folder not writable: File too large"]
    assert snapshot(out) == before
    assert not (tmp_path / "new").exists()


# --------------------------------------------------------------------------- stabilisability (PBH)

def _problem(A, B):
    nx, nu = np.shape(B)
    return build_problem(A, B, np.eye(nx), np.eye(nu), horizon=5, ts=0.1, x_min=-np.ones(nx), x_max=np.ones(nx),
                         u_min=-np.ones(nu), u_max=np.ones(nu), state_names=tuple(f"s{i}" for i in range(nx)))


def test_unstable_mode_out_of_reach_is_rejected():
    with pytest.raises(ConfigError, match=r"model: \(A, B\) is not stabilisable: no input reaches the mode "
                                          r"along s0 \(eigenvalue 1.1,"):
        _problem(np.diag([1.1, 0.5]), [[0.0], [1.0]])


def test_unstable_oscillation_out_of_reach_is_rejected():
    rot = 1.02 * np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    A = np.block([[rot, np.zeros((2, 1))], [np.zeros((1, 2)), np.array([[0.9]])]])
    with pytest.raises(ConfigError, match=r"along s0, s1 \(eigenvalue 0.97"):
        _problem(A, [[0.0], [0.0], [1.0]])


def test_stable_mode_out_of_reach_is_accepted():
    """Stabilisable, not controllable: the unreachable mode decays by itself."""
    assert _problem(np.diag([0.5, 1.2]), [[0.0], [1.0]]).nx == 2


def test_tiny_reaction_torque_is_still_stabilisable():
    """The check is not a threshold on km: 1 % of the shipped reaction torque still steers yaw."""
    config = load_robot()
    weak = config.replace("robot", km=config.robot.km * 1e-2)
    assert problem_from_config(weak).nx == 6


# --------------------------------------------------------------------------- limits (README "Limits")

def test_host_maximum_is_refused_before_numpy_is_imported(tmp_path):
    """What makes `mpcgen generate --horizon 20000` answer at once: the refusal needs only the
    robot file and targets.toml, so numpy, scipy and firmware_sim are never imported (their import
    alone is most of a second on this machine)."""
    code = ("import sys; from codegen.cli import main; rc = main(sys.argv[1:]); "
            "print(sorted(m for m in ('numpy', 'scipy', 'firmware_sim') if m in sys.modules)); sys.exit(rc)")
    out = tmp_path / "D"
    done = subprocess.run([sys.executable, "-c", code, "generate", "--horizon", "20000", "--out", str(out)],
                          capture_output=True, text=True)
    assert done.returncode == 2, done
    assert done.stdout.strip() == "[]", done.stdout
    assert done.stderr.strip().splitlines() == [
        "mpcgen: error: pruning_robot.toml: mpc.horizon: horizon 20000 above the maximum 1000 of target host "
        "(codegen/targets.toml max_horizon)"]
    assert not out.exists()


def test_memory_refusal_is_exactly_at_the_limit(monkeypatch):
    """The refusal follows the estimate: the largest horizon under the limit is accepted by the
    fit check, the next one refused (the check is the limit, not a horizon threshold)."""
    import codegen.render as render  # noqa: PLC0415
    config = load_robot()
    host = get_target("host")
    sizes = {H: generator_memory_estimate(problem_from_config(config.replace("mpc", horizon=H))) for H in range(20, 1001, 20)}
    last_ok = max(H for H, b in sizes.items() if b <= GENERATOR_MEMORY_LIMIT)
    for H, refused in ((last_ok, False), (last_ok + 20, True)):
        prob = problem_from_config(config.replace("mpc", horizon=H))
        if refused:
            with pytest.raises(ConfigError, match=f"horizon {H} too large to generate"):
                render._check_fit(prob, host, True, 5)
        else:
            render._check_fit(prob, host, True, 5)
    monkeypatch.setattr(render, "GENERATOR_MEMORY_LIMIT", sizes[100] - 1)
    with pytest.raises(ConfigError, match="horizon 100 too large to generate"):
        render._check_fit(problem_from_config(config.replace("mpc", horizon=100)), host, True, 5)


def test_generator_memory_estimate_bounds_the_measured_peak():
    """generator_memory_estimate is an upper bound of what build() (condense, tune, factorise)
    allocates through numpy, measured with tracemalloc, and not so loose that it refuses horizons
    that would fit (at most 3x).  Fails when condense/tune change what they allocate: re-derive
    the estimate then.  (OSQP's own C allocations are not traced; the estimate's 1.5 margin
    covers them, measured with the RSS at H = 250 and 400.)"""
    import tracemalloc  # noqa: PLC0415
    config = load_robot().replace("mpc", horizon=20)
    prob = problem_from_config(config)
    tracemalloc.start()
    try:
        build(config, GenerateOptions(float_type="double"))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    estimate = generator_memory_estimate(prob, config.solver.rho_levels)
    assert peak <= estimate <= 3 * peak, (peak, estimate)
