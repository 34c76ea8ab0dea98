"""The rotors' torque authority as a polytope, against an independent LP feasibility oracle."""
from __future__ import annotations

import numpy as np
from scipy.optimize import linprog

from codegen.model import rotor_torque_map
from codegen.robot import load_robot
from firmware_sim.sil.torque_authority import (authority_polytope, axis_authority, needed_torque, rotor_bounds,
                                               time_beyond_authority)


def _reachable(robot, tau, scale=None, mass_scale=1.0):
    """Is τ the torque of some commanded rotor forces f in the box that hold hover, when rotor i
    delivers scale_i f_i?  (an LP in the commands, the oracle)"""
    s = np.ones(6) if scale is None else scale
    Ts = rotor_torque_map(robot) * s
    lo, hi = rotor_bounds(robot)
    A_eq = np.vstack([Ts, np.array([1, 1, 1, 1, 0, 0]) * s, np.array([0, 0, 0, 0, 1, 1]) * s])
    b_eq = np.concatenate([tau, [robot.mass * mass_scale * robot.gravity, 0.0]])
    return linprog(np.zeros(6), A_eq=A_eq, b_eq=b_eq, bounds=list(zip(lo, hi)), method="highs").status == 0


def test_polytope_membership_agrees_with_the_lp():
    robot = load_robot(None).robot
    rng = np.random.default_rng(5)
    for scale, mass_scale in ((None, 1.0), (rng.uniform(0.9, 1.1, 6), 1.08), (rng.uniform(0.9, 1.1, 6), 0.93)):
        poly = authority_polytope(robot, scale, mass_scale)
        span = np.abs(poly.vertices).max(axis=0)
        checked = 0
        for tau in rng.uniform(-1.2, 1.2, (400, 3)) * span:
            e = poly.excess(tau)
            if abs(e) < 1e-6 * span.max():     # on the boundary: either answer is right
                continue
            assert (e <= 0) == _reachable(robot, tau, scale, mass_scale)
            checked += 1
        assert checked > 350


def test_polytope_extremes_are_the_single_axis_authority():
    robot = load_robot(None).robot
    poly = authority_polytope(robot)
    for i, axis in enumerate(("roll", "pitch", "yaw")):
        best = axis_authority(robot, axis, +1).torque
        e = np.zeros(3)
        e[i] = best
        assert abs(poly.excess(e)) <= 1e-9 * max(1.0, best)
        e[i] = best * 1.001
        assert poly.excess(e) > 0


def test_needed_torque_and_time_beyond():
    robot = load_robot(None).robot
    poly = authority_polytope(robot)
    J = np.asarray(robot.inertia)
    w = np.array([[0.1, -0.2, 0.3]])
    wd = np.array([[1.0, 2.0, -0.5]])
    ext = np.array([[0.5, 0.0, -1.0]])
    tau = needed_torque(J, w, wd, ext)
    assert np.allclose(tau[0], J * wd[0] + np.cross(w[0], J * w[0]) - ext[0], rtol=0, atol=1e-14)
    torques = np.zeros((100, 3))
    torques[10:40, 2] = 10.0                    # 30 steps of a yaw torque ~7x the authority
    assert abs(time_beyond_authority(poly, torques, 0.01) - 0.30) < 1e-12
