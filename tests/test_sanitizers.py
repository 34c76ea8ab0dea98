"""The generated C under gcc -fsanitize=address,undefined, valgrind and libFuzzer (issue 6).

Small-horizon solvers (H = 3) of the shipped robot keep this group to about a minute and a half
on two shared cores; the C is the same for every horizon (only the sizes differ).  Every call is
checked against the guarantees of firmware_sim/fuzz/solver_checks.h (finite, in-bounds command
in every status; invalid input <=> INVALID_INPUT with the safe command; bounded iterations; ...).
"""
from __future__ import annotations

import json
import re
import subprocess

import pytest

import codegen.render as render
from codegen.render import GenerateOptions, generate
from codegen.robot import load_robot
from firmware_sim.fuzz.build import (CORPUS_DIR, REGRESSIONS_DIR, FuzzError, compile_fuzzer, compile_replay,
                                     compile_stress, fuzz_config, run_fuzzer, run_replay, run_stress)

STRESS_SOLVES = 10_000
VALGRIND_SOLVES = 150
FUZZ_RUNS, FUZZ_SECONDS = 100_000, 60


@pytest.fixture(scope="module", params=["float", "double"])
def small(request, tmp_path_factory):
    """(folder, float type, max_iter) of the shipped robot at H = 3 with the shipped settings."""
    config = load_robot().replace("mpc", horizon=3)
    g = generate(config, tmp_path_factory.mktemp(f"h3{request.param}") / "mpc",
                 GenerateOptions(float_type=request.param))
    return g.out_dir, request.param, g.data.settings.max_iter


def _symbols(exe) -> str:
    return subprocess.run(["nm", str(exe)], capture_output=True, text=True, check=True).stdout


def test_stress_under_asan_and_ubsan(small, tmp_path):
    folder, float_type, max_iter = small
    exe = compile_stress(folder, tmp_path / "stress_asan")
    symbols = _symbols(exe)
    assert "__asan_init" in symbols and "__ubsan_handle" in symbols      # really instrumented
    counts = run_stress(exe, STRESS_SOLVES, seed=20240601)
    print(f"ASan+UBSan {float_type} H=3: {json.dumps(counts)}")
    assert counts["solves"] == STRESS_SOLVES and counts["double"] == (float_type == "double")
    assert counts["numerical_error"] == 0       # valid input never needs the last-resort fallback
    # every path was exercised: solved, the iteration cap, rejected input, traces and resets
    assert counts["solved"] >= 3000 and counts["max_iter"] >= 10 and counts["invalid_input"] >= 1500
    assert counts["max_iterations"] == max_iter and counts["traced"] >= 1500 and counts["resets"] >= 50
    assert counts["null_calls"] >= 100          # NULL x0 / ref / u rejected without a write through them


def test_stress_under_valgrind(small, tmp_path):
    folder, float_type, _ = small
    exe = compile_stress(folder, tmp_path / "stress_plain", sanitize=False)
    counts = run_stress(exe, VALGRIND_SOLVES, seed=7, valgrind=True)
    print(f"valgrind {float_type} H=3: {json.dumps(counts)}")
    assert counts["solves"] == VALGRIND_SOLVES and counts["numerical_error"] == 0


@pytest.mark.parametrize("mutation, broken", [
    ("accept NaN and huge input", "invalid input (NaN, Inf or above the limit) accepted"),
    ("wrong safe command", "without the safe command"),
])
def test_the_checks_catch_a_broken_solver(tmp_path, mutation, broken):
    """The stress driver is an oracle that can fail: a solver with its input check removed, or
    returning the trim plus 1 N as the 'safe' command, is caught."""
    g = generate(fuzz_config(horizon=3, max_iter=50), tmp_path / "mpc", GenerateOptions(float_type="float"))
    source = g.out_dir / "mpc_solver.c"
    text = source.read_text()
    if mutation == "accept NaN and huge input":
        text, n = re.subn(r"if \(!\((x0|ref)\[i\] >= -limit && \1\[i\] <= limit\)\)", "if (limit != limit)", text)
        assert n == 2
    else:
        text, n = re.subn(r"(ws\.u_out\[[^\]]*\] = mpc_safe_u\[[^\]]*\]);", r"\1 + 1.0f;", text)
        assert n == 1
    source.write_text(text)
    exe = compile_stress(g.out_dir, tmp_path / "stress")
    with pytest.raises(FuzzError, match=re.escape(broken)):
        run_stress(exe, 2000, seed=3)


@pytest.fixture(scope="module")
def lifted_limit(tmp_path_factory):
    """A float32 H = 3 solver with MPC_INPUT_LIMIT lifted to 3e38 (only for the regressions)."""
    saved = render.input_limit
    render.input_limit = lambda prob, double, source="": 3.0e38
    try:
        g = generate(fuzz_config(horizon=3, max_iter=50).replace("solver", rho=(0.1, 30.0)),
                     tmp_path_factory.mktemp("lifted") / "mpc", GenerateOptions(float_type="float"))
    finally:
        render.input_limit = saved
    return g.out_dir


def test_corpus_and_regressions_replay_clean(small, tmp_path, lifted_limit):
    """Every seed and every recorded regression, replayed under gcc ASan + UBSan.  The regression
    overflow_hidden_by_clamping (found by libFuzzer with the limit lifted, before the final check
    tested the iterate itself): a state of -8.8e21 overflowed float32 mid-solve and came back as
    MAX_ITER with a command saturated by clamping an Inf.  Now the limit rejects it, and without
    the limit the final check gives NUMERICAL_ERROR with the safe command."""
    folder, float_type, _ = small
    files = sorted(CORPUS_DIR.iterdir()) + sorted(REGRESSIONS_DIR.iterdir())
    assert len(files) >= 10
    counts = run_replay(compile_replay(folder, tmp_path / "replay"), files)
    assert counts["files"] == len(files) and counts["numerical_error"] == 0
    regression = REGRESSIONS_DIR / "overflow_hidden_by_clamping"
    if float_type == "float":
        assert run_replay(tmp_path / "replay", [regression])["invalid_input"] == 1
        lifted = run_replay(compile_replay(lifted_limit, tmp_path / "replay_lifted"), [regression])
        assert lifted["numerical_error"] == 1 and lifted["max_iter"] == 0


def test_bounded_libfuzzer_run(tmp_path):
    """libFuzzer (clang -fsanitize=fuzzer,address,undefined) on an H = 3 float32 solver with the
    iteration cap at 50: 1e5 executions or 60 s, whichever comes first, without a finding."""
    g = generate(fuzz_config(horizon=3, max_iter=50), tmp_path / "mpc", GenerateOptions(float_type="float"))
    exe = compile_fuzzer(g.out_dir, tmp_path / "fuzz_solver")
    result = run_fuzzer(exe, tmp_path / "work", runs=FUZZ_RUNS, seconds=FUZZ_SECONDS, seed=12345)
    print(f"libFuzzer: {result.executions} executions in {result.seconds:.1f} s, {result.new_units} new units")
    assert result.crashes == [] and result.returncode == 0, result.log_tail
    assert result.executions >= FUZZ_RUNS or result.seconds >= FUZZ_SECONDS - 1, result.log_tail
    assert result.executions >= 1000, result.log_tail
