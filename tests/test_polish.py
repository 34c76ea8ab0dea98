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


def _random_classes(prob, nb, rng):
    """Random input classes (some stages with a free tail to the horizon's end) and state-row
    classes (a few active / violated rows), with multipliers and shifted state bounds."""
    H, nu, nx = prob.horizon, prob.nu, prob.nx
    iu = rng.choice(np.array([-1, 0, 0, 0, 1], dtype=np.int8), size=(nb, H, nu))
    ix = rng.choice(np.array([-2, -1, 0, 0, 0, 0, 0, 0, 0, 0, 1, 2], dtype=np.int8), size=(nb, H, nx))
    for b in range(0, nb, 2):              # every other sample: free from a random stage on
        m = int(rng.integers(1, H - 1))
        iu[b, m:] = 0
        ix[b, m:] = np.where(np.abs(ix[b, m:]) == 1, 0, ix[b, m:])
    lam = rng.normal(size=(nb, H, nx)) * 10.0
    c = rng.normal(size=(nb, H, nx)) * 1e3
    lo_x = prob.x_min + 0.01 * rng.normal(size=(nb, H, nx))
    hi_x = prob.x_max + 0.01 * rng.normal(size=(nb, H, nx))
    lo_u, hi_u = np.broadcast_to(prob.u_min, (nb, H, nu)), np.broadcast_to(prob.u_max, (nb, H, nu))
    return iu, ix, lam, c, lo_u, hi_u, lo_x, hi_x


def _kkt_oracle(prob, W, R, ct, Wd, iu_b, lo_u, hi_u):
    """The equality-constrained LQ problem of one sample solved densely in long double: minimise
    1/2 U'RU + 1/2 X'(W + diag Wd)X + ct'X, X = Gamma U, the fixed inputs at their bounds, by
    Gaussian elimination with partial pivoting on the free block.  (U, cond(H_FF))."""
    L = np.longdouble
    H, nu, nx = prob.horizon, prob.nu, prob.nx
    A, B = prob.A.astype(L), prob.B.astype(L)
    G = np.zeros((H * nx, H * nu), dtype=L)
    for k in range(H):
        M = B.copy()
        for j in range(k, -1, -1):
            G[k * nx:(k + 1) * nx, j * nu:(j + 1) * nu] = M
            M = A @ M
    Wb = np.zeros((H * nx, H * nx), dtype=L)
    for k in range(H):
        Wb[k * nx:(k + 1) * nx, k * nx:(k + 1) * nx] = W[k].astype(L) + np.diag(Wd[k]).astype(L)
    Hm = np.kron(np.eye(H), R).astype(L) + G.T @ Wb @ G
    g = G.T @ ct.ravel().astype(L)
    cls = iu_b.ravel()
    fixed = cls != 0
    b = np.where(cls > 0, hi_u.ravel(), np.where(cls < 0, lo_u.ravel(), 0.0)).astype(L)
    F = ~fixed
    Hff = Hm[np.ix_(F, F)]
    n = Hff.shape[0]
    aug = np.concatenate([Hff, (-(g[F] + Hm[np.ix_(F, fixed)] @ b[fixed]))[:, None]], axis=1)
    for i in range(n):
        piv = i + int(np.argmax(np.abs(aug[i:, i])))
        aug[[i, piv]] = aug[[piv, i]]
        aug[i + 1:] -= np.outer(aug[i + 1:, i] / aug[i, i], aug[i])
    x = np.zeros(n, dtype=L)
    for i in range(n - 1, -1, -1):
        x[i] = (aug[i, n] - aug[i, i + 1:n] @ x[i + 1:]) / aug[i, i]
    U = b.copy()
    U[F] = x
    return U.astype(float).reshape(H, nu), float(np.linalg.cond(Hff.astype(float)))


