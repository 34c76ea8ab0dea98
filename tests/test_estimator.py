"""Offset-free groundwork (issue 11): disturbance model, Kalman gain, targets, QP vectors.

Oracles: a Riccati difference iteration for the DARE gain, scipy's lsq_linear for the bounded
least squares, the sparse (states as variables) MPC with the disturbance in its dynamics solved by
OSQP for the condensed vectors, and the linear plant itself for offset-freeness and delay."""
from __future__ import annotations

import numpy as np
import osqp
import pytest
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from codegen.condense import condense, problem_from_config
from codegen.estimator import (EstimatorSettings, OffsetFreeTwin, box_least_squares, target_ls, disturbance_free_response,
                               input_target, input_targets, kalman_gain, offset_free_vectors,
                               robot_offset_free_data)
from codegen.osqp_quiet import quiet_stdout
from codegen.robot import load_robot


@pytest.fixture(scope="module")
def setup():
    config = load_robot(None)
    prob = problem_from_config(config)
    qp = condense(prob)
    data = robot_offset_free_data(config, prob, EstimatorSettings(enabled=True, feedforward=True))
    return config, prob, qp, data


def test_rotor_inputs_enter_exactly_like_a_torque_disturbance(setup):
    _, prob, _, data = setup
    assert np.abs(data.Ed @ data.T - prob.B).max() <= 1e-12 * np.abs(prob.B).max()


def test_kalman_gain_matches_the_riccati_difference_iteration(setup):
    _, _, _, data = setup
    rng = np.random.default_rng(4)
    n, m = data.Aa.shape[0], data.nx
    Ca = np.hstack([np.eye(m), np.zeros((m, n - m))])
    W = np.diag(rng.uniform(1e-4, 1e-2, n))
    V = np.diag(rng.uniform(1e-4, 1e-2, m))
    L, P = kalman_gain(data.Aa, Ca, W, V)
    Pi = np.eye(n)
    for _ in range(200000):               # the a-priori covariance recursion, to its fixed point
        S = Ca @ Pi @ Ca.T + V
        Pn = data.Aa @ (Pi - Pi @ Ca.T @ np.linalg.solve(S, Ca @ Pi)) @ data.Aa.T + W
        if np.abs(Pn - Pi).max() <= 1e-15 * np.abs(Pi).max():
            Pi = Pn
            break
        Pi = Pn
    L_iter = Pi @ Ca.T @ np.linalg.inv(Ca @ Pi @ Ca.T + V)
    assert np.abs(P - Pi).max() <= 1e-8 * np.abs(Pi).max()
    assert np.abs(L - L_iter).max() <= 1e-8 * np.abs(L_iter).max()
    # the a-priori error evolves with Aa (I − L Ca): strictly stable
    assert max(abs(np.linalg.eigvals(data.Aa @ (np.eye(n) - L @ Ca)))) < 1.0 - 1e-6


