"""The robot's physics (paper eqs 1–7), hover trim, linearisation and ZOH discretisation.

This module is the one source of truth for the dynamics: the Python plant in
``firmware_sim`` integrates :func:`rigid_body_derivative`, the controller model is
:func:`linearise_hover` of :func:`attitude_derivative`.

Frames: body x forward (the saw arm), z along the lift rotors' thrust; Euler angles
η = (φ, θ, ψ) in ZYX order, R = Rz(ψ) Ry(θ) Rx(φ) maps body to world; world z is up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from .robot import RobotParams

NUM_ROTORS = 6
# Spin direction of each rotor: the sign of its reaction torque (eq 6: τz = −M1+M2−M3+M4,
# τx = M5 − M6).  Used for the reaction torques and the rotor gyroscopic term.
SPIN = np.array([-1.0, 1.0, -1.0, 1.0, 1.0, -1.0])
ATTITUDE_STATES = ("roll", "pitch", "yaw", "roll_rate", "pitch_rate", "yaw_rate")
INPUT_NAMES = ("f1", "f2", "f3", "f4", "f5", "f6")


def rotor_torque_map(p: RobotParams) -> np.ndarray:
    """3×6 matrix T with τ = T f (eq 6, reaction torques Mi = km/kf · fi from eq 5)."""
    h = p.arm_length / 2.0
    c = p.km / p.kf
    return np.array([
        [h, h, -h, -h, c, -c],
        [h, -h, -h, h, p.booster_arm, p.booster_arm],
        [-c, c, -c, c, 0.0, 0.0],
    ])


def body_force(p: RobotParams, forces: np.ndarray) -> np.ndarray:
    """Total rotor force in the body frame: lift rotors along z, boosters along x (eq 2)."""
    return np.array([forces[4] + forces[5], 0.0, forces[0] + forces[1] + forces[2] + forces[3]])


def rotor_speeds(p: RobotParams, forces: np.ndarray) -> np.ndarray:
    """Signed rotor speeds ω_i (rad/s) from f_i = kf ω_i² (a booster's sign follows its force)."""
    return np.sign(forces) * np.sqrt(np.abs(forces) / p.kf)


def gyro_torque(p: RobotParams, omega: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Rotor gyroscopic torque −JP ω × h, h = Σ spin_i ω_i a_i (a_i the rotor's axis)."""
    w = SPIN * rotor_speeds(p, forces)
    h = np.array([w[4] + w[5], 0.0, w[0] + w[1] + w[2] + w[3]])
    return -p.rotor_inertia * np.cross(omega, h)


def rotation(eta: np.ndarray) -> np.ndarray:
    """Body-to-world rotation for ZYX Euler angles."""
    phi, theta, psi = eta
    cf, sf, ct, st, cp, sp = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta), np.cos(psi), np.sin(psi)
    return np.array([
        [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
        [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
        [-st, ct * sf, ct * cf],
    ])


def euler_rate_matrix(eta: np.ndarray) -> np.ndarray:
    """W(η) with body rates ω = W(η) η̇ (eq 4)."""
    phi, theta, _ = eta
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]])


def euler_rates(eta: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """η̇ = W(η)⁻¹ ω, eq (4) inverted."""
    return np.linalg.solve(euler_rate_matrix(eta), omega)


def _euler_rate_matrix_dot(eta: np.ndarray, eta_dot: np.ndarray) -> np.ndarray:
    phi, theta, _ = eta
    dphi, dtheta, _ = eta_dot
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    return np.array([
        [0.0, 0.0, -ct * dtheta],
        [0.0, -sf * dphi, cf * ct * dphi - sf * st * dtheta],
        [0.0, -cf * dphi, -sf * ct * dphi - cf * st * dtheta],
    ])


def angular_acceleration(p: RobotParams, omega: np.ndarray, forces: np.ndarray,
                         ext_torque: np.ndarray, inertia: np.ndarray | None = None) -> np.ndarray:
    """ω̇ from J ω̇ = τ − ω × Jω + τ_gyro + τ_ext (eqs 3, 6)."""
    J = np.asarray(p.inertia if inertia is None else inertia, dtype=float)
    tau = rotor_torque_map(p) @ forces + gyro_torque(p, omega, forces) + ext_torque
    return (tau - np.cross(omega, J * omega)) / J


def rigid_body_derivative(p: RobotParams, state: np.ndarray, forces: np.ndarray,
                          ext_torque: np.ndarray | None = None, ext_force_body: np.ndarray | None = None,
                          inertia: np.ndarray | None = None, mass: float | None = None) -> np.ndarray:
    """Full 12-state nonlinear dynamics d/dt [position, velocity, η, ω] (eqs 1–7).

    ``inertia`` and ``mass`` override the robot's (a plant that differs from the model);
    ``ext_torque`` (body frame, N m) and ``ext_force_body`` (body frame, N) are disturbances.
    """
    ext_torque = np.zeros(3) if ext_torque is None else ext_torque
    ext_force_body = np.zeros(3) if ext_force_body is None else ext_force_body
    m = p.mass if mass is None else mass
    vel, eta, omega = state[3:6], state[6:9], state[9:12]
    R = rotation(eta)
    drag = 0.5 * p.air_density * p.drag_coefficient * p.drag_area * np.linalg.norm(vel) * vel
    acc = (R @ (body_force(p, forces) + ext_force_body) - drag) / m - np.array([0.0, 0.0, p.gravity])
    return np.concatenate([vel, acc, euler_rates(eta, omega),
                           angular_acceleration(p, omega, forces, ext_torque, inertia)])


def attitude_derivative(p: RobotParams, x: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Nonlinear attitude dynamics in the MPC's state x = [η, η̇]: d/dt x = [η̇, η̈].

    η̈ = W⁻¹ (ω̇ − Ẇ η̇) with ω = W η̇ — eq (4) differentiated, eq (3) for ω̇.
    """
    eta, eta_dot = x[:3], x[3:]
    W = euler_rate_matrix(eta)
    omega = W @ eta_dot
    omega_dot = angular_acceleration(p, omega, forces, np.zeros(3))
    eta_ddot = np.linalg.solve(W, omega_dot - _euler_rate_matrix_dot(eta, eta_dot) @ eta_dot)
    return np.concatenate([eta_dot, eta_ddot])


def hover_trim(p: RobotParams) -> np.ndarray:
    """Rotor forces at hover: f1..f4 = m g / 4, boosters 0 (level, at rest)."""
    return np.array([p.hover_lift] * 4 + [0.0, 0.0])


@dataclass(frozen=True)
class LinearModel:
    """Continuous linear model ẋ = A x + B u in deviation variables about a trim."""
    A: np.ndarray
    B: np.ndarray
    x_trim: np.ndarray
    u_trim: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]


def linearise_hover(p: RobotParams) -> LinearModel:
    """Analytic Jacobians of :func:`attitude_derivative` at hover (η = 0, η̇ = 0, f = trim).

    At hover W = I, Ẇ η̇ is quadratic in η̇, ω × Jω is quadratic in ω, and the gyro term
    vanishes because the lift rotors' momenta cancel (equal speeds, opposite spins) and the
    boosters are idle; what remains is η̈ = J⁻¹ T (f − f_trim).  The tests check this against
    central finite differences of the nonlinear model.
    """
    J = np.asarray(p.inertia)
    A = np.zeros((6, 6))
    A[:3, 3:] = np.eye(3)
    B = np.zeros((6, NUM_ROTORS))
    B[3:, :] = rotor_torque_map(p) / J[:, None]
    return LinearModel(A=A, B=B, x_trim=np.zeros(6), u_trim=hover_trim(p),
                       state_names=ATTITUDE_STATES, input_names=INPUT_NAMES)


def discretise_zoh(A: np.ndarray, B: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation via the exponential of the augmented matrix."""
    nx, nu = B.shape
    aug = np.zeros((nx + nu, nx + nu))
    aug[:nx, :nx] = A
    aug[:nx, nx:] = B
    E = expm(aug * ts)
    return E[:nx, :nx], E[:nx, nx:]
