"""Monte Carlo campaigns on Dask: a 20-sample LocalCluster campaign through the CLI, replay of
one sample alone, --workers 1 vs 2, a worker killed mid-campaign, and a scheduler and workers
started separately (`dask scheduler`, `dask worker`) on loopback.

Flights are short (2.5 s) and the saw acts early and far sideways, so that a small campaign
has passing, failing and diverging samples."""
from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import binomtest

from codegen.cli import main
from codegen.robot import ConfigError, load_robot
from firmware_sim.campaign import aggregate, cluster, draws, sample, spec as campaign_spec, store
from firmware_sim.campaign.spec import AXES, load_campaign, parse_campaign

SECONDS = "2.5"
SEED = 11
TEST_TOML = """
[sensing]
delay_steps = 0
[pulse]
start_s = [1.0, 2.0]
[saw]
start_s = 0.5
stop_s = 2.5
yaw_deg = [0.0, 30.0]
[pass]
rms_error_deg = [3.0, 3.0, 15.0]
"""


@pytest.fixture(scope="module")
def campaign_toml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("campaign_toml") / "short.toml"
    path.write_text(TEST_TOML)
    return path


def _run(args: list[str]) -> int:
    return main(["campaign", "--seed", str(SEED), "--seconds", SECONDS] + args)


@pytest.fixture(scope="module")
def local_campaign(tmp_path_factory, campaign_toml, config):
    """20 samples on a LocalCluster of 2 single-threaded workers, through the CLI."""
    sample.nominal_controller(config, "double")     # generated once per test process, reused by every run
    out = tmp_path_factory.mktemp("campaign") / "c20"
    assert _run(["--samples", "20", "--workers", "2", "--campaign-toml", str(campaign_toml), "--out", str(out)]) == 0
    return out, json.loads((out / "campaign.json").read_text())


def _metrics_by_index(rows):
    return {r["index"]: (r["params"], r["metrics"], r["passed"]) for r in rows}


# --------------------------------------------------------------------------- no cluster
def test_draws_of_the_shipped_campaign_follow_its_file():
    """The shipped campaign.toml, read independently (tomllib), against 2,000 samples' draws: each
    uniform parameter is uniform on exactly its file range (Kolmogorov-Smirnov, and the extremes
    within 1 % of the range's ends), a choice takes each of its values at its share (binomial), a
    fixed one never moves.  A swapped, mis-scaled or mis-parsed range fails."""
    import tomllib  # noqa: PLC0415

    from scipy.stats import kstest  # noqa: PLC0415
    raw = tomllib.loads(campaign_spec.default_campaign_path().read_text())
    spec = load_campaign()
    n = 2000
    drawn = [draws.draw_parameters(spec, 0, i) for i in range(n)]
    assert {name for name, *_ in campaign_spec.PARAMETERS} | {"noise_seed"} == set(drawn[0])
    for name, table, key, _, _ in campaign_spec.PARAMETERS:
        value = raw[table][key]
        v = np.array([d[name] for d in drawn], dtype=float)
        if isinstance(value, list):
            lo, hi = value
            assert lo <= v.min() and v.max() <= hi, name
            assert v.min() - lo < 0.01 * (hi - lo) and hi - v.max() < 0.01 * (hi - lo), name
            assert kstest(v, "uniform", args=(lo, hi - lo)).pvalue > 1e-4, name
        elif isinstance(value, dict):
            choices = value["choice"]
            assert set(v) <= set(choices), name
            for c in choices:
                k = int((v == c).sum())
                assert binomtest(k, n, 1 / len(choices)).pvalue > 1e-4, (name, c, k)
        else:
            assert np.all(v == value), name
    assert spec.scenario == raw["flight"]["scenario"] and spec.seconds == raw["flight"]["seconds"]
    assert spec.rms_error_deg == tuple(raw["pass"]["rms_error_deg"])
    assert spec.max_iterations is None if raw["pass"]["max_iterations"] == "cap" else spec.max_iterations