def test_box_least_squares_matches_lsq_linear():
    """Both working-set forms (range form with >= nd free inputs, normal equations below) against
    scipy's BVLS on the stacked least squares [W^½ T; √ε I] u ≈ [W^½ τ; 0], torque rows scaled
    over four decades as a rotor torque map's are (yaw from rotor drag)."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        n, nd = 6, 3
        T = rng.standard_normal((nd, n)) * np.array([1.0, 0.3, 1e-2])[:, None] * rng.uniform(0.1, 10)
        G = rng.standard_normal((nd, nd))
        W = G @ G.T + 0.1 * np.eye(nd)
        ls = target_ls(T, W, reg=1e-5)
        tau = rng.standard_normal(nd) * np.abs(T).sum(axis=1) * 30
        lo, hi = -rng.uniform(0, 40, n), rng.uniform(0, 40, n)
        Wh = np.linalg.cholesky(W).T
        A = np.vstack([Wh @ T, np.sqrt(ls.eps) * np.eye(n)])
        b = np.concatenate([Wh @ tau, np.zeros(n)])
        ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls", tol=1e-15).x
        u = box_least_squares(ls, tau, lo, hi)
        assert np.all(u >= lo) and np.all(u <= hi)
        assert np.abs(u - ref).max() <= 1e-7 * (1 + np.abs(ref).max())


def test_input_target_exact_inside_the_authority_closest_outside(setup):
    _, prob, _, data = setup
    tau = np.array([3.0, -10.0, 0.8])                  # inside: the least-N-norm exact solution
    u = input_target(data, tau)
    assert np.abs(data.T @ u - tau).max() <= 1e-10
    Ninv = np.linalg.inv(prob.R)
    assert np.abs(u - Ninv @ data.T.T @ np.linalg.solve(data.T @ Ninv @ data.T.T, tau)).max() <= 1e-10
    big = np.array([0.0, 0.0, 40.0])                    # 25x the yaw authority
    u = input_target(data, big)
    assert np.all(np.isfinite(u)) and np.all(u >= prob.u_min - 1e-12) and np.all(u <= prob.u_max + 1e-12)
    # closest achievable: lsq_linear on the same metric as the oracle
    Rw = np.linalg.cholesky(data.torque_weight).T
    ref = lsq_linear(Rw @ data.T, Rw @ big, bounds=(prob.u_min, prob.u_max), method="bvls", tol=1e-14).x
    assert abs((Rw @ (data.T @ u - big)) @ (Rw @ (data.T @ u - big))
               - (Rw @ (data.T @ ref - big)) @ (Rw @ (data.T @ ref - big))) <= 1e-6 * (Rw @ big) @ (Rw @ big)


def _sparse_solution(prob, x0, ref, u_target, d, Ed):
    """The MPC with states as variables and x⁺ = Ax + Bu + Ed d as equalities, by OSQP."""
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    Qs = [prob.Q] * (H - 1) + [prob.QN]
    P = sp.block_diag([2 * prob.R] * H + [2 * q for q in Qs], format="csc")
    q = np.concatenate([-2 * prob.R @ ut for ut in u_target] + [-2 * Qs[k] @ ref[k] for k in range(H)])
    Bu = sp.kron(sp.eye(H), prob.B)
    Ax = sp.eye(nx * H) - sp.kron(sp.eye(H, k=-1), prob.A)
    beq = np.concatenate([prob.A @ x0 + Ed @ d] + [Ed @ d] * (H - 1))
    A = sp.vstack([sp.hstack([-Bu, Ax]), sp.eye(nu * H + nx * H)], format="csc")
    lo = np.concatenate([beq, np.tile(prob.u_min, H), np.tile(prob.x_min, H)])
    hi = np.concatenate([beq, np.tile(prob.u_max, H), np.tile(prob.x_max, H)])
    s = osqp.OSQP()
    with quiet_stdout():
        s.setup(P, q, A, lo, hi, eps_abs=1e-11, eps_rel=1e-11, polishing=True, max_iter=400000, verbose=False)
        res = s.solve()
    return res.x[:nu * H].reshape(H, nu)


def test_offset_free_vectors_match_the_sparse_formulation(setup):
    _, prob, qp, data = setup
    rng = np.random.default_rng(11)
    for _ in range(3):
        x0 = rng.uniform(0.3, 0.6) * prob.x_max * rng.uniform(-1, 1, prob.nx)
        ref = np.tile(0.2 * prob.x_max * rng.uniform(-1, 1, prob.nx), (prob.horizon, 1))
        d = rng.uniform(-1, 1, 3) * np.array([5.0, 20.0, 0.5])
        ut = input_targets(data, ref, d)
        q, l, u = offset_free_vectors(qp, x0, ref, ut, disturbance_free_response(qp, data.Ed, d))
        s = osqp.OSQP()
        with quiet_stdout():
            s.setup(sp.csc_matrix(np.triu(qp.P)), q, sp.csc_matrix(qp.C), l, u, eps_abs=1e-11, eps_rel=1e-11,
                    polishing=True, max_iter=400000, verbose=False)
            U = s.solve().x.reshape(prob.horizon, prob.nu)
        assert np.abs(U - _sparse_solution(prob, x0, ref, ut, d, data.Ed)).max() <= 1e-5


def _unconstrained(qp):
    Pinv = np.linalg.inv(qp.P)

    def solve(x0, ref, ut, dfree):
        q, _, _ = offset_free_vectors(qp, x0, ref, ut, dfree)
        return (-Pinv @ q).reshape(qp.prob.horizon, qp.prob.nu)
    return solve


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_constant_disturbance_leaves_no_steady_state_error_on_the_linear_plant(setup, delay):
    """The linear model as plant, measured `delay` steps late (= the nominal delay), a constant
    torque within the rotors' authority: the attitude converges to the reference and d̂ to d."""
    config, prob, qp, _ = setup
    data = robot_offset_free_data(config, prob, EstimatorSettings(enabled=True, feedforward=True, delay_steps=delay))
    twin = OffsetFreeTwin(data, qp, _unconstrained(qp))
    d_true = np.array([2.0, -12.0, 0.4])
    ref = np.tile(np.deg2rad([2.0, -3.0, 1.0, 0, 0, 0]), (prob.horizon, 1))
    x = np.zeros(prob.nx)
    history = []
    for _ in range(3000):                # 30 s: the yaw axis (1.5 N m of authority) is the slow one
        history.append(x.copy())
        u = twin.step(history[max(0, len(history) - 1 - delay)], ref) - prob.u_trim
        x = prob.A @ x + prob.B @ u + data.Ed @ d_true
    assert np.abs(x - ref[0]).max() <= 1e-7
    assert np.abs(twin.disturbance - d_true).max() <= 1e-5 * np.abs(d_true).max()