@pytest.mark.parametrize("with_tail", [False, True])
def test_equality_solve_is_the_constrained_lq_optimum(solver, with_tail):
    """The polish's online Riccati factorisation (standard form over each stage's free inputs;
    with the free tail, those stages from the exact factor, as the C) against the same
    equality-constrained problem solved densely in long double, on random classes: forward error
    within cond(H_FF) * eps * |U| (what a backward-stable solve promises; measured 20-80x below).
    A wrong Schur complement, a fixed input not eliminated, or a wrong V_tail breaks this by orders."""
    from codegen.admm_batch import stage_weights
    from codegen.polish import equality_solve
    g, _ = solver
    data = build_admm_data(g.data.prob, g.data.settings)
    prob, s = data.prob, g.data.settings
    W, R = stage_weights(data), data.input2
    rng = np.random.default_rng(5)
    nb = 12
    iu, ix, lam, c, lo_u, hi_u, lo_x, hi_x = _random_classes(prob, nb, rng)
    tail = data.exact if with_tail else None
    U, X = equality_solve(prob.A, prob.B, W, R, c, iu, ix, lam, lo_u, hi_u, lo_x, hi_x, s.soft_weight,
                          s.polish.rho, tail)
    act = np.abs(ix) == 1
    b_x = np.where(ix > 0, hi_x, lo_x)
    ct = c + np.where(ix == 2, s.soft_weight, 0.0) - np.where(ix == -2, s.soft_weight, 0.0) \
        + np.where(act, lam - s.polish.rho * b_x, 0.0)
    Wd = np.where(act, s.polish.rho, 0.0)
    eps = np.finfo(float).eps
    for b in range(nb):
        exact, kappa = _kkt_oracle(prob, W, R, ct[b], Wd[b], iu[b], lo_u[b], hi_u[b])
        assert np.abs(U[b] - exact).max() <= kappa * eps * np.abs(exact).max()
        Xe = np.zeros(prob.nx)
        for k in range(prob.horizon):            # X = Gamma U by the model
            Xe = prob.A @ Xe + prob.B @ U[b, k]
            assert np.abs(X[b, k] - Xe).max() <= 1e-12 * max(1.0, np.abs(Xe).max())
    free_tail_stages = sum(int(np.all(iu[b, -2:] == 0) and not act[b, -2:].any()) for b in range(nb))
    assert free_tail_stages >= nb // 2          # the tail path is exercised


def test_restarted_resolve_gives_the_bits_of_a_full_one(plain, tmp_path):
    """A polish re-solve restarts the backward recursion at the highest stage whose classes or
    multipliers changed; the stages above keep what they computed.  Oracle: the same generated
    solver with the restart disabled (every pass from the last stage), on a warm-started sawing
    flight: every command and input sequence bit for bit.  The twin (which matches the C
    iteration for iteration) shows restarts below the last stage did happen."""
    import inspect
    import codegen.polish as cp
    from firmware_sim.bench.sequence import fly
    g = generate(plain, tmp_path / "mpc")
    full = tmp_path / "full"
    full.mkdir()
    for f in g.out_dir.iterdir():
        text = f.read_text()
        if f.name.endswith("_solver.c"):
            line = "int top = ws.p_fresh ? H - 1 : -1, k, i;"
            assert text.count(line) == 1
            text = text.replace(line, "int top = H - 1, k, i;\n    (void)ws.p_fresh;")
        (full / f.name).write_text(text)
    prob = g.data.prob
    restarted = CompiledSolver(g.out_dir)
    seq = fly(restarted, prob, plain.robot, "sawing", 150, {}, {})
    restarted.reset()
    every = CompiledSolver(full)
    every.reset()
    ref = AdmmReference(build_admm_data(prob, g.data.settings))
    seen = []
    orig = cp.equality_solve

    def recording(*a, **k):
        seen.append((a[5].copy(), a[6].copy(), a[7].copy()))
        return orig(*a, **k)
    cp.equality_solve = recording
    restarts = 0
    try:
        for k in range(seq.steps):
            u1, i1 = restarted.solve(seq.x0[k], seq.ref[k])
            u2, i2 = every.solve(seq.x0[k], seq.ref[k])
            assert (i1.status, i1.iterations) == (i2.status, i2.iterations)
            assert np.array_equal(u1, u2)
            assert np.array_equal(restarted.input_sequence(), every.input_sequence())
            seen.clear()
            ref.solve(seq.x0[k], seq.ref[k])
            for (u_a, x_a, l_a), (u_b, x_b, l_b) in zip(seen, seen[1:]):
                if u_a.shape != u_b.shape:
                    continue
                changed = (u_a != u_b).any(axis=2) | (x_a != x_b).any(axis=2) | (l_a != l_b).any(axis=2)
                restarts += int(not changed[0, -1])
    finally:
        cp.equality_solve = orig
    assert "equality_solve" in inspect.getsource(cp.polish)
    assert restarts >= 20
