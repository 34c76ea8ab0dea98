"""Physics: eq (6) torques, hover trim, linearisation vs finite differences, ZOH."""
import numpy as np
import pytest

from codegen.model import (attitude_derivative, discretise_zoh, euler_rate_matrix, euler_rates, hover_trim,
                           linearise_hover, rigid_body_derivative, rotor_torque_map)


def test_torque_map_is_eq6(config):
    p = config.robot
    f = np.array([11.0, 7.0, 5.0, 3.0, 2.0, -1.5])
    T = rotor_torque_map(p) @ f
    c = p.km / p.kf
    M = c * f
    assert T[0] == pytest.approx(p.arm_length / 2 * (f[0] + f[1] - f[2] - f[3]) + M[4] - M[5], rel=1e-14)
    assert T[1] == pytest.approx(p.arm_length / 2 * (f[0] - f[1] - f[2] + f[3]) + p.booster_arm * (f[4] + f[5]), rel=1e-14)
    assert T[2] == pytest.approx(-M[0] + M[1] - M[2] + M[3], rel=1e-14)


def test_hover_trim_is_an_equilibrium(config):
    p = config.robot
    d = rigid_body_derivative(p, np.zeros(12), hover_trim(p))
    assert np.abs(d).max() < 1e-12
    assert hover_trim(p)[0] == pytest.approx(p.mass * p.gravity / 4)


def _central_jacobian(f, x0, h):
    cols = []
    for i in range(x0.size):
        e = np.zeros_like(x0)
        e[i] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h))
    return np.array(cols).T


def test_linearisation_matches_central_differences(config):
    p = config.robot
    lin = linearise_hover(p)
    u0 = hover_trim(p)
    A_fd = _central_jacobian(lambda x: attitude_derivative(p, x, u0), np.zeros(6), 1e-6)
    B_fd = _central_jacobian(lambda u: attitude_derivative(p, np.zeros(6), u), u0, 1e-4)
    assert np.abs(A_fd - lin.A).max() < 1e-8
    assert np.abs(B_fd - lin.B).max() < 1e-9 * max(1.0, np.abs(lin.B).max())


def test_attitude_model_agrees_with_rigid_body_plant(config, rng):
    """η̈ of the MPC's state model equals d/dt of the plant's Euler rates (finite difference in time)."""
    p = config.robot
    for _ in range(5):
        state = np.zeros(12)
        state[6:9] = rng.uniform(-0.4, 0.4, 3)
        state[9:12] = rng.uniform(-1.0, 1.0, 3)
        f = hover_trim(p) + rng.uniform(-5, 5, 6)
        h = 1e-6
        def eta_dot_at(s):
            return euler_rates(s[6:9], s[9:12])
        d = rigid_body_derivative(p, state, f)
        num = (eta_dot_at(state + h * d) - eta_dot_at(state - h * d)) / (2 * h)
        x = np.concatenate([state[6:9], euler_rates(state[6:9], state[9:12])])
        model = attitude_derivative(p, x, f)
        assert np.abs(model[3:] - num).max() < 1e-6
        assert np.allclose(model[:3], x[3:])


def test_euler_rate_matrix_inverts(rng):
    eta = rng.uniform(-0.5, 0.5, 3)
    w = rng.normal(size=3)
    assert np.allclose(euler_rate_matrix(eta) @ euler_rates(eta, w), w, atol=1e-14)


def test_zoh_matches_fine_integration(config):
    lin = linearise_hover(config.robot)
    ts = 0.01
    Ad, Bd = discretise_zoh(lin.A, lin.B, ts)
    x0 = np.array([0.1, -0.2, 0.05, 0.3, -0.1, 0.2])
    u = np.array([1.0, -2.0, 0.5, 3.0, -1.0, 2.0])
    x, n = x0.copy(), 2000
    h = ts / n
    f = lambda x: lin.A @ x + lin.B @ u  # noqa: E731
    for _ in range(n):
        k1 = f(x); k2 = f(x + h / 2 * k1); k3 = f(x + h / 2 * k2); k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert np.abs(Ad @ x0 + Bd @ u - x).max() < 1e-13