def test_disturbance_beyond_the_authority_stays_finite_and_in_bounds(setup):
    config, prob, qp, data = setup
    twin = OffsetFreeTwin(data, qp, _unconstrained(qp))
    x = np.zeros(prob.nx)
    ref = np.zeros((prob.horizon, prob.nx))
    for _ in range(300):
        u = twin.step(x, ref) - prob.u_trim
        assert np.all(np.isfinite(u)) and np.all(u >= prob.u_min - 1e-12) and np.all(u <= prob.u_max + 1e-12)
        x = np.clip(prob.A @ x + prob.B @ u + data.Ed @ np.array([0.0, 0.0, 30.0]), -3.0, 3.0)
    assert np.all(np.abs(twin.disturbance) <= data.d_limit)


def test_switch_margin_is_two_standard_deviations_of_the_noise_score():
    """The innovation score under the right delay: an exponentially weighted mean of νᵀS⁻¹ν with
    ν ~ N(0, S), i.e. of χ² with nx degrees of freedom.  Oracle: its spread over a long simulated
    series of such innovations (not the closed form the margin uses)."""
    from codegen.estimator import DELAY_SWITCH_SIGMAS, switch_margin
    nx, forget = 6, float(np.exp(-0.01 / 0.5))
    rng = np.random.default_rng(11)
    chi2 = (rng.standard_normal((400000, nx)) ** 2).sum(axis=1)
    score, scores = float(nx), []
    for c in chi2:
        score = forget * score + (1.0 - forget) * c
        scores.append(score)
    scores = np.array(scores[1000:])
    assert abs(scores.mean() - nx) <= 0.02 * nx
    assert abs(DELAY_SWITCH_SIGMAS * scores.std() / switch_margin(nx, forget) - 1.0) <= 0.03


