"""`mpcgen report`: one short end-to-end run (pulse + inertia for 4 s, which also flies the
undisturbed tracking run and the traced run), its report.json checked against its own
trajectories recomputed independently here, and the user errors."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main
from firmware_sim import solver as solver_api
from firmware_sim.report import metrics, spec
from firmware_sim.sil.scenarios import scenario
from firmware_sim.sil.loop import Trajectory, recovered_at
from firmware_sim.sil.torque_authority import axis_authority, lateral_saw_limit

SECONDS = 4.0


@pytest.fixture(scope="module")
def pil_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("pil") / "pil.json"
    path.write_text(json.dumps({"target": "cortex-m4f", "cycles": {"median": 51234, "max": 90876}}))
    return path


@pytest.fixture(scope="module")
def reported(tmp_path_factory, pil_file):
    out = tmp_path_factory.mktemp("report") / "rep"
    rc = main(["report", "--out", str(out), "--seconds", str(SECONDS), "--scenarios", "pulse,inertia",
               "--pil-json", str(pil_file)])
    assert rc == 0
    doc = json.loads((out / "report.json").read_text())
    data = np.load(out / "trajectories.npz")
    return out, doc, data


def test_report_json_schema(reported):
    out, doc, _ = reported
    assert list(doc["scenarios"]) == ["pulse", "inertia"]
    for name, s in doc["scenarios"].items():
        for group in ("rms_error_deg", "max_error_deg"):
            assert set(s[group]) == {"roll", "pitch", "yaw"}
            assert all(isinstance(v, float) and v >= 0 for v in s[group].values())
        assert {"max_first_0_5s", "median_after_0_5s", "max"} <= set(s["iterations"])
        assert isinstance(s["iterations"]["max_first_0_5s"], int) and isinstance(s["iterations"]["max"], int)
        assert set(s["solver_call_us"]) == {"median", "p99", "max"}
        assert 0 < s["solver_call_us"]["median"] <= s["solver_call_us"]["p99"] <= s["solver_call_us"]["max"]
        assert isinstance(s["osqp_max_abs_diff"], float)
        assert s["input_bound_violation"] == 0.0
        assert all(isinstance(k, str) and isinstance(v, int) for k, v in s["status_counts"].items())
        assert sum(v for k, v in s["status_counts"].items() if not k.startswith("osqp_")) == s["steps"]
        assert "recovery_time_s" in s
    assert doc["scenarios"]["inertia"]["recovery_time_s"] is None      # nothing to recover from
    assert isinstance(doc["scenarios"]["pulse"]["recovery_time_s"], float)
    assert {c["claim"] for c in doc["paper_claims"]} and all("meets" in c for c in doc["paper_claims"])
    assert doc["run"]["wall_s"] > 0 and doc["run"]["cpu_count"] >= 1
    # The helper runs the metrics need were flown once, and labelled.
    assert doc["undisturbed_runs"] == {"pulse": "pulse_undisturbed"}
    assert doc["nominal_runs"] == {"inertia": "pulse_undisturbed"}
    assert {r["role"] for r in doc["runs"].values()} == {"scenario", "undisturbed", "cost_trace"}
    assert not list(out.parent.glob(".rep.partial-*"))                 # no half-written folder left


def test_metrics_match_the_recorded_trajectories(reported):
    """rms/max error for t ≥ 1 s, iteration splits and the OSQP difference, recomputed from the
    saved trajectories."""
    _, doc, data = reported
    for name, s in doc["scenarios"].items():
        t, x, ref = data[f"{name}/t"], data[f"{name}/x"], data[f"{name}/ref"]
        assert len(t) == s["steps"] == round(SECONDS / 0.01)
        late = t >= 1.0 - 1e-9
        err = np.rad2deg(x[late, :3] - ref[late, :3])
        for i, ax in enumerate(("roll", "pitch", "yaw")):
            assert s["rms_error_deg"][ax] == pytest.approx(math.sqrt(np.mean(err[:, i] ** 2)), rel=1e-12)
            assert s["max_error_deg"][ax] == pytest.approx(np.abs(err[:, i]).max(), rel=1e-12)
        its = data[f"{name}/iterations"]
        assert s["iterations"]["max_first_0_5s"] == its[t < 0.5 - 1e-9].max()
        assert s["iterations"]["median_after_0_5s"] == np.median(its[t >= 0.5 - 1e-9])
        d = data[f"{name}/osqp_diff"]
        assert s["osqp_max_abs_diff"] == pytest.approx(np.nanmax(d), rel=1e-12)
        assert s["osqp_max_abs_diff"] <= spec.OSQP_TOLERANCE_N


def test_recovery_time_recomputed_from_the_two_runs(reported):
    _, doc, data = reported
    t = data["pulse/t"]
    dev = np.rad2deg(np.abs(data["pulse/x"][:, :3] - data["pulse_undisturbed/x"][:, :3])).max(axis=1)
    assert dev[t < 3.0 - 1e-9].max() == 0.0          # identical flights until the pulse starts
    # the pulse did push the robot (with the offset-free controller it may stay within the
    # recovery tolerance: then it has recovered when the pulse ends)
    assert dev.max() > 0.05
    after = np.nonzero(t >= 3.25 - 1e-9)[0]
    bad = after[dev[after] > spec.RECOVERY_TOLERANCE_DEG]
    expected = (t[bad[-1] + 1] if bad.size else t[after[0]]) - 3.25
    rec = doc["scenarios"]["pulse"]
    assert rec["recovery_time_s"] == pytest.approx(expected, abs=1e-12)
    assert rec["recovery"]["max_deviation_deg"] == pytest.approx(dev.max(), rel=1e-12)


def test_inertia_run_shares_the_controller_with_its_nominal(reported):
    """The +25 % plant is flown by the same controller: same first command, different flight."""
    _, _, data = reported
    np.testing.assert_array_equal(data["inertia/u"][0], data["pulse_undisturbed/u"][0])
    assert np.abs(data["inertia/x"] - data["pulse_undisturbed/x"]).max() > 1e-3


def test_traced_run_flies_the_same_commands(reported):
    """Recording every iterate's cost (p_solve_trace) does not change the solver's iterates."""
    _, doc, data = reported
    assert doc["cost_trace"]["run"] == "pulse_traced"      # no plain scenario selected: the first one
    assert doc["cost_trace"]["max_abs_command_diff_n"] == 0.0
    np.testing.assert_array_equal(data["pulse_traced/u"], data["pulse/u"])
    assert doc["cost_trace"]["iterates_recorded"] == int(data["pulse_traced/iterations"].sum())


def test_iteration_cap_replay_reproduces_the_c(reported):
    cap = reported[1]["iteration_cap_replay"]
    assert cap["replay_matches_c_iterations"] is True
    assert cap["steps"] == 50 and cap["cap"] == 40
    assert cap["max_abs_diff_uncapped_n"] <= spec.OSQP_TOLERANCE_N


def test_markdown_has_the_tables_figures_arithmetic_and_pil(reported, config, pil_file):
    out, doc, _ = reported
    md = (out / "report.md").read_text()
    assert "| metric | pulse | inertia |" in md
    s = doc["scenarios"]["pulse"]
    assert f"| RMS error pitch (deg) | {s['rms_error_deg']['pitch']:.3f} |" in md
    assert "## The paper's claims beside ours" in md
    # Every figure the report lists exists, is a real PNG of a sensible size, and is embedded.
    import matplotlib.image as mpimg  # noqa: PLC0415
    files = [f["file"] for f in doc["figures"]]
    assert {Path(f).name for f in files} >= {"attitude.png", "body_rates.png", "disturbances.png", "rotor_forces.png",
                                              "cost_iterates.png", "solve_time.png", "iterations.png",
                                              "osqp_difference.png", "plant_variation_inertia.png",
                                              "disturbance_estimate_pulse.png", "disturbance_estimate_inertia.png"}
    for f in files:
        img = mpimg.imread(out / f)
        assert img.shape[0] > 300 and img.shape[1] > 800
        assert f"]({f})" in md
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(Path(f).name for f in files)
    # The shipped robot file flies <prefix>_step: one d̂ figure per scenario, under its own heading.
    assert doc["solver"]["estimator"] is True
    for n in ("pulse", "inertia"):
        assert f"### Disturbance estimate: {n}\n\n![Disturbance estimate: {n}](figures/disturbance_estimate_{n}.png)" in md
    # The lateral-force arithmetic, from the robot file: with the weight carried the yaw limit
    # is (km/kf)·min(m g, 4 f_max − m g), divided by the saw's lever arm.
    r = config.robot
    mg = r.mass * r.gravity
    limit = r.km / r.kf * min(mg, 4 * r.lift_force[1] - mg) / 1.6
    assert f"**{limit:.3f} N**" in md
    # The PIL hook.
    assert doc["pil"] == json.loads(pil_file.read_text())
    assert "## Processor in the loop (PIL)" in md and "| `cycles.median` | 51234 |" in md


def test_yaw_authority_lp_matches_the_closed_form(config):
    r = config.robot
    mg = r.mass * r.gravity
    ratio = r.km / r.kf
    assert axis_authority(r, "yaw", +1).torque == pytest.approx(ratio * min(mg, 4 * r.lift_force[1] - mg), rel=1e-9)
    assert axis_authority(r, "yaw", -1).torque == pytest.approx(-ratio * min(mg, 4 * r.lift_force[1] - mg), rel=1e-9)
    assert axis_authority(r, "yaw", +1, hold_lift=False).torque == pytest.approx(ratio * 2 * r.lift_force[1], rel=1e-9)
    # A robot whose lift bound binds before the weight does: 4·60 − m g < m g.
    low = config.replace("robot", lift_force=[0.0, 60.0]).robot
    assert axis_authority(low, "yaw", +1).torque == pytest.approx(ratio * (4 * 60.0 - mg), rel=1e-9)
    lat = lateral_saw_limit(r, (1.6, 0.0, -0.1))
    assert lat["max_lateral_force_n"] == pytest.approx(ratio * mg / 1.6, rel=1e-9)
    assert lat["lift_difference_n"] == pytest.approx(mg, rel=1e-9)


def _trajectory(t, angles_deg, ts=0.01, diverged=False) -> Trajectory:
    tr = Trajectory(scenario="synthetic", ts=ts)
    for ti, a in zip(t, angles_deg):
        tr.t.append(float(ti))
        tr.x.append(np.concatenate([np.deg2rad(a), np.zeros(3)]))
    tr.diverged = diverged
    return tr


def test_recovered_at_on_synthetic_flights():
    t = np.arange(0, 200) * 0.01
    base = _trajectory(t, np.zeros((200, 3)))
    dev = np.zeros((200, 3))
    dev[120:150, 1] = 0.8          # out on pitch from 1.20 s to 1.49 s
    dev[160, 2] = -0.6             # one more excursion on yaw at 1.60 s
    assert recovered_at(_trajectory(t, dev), base, 1.0) == pytest.approx(1.61)
    assert recovered_at(_trajectory(t, dev), base, 1.0, tolerance_deg=0.7) == pytest.approx(1.50)
    assert recovered_at(_trajectory(t, dev), base, 1.7) == pytest.approx(1.70)   # already within
    dev[-1, 0] = 1.0
    assert recovered_at(_trajectory(t, dev), base, 1.0) is None                 # out at the end
    assert recovered_at(_trajectory(t, np.zeros((200, 3)), diverged=True), base, 1.0) is None
    assert recovered_at(_trajectory(t, np.zeros((200, 3))), base, 5.0) is None  # ended before


def test_cost_settled_on_a_synthetic_periodic_cost():
    scen = scenario("tracking")
    t = np.arange(0, 1000) * 0.01
    tr = Trajectory(scenario="synthetic", ts=0.01)
    tr.t = list(t)
    tr.objective = list(100 * (1.5 + np.sin(t)) + 5000 * np.exp(-t / 0.1))
    envelope = 250.0
    expected = t[np.nonzero(np.asarray(tr.objective) > 1.05 * envelope)[0][-1]] + 0.01
    assert metrics.cost_settled_s(tr, scen) == pytest.approx(expected)
    assert 0.2 < expected < 0.5
    tr.t, tr.objective = tr.t[:500], tr.objective[:500]          # 5 s < one 2π period
    assert metrics.cost_settled_s(tr, scen) is None


def test_plan_adds_only_the_runs_the_metrics_need():
    runs, baselines, nominals, traced = spec.plan_runs([scenario(n) for n in ("tracking", "pulse", "inertia")])
    assert [r.name for r in runs] == ["tracking", "pulse", "inertia", "tracking_traced"]
    assert baselines == {"pulse": "tracking"} and nominals == {"inertia": "tracking"}
    assert [r.cross_check for r in runs] == [True, True, True, False] and runs[-1].trace


@pytest.mark.parametrize("argv, message", [
    (["--scenarios", "tracking,wobble"], "--scenarios: unknown scenario 'wobble'"),
    (["--scenarios", ","], "--scenarios ',': name at least one of"),
    (["--seconds", "0"], "--seconds 0.0: must be a positive number of seconds"),
    (["--seconds", "nan"], "--seconds nan: must be a positive number of seconds"),
    (["--pil-json", "/nonexistent/pil.json"], "--pil-json /nonexistent/pil.json: cannot read"),
    (["--solver", "generated_c/pruning_robot", "--horizon", "10"], "--solver and --horizon: the generated folder"),
    (["--solver", "/nonexistent/folder"], "--solver /nonexistent/folder: not a folder"),
])
def test_user_errors_are_one_line_and_write_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "rep"
    assert main(["report", "--out", str(out)] + argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mpcgen: error: {message}") and "\n" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_pil_json_must_be_an_object_and_out_a_folder(tmp_path, capsys):
    bad = tmp_path / "pil.json"
    bad.write_text("[1, 2]")
    assert main(["report", "--out", str(tmp_path / "rep"), "--pil-json", str(bad)]) == 2
    assert "expected a JSON object, got list" in capsys.readouterr().err
    bad.write_text("{nope")
    assert main(["report", "--out", str(tmp_path / "rep"), "--pil-json", str(bad)]) == 2
    assert "not JSON" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("x")
    assert main(["report", "--out", str(afile), "--seconds", "0.1", "--scenarios", "tracking"]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "pil.json"]


def test_a_rerun_into_an_earlier_report_replaces_only_its_files(tmp_path, capsys):
    """Through the real command: the report's files are replaced, figures it did not draw this time
    are dropped, a user's own file stays, no partial folder is left, and the progress written to a
    pipe (pytest's capture is not a terminal) is plain lines without carriage returns."""
    out = tmp_path / "rep"
    (out / "figures").mkdir(parents=True)
    (out / "report.json").write_text("{}")
    (out / "figures" / "stale.png").write_bytes(b"old")
    (out / "figures" / "attitude.png").write_bytes(b"old")
    (out / "notes.txt").write_text("mine")
    assert main(["report", "--out", str(out), "--seconds", "0.2", "--scenarios", "tracking"]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err and "report: run 1/" in err
    assert (out / "figures" / "attitude.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "figures" / "stale.png").exists()
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "report.json").read_text())["scenarios"].keys() == {"tracking"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]
    umask = os.umask(0)
    os.umask(umask)
    fresh = tmp_path / "fresh"
    assert main(["report", "--out", str(fresh), "--seconds", "0.1", "--scenarios", "tracking"]) == 0
    assert fresh.stat().st_mode & 0o777 == 0o777 & ~umask       # a normal folder, not mkdtemp's 0700


def test_a_failure_while_writing_leaves_out_untouched(tmp_path, monkeypatch):
    """An error after the flights (here: in the figures) publishes nothing."""
    from firmware_sim.report import output
    out = tmp_path / "rep"
    out.mkdir()
    (out / "report.json").write_text('{"old": 1}')

    def broken(*_):
        raise RuntimeError("figure failed")
    monkeypatch.setattr(output, "figure_set", broken)
    with pytest.raises(RuntimeError, match="figure failed"):
        main(["report", "--out", str(out), "--seconds", "0.1", "--scenarios", "tracking"])
    assert json.loads((out / "report.json").read_text()) == {"old": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rep"]


def test_solver_folder_is_flown_as_it_is(tmp_path, config, monkeypatch):
    """--solver DIR flies that folder (its horizon, its settings) without generating; load is stood
    in by obtain() on a robot file with another horizon until the loader lands."""
    loaded = solver_api.obtain(config.replace("mpc", horizon=7), "double", tag="test-report")
    closed = []
    monkeypatch.setattr(loaded, "close", lambda: closed.append(True))
    monkeypatch.setattr(solver_api, "load", lambda folder: loaded if str(folder) == str(loaded.folder)
                        else pytest.fail(f"loaded {folder}"))
    monkeypatch.setattr(solver_api, "obtain", lambda *a, **k: pytest.fail("--solver must not generate"))
    out = tmp_path / "rep"
    try:
        assert main(["report", "--out", str(out), "--solver", str(loaded.folder), "--seconds", "0.3",
                     "--scenarios", "tracking"]) == 0
    finally:
        type(loaded).close(loaded)
    doc = json.loads((out / "report.json").read_text())
    assert doc["solver"]["horizon"] == 7 and doc["solver"]["folder"] == str(loaded.folder)
    assert doc["solver"]["eps_abs"] == loaded.settings["eps_abs"] and closed == [True]
    assert "--solver" in doc["run"]["command"]
    assert f"Solver: the generated folder `{loaded.folder}`" in (out / "report.md").read_text()


def test_solver_folder_with_the_real_loader(tmp_path):
    out = tmp_path / "rep"
    assert main(["report", "--out", str(out), "--solver", "generated_c/pruning_robot", "--seconds", "0.2",
                 "--scenarios", "tracking"]) == 0
    assert json.loads((out / "report.json").read_text())["solver"]["folder"] == "generated_c/pruning_robot"
