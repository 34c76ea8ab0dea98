"""The condensed QP (eqs 15–25) against the sparse formulation and direct simulation."""
import numpy as np
import osqp

from codegen.condense import prediction_matrices, sparse_qp
from codegen.tune import sample_instances
from firmware_sim.sil.loop import OsqpOracle, _quiet_stdout


def test_prediction_matches_simulation(prob, rng):
    Phi, Gamma = prediction_matrices(prob)
    x0 = rng.normal(size=prob.nx)
    U = rng.normal(size=(prob.horizon, prob.nu))
    x, X = x0, []
    for k in range(prob.horizon):
        x = prob.A @ x + prob.B @ U[k]
        X.append(x)
    assert np.allclose(Phi @ x0 + Gamma @ U.ravel(), np.concatenate(X), atol=1e-12)
    # block lower triangular: the block above the diagonal is zero
    assert np.all(Gamma[:prob.nx, prob.nu:] == 0)


def test_dare_terminal_weight_solves_riccati(prob):
    A, B, Q, R, S = prob.A, prob.B, prob.Q, prob.R, prob.QN
    rhs = A.T @ S @ A - A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A) + Q
    assert np.abs(rhs - S).max() < 1e-7 * np.abs(S).max()


def test_condensed_equals_sparse_qp(qp, prob):
    """Same optimal U from the condensed QP and from states-as-variables with equalities."""
    oracle = OsqpOracle(qp, eps=1e-10)
    active = 0
    for inst in sample_instances(prob, 6, seed=7):
        U_c, status, y = oracle.solve(inst.x0, inst.ref)
        assert status == "solved"
        active += np.abs(y).max() > 1e-6
        P, q, A, l, u = sparse_qp(prob, inst.x0, inst.ref)
        m = osqp.OSQP()
        with _quiet_stdout():
            m.setup(P, q, A, l, u, eps_abs=1e-10, eps_rel=1e-10, polishing=True, max_iter=400000, verbose=False,
                    polish_refine_iter=20)
            res = m.solve(raise_error=False)
        assert res.info.status == "solved"
        U_s = res.x[:prob.n].reshape(prob.horizon, prob.nu)
        # P's smallest eigenvalue is 2N = 0.02: the objective pins U to ~1e-5 N at this accuracy,
        # and the objectives agree to 1e-10 relative.
        assert np.abs(U_c - U_s).max() < 1e-4
        qv = qp.vectors(inst.x0, inst.ref)[0]
        f = lambda U: 0.5 * U.ravel() @ qp.P @ U.ravel() + qv @ U.ravel()  # noqa: E731
        assert abs(f(U_c) - f(U_s)) <= 1e-10 * abs(f(U_c))
    assert active >= 3  # the comparison covers constrained optima
