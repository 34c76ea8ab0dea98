"""The reference plant: RK4 over codegen.model's numpy dynamics, term by term as the paper writes them.

It is the oracle of the fast plant (firmware_sim.sil.plant.Plant, what every command flies):
tests/test_plant.py flies both over whole flights of every scenario and compares them step by
step.  Slow (numpy call overhead on 3-vectors: ~2 ms per 10 ms step); fly it only to check.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from codegen.model import euler_rates, rigid_body_derivative
from codegen.robot import RobotParams

from firmware_sim.sil.plant import Disturbance, PlantVariation, no_disturbance


@dataclass
class ReferencePlant:
    """The plant of firmware_sim.sil.plant, computed with codegen.model's numpy functions."""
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

    def _derivative(self, state: np.ndarray, force: np.ndarray, torque: np.ndarray, fb: np.ndarray) -> np.ndarray:
        applied = self.thrust_scale * force
        return rigid_body_derivative(self.robot, state, applied, ext_torque=torque, ext_force_body=fb,
                                     inertia=self.inertia, mass=self.mass)

    def _lagged_force(self, start: np.ndarray, command: np.ndarray, s: float) -> np.ndarray:
        """The rotor forces s seconds into a step that began at ``start`` under the held command:
        the first-order lag solved exactly (stable for any time constant, where RK4 on the lag
        diverges once the sub-step exceeds ~2.8 time constants)."""
        lag = self.variation.rotor_lag_s
        if lag <= 0:
            return command
        return command + (start - command) * np.exp(-s / lag)

    def step(self, t: float, command: np.ndarray, ts: float, disturbance: Disturbance = no_disturbance) -> None:
        """Advance by ts under a zero-order-held command (RK4 with ``substeps`` sub-steps for the
        rigid body; the rotor lag, linear, in closed form)."""
        command = np.asarray(command, dtype=float)
        if self.variation.rotor_lag_s <= 0:
            self.rotor_force = command.copy()
        start = np.asarray(self.rotor_force, dtype=float).copy()
        y = self.state
        h = ts / self.substeps
        for i in range(self.substeps):
            s = i * h
            ti = t + s
            f0 = self._lagged_force(start, command, s)
            fm = self._lagged_force(start, command, s + h / 2)
            f1 = self._lagged_force(start, command, s + h)
            # the disturbance is sampled at the sub-step's midpoint and held over it, so a pulse
            # on [3.00, 3.25) acts on exactly the sub-steps inside that interval
            torque, fb = disturbance(ti + h / 2, y)
            k1 = self._derivative(y, f0, torque, fb)
            k2 = self._derivative(y + h / 2 * k1, fm, torque, fb)
            k3 = self._derivative(y + h / 2 * k2, fm, torque, fb)
            k4 = self._derivative(y + h * k3, f1, torque, fb)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        self.state = y
        self.rotor_force = np.array(self._lagged_force(start, command, ts), dtype=float)

    def position(self) -> np.ndarray:
        return self.state[:3].copy()

    def attitude(self) -> np.ndarray:
        """The MPC's state [φ, θ, ψ, φ̇, θ̇, ψ̇] (Euler rates from body rates, eq 4)."""
        eta, omega = self.state[6:9], self.state[9:12]
        return np.concatenate([eta, euler_rates(eta, omega)])
