"""The nonlinear plant: RK4 over codegen.model's dynamics (one source of truth for the physics).

The plant may differ from the controller's model (inertia, mass, per-rotor thrust
coefficient, first-order rotor lag) and takes body-frame disturbance torques and forces.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from codegen.model import euler_rates, rigid_body_derivative
from codegen.robot import RobotParams

# A disturbance maps time (s) and the plant state to (torque_body N m, force_body N).
Disturbance = Callable[[float, np.ndarray], tuple[np.ndarray, np.ndarray]]


def no_disturbance(t: float, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(3), np.zeros(3)


@dataclass(frozen=True)
class PlantVariation:
    """How the real robot differs from the model (all neutral by default)."""
    inertia_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    mass_scale: float = 1.0
    thrust_scale: tuple[float, ...] = (1.0,) * 6      # each rotor's kf relative to nominal
    rotor_lag_s: float = 0.0                          # first-order lag time constant


@dataclass
class Plant:
    robot: RobotParams
    variation: PlantVariation = field(default_factory=PlantVariation)
    substeps: int = 4
    state: np.ndarray = field(default_factory=lambda: np.zeros(12))  # p, v, η, ω
    rotor_force: np.ndarray | None = None                             # actual forces (with lag)

    def __post_init__(self) -> None:
        self.inertia = np.asarray(self.robot.inertia) * np.asarray(self.variation.inertia_scale)
        self.mass = self.robot.mass * self.variation.mass_scale
        self.thrust_scale = np.asarray(self.variation.thrust_scale, dtype=float)
        if self.rotor_force is None:
            self.rotor_force = np.array([self.robot.hover_lift] * 4 + [0.0, 0.0])

    def _derivative(self, t: float, y: np.ndarray, command: np.ndarray, disturbance: Disturbance) -> np.ndarray:
        state, force = y[:12], y[12:]
        torque, fb = disturbance(t, state)
        applied = self.thrust_scale * force
        dstate = rigid_body_derivative(self.robot, state, applied, ext_torque=torque, ext_force_body=fb,
                                       inertia=self.inertia, mass=self.mass)
        lag = self.variation.rotor_lag_s
        dforce = (command - force) / lag if lag > 0 else np.zeros(6)
        return np.concatenate([dstate, dforce])

    def step(self, t: float, command: np.ndarray, ts: float, disturbance: Disturbance = no_disturbance) -> None:
        """Advance by ts under a zero-order-held command (RK4 with ``substeps`` sub-steps)."""
        command = np.asarray(command, dtype=float)
        if self.variation.rotor_lag_s <= 0:
            self.rotor_force = command.copy()
        y = np.concatenate([self.state, self.rotor_force])
        h = ts / self.substeps
        for i in range(self.substeps):
            ti = t + i * h
            k1 = self._derivative(ti, y, command, disturbance)
            k2 = self._derivative(ti + h / 2, y + h / 2 * k1, command, disturbance)
            k3 = self._derivative(ti + h / 2, y + h / 2 * k2, command, disturbance)
            k4 = self._derivative(ti + h, y + h * k3, command, disturbance)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.state, self.rotor_force = y[:12], y[12:]

    def attitude(self) -> np.ndarray:
        """The MPC's state [φ, θ, ψ, φ̇, θ̇, ψ̇] (Euler rates from body rates, eq 4)."""
        eta, omega = self.state[6:9], self.state[9:12]
        return np.concatenate([eta, euler_rates(eta, omega)])
