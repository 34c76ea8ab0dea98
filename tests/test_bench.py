"""`mpcgen bench` smoke test: the whole harness on a short H = 10 sequence (no timing assertions).

It checks that every solver runs in its harness, that every answer is within 1e-2 N of the exact
optimum, that the C harness returns what the generated solver computes, and that BENCHMARKS.md
carries the numbers of the JSON written by the same run."""
import json

import numpy as np
import pytest

from codegen.cli import main
from firmware_sim.bench import run as bench

STEPS = 40          # the paper's loop has its constrained steps at the start: ADMM runs too


@pytest.fixture(scope="module")
def bench_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    code = main(["bench", "--horizons", "10", "--steps", str(STEPS), "--repeats", "1", "--out", str(out),
                 "--json", str(out / "result.json")])
    assert code == 0
    return out, json.loads((out / "result.json").read_text())


def test_every_solver_runs_and_is_exact_enough(bench_run):
    _, report = bench_run
    h = report["horizons"]["10"]
    assert set(h["solvers"]) == set(bench.SOLVER_NAMES)
    assert h["active_steps"], "the sequence should contain constrained steps"
    for name, s in h["solvers"].items():
        for key in ("median_us", "p99_us", "max_us", "max_error", "within_tol"):
            assert np.isfinite(s[key]), (name, key)
        assert 0 < s["median_us"] <= s["p99_us"] <= s["max_us"], name
        assert set(s["iterations"]) == {"median", "p99", "max"}
        assert s["within_tol"] == 1.0 and s["max_error"] <= bench.TOLERANCE, name
        assert s["solved_fraction"] == 1.0, name
    gen = h["solvers"]["generated_f64"]
    assert gen["max_error"] < 1e-3                       # eps 1e-7: far inside the tolerance
    assert gen["iterations"]["max"] > 0 and gen["iterations"]["median"] == 0   # ADMM ran; shortcut elsewhere
    cap = gen["at_cap"]
    assert cap["iterations_run"] == cap["max_iter"] and cap["time_us"] > 0
    assert h["solvers"]["daqp"]["internal_median_us"] > 0
    assert h["exact_reference"]["daqp_vs_osqp_max_diff_on_active_steps"] < 1e-6
    assert report["machine"]["compiler"] and report["machine"]["cpu"]


def test_markdown_and_plot_come_from_the_same_run(bench_run):
    out, report = bench_run
    md = (out / "BENCHMARKS.md").read_text()
    assert "result.json" in md and report["machine"]["cpu"] in md
    for name, s in report["horizons"]["10"]["solvers"].items():
        row = (f"| 10 | {bench.SOLVER_LABELS[name]} | {bench._fmt_us(s['median_us'])}")
        assert row in md, row
        assert f"{s['max_error']:.1e} | {s['within_tol']:.3f} |" in md
    png = (out / bench.PNG_NAME).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000


def test_c_harness_returns_what_the_generated_solver_computes(tmp_path, config):
    """The C loop (bench_main.c + adapter) against the same solver through cffi, same sequence."""
    from firmware_sim.sil.build import CompiledSolver
    seq = bench.record_sequence(config, 10, "pulse", 12, tmp_path, need_f32=False)
    exe = bench.compile_generated_harness(seq.folders["f64"], tmp_path / "bench_f64")
    run = bench.run_harness(exe, bench.generated_inputs(seq), 2, tmp_path)
    solver = CompiledSolver(seq.folders["f64"])
    solver.reset()
    for k in range(seq.steps):
        _, info = solver.solve(seq.x0[k], seq.ref[k])
        assert info.iterations == run.iterations[k] and info.status == run.status[k]
        assert np.abs(solver.input_sequence().ravel() - run.answers[k]).max() < 1e-12
    assert run.times_ns.shape == (2, seq.steps) and (run.times_ns > 0).all()


@pytest.mark.parametrize("argv, message", [
    (["--horizons", "0"], "--horizons 0: horizons must be positive"),
    (["--horizons", "ten"], "--horizons ten: 'ten' is not valid"),
    (["--solvers", "cvxgen"], "--solvers cvxgen: unknown 'cvxgen'"),
    (["--steps", "0"], "--steps 0: must be positive"),
    (["--horizons", "10,500"], "--horizons 10,500: at most 50"),
    (["--scenario", "hover"], "--scenario: unknown scenario 'hover'"),
    (["--horizon", "10", "--horizons", "20"], "--horizon and --horizons"),
])
def test_bad_arguments_are_one_line_errors(argv, message, capsys, tmp_path):
    assert main(["bench", "--out", str(tmp_path / "b")] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mpcgen: error:") and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "b").exists()
