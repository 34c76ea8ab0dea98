"""The generated C against its numpy twin (iteration for iteration, double) and against OSQP."""
import json

import numpy as np
import pytest

from codegen.admm import AdmmReference, AdmmSettings, build_admm_data
from codegen.render import GenerateOptions, generate
from codegen.tune import sample_instances
from firmware_sim.sil.build import CompiledSolver
from firmware_sim.sil.loop import OsqpOracle


def _sequence(prob, count=6):
    """Warm-started QPs: a disturbed state relaxing towards hover on the linear model,
    plus independent hard states from the check distribution."""
    x = 0.45 * prob.x_max
    states = []
    for _ in range(count):
        states.append(x)
        x = prob.A @ x + prob.B @ np.clip(-np.linalg.pinv(prob.B) @ x * 0.2, prob.u_min, prob.u_max)
    states += [inst.x0 for inst in sample_instances(prob, 3, seed=21)]
    ref = np.tile(prob.x_trim, (prob.horizon, 1))
    return [(s + prob.x_trim, ref) for s in states]


@pytest.mark.parametrize("max_iter", [1, 4, 25, 1000])
def test_c_matches_numpy_iteration_for_iteration(config, prob, tmp_path, max_iter):
    cfg = config.replace("solver", max_iter=max_iter)
    g = generate(cfg, tmp_path / "mpc")
    c = CompiledSolver(g.out_dir)
    ref = AdmmReference(build_admm_data(prob, g.data.settings))
    iterated = 0
    for x0, r in _sequence(prob):
        u, info, trace = c.solve(x0, r, trace=True)
        res = ref.solve(x0, r, trace=True)
        assert info.status == res.status
        assert info.iterations == res.iterations
        iterated += info.iterations
        assert np.abs(c.input_sequence() - res.U).max() < 1e-10
        assert np.abs(u - res.u).max() < 1e-10
        assert info.prim_res == pytest.approx(res.prim_res, rel=1e-8, abs=1e-12)
        assert info.dual_res == pytest.approx(res.dual_res, rel=1e-8, abs=1e-12)
        assert info.objective == pytest.approx(res.objective, rel=1e-12)
        assert len(trace) == len(res.cost_trace)
        assert np.allclose(trace, res.cost_trace, rtol=1e-12)
    assert iterated > 0  # the ADMM path ran, not only the unconstrained shortcut


def test_context_records_settings(generated):
    ctx = json.loads((generated.out_dir / "mpc_context.json").read_text())
    assert AdmmSettings(**ctx["settings"]) == generated.data.settings
    assert ctx["nx"] == 6 and ctx["nu"] == 6 and ctx["horizon"] == 20


def _worst_against_osqp(solver, prob, qp, count):
    oracle = OsqpOracle(qp, eps=1e-10)
    worst, statuses = 0.0, set()
    for inst in sample_instances(prob, count, seed=33):
        solver.reset()
        _, info = solver.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
        statuses.add(info.status_name)
        U_star, status, _ = oracle.solve(inst.x0, inst.ref)
        assert status == "solved"
        worst = max(worst, np.abs(solver.input_sequence() - prob.u_trim - U_star).max())
    return worst, statuses


# The double solver's stated accuracy on the check distribution (README, "Measured": `mpcgen check
# --samples 200`, worst 6.6e-4 N at seed 33 with the default eps_abs 1e-7 / eps_rel 1e-8, set by
# the weakly acting boosters): at most 1e-3 N.  A regression a user would notice (stopping early,
# a wrong rho, a lost iteration) leaves this band; the old 1e-2 N let a 15x loss through.
DOUBLE_ACCURACY_N = 1e-3


def test_double_c_matches_osqp(solver, prob, qp):
    worst, statuses = _worst_against_osqp(solver, prob, qp, 25)
    assert statuses == {"solved"}
    assert worst < DOUBLE_ACCURACY_N


def test_float32_c_matches_osqp(solver_float, prob, qp):
    """float32 polishes with its own rho_p and tolerances (codegen/polish.py): on the hard check
    QPs every answer within 5e-3 N, half the 1e-2 N bar (eq (33) alone at eps 1e-5 / 1e-6 let the
    weakly acting booster inputs carry ~2e-2 N; README, float32)."""
    assert not solver_float.double
    worst, statuses = _worst_against_osqp(solver_float, prob, qp, 25)
    assert statuses == {"solved"}
    assert worst < 5e-3


def test_float32_c_in_closed_loop_matches_osqp(solver_float, prob, config):
    """The paper's first 1.5 s (saturated steps included) in float32: every step within 1e-2 N."""
    from firmware_sim.sil.scenarios import scenario
    from firmware_sim.sil.loop import metrics, run_closed_loop
    m = metrics(run_closed_loop(solver_float, prob, config.robot, scenario("tracking"), seconds=1.5), prob)
    assert m["status_counts"] == {"solved": 150}
    assert m["iterations"]["max_first_0_5s"] > 0
    assert m["osqp_max_abs_diff"] < 1e-2
    assert m["input_bound_violation"] == 0.0


def test_commands_inside_bounds_and_sequence_absolute(solver, prob):
    lo, hi = prob.u_min + prob.u_trim, prob.u_max + prob.u_trim
    for inst in sample_instances(prob, 10, seed=2):
        u, info = solver.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
        U = solver.input_sequence()
        assert np.array_equal(U[0], u)
        assert np.all(U >= lo) and np.all(U <= hi)
