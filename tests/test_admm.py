"""The numpy reference ADMM: its linear algebra against dense numpy, its answers against OSQP."""
from dataclasses import replace

import numpy as np
import pytest

from codegen.admm import AdmmReference, AdmmSettings, SOLVED, build_admm_data, rho_ladder
from codegen.admm_batch import adapt_level_b, exact_solve_b, riccati_solve_b
from codegen.lq_batch import gamma_times_b, gamma_transpose_b
from codegen.tune import QpInstance, row_rho, sample_instances
from firmware_sim.sil.loop import OsqpOracle

SETTINGS = AdmmSettings(rho_input=0.1, rho_state=30.0, eps_abs=1e-5, eps_rel=1e-6, max_iter=1000, soft_weight=1000.0)


def _K(qp, s, factor):
    prob = qp.prob
    rho = row_rho(prob, s, factor)
    return qp.P + s.sigma * np.eye(prob.n) + qp.C.T @ (rho[:, None] * qp.C)


def test_riccati_solve_equals_dense_K_solve(qp, prob, rng):
    data = build_admm_data(prob, SETTINGS)
    for level, factor in enumerate(rho_ladder(SETTINGS)):
        g = rng.normal(size=(prob.horizon, prob.nu))
        h = rng.normal(size=(prob.horizon, prob.nx)) * 100
        fac = data.admm[level]
        U, X = (a[0] for a in riccati_solve_b(fac.K[None], fac.Ginv[None], np.zeros(1, dtype=int),
                                              prob.A, prob.B, g[None], h[None]))
        U_dense = np.linalg.solve(_K(qp, SETTINGS, factor), g.ravel() + qp.Gamma.T @ h.ravel())
        assert np.abs(U.ravel() - U_dense).max() < 1e-9 * np.abs(U_dense).max()
        assert np.abs(X.ravel() - qp.Gamma @ U.ravel()).max() < 1e-12 * max(1.0, np.abs(X).max())


def test_exact_factor_gives_unconstrained_optimum(qp, prob, rng):
    data = build_admm_data(prob, SETTINGS)
    x0 = rng.uniform(0.1 * prob.x_min, 0.1 * prob.x_max)
    ref = np.zeros((prob.horizon, prob.nx))
    q, _, _ = qp.vectors(x0, ref)
    # P U = -q  with  q = Gamma' c  <=>  g = 0, h = -c
    c = (qp.Qbar @ (qp.Phi @ x0 - ref.ravel())).reshape(prob.horizon, prob.nx) * 2
    U = exact_solve_b(data.exact, prob.A, prob.B, -c[None])[0][0]
    assert np.allclose(U.ravel(), np.linalg.solve(qp.P, -q), rtol=1e-9, atol=1e-10)


def test_gamma_products(qp, prob, rng):
    v = rng.normal(size=(prob.horizon, prob.nx))
    U = rng.normal(size=(prob.horizon, prob.nu))
    assert np.allclose(gamma_transpose_b(prob.A, prob.B, v[None]).ravel(), qp.Gamma.T @ v.ravel(), atol=1e-13)
    assert np.allclose(gamma_times_b(prob.A, prob.B, U[None]).ravel(), qp.Gamma @ U.ravel(), atol=1e-13)


def test_adapt_level_is_osqp_rule_on_the_ladder(rng):
    """Nearest ladder level to log10(rho * sqrt(ratio)), computed independently with log/sqrt."""
    levels = 5
    for _ in range(500):
        level = int(rng.integers(0, levels))
        prim, dual = 10 ** rng.uniform(-8, 2, 2)
        ps, ds = 10 ** rng.uniform(-2, 4, 2)
        ratio = np.sqrt((prim / ps) / (dual / ds))
        target = level + np.log10(ratio)
        expected = int(np.clip(np.floor(target + 0.5), 0, levels - 1))
        if abs((target + 0.5) - np.round(target + 0.5)) < 1e-9:
            continue  # exactly on a boundary: either side is right
        got = adapt_level_b(np.array([level]), levels, np.array([prim]), np.array([ps]), np.array([dual]),
                            np.array([ds]))
        assert int(got[0]) == expected


def test_reference_admm_matches_osqp(qp, prob):
    """Cold solves on the check distribution: within 1e-2 N of OSQP (eps 1e-10, polished)."""
    ref = AdmmReference(build_admm_data(prob, SETTINGS))
    oracle = OsqpOracle(qp, eps=1e-10)
    worst = 0.0
    for inst in sample_instances(prob, 8, seed=11):
        ref.reset()
        res = ref.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
        U_star, status, _ = oracle.solve(inst.x0, inst.ref)
        assert res.status == SOLVED and status == "solved"
        worst = max(worst, np.abs(res.U - prob.u_trim - U_star).max())
    assert worst < 1e-2


