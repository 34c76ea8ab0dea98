"""How much torque the rotors can give about each body axis while the robot keeps hovering,
and hence the largest saw force it can hold (the arithmetic behind report.md's limit).

The rotor torques are eq (6), τ = T f (codegen.model.rotor_torque_map); each rotor force is
bounded by the robot file (lift rotors f1..f4 in ``lift_force``, boosters f5, f6 in
``booster_force``).  "Holding hover" means the lift rotors still carry the weight
(f1 + f2 + f3 + f4 = m g), the boosters add no net forward force (f5 + f6 = 0) and the other
two torques are zero.  The largest torque about one axis is then a small linear program.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from codegen.model import rotor_torque_map
from codegen.robot import RobotParams

AXES = ("roll", "pitch", "yaw")


@dataclass(frozen=True)
class AxisAuthority:
    """The largest torque about one axis (N m) and the rotor forces (N) that give it."""
    axis: str
    sign: int                # +1: the largest positive torque, -1: the largest negative one
    torque: float            # N m, signed
    forces: tuple[float, ...]


def rotor_bounds(robot: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([robot.lift_force[0]] * 4 + [robot.booster_force[0]] * 2)
    hi = np.array([robot.lift_force[1]] * 4 + [robot.booster_force[1]] * 2)
    return lo, hi


def axis_authority(robot: RobotParams, axis: str, sign: int = 1, hold_lift: bool = True) -> AxisAuthority:
    """Maximise sign·τ_axis over the rotor forces within their bounds, the other two torques
    zero; with ``hold_lift`` the lift rotors also carry the weight and the boosters cancel."""
    from scipy.optimize import linprog  # noqa: PLC0415
    i = AXES.index(axis)
    T = rotor_torque_map(robot)
    others = [j for j in range(3) if j != i]
    A_eq = [T[j] for j in others]
    b_eq = [0.0, 0.0]
    if hold_lift:
        A_eq += [[1.0, 1.0, 1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0, 1.0]]
        b_eq += [robot.mass * robot.gravity, 0.0]
    lo, hi = rotor_bounds(robot)
    res = linprog(-sign * T[i], A_eq=np.array(A_eq), b_eq=np.array(b_eq),
                  bounds=list(zip(lo, hi)), method="highs")
    if res.status != 0:
        raise ValueError(f"the rotors cannot hover within their bounds ({res.message})")
    f = np.asarray(res.x)
    return AxisAuthority(axis=axis, sign=sign, torque=float(T[i] @ f), forces=tuple(float(v) for v in f))


def torque_budget(robot: RobotParams) -> dict[str, dict[str, float]]:
    """{axis: {"min": N m, "max": N m}} while holding hover (see the module docstring)."""
    return {ax: {"min": axis_authority(robot, ax, -1).torque, "max": axis_authority(robot, ax, +1).torque}
            for ax in AXES}


def lateral_saw_limit(robot: RobotParams, saw_position: tuple[float, float, float]) -> dict:
    """The largest steady lateral (body Y) force at ``saw_position`` the yaw channel can hold.

    A force F along body Y at r gives the yaw torque (r × F)_z = r_x F; the rotors' yaw torque
    is (km/kf)(−f1 + f2 − f3 + f4) (eq 6).  Returns the numbers of that arithmetic."""
    r_x = float(saw_position[0])
    if r_x == 0.0:
        raise ValueError("the saw is on the yaw axis: a lateral force makes no yaw torque")
    held = axis_authority(robot, "yaw", +1, hold_lift=True)
    free = axis_authority(robot, "yaw", +1, hold_lift=False)
    ratio = robot.km / robot.kf
    spin = np.array([-1.0, 1.0, -1.0, 1.0])
    difference = float(spin @ np.asarray(held.forces[:4]))
    return {
        "km_over_kf_m": ratio,
        "hover_lift_n": robot.hover_lift,
        "lift_bounds_n": list(robot.lift_force),
        "yaw_forces_n": list(held.forces[:4]),             # f1..f4 giving the largest yaw torque
        "lift_difference_n": difference,                    # −f1 + f2 − f3 + f4
        "yaw_authority_nm": held.torque,                    # while the lift rotors carry m g
        "yaw_authority_without_lift_nm": free.torque,       # the bounds alone (altitude lost)
        "arm_x_m": r_x,
        "max_lateral_force_n": held.torque / abs(r_x),
    }


@dataclass(frozen=True)
class AuthorityPolytope:
    """The body torques the rotors can give while holding hover, as {τ : normals·τ ≤ offsets}.

    The rotor forces live in a box cut by two equalities (the lift rotors carry m g, the boosters
    cancel): a 4-dimensional polytope whose vertices have at least four forces at a bound.  They
    are enumerated once per robot and mapped through eq (6); the convex hull of their images is
    this polytope (precomputed, so a campaign tests thousands of steps with one matrix product)."""
    normals: np.ndarray      # F×3, unit outward normals
    offsets: np.ndarray      # F
    vertices: np.ndarray     # V×3 torque vertices, N m

    def excess(self, torques: np.ndarray) -> np.ndarray:
        """How far each torque (…×3) lies outside the polytope, N m (≤ 0 inside)."""
        t = np.asarray(torques, dtype=float)
        return (t @ self.normals.T - self.offsets).max(axis=-1)


def authority_polytope(robot: RobotParams, thrust_scale: np.ndarray | None = None) -> AuthorityPolytope:
    """:class:`AuthorityPolytope` of ``robot``; ``thrust_scale`` (6) scales each rotor's force
    (a plant whose thrust coefficients differ from the model's: the torque map's columns scale)."""
    from itertools import combinations, product  # noqa: PLC0415

    from scipy.spatial import ConvexHull  # noqa: PLC0415
    T = rotor_torque_map(robot) * (np.ones(6) if thrust_scale is None else np.asarray(thrust_scale, dtype=float))
    lo, hi = rotor_bounds(robot)
    Aeq = np.array([[1.0, 1.0, 1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0, 1.0]])
    beq = np.array([robot.mass * robot.gravity, 0.0])
    points = []
    for fixed in combinations(range(6), 4):
        free = [i for i in range(6) if i not in fixed]
        M = Aeq[:, free]
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        for corner in product(*[(lo[i], hi[i]) for i in fixed]):
            f = np.zeros(6)
            f[list(fixed)] = corner
            f[free] = np.linalg.solve(M, beq - Aeq[:, list(fixed)] @ np.asarray(corner))
            if np.all(f >= lo - 1e-9) and np.all(f <= hi + 1e-9):
                points.append(T @ f)
    if not points:
        raise ValueError("the rotors cannot hover within their bounds")
    pts = np.unique(np.round(np.array(points), 12), axis=0)
    hull = ConvexHull(pts)
    normals, offsets = hull.equations[:, :3], -hull.equations[:, 3]
    return AuthorityPolytope(normals=normals, offsets=offsets, vertices=pts[hull.vertices])


def needed_torque(inertia: np.ndarray, omega: np.ndarray, omega_dot: np.ndarray,
                  external_torque: np.ndarray) -> np.ndarray:
    """The rotor torque a motion needs, J ω̇ + ω × Jω − τ_ext (eq 3 solved for τ), row-wise."""
    J = np.asarray(inertia, dtype=float)
    w = np.atleast_2d(omega)
    return J * np.atleast_2d(omega_dot) + np.cross(w, J * w) - np.atleast_2d(external_torque)


def time_beyond_authority(polytope: AuthorityPolytope, torques: np.ndarray, ts: float,
                          margin: float = 1e-9) -> float:
    """Cumulative time (s) the needed torques (steps×3, one per control step) lie outside."""
    return float(np.count_nonzero(polytope.excess(torques) > margin) * ts)
