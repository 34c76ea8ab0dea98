"""`mpcgen bench` smoke test: the whole harness on a short H = 10 sequence (no timing assertions).

It checks that every solver runs in its harness, that every answer is within 1e-2 N of the exact
optimum, that the C harness returns what the generated solver computes (any prefix), that OSQP's
generated C runs with the ρ its sweep chose and does the iterations the sweep measured, that
--solver benchmarks a folder's own horizon without generating variants, and that BENCHMARKS.md
carries the numbers of the JSON written by the same run."""
import json
from importlib import metadata

import numpy as np
import pytest

from codegen.cli import main
from codegen.render import GenerateOptions, generate
from firmware_sim import solver as solver_api
from firmware_sim.bench import harness, markdown, sequence, spec
from firmware_sim.bench.adapters.generated import generated_inputs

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
    assert set(h["solvers"]) == set(spec.SOLVER_NAMES)
    assert h["active_steps"], "the sequence should contain constrained steps"
    for name, s in h["solvers"].items():
        for key in ("median_us", "p99_us", "max_us", "max_error", "within_tol"):
            assert np.isfinite(s[key]), (name, key)
        assert 0 < s["median_us"] <= s["p99_us"] <= s["max_us"], name
        assert set(s["iterations"]) == {"median", "p99", "max"}
        assert s["within_tol"] == 1.0 and s["max_error"] <= spec.TOLERANCE, name
        assert s["solved_fraction"] == 1.0, name
    gen = h["solvers"]["generated_f64"]
    assert gen["max_error"] < 1e-3                       # eps 1e-7: far inside the tolerance
    assert gen["iterations"]["max"] > 0 and gen["iterations"]["median"] == 0   # ADMM ran; shortcut elsewhere
    cap = gen["at_cap"]
    assert cap["iterations_run"] == cap["max_iter"] and cap["time_us"] > 0
    assert h["solvers"]["daqp"]["internal_median_us"] > 0
    assert h["exact_reference"]["daqp_vs_osqp_max_diff_on_active_steps"] < 1e-6
    assert report["machine"]["compiler"] and report["machine"]["cpu"]


def test_osqp_codegen_runs_the_swept_rho(bench_run):
    """The chosen ρ has the fewest iterations of every grid value that ran the whole sequence
    within the tolerance, no stopped value could have beaten it, and the generated C did exactly
    the iterations the sweep counted for it (so it really runs with that ρ, adaptive ρ off)."""
    _, report = bench_run
    osqp = report["horizons"]["10"]["solvers"]["osqp_codegen"]
    sweep = osqp["osqp"]["rho_sweep"]
    assert osqp["osqp"]["rho"] == pytest.approx(sweep["rho"], rel=1e-12)
    assert {t["rho"] for t in sweep["tried"]} == set(sweep["grid"])
    complete = [t for t in sweep["tried"] if t["complete"]]
    assert all(t["within_tol"] and t["max_error"] <= spec.TOLERANCE for t in complete)
    best = min(t["total_iterations"] for t in complete)
    assert sweep["chosen"]["total_iterations"] == best
    for t in sweep["tried"]:
        if not t["complete"] and t["stopped_because"].startswith("more"):
            assert t["iterations_so_far"] > best
    assert osqp["osqp"]["c_iterations_match_sweep"] is True
    its = osqp["iterations"]
    assert its["max"] == sweep["chosen"]["max_iterations"] and its["median"] == sweep["chosen"]["median_iterations"]
    old = report["horizons"]["10"]["solvers"]["osqp_codegen_first_step_rho"]["osqp"]
    assert old["rho_choice"].startswith("adaptive rule") and old["rho"] > 0


def test_labels_name_the_installed_versions(bench_run):
    out, report = bench_run
    osqp, daqp = metadata.version("osqp"), metadata.version("daqp")
    assert f"OSQP {osqp}" in spec.SOLVER_LABELS["osqp_python"] and f"DAQP {daqp}" in spec.SOLVER_LABELS["daqp"]
    assert report["machine"]["osqp"] == osqp and report["machine"]["daqp"] == daqp


def test_caveats_are_computed_from_the_run(bench_run):
    _, report = bench_run
    text = "\n".join(report["caveats"])
    active = len(report["horizons"]["10"]["active_steps"])
    assert f"H = 10: {active} of {STEPS} ({100 * active / STEPS:.1f} %)" in text
    assert f"load average {report['machine']['load_average_at_start'][0]:g} at the start" in text
    rho = report["horizons"]["10"]["solvers"]["osqp_codegen"]["osqp"]["rho"]
    assert f"H = 10: ρ = {rho:g}" in text


