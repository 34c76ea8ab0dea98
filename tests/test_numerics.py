"""Issue 10: what the generator fits per robot, on robots it has never seen (tests/robots/*.toml).

Oracles: OSQP at eps 1e-10 with polishing (hard QP) and the generated C itself through cffi;
the fitted values are checked on samples the tuning did not see (tuning seeds 2, 3, 4; `mpcgen
check`'s 0 and 33; here 5 and 41).
"""
import itertools
import json
import os
from pathlib import Path

import numpy as np
import pytest

from codegen.cli import main
from codegen.condense import condense, problem_from_config
from codegen.robot import default_robot_path, load_robot
from codegen.tune import ExactQp, choose_soft_weight, sample_instances
from firmware_sim.sil.loop import OsqpOracle

ROBOTS = Path(__file__).parent / "robots"
TEST_ROBOTS = ("heavy_saw", "light_agile")


def _qp(name: str, horizon: int):
    config = load_robot(ROBOTS / f"{name}.toml").replace("mpc", horizon=horizon)
    return condense(problem_from_config(config))


@pytest.mark.parametrize("name", TEST_ROBOTS)
def test_test_robots_differ_from_the_default_by_40_to_60_percent(name):
    """The brief's ±40–60 % in mass, inertias, arm lengths and rotor limits (one heavier, one lighter)."""
    base, other = load_robot().robot, load_robot(ROBOTS / f"{name}.toml").robot
    pairs = [(base.mass, other.mass), (base.arm_length, other.arm_length), (base.booster_arm, other.booster_arm),
             (base.lift_force[1], other.lift_force[1]), (base.booster_force[1], other.booster_force[1])]
    pairs += list(zip(base.inertia, other.inertia))
    changes = [abs(b - a) / a for a, b in pairs]
    assert all(0.39 <= c <= 0.61 for c in changes), changes
    assert (other.mass > base.mass) == (name == "heavy_saw")


def test_exact_qp_agrees_with_osqp():
    """DAQP's optimum (used offline for the accuracy target and the multipliers) against OSQP."""
    qp = _qp("heavy_saw", 10)
    exact, osqp = ExactQp(qp), OsqpOracle(qp, eps=1e-10)
    n = qp.prob.n
    for inst in sample_instances(qp.prob, 6, seed=5):
        U, y = exact(*qp.vectors(inst.x0, inst.ref))
        U_osqp, status, y_osqp = osqp.solve(inst.x0, inst.ref)
        assert status == "solved"
        assert np.abs(U - U_osqp.ravel()).max() < 1e-6
        # multipliers: same size (the sign convention may differ), to OSQP's accuracy
        assert np.abs(np.abs(y[n:]) - np.abs(y_osqp[n:])).max() <= 1e-4 * max(1.0, np.abs(y_osqp).max())


@pytest.mark.parametrize("name", TEST_ROBOTS)
def test_soft_weight_exceeds_the_multipliers_of_unseen_feasible_states(name):
    """The exact-penalty weight must exceed every state multiplier of the check distribution:
    checked with OSQP's multipliers on states the choice did not sample; and the full-range
    coverage it records is what OSQP measures on unseen full-range states (± sampling)."""
    qp = _qp(name, 10)
    choice = choose_soft_weight(qp)
    osqp = OsqpOracle(qp, eps=1e-10)
    largest, full = 0.0, []
    for inst in sample_instances(qp.prob, 60, seed=41):
        U, status, y = osqp.solve(inst.x0, inst.ref)
        assert status == "solved"
        largest = max(largest, float(np.abs(y[qp.prob.n:]).max()))
    assert largest > 0 and choice.weight > largest
    for inst in sample_instances(qp.prob, 60, seed=42, state_range=1.0):
        U, status, y = osqp.solve(inst.x0, inst.ref)
        if status == "solved":
            full.append(float(np.abs(y[qp.prob.n:]).max()) < choice.weight)
    assert abs(np.mean(full) - choice.covered) <= 0.15


def _check(tmp_path, *argv):
    out = tmp_path / "check.json"
    assert main(["check", *argv, "--json", str(out)]) == 0
    return json.loads(out.read_text())


