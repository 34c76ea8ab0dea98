"""The polish (codegen/polish.py, templates/mpc_polish.c.j2): `solved` only after a KKT check of an
exact solve on the guessed active set.  Oracle: OSQP at eps 1e-12 with its own polishing, on the
hard condensed QP."""
from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp

from codegen.admm import AdmmReference, build_admm_data
from codegen.condense import condense
from codegen.polish import polish
from codegen.polish import polish_settings
from codegen.render import generate
from codegen.tune import sample_instances
from firmware_sim.sil.build import CompiledSolver


def _osqp_exact(qp, q, l, u):
    m = osqp.OSQP()
    m.setup(sp.csc_matrix(qp.P), q, sp.csc_matrix(qp.C), l, u, eps_abs=1e-12, eps_rel=1e-12,
            max_iter=200000, polishing=True, verbose=False)
    r = m.solve()
    return (r.x, r.y) if r.info.status == "solved" else None


@pytest.fixture(scope="module")
def plain(config):
    return config.replace("estimator", enabled=False, feedforward=False, max_delay_steps="nominal")


@pytest.fixture(scope="module")
def solver(plain, tmp_path_factory):
    g = generate(plain, tmp_path_factory.mktemp("pol") / "mpc")
    return g, CompiledSolver(g.out_dir)


@pytest.mark.parametrize("state_range", [0.5, 1.0])
def test_solved_means_the_exact_optimum(solver, state_range):
    """Every `solved` answer of the generated double solver is the hard QP's optimum to 1e-6 N
    (the check's tolerances are 1e-9 of the bound ranges); over the full state bounds, where the
    multipliers reach 1e7 near the edge of feasibility, to 1e-5 N (measured 1.2e-6)."""
    g, c = solver
    prob = g.data.prob
    qp = condense(prob)
    checked = 0
    for inst in sample_instances(prob, 25, 7, state_range=state_range):
        c.reset()
        _, info = c.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
        exact = _osqp_exact(qp, *qp.vectors(inst.x0, inst.ref))
        if info.status_name != "solved" or exact is None:
            continue
        U = c.input_sequence().ravel() - np.tile(prob.u_trim, prob.horizon)
        assert np.abs(U - exact[0]).max() < (1e-6 if state_range <= 0.5 else 1e-5)
        checked += 1
    assert checked >= 15


def _pieces(data, inst):
    p = data.prob
    H = p.horizon
    W = np.array([data.stage2] * (H - 1) + [data.terminal2])
    free = np.empty((H, p.nx))
    x = inst.x0
    for k in range(H):
        x = p.A @ x
        free[k] = x
    c = np.einsum("kij,kj->ki", W, free - inst.ref)
    return W, c, np.tile(p.u_min, (H, 1)), np.tile(p.u_max, (H, 1)), p.x_min - free, p.x_max - free


def test_check_accepts_the_right_active_set_and_refuses_a_wrong_one(solver):
    """From OSQP's exact (z, y) the polish accepts at once and returns OSQP's answer and multipliers;
    from the unconstrained classes (every row free) with one pass it must refuse: that answer
    violates the bounds, which the check sees."""
    g, _ = solver
    data = build_admm_data(g.data.prob, g.data.settings)
    prob, s = data.prob, g.data.settings
    qp = condense(prob)
    one = s.polish.__class__(**{**s.polish.__dict__, "passes": 1})
    tried = 0
    for inst in sample_instances(prob, 40, 11):
        q, l, u = qp.vectors(inst.x0, inst.ref)
        exact = _osqp_exact(qp, q, l, u)
        if exact is None or np.all(np.abs(exact[1]) < 1e-9):
            continue
        W, c, lo_u, hi_u, lo_x, hi_x = _pieces(data, inst)
        H, nu, nx = prob.horizon, prob.nu, prob.nx
        Ux, y = exact
        z = np.clip(qp.C @ Ux, l, u)
        b1 = lambda a: a[None]   # noqa: E731 -- a batch of one
        args = (prob.A, prob.B, W, data.input2, b1(c), b1(lo_u), b1(hi_u), b1(lo_x), b1(hi_x), s.soft_weight)
        good = polish(*args, b1(z[:prob.n].reshape(H, nu)), b1(z[prob.n:].reshape(H, nx)),
                      b1(y[:prob.n].reshape(H, nu)), b1(y[prob.n:].reshape(H, nx)), one, float(np.abs(q).max()))
        assert good.ok[0]
        assert np.abs(good.U[0].ravel() - Ux).max() < 1e-6
        scale = max(1.0, np.abs(y).max())
        assert np.abs(np.concatenate([good.y_u[0].ravel(), good.y_x[0].ravel()]) - y).max() < 1e-6 * scale
        zero_u, zero_x = np.zeros((1, H, nu)), np.zeros((1, H, nx))
        bad = polish(*args, zero_u, zero_x, zero_u, zero_x, one, float(np.abs(q).max()))
        assert not bad.ok[0] and bad.prim[0] > one.tol_u
        tried += 1
        if tried == 5:
            break
    assert tried == 5


def test_warm_polish_solves_repeated_active_sets_without_iterating(solver):
    """Re-solving the same constrained QP from the previous answer: the warm start's active set is
    right, so the polish accepts before any ADMM iteration (the constrained steps' fast path)."""
    g, c = solver
    prob = g.data.prob
    ref = AdmmReference(build_admm_data(prob, g.data.settings))
    inst = next(i for i in sample_instances(prob, 40, 3)
                if ref.solve(i.x0 + prob.x_trim, i.ref + prob.x_trim).iterations > 0)
    c.reset()
    first = c.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)[1]
    # the shifted warm start of a constant reference: solve the QP one step later along its own plan
    x1 = prob.A @ inst.x0 + prob.B @ (c.input_sequence()[0] - prob.u_trim)
    second = c.solve(x1 + prob.x_trim, inst.ref + prob.x_trim)[1]
    assert first.status_name == "solved" and second.status_name == "solved"
    assert second.iterations < first.iterations


def test_float32_solved_answers_within_the_bar(plain, tmp_path):
    """The float32 solver polishes too, with ρ_p and tolerances at what float32 resolves: every
    `solved` answer is the hard QP's optimum within 5e-3 N (half the 1e-2 N bar; measured 3.4e-3 N
    over 200 samples, where eq (33) alone let 4.8e-2 N through), on samples with active state rows
    (the augmented-Lagrangian path) and without."""
    from codegen.render import GenerateOptions
    g = generate(plain, tmp_path / "mpc", GenerateOptions(float_type="float"))
    c = CompiledSolver(g.out_dir)
    prob = g.data.prob
    qp = condense(prob)
    assert g.data.settings.polish is not None
    assert g.data.settings.polish.rho < np.abs(2.0 * prob.QN).max()       # at the weights' scale
    solved, state_active = 0, 0
    for inst in sample_instances(prob, 40, 33):
        c.reset()
        _, info = c.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
        exact = _osqp_exact(qp, *qp.vectors(inst.x0, inst.ref))
        assert exact is not None
        if info.status_name != "solved":
            continue
        U = c.input_sequence().ravel() - np.tile(prob.u_trim, prob.horizon)
        assert np.abs(U - exact[0]).max() <= 5e-3
        solved += 1
        state_active += bool(np.abs(exact[1][prob.n:]).max() > 1e-6)
    assert solved >= 38 and state_active >= 2