def test_markdown_and_plot_come_from_the_same_run(bench_run):
    out, report = bench_run
    md = (out / "BENCHMARKS.md").read_text()
    assert "result.json" in md and report["machine"]["cpu"] in md
    for name, s in report["horizons"]["10"]["solvers"].items():
        row = (f"| 10 | {spec.SOLVER_LABELS[name]} | {markdown.fmt_us(s['median_us'])}")
        assert row in md, row
        assert f"{s['max_error']:.1e} | {s['within_tol']:.3f} |" in md
    for c in report["caveats"]:
        assert f"- {c}" in md
    assert f"| 10 | {report['horizons']['10']['solvers']['osqp_codegen']['osqp']['rho']:g} **(chosen)** |" in md
    png = (out / spec.PNG_NAME).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10000
    assert sorted(p.name for p in out.iterdir()) == sorted([spec.MD_NAME, spec.PNG_NAME, "result.json"])


@pytest.mark.parametrize("prefix", ["mpc", "ctl"])
def test_c_harness_returns_what_the_generated_solver_computes(tmp_path, config, prefix):
    """The C loop (bench_main.c + adapter) against the same solver through cffi, same sequence;
    a folder generated with another prefix goes through the same adapter."""
    from firmware_sim.sil.build import CompiledSolver
    opened = []
    try:
        seq = sequence.record_sequence(config, 10, "pulse", 12, False, opened)
    finally:
        for o in opened:
            o.close()
    folder = generate(config.replace("mpc", horizon=10), tmp_path / "gen", GenerateOptions(prefix=prefix)).out_dir
    exe = harness.compile_generated_harness(folder, tmp_path / "bench_f64", prefix)
    run = harness.run_harness(exe, generated_inputs(seq), 2, tmp_path)
    solver = CompiledSolver(folder)
    solver.reset()
    for k in range(seq.steps):
        _, info = solver.solve(seq.x0[k], seq.ref[k])
        assert info.iterations == run.iterations[k] and info.status == run.status[k]
        assert np.abs(solver.input_sequence().ravel() - run.answers[k]).max() < 1e-12
    assert run.iterations.max() > 0                    # the constrained start ran ADMM
    assert run.times_ns.shape == (2, seq.steps) and (run.times_ns > 0).all()


def test_solver_folder_runs_its_own_horizon_without_variants(tmp_path, config, monkeypatch):
    """--solver DIR: the folder's horizon (not the default 10, 20, 30), its float type only, no
    cap build.  firmware_sim.solver.load is stood in by obtain() on the same robot file until the
    loader lands (the real loader is exercised below)."""
    loaded = solver_api.obtain(config.replace("mpc", horizon=6), "double", tag="test-bench")
    try:
        monkeypatch.setattr(solver_api, "load", lambda folder: loaded if str(folder) == str(loaded.folder)
                            else pytest.fail(f"loaded {folder}"))
        out = tmp_path / "b"
        assert main(["bench", "--solver", str(loaded.folder), "--steps", "30", "--repeats", "1",
                     "--solvers", "generated_f64,daqp", "--out", str(out)]) == 0
        report = json.loads((out / "bench.json").read_text())
    finally:
        loaded.close()
    assert list(report["horizons"]) == ["6"] and report["solver_folder"] == str(loaded.folder)
    h = report["horizons"]["6"]
    assert list(h["solvers"]) == ["generated_f64", "daqp"] and list(h["generated_settings"]) == ["f64"]
    assert "at_cap" not in h["solvers"]["generated_f64"]
    assert h["solvers"]["generated_f64"]["within_tol"] == 1.0
    assert any("--solver" in c for c in report["caveats"])


def test_solver_folder_with_the_real_loader(tmp_path):
    """The committed generated_c/pruning_robot through firmware_sim.solver.load."""
    out = tmp_path / "b"
    assert main(["bench", "--solver", "generated_c/pruning_robot", "--steps", "20", "--repeats", "1",
                 "--solvers", "generated_f64,daqp", "--out", str(out)]) == 0
    report = json.loads((out / "bench.json").read_text())
    assert list(report["horizons"]) == [str(json.loads(open("generated_c/pruning_robot/mpc_context.json").read())
                                            ["horizon"])]