@pytest.mark.parametrize("text, message", [
    ("[plant]\ninertia_scale = [1.3, 0.7]\n", "low 1.3 is above high 0.7"),
    ("[plant]\nmass_scale = [0.0, 1.1]\n", "[plant] mass_scale: every value must be > 0"),
    ("[plant]\nwind = 3\n", "[plant] unknown key 'wind'"),
    ("[sensing]\ndelay_steps = [0, 2]\n", "whole control steps"),
    ("[pass]\nmax_iterations = \"many\"\n", "expected \"cap\" or an integer"),
    ("[flight]\nseconds = 0.5\n", "more than 1 s"),
    ("[weather]\nrain = 1\n", "unknown table [weather]"),
    ("[pass]\nbeyond_authority_s = 0\n", "beyond_authority_s must be positive"),
])
def test_bad_campaign_file_is_one_line(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_campaign(path)
    assert message in str(err.value) and str(path) in str(err.value) and "\n" not in str(err.value)


def test_draws_depend_on_seed_and_index_only():
    spec = load_campaign()
    a = draws.draw_parameters(spec, 5, 17)
    assert a == draws.draw_parameters(spec, 5, 17)
    assert a != draws.draw_parameters(spec, 5, 18) and a != draws.draw_parameters(spec, 6, 17)
    for name, d in spec.draws:
        v = a[name]
        assert (v in d.choice) if d.choice else (d.low <= v <= d.high), name
    # another range for one parameter leaves every other draw of the sample as it was
    raw = json.loads(json.dumps(spec.record))
    raw["pulse"]["scale"] = [2.0, 3.0]
    b = draws.draw_parameters(parse_campaign(raw), 5, 17)
    assert 2.0 <= b["pulse_scale"] <= 3.0
    assert {k: v for k, v in b.items() if k != "pulse_scale"} == {k: v for k, v in a.items() if k != "pulse_scale"}


@pytest.mark.parametrize("k, n", [(0, 20), (13, 20), (20, 20), (612, 1000), (999, 1000)])
def test_wilson_interval_matches_scipy(k, n):
    ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
    lo, hi = aggregate.wilson_interval(k, n)
    assert abs(lo - ci.low) < 1e-12 and abs(hi - ci.high) < 1e-12


def test_saw_direction_rotation():
    # pitch tilts body X towards -Z (right-handed about Y), yaw then turns it towards +Y
    assert np.allclose(draws._saw_direction((1, 0, 0), 90.0, 0.0), (0, 0, -1), atol=1e-12)
    assert np.allclose(draws._saw_direction((1, 0, 0), 0.0, 90.0), (0, 1, 0), atol=1e-12)
    d = draws._saw_direction((2, 0, 0), 10.0, -2.0)
    assert math.isclose(np.linalg.norm(d), 1.0, rel_tol=1e-12)


def test_sample_log_cuts_a_torn_line_and_refuses_a_damaged_one(tmp_path):
    """The store alone: appended samples read back, a torn last line is cut (and only it), a
    damaged line before the last is refused in one line, and a second writer is locked out."""
    ident = {"seed": 3, "controller": {"sources_sha256": "ab"}, "campaign": {}, "flight": {}}
    out = tmp_path / "log"
    log = store.SampleLog.open(out, ident)
    series = np.arange(6, dtype=np.float32).reshape(2, 3) / 7
    for i in (0, 1, 2):
        log.append({"row": {"index": i, "passed": True, "x": i / 3}, "series": series + i})
    with pytest.raises(ConfigError, match="another mpcgen campaign is writing"):
        store.SampleLog.open(out, ident)
    log.close()
    path = out / store.LOG_NAME
    good = path.read_bytes()
    path.write_bytes(good[:-5])                                  # sample 2 torn mid-write
    log = store.SampleLog.open(out, ident)
    assert sorted(log.rows) == [0, 1] and log.missing(3) == [2]
    assert path.read_bytes() == good[:good.rindex(b"\n", 0, len(good) - 1) + 1]
    rows, got = log.results(2)
    assert [r["x"] for r in rows] == [0.0, 1 / 3]
    np.testing.assert_array_equal(got, np.stack([series, series + 1]))    # float32 bits kept
    log.close()
    lines = path.read_bytes().split(b"\n")
    lines[1] = lines[1][:-3]
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(ConfigError, match="line 2 is damaged") as err:
        store.SampleLog.open(out, ident)
    assert "\n" not in str(err.value)


def test_cli_errors_are_one_line(tmp_path, capsys):
    cases = [
        (["--samples", "0", "--out", str(tmp_path / "x")], "--samples 0: must be positive"),
        (["--scheduler", "tcp://127.0.0.1:1", "--workers", "2", "--out", str(tmp_path / "x")], "--workers sets"),
        (["--scheduler", "127.0.0.1", "--out", str(tmp_path / "x")], "expected 'local' or tcp://HOST:PORT"),
        (["--campaign-toml", str(tmp_path / "none.toml"), "--out", str(tmp_path / "x")], "campaign file not found"),
    ]
    for args, message in cases:
        assert main(["campaign"] + args) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1, err
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("keep me")
    assert main(["campaign", "--samples", "1", "--out", str(busy)]) == 2
    assert "holds no campaign log (samples.jsonl)" in capsys.readouterr().err
    assert [p.name for p in busy.iterdir()] == ["notes.txt"]
    assert not (tmp_path / "x").exists()


# --------------------------------------------------------------------------- on a LocalCluster
def test_local_campaign_outputs(local_campaign, campaign_toml):
    out, doc = local_campaign
    rows = doc["samples"]
    assert [r["index"] for r in rows] == list(range(20))
    assert doc["seed"] == SEED and doc["run"]["workers"] == 2 and doc["run"]["scheduler"] == "local"
    spec = load_campaign(campaign_toml)
    ctl = sample.nominal_controller(load_robot())
    for r in rows:
        # every sample's parameters are those of (seed, index), whichever worker flew it
        assert r["params"] == draws.draw_parameters(spec, SEED, r["index"])
        m = r["metrics"]
        assert set(m) == {"scenario", "steps", "seconds", "diverged", "rms_error_deg", "max_error_deg",
                          "iterations", "input_bound_violation", "status_counts"}
        assert sum(v for k, v in m["status_counts"].items() if k != "diverged") == m["steps"]
        assert m["diverged"] or m["steps"] == 250
        expect = (not m["diverged"] and all(m["rms_error_deg"][a] is not None and m["rms_error_deg"][a] <= limit
                                            for a, limit in zip(AXES, (3.0, 3.0, 15.0)))
                  and m["input_bound_violation"] <= 1e-6 and set(m["status_counts"]) == {"solved"}
                  and m["iterations"]["max"] <= ctl.max_iter)
        assert r["passed"] == expect, r
    passed = sum(r["passed"] for r in rows)
    assert 0 < passed < 20, "the test campaign should have passing and failing samples"
    assert any(r["metrics"]["diverged"] for r in rows), "and a diverging one"
    agg = doc["aggregate"]
    assert agg["passed"] == passed and agg["pass_rate"] == passed / 20
    ci = binomtest(passed, 20).proportion_ci(0.95, method="wilson")
    assert np.allclose(agg["pass_rate_ci95"], [ci.low, ci.high], atol=1e-12)
    yaw = [r["metrics"]["rms_error_deg"]["yaw"] for r in rows if r["metrics"]["rms_error_deg"]["yaw"] is not None]
    assert math.isclose(agg["percentiles"]["rms_error_deg"]["yaw"]["p90"], float(np.percentile(yaw, 90)))
    assert agg["percentiles"]["rms_error_deg"]["yaw"]["missing"] == 20 - len(yaw)
    worst = agg["worst"]["iterations.max"][0]
    assert worst["value"] == max(r["metrics"]["iterations"]["max"] for r in rows)
    assert rows[worst["index"]]["metrics"]["iterations"]["max"] == worst["value"]
    assert agg["failed_indices"] == [r["index"] for r in rows if not r["passed"]]
    # the sideways saw is what fails these flights: it must come out as the most influential
    assert agg["influence"][0]["parameter"] == "saw_yaw_deg"
    series = np.load(out / "error_series.npz")
    assert series["error_deg"].shape == (20, 25, 3) and list(series["index"]) == list(range(20))
    env = agg["error_envelope_deg"]
    assert np.allclose(env["yaw"]["max"], series["error_deg"][:, :, 2].max(axis=0))
    for name in ("rms_histogram.png", "error_envelope.png", "pass_fail_scatter.png"):
        assert (out / name).stat().st_size > 10_000, name
    md = (out / "campaign.md").read_text()
    assert f"**Pass rate {passed / 20:.3f}**" in md and "saw_yaw_deg" in md
    assert not list(out.parent.glob(".c20.*"))              # no staging folder left behind
    log = (out / "samples.jsonl").read_text().splitlines()
    assert len(log) == 21 and json.loads(log[0])["identity"]["seed"] == SEED


def _lp_seconds_beyond(robot, scen, params, steps: int) -> float:
    """Time the flight's needed torque is unreachable, recomputed step by step without
    torque_authority: ω = W(η) η̇ from codegen.model, ω̇ by finite differences of it, the drawn
    plant's inertia, and one LP per step over the commanded rotor forces (the drawn thrust scales
    and mass, lift carrying the weight, boosters cancelling)."""
    from scipy.optimize import linprog  # noqa: PLC0415

    from codegen.model import euler_rate_matrix, rotor_torque_map  # noqa: PLC0415
    J = np.asarray(robot.inertia) * [params[f"inertia_scale_{a}"] for a in "xyz"]
    s = np.array([params[f"thrust_scale_{i}"] for i in range(1, 7)])
    lo = [robot.lift_force[0]] * 4 + [robot.booster_force[0]] * 2
    hi = [robot.lift_force[1]] * 4 + [robot.booster_force[1]] * 2
    weight = robot.mass * params["mass_scale"] * robot.gravity

    def omega(t):
        r = scen.reference.at([t])[0]
        return euler_rate_matrix(r[:3]) @ r[3:]
    beyond, h = 0, 1e-5
    for k in range(steps):
        t = k * 0.01
        w, wd = omega(t), (omega(t + h) - omega(t - h)) / (2 * h)
        tau = J * wd + np.cross(w, J * w) - scen.disturbance(t, np.zeros(12))[0]
        A_eq = np.vstack([rotor_torque_map(robot) * s, np.r_[s[:4], 0, 0], np.r_[0, 0, 0, 0, s[4:]]])
        res = linprog(np.zeros(6), A_eq=A_eq, b_eq=np.r_[tau, weight, 0.0], bounds=list(zip(lo, hi)), method="highs")
        beyond += res.status == 2
    return beyond * 0.01


def test_controller_failures_and_authority_recounted(local_campaign, config):
    """campaign.json's controller failure rate and outcome table recounted from the rows; each
    row's classification follows its beyond_authority_s and [pass] beyond_authority_s; for a few
    samples the time beyond is recomputed by an LP per step (±1 step: a torque on a face)."""
    out, doc = local_campaign
    rows, agg = doc["samples"], doc["aggregate"]
    n = len(rows)
    within = [r for r in rows if not r["passed"] and not r["physically_impossible"]]
    beyond = [r for r in rows if not r["passed"] and r["physically_impossible"]]
    assert agg["controller_failure_rate"] == len(within) / n
    o = agg["outcomes"]
    assert (o["failed_within_authority"]["count"], o["failed_beyond_authority"]["count"], o["passed"]["count"]) == \
        (len(within), len(beyond), sum(r["passed"] for r in rows))
    assert beyond, "the test campaign's sideways saw asks for more yaw torque than the rotors have"
    for r in rows:
        assert r["physically_impossible"] == (r["beyond_authority_s"] >= 0.2 - 1e-9)
        assert (r["beyond_authority_s"] > 0) == (r["authority_excess_nm"] > 0)
    assert agg["pass_rate_by_delay"] == {"0": {"samples": n, "passed": agg["passed"], "pass_rate": agg["pass_rate"],
                                                "pass_rate_ci95": agg["pass_rate_ci95"],
                                                "controller_failures": len(within),
                                                "controller_failure_rate": agg["controller_failure_rate"]}}
    plan = draws.make_plan(load_campaign(campaign_spec.default_campaign_path()), SEED, float(SECONDS))
    plan = draws.Plan(**{**plan.__dict__, "spec": parse_campaign(doc["campaign"])})
    partly = [r for r in rows if 0 < r["beyond_authority_s"] < 1.0]     # beyond for a part of the flight only
    assert partly
    for r in [min(beyond, key=lambda r: r["beyond_authority_s"]), partly[0]] + within[:1]:
        scen, _ = draws.sample_flight(plan, r["index"], r["params"])
        lp = _lp_seconds_beyond(config.robot, scen, r["params"], 250)
        assert abs(lp - r["beyond_authority_s"]) <= 0.01 + 1e-9, (r["index"], lp, r["beyond_authority_s"])
    md = (out / "campaign.md").read_text()
    assert f"**Controller failure rate {len(within) / n:.3f}**" in md
    assert f"| failed beyond authority (physically impossible) | {len(beyond)} | {len(beyond) / n:.3f} |" in md
    assert f"| 0 | {n} | {agg['passed']} | {agg['pass_rate']:.3f} |" in md


def test_replay_gives_the_same_metrics(local_campaign, tmp_path, capsys):
    out, doc = local_campaign
    failed = [r for r in doc["samples"] if not r["passed"]]
    gentlest = min((r for r in doc["samples"] if r["passed"]), key=lambda r: r["rms_over_threshold"])
    # as the campaign flew it (no OSQP), and with the per-step OSQP cross-check of `mpcgen simulate`
    for row, extra in ((failed[0], ["--no-osqp"]), (gentlest, [])):
        dest = tmp_path / f"sample_{row['index']}.json"
        rc = main(["simulate", "--campaign", str(out / "campaign.json"), "--sample", str(row["index"]),
                   "--json", str(dest)] + extra)
        assert rc == 0
        assert "identical to the campaign's row" in capsys.readouterr().out
        got = json.loads(dest.read_text())
        assert {k: got[k] for k in row["metrics"]} == row["metrics"]
        assert got["campaign"]["params"] == row["params"] and got["campaign"]["passed"] == row["passed"]
        assert set(got["solver_call_us"]) == {"median", "p99", "max"} and got["flight_s"] > 0
        if extra:
            assert got["osqp_compared_steps"] == 0
        else:
            assert got["osqp_compared_steps"] == row["metrics"]["steps"] and got["osqp_max_abs_diff"] < 1e-3
    assert main(["simulate", "--campaign", str(out / "campaign.json"), "--sample", "20", "--json",
                 str(tmp_path / "none.json")]) == 2
    assert "has samples 0..19" in capsys.readouterr().err


def test_one_worker_gives_the_same_samples_as_two(local_campaign, campaign_toml, tmp_path):
    _, doc2 = local_campaign
    out = tmp_path / "w1"
    assert _run(["--samples", "8", "--workers", "1", "--campaign-toml", str(campaign_toml), "--out", str(out)]) == 0
    doc1 = json.loads((out / "campaign.json").read_text())
    assert doc1["run"]["workers"] == 1
    one = _metrics_by_index(doc1["samples"])
    two = _metrics_by_index(doc2["samples"])
    assert one == {i: two[i] for i in range(8)}


def test_killed_worker_every_sample_exactly_once(local_campaign, campaign_toml):
    from distributed import Client
    _, ref = local_campaign
    controller = sample.nominal_controller(load_robot())
    plan = draws.make_plan(load_campaign(campaign_toml), SEED, float(SECONDS))
    killed = {}
    with cluster._local_cluster(2) as local, Client(local) as client:
        pids = client.run(os.getpid)

        def kill_one(result, done):
            if done == 3 and not killed:
                busy = [addr for addr, keys in client.processing().items() if keys]
                addr = busy[0]
                os.kill(pids[addr], signal.SIGKILL)
                killed.update(addr=addr, pid=pids[addr], running=len(client.processing()[addr]))

        results = cluster.run_samples(client, controller, plan, range(20), on_result=kill_one)
        assert killed and killed["running"] >= 1
        assert killed["pid"] not in client.run(os.getpid).values()
    indices = sorted(r["row"]["index"] for r in results)
    assert indices == list(range(20))          # every sample present exactly once
    assert _metrics_by_index([r["row"] for r in results]) == _metrics_by_index(ref["samples"])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, deadline: float) -> None:
    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise AssertionError(f"dask scheduler did not listen on port {port}")


