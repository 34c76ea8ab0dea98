"""The iteration cap in time (issue 14): MPC_MAX_ITER derived from a board's clock, its measured
solver cost (codegen/targets.toml) and a budget.

- the cap follows the cost data: a targets file with other costs gives the cap its arithmetic
  predicts (computed here independently), and the arithmetic is written into mpc_config.h;
- the host, a float type or problem size without a measured cost keep the robot file's cap;
  --budget-us that cannot be priced, is not positive, or leaves < 10 iterations is one line, exit 2,
  and no output folder;
- make target-costs' fit recovers known coefficients and rewrites only its block of the file;
- `mpcgen simulate --target cortex-m4f` flies the board's float type and cap on the host."""
import json
import math
import re

import numpy as np
import pytest

import codegen.targets as targets_mod
from codegen.budget import MIN_ADMM_ITERATIONS, MIN_SANE_ITERATIONS, WORK_UNIT, iteration_cap
from codegen.polish import POLISH_PASSES
from codegen.cli import main
from codegen.robot import ConfigError
from codegen.targets import parse_targets, targets_file
from firmware_sim.pil.costs import BEGIN, END, fit_costs, write_costs

# Made-up costs, far from the measured ones: the cap must follow them, not the default robot.
OTHER_COST = """
[cortex-m4f.cost.float]
nx = 6
nu = 6
fixed = [30000.0, 4000.0]
per_iteration = [5000.0, 2500.0]
horizons = [10, 20]
solves = 50
max_rel_error = 0.08
"""


def other_targets():
    text = targets_file().read_text(encoding="utf-8")
    if BEGIN in text:
        text = text.split(BEGIN)[0]
    return parse_targets(text + OTHER_COST)


def expected_cap(budget_s: float, clock_hz: float, horizon: int) -> int:
    fixed, per_it = 30000.0 + 4000.0 * horizon, 5000.0 + 2500.0 * horizon
    return math.floor((budget_s * clock_hz / 1.08 - fixed) / per_it)


def test_cap_follows_the_cost_data():
    m4f = other_targets()["cortex-m4f"]
    for horizon, budget_us in ((20, None), (20, 5000.0), (35, None), (8, 2500.0)):
        budget_s = 0.01 if budget_us is None else budget_us * 1e-6
        cap = iteration_cap(m4f, "float", 6, 6, horizon, 0.01, 2000, budget_us)
        assert cap.max_iter == expected_cap(budget_s, 168e6, horizon)
    # never above the robot file's cap (the host cap)
    assert iteration_cap(m4f, "float", 6, 6, 10, 0.01, 120, 1e6).max_iter == 120
    # a slower clock, same cost: the cap shrinks in proportion to the instructions it can run
    slow = targets_mod.Target(**{**m4f.__dict__, "clock_hz": 84_000_000})
    assert iteration_cap(slow, "float", 6, 6, 20, 0.01, 2000).max_iter == expected_cap(0.01, 84e6, 20)


def test_unpriced_targets_keep_the_robot_files_cap():
    m4f = other_targets()["cortex-m4f"]
    host = targets_mod.get_target("host")
    assert iteration_cap(host, "double", 6, 6, 20, 0.01, 2000).max_iter == 2000
    assert iteration_cap(m4f, "double", 6, 6, 20, 0.01, 777).max_iter == 777        # no double cost
    note = iteration_cap(m4f, "float", 4, 2, 20, 0.01, 777)                          # other sizes
    assert note.max_iter == 777 and "measured for nx = 6, nu = 6, not 4, 2" in " ".join(note.note)
    with pytest.raises(ConfigError, match=r"^--budget-us 500: cannot be priced: target host has no clock"):
        iteration_cap(host, "double", 6, 6, 20, 0.01, 2000, 500.0)
    with pytest.raises(ConfigError, match=r"^--budget-us 500: cannot be priced: .*no measured double solver cost"):
        iteration_cap(m4f, "double", 6, 6, 20, 0.01, 2000, 500.0)