def test_tight_tolerance_converges_to_the_nominal_qp(qp, prob):
    """ADMM converges to the QP's optimum, not a rho-shifted one: tighten eps, error vanishes."""
    s = replace(SETTINGS, eps_abs=1e-11, eps_rel=1e-11, max_iter=20000)
    ref = AdmmReference(build_admm_data(prob, s))
    oracle = OsqpOracle(qp, eps=1e-10)
    inst = sample_instances(prob, 1, seed=3)[0]
    res = ref.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
    U_star, _, _ = oracle.solve(inst.x0, inst.ref)
    assert np.abs(res.U - prob.u_trim - U_star).max() < 1e-7


def test_batch_equals_the_twin_sample_by_sample(qp, prob):
    """The generator's tuning solves many QPs and rho candidates in one batch (codegen.admm_batch);
    the twin of the C is the batch of one.  A batch mixing two candidates, cold check states and a
    state beyond its bounds gives every sample the twin's own status, iteration count, rho level and
    answer (to rounding: the same double arithmetic in another order)."""
    from codegen.admm_batch import qp_terms_b, solve_batch, tables_of
    from codegen.polish import polish_settings
    base = replace(SETTINGS, eps_abs=1e-3, eps_rel=1e-3, polish=polish_settings(prob, True))
    datas = [build_admm_data(prob, base), build_admm_data(prob, replace(base, rho_input=0.03, rho_state=300.0))]
    beyond = QpInstance(x0=1.5 * prob.x_max, ref=np.zeros((prob.horizon, prob.nx)))
    insts = sample_instances(prob, 4, seed=5) + [beyond]
    H, nu, nx = prob.horizon, prob.nu, prob.nx
    x0 = np.array([i.x0 for i in insts] * 2)
    ref = np.array([i.ref for i in insts] * 2)
    b = x0.shape[0]
    _, c, lo_x, hi_x = qp_terms_b(datas[0], x0, ref)
    base_rows = np.repeat([0, base.rho_levels], len(insts))
    out = solve_batch(datas[0], tables_of(datas), base_rows, c, prob.u_min, prob.u_max, lo_x, hi_x,
                      np.zeros((b, H, nu)), np.zeros((b, H, nu)), np.zeros((b, H, nx)),
                      np.zeros(b, dtype=int), np.zeros(b, dtype=bool))
    iterated = 0
    for k in range(b):
        ref_solver = AdmmReference(datas[k // len(insts)])
        res = ref_solver.solve(x0[k] + prob.x_trim, ref[k] + prob.x_trim)
        assert out.status[k] == res.status and out.iterations[k] == res.iterations
        assert out.level[k] == ref_solver.level
        assert np.abs(np.clip(out.x[k], prob.u_min, prob.u_max) + prob.u_trim - res.U).max() < 1e-10
        iterated += res.iterations
    assert iterated > 2 * base.adapt_interval        # long enough that rho adaptation took part


def test_soft_state_bounds_keep_an_infeasible_state_solvable(prob):
    """A state far outside its bounds: the hard QP is infeasible, the soft one still solves."""
    ref = AdmmReference(build_admm_data(prob, SETTINGS))
    x0 = prob.x_trim + 2.0 * prob.x_max            # every state at twice its bound
    res = ref.solve(x0, np.tile(prob.x_trim, (prob.horizon, 1)))
    assert res.status in (SOLVED, 1)
    lo, hi = prob.u_min + prob.u_trim, prob.u_max + prob.u_trim
    assert np.all(res.U >= lo) and np.all(res.U <= hi) and np.all(np.isfinite(res.U))


def test_warm_start_saves_iterations_in_closed_loop(prob):
    """Along a closed loop from a disturbed state, warm starts (shifted previous solution) need
    fewer iterations in total than cold starts of the same QPs."""
    s = replace(SETTINGS, unconstrained_shortcut=False)
    warm_ref, cold_ref = AdmmReference(build_admm_data(prob, s)), AdmmReference(build_admm_data(prob, s))
    x = 0.4 * prob.x_max
    target = np.tile(prob.x_trim, (prob.horizon, 1))
    warm_total = cold_total = 0
    for _ in range(8):
        res = warm_ref.solve(x + prob.x_trim, target)
        cold_ref.reset()
        cold = cold_ref.solve(x + prob.x_trim, target)
        warm_total += res.iterations
        cold_total += cold.iterations
        x = prob.A @ x + prob.B @ (res.u - prob.u_trim)
    assert warm_total < 0.8 * cold_total