def test_check_counts_every_status_under_one_key(tmp_path):
    """statuses per float type sum to the samples; OSQP's (with spaces in its names) too."""
    m = _check(tmp_path, "--robot", str(ROBOTS / "light_agile.toml"), "--horizon", "10", "--samples", "12",
               "--state-range", "1.2", "--float", "both")
    assert set(m["by_float"]) == {"double", "float"}
    for section in m["by_float"].values():
        assert sum(section["status_counts"].values()) == 12
        assert sum(section["osqp_status_counts"].values()) == 12
        assert all(" " not in k for k in section["osqp_status_counts"])
        assert section["feasible"] + section["infeasible"] + section["uncompared"] == 12
        assert section["infeasible"] + section["uncompared"] > 0       # 1.2 x the bounds: some infeasible
        assert section["capped"] == section["status_counts"].get("max_iter", 0)
        assert section["max_abs_diff_solved"] <= section["max_abs_diff"]


@pytest.mark.parametrize("argv", [["--eps", "1e-8"], ["--max-iter", "100"], ["--robot", "x.toml"], ["--float", "float"]])
def test_check_refuses_solver_with_settings_in_one_line(tmp_path, monkeypatch, capsys, argv):
    monkeypatch.chdir(tmp_path)
    assert main(["check", "--solver", str(tmp_path), *argv, "--json", "x.json"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mpcgen: error: --solver") and "\n" not in err
    assert not (tmp_path / "x.json").exists()


# Representative cases of the bars (the full matrix: `make test-full`): the C against OSQP
# at the default tolerances, double within 1e-3 N and float within 1e-2 N, every sample solved.
FULL = bool(os.environ.get("MPCGEN_TEST_FULL"))
CASES = ([(r, h, f, s) for r, h, f, s in itertools.product(("default",) + TEST_ROBOTS, (10, 20), ("double", "float"), (0, 33))]
         if FULL else [("heavy_saw", 10, "double", 33), ("heavy_saw", 20, "float", 33),
                       ("light_agile", 20, "double", 33), ("light_agile", 10, "float", 33)])
SAMPLES = 200 if FULL else 25


def _robot_file(name: str) -> str:
    return str(default_robot_path() if name == "default" else ROBOTS / f"{name}.toml")


@pytest.mark.parametrize("name, horizon, float_type, seed", CASES)
def test_check_on_an_unseen_robot(tmp_path, name, horizon, float_type, seed):
    m = _check(tmp_path, "--robot", _robot_file(name), "--horizon", str(horizon), "--samples", str(SAMPLES),
               "--float", float_type, "--seed", str(seed))
    assert m["status_counts"] == {"solved": SAMPLES}
    assert m["feasible"] == SAMPLES
    assert m["max_abs_diff"] <= (1e-3 if float_type == "double" else 1e-2)
    if float_type == "double":          # the polished double solver: issue 10's iteration bar
        assert m["max_iterations"] <= 200


def _scenarios() -> list[str]:
    from firmware_sim.sil.scenarios import load_scenarios  # noqa: PLC0415
    return sorted(load_scenarios())


SIM_CASES = ([(r, h, f, sc) for r, h, f in itertools.product(("default",) + TEST_ROBOTS, (10, 20), ("double", "float"))
              for sc in _scenarios()] if FULL
             else [("heavy_saw", 20, "double", "cutting_y"), ("light_agile", 10, "float", "cutting_y")])


@pytest.mark.parametrize("name, horizon, float_type, scenario", SIM_CASES)
def test_simulate_on_an_unseen_robot(tmp_path, name, horizon, float_type, scenario):
    out = tmp_path / "sim.json"
    assert main(["simulate", "--robot", _robot_file(name), "--horizon", str(horizon), "--float",
                 float_type, "--seconds", "10" if FULL else "3", "--scenario", scenario, "--json", str(out)]) == 0
    m = json.loads(out.read_text())
    assert m["input_bound_violation"] == 0.0
    assert m["osqp_max_abs_diff"] is not None and m["osqp_max_abs_diff"] <= 1e-2
