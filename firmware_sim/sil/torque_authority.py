"""How much torque the rotors can give about each body axis while the robot keeps hovering,
and hence the largest saw force it can hold (the arithmetic behind report.md's limit).

The rotor torques are eq (6), τ = T f (codegen.model.rotor_torque_map); each rotor force is
bounded by the robot file (lift rotors f1..f4 in ``lift_force``, boosters f5, f6 in
``booster_force``).  "Holding hover" means the lift rotors still carry the weight
(f1 + f2 + f3 + f4 = m g), the boosters add no net forward force (f5 + f6 = 0) and the other
two torques are zero.  The largest torque about one axis is then a small linear program.

All three axes at once: :class:`AuthorityPolytope`, the set of torques the rotors can give while
holding hover, and :func:`flight_needed_torque`, the torque a flight's reference and disturbance
ask of them at each step.  A campaign sample whose needed torque lies outside its plant's polytope
for long enough asked for what no controller could give (firmware_sim.campaign.sample).  Not
counted: the rotor lag and the rotors' gyroscopic torque (−JP ω × h, zero at hover, where the
spins cancel), and the extra lift a tilted robot needs (1/(cos φ cos θ), 3 % at 10°).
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
    are enumerated once per set of rotors and mapped through eq (6); the convex hull of their
    images is this polytope (precomputed, so a campaign tests a whole flight with one matrix
    product)."""
    normals: np.ndarray      # F×3, unit outward normals
    offsets: np.ndarray      # F
    vertices: np.ndarray     # V×3 torque vertices, N m

    def excess(self, torques: np.ndarray) -> np.ndarray:
        """How far each torque (…×3) lies outside the polytope, N m (≤ 0 inside)."""
        t = np.asarray(torques, dtype=float)
        return (t @ self.normals.T - self.offsets).max(axis=-1)


def authority_polytope(robot: RobotParams, thrust_scale=None, mass_scale: float = 1.0) -> AuthorityPolytope:
    """:class:`AuthorityPolytope` of ``robot``, or of a plant whose rotor i delivers thrust_scale[i]
    times its commanded force (firmware_sim.sil.plant.PlantVariation) and whose mass is
    mass_scale times the model's.  In the forces g = scale·f that act, each rotor's box is
    scale·[lo, hi], the lift rotors carry the plant's weight and τ = T g."""
    from itertools import combinations, product  # noqa: PLC0415

    from scipy.spatial import ConvexHull  # noqa: PLC0415
    scale = np.ones(6) if thrust_scale is None else np.asarray(thrust_scale, dtype=float).reshape(6)
    if not np.all(scale > 0) or not mass_scale > 0:
        raise ValueError("thrust and mass scales must be positive")
    T = rotor_torque_map(robot)
    lo, hi = rotor_bounds(robot)
    lo, hi = lo * scale, hi * scale
    Aeq = np.array([[1.0, 1.0, 1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0, 1.0]])
    beq = np.array([robot.mass * mass_scale * robot.gravity, 0.0])
    points = []
    for fixed in combinations(range(6), 4):
        free = [i for i in range(6) if i not in fixed]
        M = Aeq[:, free]
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        for corner in product(*[(lo[i], hi[i]) for i in fixed]):
            g = np.zeros(6)
            g[list(fixed)] = corner
            g[free] = np.linalg.solve(M, beq - Aeq[:, list(fixed)] @ np.asarray(corner))
            if np.all(g >= lo - 1e-9) and np.all(g <= hi + 1e-9):
                points.append(T @ g)
    if not points:
        raise ValueError("the rotors cannot hover within their bounds")
    pts = np.unique(np.round(np.array(points), 12), axis=0)
    hull = ConvexHull(pts)
    normals, offsets = hull.equations[:, :3], -hull.equations[:, 3]
    return AuthorityPolytope(normals=normals, offsets=offsets, vertices=pts[hull.vertices])