def test_too_small_a_budget_names_it():
    m4f = other_targets()["cortex-m4f"]
    budget_us = 1e6 * 1.08 * (30000 + 4000 * 20 + (MIN_SANE_ITERATIONS - 0.5) * (5000 + 2500 * 20)) / 168e6
    assert expected_cap(budget_us * 1e-6, 168e6, 20) == MIN_SANE_ITERATIONS - 1
    with pytest.raises(ConfigError, match=rf"--budget-us {budget_us:g} on cortex-m4f .* leaves a cap of 9 iterations, "
                                          r"below the 10 a sane solve needs"):
        iteration_cap(m4f, "float", 6, 6, 20, 0.01, 2000, budget_us)
    ok = 1e6 * 1.08 * (30000 + 4000 * 20 + (MIN_SANE_ITERATIONS + 0.5) * (5000 + 2500 * 20)) / 168e6
    assert iteration_cap(m4f, "float", 6, 6, 20, 0.01, 2000, ok).max_iter == MIN_SANE_ITERATIONS
    # the default budget (one period) named as such when a long horizon does not fit in it
    with pytest.raises(ConfigError, match=r"^robot.toml: the default budget, one control period \(mpc.ts = 10 ms\)"):
        iteration_cap(m4f, "float", 6, 6, 600, 0.01, 2000, None, "robot.toml")


def test_generated_header_records_the_arithmetic(config, generated, tmp_path, monkeypatch):
    from codegen.render import GenerateOptions, generate
    monkeypatch.setitem(targets_mod.TARGETS, "cortex-m4f", other_targets()["cortex-m4f"])
    s = generated.data.settings
    tuned = config.replace("solver", rho=[s.rho_input, s.rho_state])      # no re-tuning
    g = generate(tuned, tmp_path / "m4f", GenerateOptions(target="cortex-m4f", budget_us=6000.0))
    cap = expected_cap(6e-3, 168e6, config.mpc.horizon)
    header = re.sub(r"\n \*\s+", " ", (tmp_path / "m4f" / "mpc_config.h").read_text())   # unwrapped
    assert f"#define MPC_MAX_ITER {cap} " in header and g.data.settings.max_iter == cap
    fixed, per_it = 30000 + 4000 * config.mpc.horizon, 5000 + 2500 * config.mpc.horizon
    worst = 1.08 * (fixed + cap * per_it)
    for text in ("derived from --budget-us 6000", "on cortex-m4f at 168 MHz: 1008000 instructions at one per cycle",
                 f"fixed 30000 + 4000 H = {fixed} instructions", f"per iteration 5000 + 2500 H = {per_it} instructions",
                 f"largest error 8.0 %", f"at most {worst:.0f} instructions",
                 f"Estimated cycles at 1.3 cycles per instruction: {1.3 * worst:.0f}",
                 f"left for the rest of the flight software at that estimate: {100 * (1 - 1.3 * worst / 1.68e6):.0f} %"):
        assert text in header, text
    ctx = json.loads((tmp_path / "m4f" / "mpc_context.json").read_text())
    assert ctx["settings"]["max_iter"] == cap and ctx["max_iter_note"][0].startswith("derived from --budget-us 6000")
    # the host keeps the robot file's cap, and says why
    host = (generated.out_dir / "mpc_config.h").read_text()
    assert f"#define MPC_MAX_ITER {config.solver.max_iter} " in host and "has no clock" in host


