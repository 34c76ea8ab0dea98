"""The nonlinear plant that every command flies: RK4 over the robot's rigid-body dynamics (eqs 1–7).

The plant may differ from the controller's model (inertia, mass, per-rotor thrust coefficient,
first-order rotor lag) and takes body-frame disturbance torques and forces.

The physics is codegen.model's (rigid_body_derivative), hand-expanded into scalar ``math`` on
Python floats: one 10 ms step is 16 derivative evaluations of 3-vectors and 3×3 matrices, where
numpy's per-call overhead (np.cross, small matmuls, np.linalg.solve) cost ~2 ms a step and a
scalar evaluation costs a few µs.  The numpy form stays as the oracle
(firmware_sim.sil.plant_reference.ReferencePlant); tests/test_plant.py flies both over whole
flights of every scenario and holds them to 1e-12 per step.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from codegen.model import SPIN, rotor_torque_map
from codegen.robot import RobotParams

# A disturbance maps time (s) and the plant state to (torque_body N m, force_body N), each three
# numbers (arrays or tuples).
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


def _rigid_body(robot: RobotParams, inertia: tuple[float, float, float], mass: float):
    """(force_terms, derivative) for this robot, inertia and mass, as closures over floats.

    force_terms(f) -> the parts of the derivative that depend on the rotor forces only (eq 2's
    body force, eq 6's rotor torques, the rotor momentum of the gyroscopic term); derivative(y,
    terms, ext) -> d/dt of the 12-state y = [p, v, η, ω] under those terms and the external
    (τx, τy, τz, Fx, Fy, Fz) in the body frame.  Term by term codegen.model.rigid_body_derivative."""
    (t00, t01, t02, t03, t04, t05), (t10, t11, t12, t13, t14, t15), (t20, t21, t22, t23, t24, t25) = \
        rotor_torque_map(robot).tolist()
    s0, s1, s2, s3, s4, s5 = SPIN.tolist()
    kf = float(robot.kf)
    neg_jp = -float(robot.rotor_inertia)
    jx, jy, jz = (float(v) for v in inertia)
    m = float(mass)
    g = float(robot.gravity)
    kd = 0.5 * robot.air_density * robot.drag_coefficient * robot.drag_area
    sqrt, copysign, sin, cos = math.sqrt, math.copysign, math.sin, math.cos

    def force_terms(f: list[float]) -> tuple[float, ...]:
        a0, a1, a2, a3, a4, a5 = f
        # signed rotor speeds times spin (gyro_torque): sign(f) sqrt(|f| / kf)
        w0 = s0 * copysign(sqrt(abs(a0) / kf), a0) if a0 else 0.0
        w1 = s1 * copysign(sqrt(abs(a1) / kf), a1) if a1 else 0.0
        w2 = s2 * copysign(sqrt(abs(a2) / kf), a2) if a2 else 0.0
        w3 = s3 * copysign(sqrt(abs(a3) / kf), a3) if a3 else 0.0
        w4 = s4 * copysign(sqrt(abs(a4) / kf), a4) if a4 else 0.0
        w5 = s5 * copysign(sqrt(abs(a5) / kf), a5) if a5 else 0.0
        return (a4 + a5, a0 + a1 + a2 + a3,                                        # body force x, z
                t00 * a0 + t01 * a1 + t02 * a2 + t03 * a3 + t04 * a4 + t05 * a5,   # T f
                t10 * a0 + t11 * a1 + t12 * a2 + t13 * a3 + t14 * a4 + t15 * a5,
                t20 * a0 + t21 * a1 + t22 * a2 + t23 * a3 + t24 * a4 + t25 * a5,
                w4 + w5, w0 + w1 + w2 + w3)                                        # rotor momentum h x, z

    def derivative(y: list[float], terms: tuple[float, ...], ext: tuple[float, ...]) -> list[float]:
        _, _, _, vx, vy, vz, phi, theta, psi, ox, oy, oz = y
        fbx, fbz, trx, try_, trz, hx, hz = terms
        tx, ty, tz, ex, ey, ez = ext
        cf, sf, ct, st, cp, sp = cos(phi), sin(phi), cos(theta), sin(theta), cos(psi), sin(psi)
        # translational: (R (F + F_ext) - drag) / m - g e_z   (eqs 1, 2)
        bx, by, bz = fbx + ex, ey, fbz + ez
        d = kd * sqrt(vx * vx + vy * vy + vz * vz)
        ax = (cp * ct * bx + (cp * st * sf - sp * cf) * by + (cp * st * cf + sp * sf) * bz - d * vx) / m
        ay = (sp * ct * bx + (sp * st * sf + cp * cf) * by + (sp * st * cf - cp * sf) * bz - d * vy) / m
        az = (-st * bx + ct * sf * by + ct * cf * bz - d * vz) / m - g
        # Euler rates η̇ = W(η)⁻¹ ω (eq 4 inverted: det W = cos θ)
        rt = (sf * oy + cf * oz) / ct
        # J ω̇ = T f + τ_gyro + τ_ext − ω × Jω  (eqs 3, 6); τ_gyro = −JP ω × h, h = (hx, 0, hz)
        gx, gy, gz = neg_jp * (oy * hz), neg_jp * (oz * hx - ox * hz), neg_jp * (-(oy * hx))
        lx, ly, lz = jx * ox, jy * oy, jz * oz
        return [vx, vy, vz, ax, ay, az,
                ox + st * rt, cf * oy - sf * oz, rt,
                (trx + gx + tx - (oy * lz - oz * ly)) / jx,
                (try_ + gy + ty - (oz * lx - ox * lz)) / jy,
                (trz + gz + tz - (ox * ly - oy * lx)) / jz]

    return force_terms, derivative


def _floats(torque, force) -> tuple[float, ...]:
    return (float(torque[0]), float(torque[1]), float(torque[2]),
            float(force[0]), float(force[1]), float(force[2]))


class Plant:
    """The robot in flight: a 12-state [position, velocity, η, ω] advanced by :meth:`step`.

    ``state`` and ``rotor_force`` read and write as numpy arrays; inside they are Python floats."""

    def __init__(self, robot: RobotParams, variation: PlantVariation = PlantVariation(), substeps: int = 4,
                 state: np.ndarray | None = None, rotor_force: np.ndarray | None = None):
        self.robot, self.variation, self.substeps = robot, variation, int(substeps)
        inertia = tuple(float(j) * float(s) for j, s in zip(robot.inertia, variation.inertia_scale))
        self.inertia = np.asarray(inertia)
        self.mass = robot.mass * variation.mass_scale
        self._scale = [float(v) for v in variation.thrust_scale]
        self._lag = float(variation.rotor_lag_s)
        self._force_terms, self._derivative = _rigid_body(robot, inertia, self.mass)
        self.state = np.zeros(12) if state is None else state
        self.rotor_force = [robot.hover_lift] * 4 + [0.0, 0.0] if rotor_force is None else rotor_force

    @property
    def state(self) -> np.ndarray:
        return np.array(self._y)

    @state.setter
    def state(self, value) -> None:
        self._y = [float(v) for v in np.asarray(value, dtype=float).reshape(12)]

    @property
    def rotor_force(self) -> np.ndarray:
        """The rotor forces acting now (the command, or on its way to it under the rotor lag)."""
        return np.array(self._force)

    @rotor_force.setter
    def rotor_force(self, value) -> None:
        self._force = [float(v) for v in np.asarray(value, dtype=float).reshape(6)]

    def _terms(self, start: list[float], command: list[float], s: float) -> tuple[float, ...]:
        """Force terms s seconds into a step that began at ``start`` under the held command: the
        first-order lag solved exactly (stable for any time constant, where RK4 on the lag
        diverges once the sub-step exceeds ~2.8 time constants), times each rotor's kf scale."""
        if self._lag > 0:
            e = math.exp(-s / self._lag)
            forces = [c + (f - c) * e for f, c in zip(start, command)]
        else:
            forces = command
        return self._force_terms([k * f for k, f in zip(self._scale, forces)])

    def step(self, t: float, command, ts: float, disturbance: Disturbance = no_disturbance) -> None:
        """Advance by ts under a zero-order-held command (RK4 with ``substeps`` sub-steps for the
        rigid body; the rotor lag, linear, in closed form).  The disturbance is sampled at each
        sub-step's midpoint and held over it, so a pulse on [3.00, 3.25) acts on exactly the
        sub-steps inside that interval."""
        command = [float(v) for v in np.asarray(command, dtype=float).reshape(6)]
        start = command if self._lag <= 0 else self._force
        deriv = self._derivative
        y = self._y
        h = ts / self.substeps
        h2, h6 = h / 2, h / 6
        fixed = self._terms(start, command, 0.0) if self._lag <= 0 else None
        for i in range(self.substeps):
            s = i * h
            if fixed is None:
                f0 = self._terms(start, command, s)
                fm = self._terms(start, command, s + h / 2)
                f1 = self._terms(start, command, s + h)
            else:
                f0 = fm = f1 = fixed
            ext = _floats(*disturbance(t + s + h / 2, np.array(y)))
            k1 = deriv(y, f0, ext)
            k2 = deriv([a + h2 * b for a, b in zip(y, k1)], fm, ext)
            k3 = deriv([a + h2 * b for a, b in zip(y, k2)], fm, ext)
            k4 = deriv([a + h * b for a, b in zip(y, k3)], f1, ext)
            y = [a + h6 * (b1 + 2 * b2 + 2 * b3 + b4) for a, b1, b2, b3, b4 in zip(y, k1, k2, k3, k4)]
        self._y = y
        if self._lag > 0:
            e = math.exp(-ts / self._lag)
            self._force = [c + (f - c) * e for f, c in zip(start, command)]
        else:
            self._force = command

    def position(self) -> np.ndarray:
        return np.array(self._y[:3])

    def attitude(self) -> np.ndarray:
        """The MPC's state [φ, θ, ψ, φ̇, θ̇, ψ̇] (Euler rates from body rates, eq 4)."""
        phi, theta, psi, ox, oy, oz = self._y[6:]
        cf, sf = math.cos(phi), math.sin(phi)
        rt = (sf * oy + cf * oz) / math.cos(theta)
        return np.array((phi, theta, psi, ox + math.sin(theta) * rt, cf * oy - sf * oz, rt))