def _band_twin(config, prob, qp, lo, hi, ff=True):
    data = robot_offset_free_data(config, prob, EstimatorSettings(enabled=True, feedforward=ff, delay_steps=lo,
                                                                  max_delay_steps=hi))
    assert data.delays == tuple(range(lo, hi + 1)) and data.delay == lo
    return data, OffsetFreeTwin(data, qp, _unconstrained(qp))


@pytest.mark.parametrize("true_delay", [0, 1, 3])
def test_delay_band_identifies_the_true_delay_and_tracks_as_if_known(setup, true_delay):
    """Band [0, 3], the linear plant measured `true_delay` steps late with the campaign's sensor
    noise, a moving reference and a constant torque: <prefix>_step's observers identify the delay
    (and keep it: no later switch), and the tracking error is that of the controller generated
    for the true delay (the oracle: same noise, same plant), not the one-step timing error ṙ·Ts of
    a wrong delay."""
    config, prob, qp, _ = setup
    data, twin = _band_twin(config, prob, qp, 0, 3)
    known = OffsetFreeTwin(robot_offset_free_data(config, prob, EstimatorSettings(
        enabled=True, feedforward=True, delay_steps=true_delay)), qp, _unconstrained(qp))
    wrong = OffsetFreeTwin(robot_offset_free_data(config, prob, EstimatorSettings(
        enabled=True, feedforward=True, delay_steps=0 if true_delay else 1)), qp, _unconstrained(qp))
    d_true = np.array([0.5, -3.0, 0.2])
    steps, H = 600, prob.horizon
    t = np.arange(steps + H + 1) * prob.ts
    r = np.zeros((len(t), prob.nx))
    r[:, 1], r[:, 4] = np.deg2rad(10.0) * np.sin(2.0 * t), np.deg2rad(20.0) * np.cos(2.0 * t)
    noise = np.random.default_rng(5).normal(0.0, 1.0, (steps, prob.nx)) * np.r_[[np.deg2rad(0.1)] * 3,
                                                                                [np.deg2rad(0.5)] * 3]
    rms, chosen = {}, []
    for name, ctrl in (("band", twin), ("known", known), ("wrong", wrong)):
        x, history, err = np.zeros(prob.nx), [], []
        for k in range(steps):
            history.append(x + noise[k])
            u = ctrl.step(history[max(0, len(history) - 1 - true_delay)], r[k + 1:k + 1 + H]) - prob.u_trim
            if name == "band":
                chosen.append(ctrl.estimator.delay)
            err.append(x[1] - r[k, 1])
            x = prob.A @ x + prob.B @ u + data.Ed @ d_true
        rms[name] = float(np.sqrt(np.mean(np.square(err[100:]))))
    chosen = np.array(chosen)
    assert np.all(chosen[50:] == true_delay), np.bincount(chosen)
    assert rms["band"] <= 1.05 * rms["known"], rms
    # a wrong delay costs the timing error ṙ·Ts (RMS 20 deg/s · Ts / sqrt 2 = 0.14 deg): the band removes it
    assert rms["wrong"] >= 2.0 * rms["known"], rms


def test_delay_band_keeps_the_nominal_delay_without_evidence(setup):
    """Noise-free measurements (innovations far below the noise model) of a disturbed, moving
    flight at the nominal delay: no delay of the band gains the score lead a switch needs."""
    config, prob, qp, _ = setup
    data, twin = _band_twin(config, prob, qp, 0, 5)
    x = np.zeros(prob.nx)
    for k in range(500):
        ref = np.zeros((prob.horizon, prob.nx))
        ref[:, 1] = np.deg2rad(5.0) * np.sin(2.0 * (k + 1 + np.arange(prob.horizon)) * prob.ts)
        u = twin.step(x, ref) - prob.u_trim
        d = np.array([0.0, 15.0 + 5.0 * np.sin(2 * np.pi * 4.0 * k * prob.ts), 0.0])   # a saw's stroke
        x = prob.A @ x + prob.B @ u + data.Ed @ d
        assert twin.estimator.delay == 0, k