@pytest.mark.parametrize("argv, message", [
    (["--target", "cortex-m4f", "--budget-us", "100"], r"--budget-us 100 on cortex-m4f is 16800 instructions at "
                                                       r"168 MHz; .* below the 10 a sane solve needs"),
    (["--budget-us", "500"], r"--budget-us 500: cannot be priced: target host has no clock"),
    (["--target", "cortex-m4f", "--budget-us", "-3"], r"--budget-us -3: must be a positive number of microseconds"),
    (["--target", "cortex-m4f", "--budget-us", "nan"], r"--budget-us nan: must be a positive number"),
])
def test_cli_budget_errors_are_one_line(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert main(["generate", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("mpcgen: error: ") and re.search(message, err), err
    assert not out.exists()


def test_fit_recovers_known_costs():
    rng = np.random.default_rng(3)
    horizons = (10, 20, 30)
    its = [rng.integers(0, 200, 40) for _ in horizons]
    pas = [rng.integers(0, 9, 40) for _ in horizons]
    ins = [1000 + 500 * h + (300 + 40 * h) * k + (900 + 70 * h) * n + 0.0 for h, k, n in zip(horizons, its, pas)]
    fit = fit_costs(horizons, ins, its, pas)
    np.testing.assert_allclose(fit["fixed"], [1000, 500], rtol=1e-9)
    np.testing.assert_allclose(fit["per_iteration"], [300, 40], rtol=1e-9)
    np.testing.assert_allclose(fit["per_pass"], [900, 70], rtol=1e-9)
    assert fit["max_rel_error"] < 1e-12
    assert fit["solves"] == sum(int(((k > 0) | (n > 0)).sum()) for k, n in zip(its, pas))
    # cap builds whose passes cost more (a full re-solve and check): passes are priced at those,
    # and the margin is one-sided, so the flown solves' cheaper passes do not widen it
    full = [np.zeros(40, dtype=bool) for _ in horizons]
    for h, k, n, i, f in zip(horizons, its, pas, ins, full):
        f[:10] = True
        n[:10] = np.maximum(n[:10], 1)
        i[:10] = 1000 + 500 * h + (300 + 40 * h) * k[:10] + (2000 + 150 * h) * n[:10]
        i[10:] = 1000 + 500 * h + (300 + 40 * h) * k[10:] + (900 + 70 * h) * n[10:]
    fit = fit_costs(horizons, ins, its, pas, full)
    np.testing.assert_allclose(fit["per_pass"], [2000, 150], rtol=0.05)
    np.testing.assert_array_less(fit["per_pass"][0] + fit["per_pass"][1] * np.array(horizons),
                                 2000 + 150 * np.array(horizons) + 1e-6 + 0.05 * (2000 + 150 * np.array(horizons)))
    model = [fit["fixed"][0] + fit["fixed"][1] * h + (fit["per_iteration"][0] + fit["per_iteration"][1] * h) * k
             + (fit["per_pass"][0] + fit["per_pass"][1] * h) * n for h, k, n in zip(horizons, its, pas)]
    work = [k + n * (fit["per_pass"][0] + fit["per_pass"][1] * h) / (fit["per_iteration"][0] + fit["per_iteration"][1] * h)
            for h, k, n in zip(horizons, its, pas)]
    for m, i, w in zip(model, ins, work):
        big = w >= 20
        assert np.all(i[big] <= (1 + fit["max_rel_error"]) * m[big] * (1 + 1e-12))   # the margin bounds them
    with pytest.raises(ValueError, match="too few solves"):
        fit_costs((10, 20), [np.ones(3), np.ones(3)], [np.zeros(3, int), np.zeros(3, int)],
                  [np.zeros(3, int), np.zeros(3, int)])


def test_polish_passes_are_priced_from_the_cost_data():
    """With per_pass in the cost table the board polishes: a pass costs ceil(per_pass / per_iteration)
    iterations of the same cap, and ADMM keeps a whole attempt's passes (or as many as leave
    MIN_ADMM_ITERATIONS to ADMM) for the attempt at the cap."""
    text = targets_file().read_text(encoding="utf-8").split(BEGIN)[0]
    m4f = parse_targets(text + OTHER_COST + "per_pass = [20000.0, 9000.0]\n")["cortex-m4f"]
    for horizon in (8, 20):
        cap = iteration_cap(m4f, "float", 6, 6, horizon, 0.01, 2000)
        kappa = math.ceil(WORK_UNIT * (20000.0 + 9000.0 * horizon) / (5000.0 + 2500.0 * horizon))
        assert cap.polish and cap.max_iter == expected_cap(0.01, 168e6, horizon)
        kept = min(POLISH_PASSES, (WORK_UNIT * (cap.max_iter - MIN_ADMM_ITERATIONS) - (WORK_UNIT - 1)) // kappa)
        assert kept >= 1 and cap.pass_cost == kappa and cap.work_unit == WORK_UNIT
        assert cap.reserve == kept * kappa + WORK_UNIT - 1      # ADMM's last iteration may reach into it
        assert f"= {kappa} of the cap's {WORK_UNIT} units" in " ".join(" ".join(cap.note).split())
    off = iteration_cap(m4f, "float", 6, 6, 20, 0.01, 2000, polish=False)
    assert (off.polish, off.pass_cost, off.reserve) == (False, 0, 0)
    assert not iteration_cap(other_targets()["cortex-m4f"], "float", 6, 6, 20, 0.01, 2000).polish
    # a budget whose cap the reserve would eat is refused, naming the polish
    per_it = 5000.0 + 2500.0 * 20
    tight = 1e6 * 1.08 * (30000 + 4000 * 20 + (MIN_SANE_ITERATIONS + 0.5) * per_it) / 168e6
    dear = parse_targets(text + OTHER_COST + "per_pass = [20000.0, 15000.0]\n")["cortex-m4f"]   # 5.8 iterations a pass
    with pytest.raises(ConfigError, match=r"kept for the attempt at the cap, below the 5 ADMM iterations"):
        iteration_cap(dear, "float", 6, 6, 20, 0.01, 2000, tight)


def test_write_costs_rewrites_only_its_block(tmp_path):
    original = targets_file().read_text(encoding="utf-8")
    path = tmp_path / "targets.toml"
    path.write_text(original)
    fit = {"nx": 6, "nu": 6, "fixed": [1.0, 2.0], "per_iteration": [3.0, 4.0], "horizons": [10, 20],
           "solves": 9, "max_rel_error": 0.01, "rms_rel_error": 0.005, "iterations_range": [3, 50]}
    write_costs(path, {("cortex-m4f", "float"): fit})
    write_costs(path, {("cortex-m4f", "float"): {**fit, "fixed": [5.0, 6.0]}})    # twice: one block
    text = path.read_text()
    assert text.count(BEGIN) == 1 and text.count(END) == 1
    assert text.split(BEGIN)[0].rstrip("\n") == original.split(BEGIN)[0].rstrip("\n")
    parsed = parse_targets(text)
    cost = parsed["cortex-m4f"].solver_cost("float")
    assert cost.fixed == (5.0, 6.0) and cost.per_iteration == (3.0, 4.0) and cost.max_rel_error == 0.01
    # the boards' other tables survive a rewrite that measured only one of them
    before = parse_targets(original)
    for name, target in before.items():
        for ft, c in target.cost:
            if (name, ft) != ("cortex-m4f", "float"):
                assert parsed[name].solver_cost(ft) == c


def test_simulate_flies_the_boards_cap(tmp_path, capsys):
    out = tmp_path / "sim.json"
    assert main(["simulate", "--target", "cortex-m4f", "--seconds", "0.3", "--no-osqp", "--json", str(out)]) == 0
    m = json.loads(out.read_text())
    from codegen.robot import load_robot
    config = load_robot()
    m4f = targets_mod.get_target("cortex-m4f")
    cap = iteration_cap(m4f, "float", 6, 6, config.mpc.horizon, config.mpc.ts, config.solver.max_iter).max_iter
    assert m["solver"]["target"] == "cortex-m4f" and m["solver"]["float"] == "float"
    assert m["solver"]["max_iter"] == cap
    assert m4f.solver_cost("float") is None or cap < config.solver.max_iter    # measured: a cap in time
    assert set(m["status_counts"]) <= {"solved", "max_iter"} and m["input_bound_violation"] == 0
    assert f"target cortex-m4f, MAX_ITER {cap}" in capsys.readouterr().out
    # a folder is flown as generated: no budget with --solver
    assert main(["simulate", "--solver", str(tmp_path), "--budget-us", "900", "--json", str(out)]) == 2