_POLYTOPES: dict = {}          # this process's polytopes, by (robot, thrust scales, mass scale)


def plant_polytope(robot: RobotParams, variation) -> AuthorityPolytope:
    """The authority polytope of the rotors a plant really has (its PlantVariation's thrust and
    mass scales), computed once per distinct set and kept (a campaign whose rotors do not vary
    computes it once per worker; one that draws them, once per sample, ~4 ms)."""
    key = (robot, tuple(float(v) for v in variation.thrust_scale), float(variation.mass_scale))
    poly = _POLYTOPES.get(key)
    if poly is None:
        if len(_POLYTOPES) > 64:
            _POLYTOPES.clear()
        poly = _POLYTOPES[key] = authority_polytope(robot, key[1], key[2])
    return poly


def needed_torque(inertia: np.ndarray, omega: np.ndarray, omega_dot: np.ndarray,
                  external_torque: np.ndarray) -> np.ndarray:
    """The rotor torque a motion needs, J ω̇ + ω × Jω − τ_ext (eq 3 solved for τ), row-wise."""
    J = np.asarray(inertia, dtype=float)
    w = np.atleast_2d(omega)
    return J * np.atleast_2d(omega_dot) + np.cross(w, J * w) - np.atleast_2d(external_torque)


def reference_body_motion(reference, t: np.ndarray, h: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """(ω, ω̇) the reference asks for at the times t (each len(t)×3, rad/s and rad/s²).

    ω = W(η) η̇ (eq 4) from the reference's angles and Euler rates (``reference.at``);
    ω̇ = Ẇ η̇ + W η̈, with η̈ the central difference of the rate reference over ±h (its error,
    O(h²) times the rate's third derivative, is ~1e-10 of ω̇ for the eq (34) sinusoids)."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    r = reference.at(t)
    eta, eta_dot = r[:, :3], r[:, 3:]
    eta_ddot = (reference.at(t + h)[:, 3:] - reference.at(t - h)[:, 3:]) / (2 * h)
    phi, theta = eta[:, 0], eta[:, 1]
    dphi, dtheta, dpsi = eta_dot.T
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    omega = np.column_stack([dphi - st * dpsi, cf * dtheta + sf * ct * dpsi, -sf * dtheta + cf * ct * dpsi])
    ddphi, ddtheta, ddpsi = eta_ddot.T
    omega_dot = np.column_stack([
        ddphi - st * ddpsi - ct * dtheta * dpsi,
        cf * ddtheta + sf * ct * ddpsi - sf * dphi * dtheta + (cf * ct * dphi - sf * st * dtheta) * dpsi,
        -sf * ddtheta + cf * ct * ddpsi - cf * dphi * dtheta + (-sf * ct * dphi - cf * st * dtheta) * dpsi])
    return omega, omega_dot


def flight_needed_torque(scen, inertia, ts: float, steps: int) -> np.ndarray:
    """The rotor torque (steps×3, N m) a flight of ``scen`` needs at each control step k·ts:
    the reference's own motion (:func:`reference_body_motion`) on the plant's inertia, against
    the scenario's external torques (pulses and the saw's r × F; they do not depend on the
    state).  What the task asks of the rotors, whatever the controller does."""
    t = np.arange(int(steps)) * float(ts)
    omega, omega_dot = reference_body_motion(scen.reference, t)
    zero = np.zeros(12)
    external = np.array([scen.disturbance(float(tk), zero)[0] for tk in t]) if t.size else np.zeros((0, 3))
    return needed_torque(inertia, omega, omega_dot, external)


def time_beyond_authority(polytope: AuthorityPolytope, torques: np.ndarray, ts: float,
                          margin: float = 1e-9) -> float:
    """Cumulative time (s) the needed torques (steps×3, one per control step) lie outside."""
    return float(np.count_nonzero(polytope.excess(torques) > margin) * ts)
