"""A board's polish inside its time cap: passes priced as iterations of MPC_MAX_ITER (codegen/budget.py).

The C (built on the host from a folder generated for the Cortex-M7, double, so the numpy twin can
match it bit for bit) against its twin, iteration for iteration and pass for pass, with budgets
small enough that the cap binds; and the arithmetic's promise: iterations + POLISH_PASS_COST x
passes never exceeds MPC_MAX_ITER, and ADMM stops POLISH_RESERVE early.
"""
import numpy as np
import pytest

from codegen.admm import MAX_ITER, SOLVED, AdmmReference
from codegen.render import GenerateOptions, generate
from codegen.targets import get_target
from codegen.tune import sample_instances
from firmware_sim.sil.build import CompiledSolver


def _states(prob, count):
    """Hard states (check distribution) in pairs: cold, then warm from the same state nudged."""
    out = []
    for inst in sample_instances(prob, count, seed=57):
        out.append((inst.x0 + prob.x_trim, inst.ref + prob.x_trim, True))
        out.append((0.97 * inst.x0 + prob.x_trim, inst.ref + prob.x_trim, False))
    return out


@pytest.mark.parametrize("cap", [20, 40])
def test_board_polish_matches_twin_within_the_budget(config, tmp_path, cap):
    # the budget that gives about this cap on the M7 at H = 10 (from its measured cost, so the test
    # follows a re-measurement): small enough that it binds on the hard states below
    m7 = get_target("cortex-m7")
    cost = m7.solver_cost("double")
    budget_us = 1e6 * (1 + cost.max_rel_error) * (cost.fixed_at(10) + (cap + 0.5) * cost.per_iteration_at(10)) / m7.clock_hz
    g = generate(config.replace("mpc", horizon=10), tmp_path / "m7",
                 GenerateOptions(target="cortex-m7", budget_us=budget_us))
    assert g.data.settings.max_iter == cap
    s = g.data.settings
    assert s.polish is not None and s.polish.pass_cost >= 1
    unit = s.polish.work_unit
    kept, slack = divmod(s.polish.reserve - (unit - 1), s.polish.pass_cost)
    assert slack == 0 and 1 <= kept <= s.polish.passes       # whole passes, + unit - 1 for ADMM's last iteration
    assert unit > 1 and f"#define MPC_POLISH_WORK_UNIT {unit}" in (g.out_dir / "mpc_config.h").read_text()
    config_h = (g.out_dir / "mpc_config.h").read_text()
    assert f"#define MPC_POLISH_PASS_COST {s.polish.pass_cost}" in config_h
    assert f"#define MPC_MAX_ITER {s.max_iter}" in config_h
    c = CompiledSolver(g.out_dir)
    twin = AdmmReference(g.data)
    prob = g.data.prob
    stats = {"capped": 0, "passes": 0, "solved": 0}
    for x0, ref, cold in _states(prob, 40):
        if cold:
            c.reset()
            twin.reset()
        u, info = c.solve(x0, ref)
        res = twin.solve(x0, ref)
        assert (info.status, info.iterations, info.polish_passes) == (res.status, res.iterations, res.polish_passes)
        # the same bits but for rounding: an active state row's augmented-Lagrangian term (rho_p =
        # 100 x the weights in double) amplifies a last-bit difference to ~1e-8 N (the host too)
        assert np.abs(u - res.u).max() < 1e-6
        work = info.iterations * unit + s.polish.pass_cost * info.polish_passes
        assert work <= s.max_iter * unit                    # the budget holds, polish included
        assert info.iterations * unit < s.max_iter * unit - s.polish.reserve + unit    # ADMM stops at the reserve
        assert info.status in (SOLVED, MAX_ITER)
        if info.status == MAX_ITER:
            # the iterate at the cap got its attempt, on the reserve: a warm attempt takes at most
            # half the iterations' budget and none runs at the last iteration, so it cannot be skipped
            stop = s.max_iter * unit - s.polish.reserve
            assert info.iterations >= 1 and work >= stop + s.polish.pass_cost
            assert info.polish_passes >= kept or s.max_iter * unit - work < s.polish.pass_cost
        assert np.all(u >= prob.u_min + prob.u_trim - 1e-12) and np.all(u <= prob.u_max + prob.u_trim + 1e-12)
        stats["capped"] += info.status == MAX_ITER
        stats["passes"] += info.polish_passes
        stats["solved"] += info.status == SOLVED and info.iterations > 0
    # the cases this is about ran: solves that polished after iterating, and solves the cap ended
    assert stats["passes"] > 0 and stats["solved"] > 0
    if cap == 20:
        assert stats["capped"] > 0