@pytest.mark.parametrize("argv, message", [
    (["--horizons", "0"], "--horizons 0: horizons must be positive"),
    (["--horizons", "ten"], "--horizons ten: 'ten' is not valid"),
    (["--solvers", "cvxgen"], "--solvers cvxgen: unknown 'cvxgen'"),
    (["--steps", "0"], "--steps 0: must be positive"),
    (["--horizons", "10,500"], "--horizons 10,500: at most 50"),
    (["--scenario", "hover"], "--scenario: unknown scenario 'hover'"),
    (["--scenarios", "tracking,hover"], "--scenarios: unknown scenario 'hover'"),
    (["--scenarios", "tracking,tracking"], "--scenarios tracking,tracking: 'tracking' given twice"),
    (["--scenario", "pulse", "--scenarios", "tracking"], "--scenario and --scenarios"),
    (["--horizon", "10", "--horizons", "20"], "--horizon and --horizons"),
    (["--solver", "generated_c/pruning_robot", "--horizons", "20"], "--solver and --horizons"),
    (["--solver", "generated_c/pruning_robot", "--pil"], "--solver and --pil"),
    (["--solver", "generated_c/pruning_robot", "--solvers", "generated_f32"], "--solvers generated_f32: the --solver"),
    (["--solver", "/nonexistent/folder"], "--solver /nonexistent/folder: not a folder"),
])
def test_bad_arguments_are_one_line_errors(argv, message, capsys, tmp_path):
    assert main(["bench", "--out", str(tmp_path / "b")] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mpcgen: error:") and message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "b").exists()


# --------------------------------------------------------------------------- constrained benchmark

def test_activity_counts_hand_made_active_sets():
    """activity() on active sets built by hand: 2 input rows, 1 state row, 5 steps."""
    from firmware_sim.bench.activity import activity
    sets = np.array([[1, 0, 0],      # input bound
                     [1, 0, 0],      # same set: no change
                     [0, 0, -1],     # only a state bound: constrained, not input-active, changed
                     [0, 0, 0],      # unconstrained (changed, but not a constrained step)
                     [0, -1, 0]], dtype=np.int8)   # input bound, changed
    exact = sequence.Exact(U=np.zeros((5, 2)), active=sets.any(axis=1), source=["daqp"] * 5, osqp_cross_check=0.0,
                           active_set=sets, feasible=np.ones(5, dtype=bool))
    a = activity(exact, 2)
    assert (a.steps, a.constrained_steps) == (5, 4)
    assert a.input_active_fraction == pytest.approx(3 / 5) and a.active_fraction == pytest.approx(4 / 5)
    assert a.change_fraction == pytest.approx(2 / 3)            # steps 1, 2, 4 constrained after the first
    assert a.feasible and not a.infeasible_steps
    exact.feasible[3] = False
    assert not activity(exact, 2).feasible and activity(exact, 2).infeasible_steps == (3,)


def test_sawing_scenario_stays_a_constrained_benchmark(config):
    """Issue 14's three criteria on the whole sawing flight (H = 10 here; `make bench-activity`
    measures H = 10, 20, 30), each with a 10 % margin so that a controller change that erodes the
    scenario fails here before the benchmark quietly stops measuring constrained steps.  The active
    sets come from DAQP's multipliers; every constrained step of it is cross-checked against OSQP."""
    from firmware_sim.bench.activity import measure
    from firmware_sim.sil.scenarios import scenario
    saw = scenario("sawing").saw
    assert saw.frequency_hz >= 4.0 and abs(saw.amplitude) >= saw.steady / 3
    a, seq = measure(config, 10, "sawing")
    assert a.steps == 1000 and a.feasible, a.infeasible_steps
    assert a.meets(margin=1.1), a
    assert seq.exact.osqp_cross_check < 1e-6


def test_bench_scenarios_layout_and_constrained_statistics(tmp_path):
    """--scenarios: scenarios.NAME.horizons.H.solvers.SOLVER, each with its constrained-step
    statistics over exactly the steps whose exact optimum has an active bound; BENCHMARKS.md
    shows both scenarios and a PNG each."""
    out = tmp_path / "b"
    assert main(["bench", "--horizons", "6", "--steps", "40", "--repeats", "1", "--scenarios", "tracking,sawing",
                 "--solvers", "generated_f64,daqp", "--out", str(out)]) == 0
    report = json.loads((out / "bench.json").read_text())
    assert "horizons" not in report and list(report["scenarios"]) == ["tracking", "sawing"]
    md = (out / spec.MD_NAME).read_text()
    for name, block in report["scenarios"].items():
        h = block["horizons"]["6"]
        active = h["active_steps"]
        for solver, s in h["solvers"].items():
            c = s["constrained"]
            assert c["steps"] == len(active), solver
            if active:
                assert c["median_us"] <= c["p99_us"] <= c["max_us"] <= s["max_us"]
                assert c["iterations"]["max"] <= s["iterations"]["max"]
        gen, dq = h["solvers"]["generated_f64"]["constrained"], h["solvers"]["daqp"]["constrained"]
        if active:
            assert gen["iterations"]["max"] > 0          # an active bound: the unconstrained shortcut cannot answer
            assert dq["internal_median_us"] <= dq["internal_max_us"]
        assert f"## Scenario `{name}`" in md and (out / f"bench_time_vs_horizon_{name}.png").is_file()
    saw = report["scenarios"]["sawing"]["horizons"]["6"]
    assert len(saw["active_steps"]) > len(report["scenarios"]["tracking"]["horizons"]["6"]["active_steps"])
    assert saw["activity"]["constrained_steps"] == len(saw["active_steps"])


def test_report_flies_the_sawing_benchmark_only_when_named():
    """sawing saturates on purpose (a benchmark, not one of the paper's experiments): `mpcgen
    report` leaves it out of its default list and flies it when named."""
    from firmware_sim.report.command import _parse_scenarios
    from firmware_sim.sil.scenarios import load_scenarios
    known = load_scenarios()
    assert known["sawing"].benchmark_only and not any(s.benchmark_only for n, s in known.items() if n != "sawing")
    assert "sawing" not in [s.name for s in _parse_scenarios(None, known)]
    assert [s.name for s in _parse_scenarios("sawing", known)] == ["sawing"]