def test_campaign_on_a_separately_started_scheduler(local_campaign, campaign_toml, tmp_path):
    _, ref = local_campaign
    dask = Path(sys.executable).parent / "dask"
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    log = open(tmp_path / "dask.log", "w")
    procs = []
    try:
        procs.append(subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                                       "--no-dashboard"], stdout=log, stderr=log, start_new_session=True))
        _wait_port(port, time.monotonic() + 60)
        procs.append(subprocess.Popen([str(dask), "worker", address, "--nworkers", "2", "--nthreads", "1",
                                       "--host", "127.0.0.1", "--no-dashboard", "--death-timeout", "60"],
                                      stdout=log, stderr=log, start_new_session=True))
        out = tmp_path / "remote"
        assert _run(["--samples", "6", "--scheduler", address, "--campaign-toml", str(campaign_toml),
                     "--out", str(out)]) == 0
        doc = json.loads((out / "campaign.json").read_text())
        assert doc["run"]["scheduler"] == address and doc["run"]["workers"] >= 1
        two = _metrics_by_index(ref["samples"])
        assert _metrics_by_index(doc["samples"]) == {i: two[i] for i in range(6)}
        # the scheduler goes away mid-campaign: the client says so in one line and keeps what finished
        lost = tmp_path / "lost"
        client = subprocess.Popen(_campaign_cmd(lost, campaign_toml, 200, "--scheduler", address),
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        procs.append(client)
        _wait_lines(lost / "samples.jsonl", 1 + 21, client)    # past the first progress line (every 10 %)
        procs[0].kill()
        _, err = client.communicate(timeout=120)
        assert client.returncode == 2, err
        last = err.strip().splitlines()[-1]
        assert last.startswith("mpcgen: error: lost the Dask scheduler") and "rerun the same command" in last, err
        assert "Traceback" not in err and "\r" not in err
        assert "pass rate so far" in err               # progress lines in a pipe, no bar
        kept = [json.loads(line)["row"] for line in (lost / "samples.jsonl").read_text().splitlines()[1:]]
        assert len(kept) >= 21
        assert all(_metrics_by_index([r])[r["index"]] == two[r["index"]] for r in kept if r["index"] in two)
    finally:
        for p in reversed(procs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in reversed(procs):
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=10)
        log.close()


def test_rotor_lag_is_exact_and_stable_for_any_time_constant(config):
    """The campaign draws rotor lags down to 0 s: the plant solves the first-order lag in closed
    form, so a lag far below the RK4 sub-step (2.5 ms) does not diverge (RK4 on the lag itself
    does beyond ~2.8 lags per sub-step), and the rigid body stays close to a 25x finer solve."""
    from firmware_sim.sil.plant import Plant, PlantVariation
    robot = config.robot
    command = np.array([robot.hover_lift + 3.0, robot.hover_lift - 2.0, robot.hover_lift, robot.hover_lift, 4.0, -4.0])
    start = np.array([robot.hover_lift] * 4 + [0.0, 0.0])
    for lag, rel in ((1e-4, 5e-3), (0.004, 1e-5), (0.03, 1e-7)):
        coarse = Plant(robot, PlantVariation(rotor_lag_s=lag))
        fine = Plant(robot, PlantVariation(rotor_lag_s=lag), substeps=100)
        for k in range(20):
            coarse.step(k * 0.01, command, 0.01)
            fine.step(k * 0.01, command, 0.01)
        expect = command + (start - command) * np.exp(-0.01 / lag) ** 20
        np.testing.assert_allclose(coarse.rotor_force, expect, rtol=0, atol=1e-9)
        assert np.all(np.isfinite(coarse.state))
        assert np.abs(coarse.state - fine.state).max() <= rel * np.abs(fine.state).max(), lag


# --------------------------------------------------------------------------- resumable, loss-free
def _rows(out: Path) -> list[dict]:
    return json.loads((out / "campaign.json").read_text())["samples"]


def _campaign_cmd(out: Path, toml: Path, samples: int, *extra: str) -> list[str]:
    return [str(Path(sys.executable).parent / "mpcgen"), "campaign", "--seed", str(SEED), "--seconds", SECONDS,
            "--samples", str(samples), "--campaign-toml", str(toml), "--out", str(out), *extra]


def _wait_lines(path: Path, lines: int, proc, deadline_s: float = 180.0) -> int:
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline and proc.poll() is None:
        n = path.read_bytes().count(b"\n") if path.is_file() else 0
        if n >= lines:
            return n
        time.sleep(0.01)
    raise AssertionError(f"{path}: fewer than {lines} lines (client exit {proc.poll()})")


def test_client_killed_with_sigkill_resumes_to_the_uninterrupted_rows(local_campaign, campaign_toml, tmp_path):
    """The client process SIGKILLed after some samples finished (plus a torn last line, as a kill
    mid-write leaves it); the same command then flies only the missing samples, and campaign.json's
    rows equal the uninterrupted 20-sample run's."""
    _, ref = local_campaign
    out = tmp_path / "killed"
    log = out / "samples.jsonl"
    proc = subprocess.Popen(_campaign_cmd(out, campaign_toml, 20, "--workers", "1"), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        _wait_lines(log, 1 + 3, proc)              # the identity line and 3 samples
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)    # the orphaned local workers
    assert proc.returncode == -signal.SIGKILL
    lines = log.read_bytes().splitlines()
    finished = len(lines) - 1
    assert 3 <= finished < 20 and not (out / "campaign.json").exists()
    with open(log, "ab") as fh:                    # a sample torn mid-write
        fh.write(lines[-1][: len(lines[-1]) // 2])
    assert _run(["--samples", "20", "--workers", "2", "--campaign-toml", str(campaign_toml), "--out", str(out)]) == 0
    doc = json.loads((out / "campaign.json").read_text())
    assert doc["run"]["from_log"] == finished and doc["run"]["flown"] == 20 - finished
    assert doc["samples"] == ref["samples"]
    assert doc["aggregate"] == ref["aggregate"]
    assert len(log.read_bytes().splitlines()) == 21 and log.read_bytes().endswith(b"\n")


def test_rerun_extends_and_another_campaign_is_refused(local_campaign, campaign_toml, tmp_path, capsys):
    src, ref = local_campaign
    out = tmp_path / "extend"
    shutil.copytree(src, out)
    log = (out / "samples.jsonl").read_bytes()
    other_toml = tmp_path / "other.toml"
    other_toml.write_text(campaign_toml.read_text().replace("yaw_deg = [0.0, 30.0]", "yaw_deg = [0.0, 20.0]"))
    same = ["campaign", "--seconds", SECONDS, "--samples", "20", "--out", str(out)]
    for args, words in ((["--seed", str(SEED + 1), "--campaign-toml", str(campaign_toml)], "another seed (seed 11)"),
                        (["--seed", str(SEED), "--campaign-toml", str(other_toml)], "another campaign file"),
                        (["--seed", str(SEED), "--campaign-toml", str(campaign_toml), "--horizon", "15"],
                         "another controller")):
        assert main(same + args) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1 and "nothing was changed" in err, err
        assert (out / "samples.jsonl").read_bytes() == log
    # a larger --samples flies only the new samples; the first 20 rows stay as they were
    assert _run(["--samples", "23", "--workers", "1", "--campaign-toml", str(campaign_toml), "--out", str(out)]) == 0
    doc = json.loads((out / "campaign.json").read_text())
    assert doc["run"]["flown"] == 3 and doc["run"]["from_log"] == 20
    assert doc["samples"][:20] == ref["samples"]
    assert [r["params"] for r in doc["samples"][20:]] == [draws.draw_parameters(load_campaign(campaign_toml), SEED, i)
                                                          for i in (20, 21, 22)]


def test_solver_folder_flies_through_the_loader(generated, campaign_toml, tmp_path):
    out = tmp_path / "from_folder"
    assert _run(["--samples", "3", "--workers", "1", "--solver", str(generated.out_dir),
                 "--campaign-toml", str(campaign_toml), "--out", str(out)]) == 0
    assert json.loads((out / "campaign.json").read_text())["controller"]["solver_folder"] == str(generated.out_dir)


def test_solver_with_robot_flags_is_one_line(tmp_path, capsys):
    assert main(["campaign", "--solver", str(tmp_path), "--horizon", "15", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--horizon: not used with --solver" in err and err.count("\n") == 1
