"""What physics allows, per campaign sample: the torque a flight needs against its plant's rotor
authority (all three axes at once), the sample's classification, and the campaign's recount of
controller failures and pass rates per drawn delay.  No flight is flown here (seconds)."""
from __future__ import annotations

import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.optimize import linprog

from codegen.model import euler_rate_matrix, rotor_torque_map
from codegen.robot import load_robot
from firmware_sim.campaign import aggregate, sample
from firmware_sim.campaign.spec import load_campaign
from firmware_sim.sil.plant import PlantVariation
from firmware_sim.sil.scenarios import Pulse, Reference, Scenario
from firmware_sim.sil.torque_authority import (axis_authority, flight_needed_torque, plant_polytope,
                                               reference_body_motion, rotor_bounds, time_beyond_authority)

TS = 0.01
STILL = Reference(amplitude_deg=(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def robot():
    return load_robot(None).robot


def _authority(robot, scen, seconds=2.0, threshold=0.2):
    """sample.authority for a hand-made scenario (the controller only lends its robot and Ts)."""
    controller = SimpleNamespace(robot=robot, prob=SimpleNamespace(ts=TS))
    plan = SimpleNamespace(seconds=seconds, spec=SimpleNamespace(beyond_authority_s=threshold))
    return sample.authority(controller, scen, plan)


def test_reference_body_motion_against_eq4_and_finite_differences():
    """ω = W(η) η̇ row by row (codegen.model's W), ω̇ as the central difference of that ω."""
    ref = Reference(amplitude_deg=(10.0, 25.0, 40.0), frequency_rad_s=(1.3, 2.0, 0.7), phase_rad=(0.2, 1.0, -0.5))
    t = np.linspace(0.0, 6.0, 61)
    omega, omega_dot = reference_body_motion(ref, t)
    r = ref.at(t)
    expect = np.array([euler_rate_matrix(row[:3]) @ row[3:] for row in r])
    assert np.abs(omega - expect).max() < 1e-13
    h = 1e-4
    w = [np.array([euler_rate_matrix(row[:3]) @ row[3:] for row in ref.at(t + s)]) for s in (-h, h)]
    fd = (w[1] - w[0]) / (2 * h)                 # O(h²) ≈ 1e-8 rad/s² for these sinusoids
    assert np.abs(omega_dot - fd).max() < 1e-6


def test_needed_torque_of_a_flight_is_reference_minus_disturbance(robot):
    J = np.asarray(robot.inertia)
    scen = Scenario(name="handmade", seconds=1.0, pulses=(Pulse(0.3, 0.5, (0.4, -2.0, 0.7)),))
    need = flight_needed_torque(scen, J, TS, 100)
    omega, omega_dot = reference_body_motion(scen.reference, np.arange(100) * TS)
    motion = J * omega_dot + np.cross(omega, J * omega)
    assert np.abs(need[:30] - motion[:30]).max() == 0.0
    assert np.abs(need[30:50] - (motion[30:50] - [0.4, -2.0, 0.7])).max() < 1e-15


def test_hover_is_within_authority_and_a_far_torque_is_not(robot):
    """Hand-made torques against the nominal rotors: hover needs nothing; a yaw torque ten times
    the single-axis authority for 0.3 s (and the same with roll and pitch at once) is beyond."""
    poly = plant_polytope(robot, PlantVariation())
    yaw = axis_authority(robot, "yaw", +1).torque
    torques = np.zeros((200, 3))
    assert time_beyond_authority(poly, torques, TS) == 0.0
    torques[50:80] = [5.0, -5.0, 10 * yaw]
    assert math.isclose(time_beyond_authority(poly, torques, TS), 0.30, abs_tol=1e-12)
    # at 0.99 of the yaw authority on the yaw axis alone: inside
    torques[50:80] = [0.0, 0.0, 0.99 * yaw]
    assert time_beyond_authority(poly, torques, TS) == 0.0


def test_sample_classification_at_hover_and_far_beyond(robot):
    hover = Scenario(name="hover", seconds=2.0, reference=STILL)
    a = _authority(robot, hover)
    assert a["beyond_authority_s"] == 0.0 and not a["physically_impossible"] and a["authority_excess_nm"] < 0
    yaw = axis_authority(robot, "yaw", +1).torque
    far = replace(hover, pulses=(Pulse(0.505, 0.705, (0.0, 0.0, -10 * yaw)),))   # steps 0.51 … 0.70: 0.2 s
    a = _authority(robot, far)
    assert math.isclose(a["beyond_authority_s"], 0.2, abs_tol=1e-12) and a["physically_impossible"]
    assert math.isclose(a["authority_excess_nm"], 9 * yaw, rel_tol=1e-9)       # 10x the face's distance 1x
    short = replace(hover, pulses=(Pulse(0.505, 0.695, (0.0, 0.0, -10 * yaw)),))  # 19 steps
    a = _authority(robot, short)
    assert math.isclose(a["beyond_authority_s"], 0.19, abs_tol=1e-12) and not a["physically_impossible"]


def test_the_drawn_plant_rotors_decide(robot):
    """A yaw torque the nominal rotors give is beyond a plant whose yaw-giving rotors (f2, f4:
    spin +1 in eq 6) are 10 % weak, and beyond a 10 % heavier plant's too (an LP oracle agrees)."""
    yaw = axis_authority(robot, "yaw", +1).torque
    need = 0.97 * yaw
    scen = Scenario(name="yaw", seconds=1.0, reference=STILL, pulses=(Pulse(0.0, 1.0, (0.0, 0.0, -need)),))
    assert _authority(robot, scen, seconds=1.0)["beyond_authority_s"] == 0.0
    for variation in (PlantVariation(thrust_scale=(1.0, 0.9, 1.0, 0.9, 1.0, 1.0)), PlantVariation(mass_scale=1.1)):
        a = _authority(robot, replace(scen, plant=variation), seconds=1.0)
        assert math.isclose(a["beyond_authority_s"], 1.0, abs_tol=1e-12) and a["physically_impossible"]
        s, lo, hi = np.asarray(variation.thrust_scale), *rotor_bounds(robot)
        A_eq = np.vstack([rotor_torque_map(robot) * s, np.array([1, 1, 1, 1, 0, 0]) * s, np.array([0, 0, 0, 0, 1, 1]) * s])
        b_eq = [0.0, 0.0, need, robot.mass * variation.mass_scale * robot.gravity, 0.0]
        assert linprog(np.zeros(6), A_eq=A_eq, b_eq=b_eq, bounds=list(zip(lo, hi)), method="highs").status == 2


def _row(i, passed, impossible, delay):
    return {"index": i, "passed": passed, "physically_impossible": impossible, "params": {"delay_steps": delay}}


def test_outcomes_and_rates_per_delay_recount():
    rng = np.random.default_rng(3)
    rows = [_row(i, bool(rng.random() < 0.6), bool(rng.random() < 0.3), int(rng.integers(0, 3))) for i in range(500)]
    o = aggregate.outcomes(rows)
    failed_within = sum(1 for r in rows if not r["passed"] and not r["physically_impossible"])
    failed_beyond = sum(1 for r in rows if not r["passed"] and r["physically_impossible"])
    passed = sum(1 for r in rows if r["passed"])
    assert (o["failed_within_authority"]["count"], o["failed_beyond_authority"]["count"], o["passed"]["count"]) == \
        (failed_within, failed_beyond, passed)
    assert o["failed_within_authority"]["rate"] == failed_within / 500 and failed_within + failed_beyond + passed == 500
    assert o["passed_beyond_authority"] == sum(1 for r in rows if r["passed"] and r["physically_impossible"])
    by = aggregate.pass_rate_by_delay(rows)
    assert list(by) == ["0", "1", "2"]
    for d, v in by.items():
        group = [r for r in rows if r["params"]["delay_steps"] == int(d)]
        assert v["samples"] == len(group) and v["passed"] == sum(r["passed"] for r in group)
        assert v["pass_rate"] == v["passed"] / len(group)
        assert v["controller_failures"] == sum(1 for r in group if not r["passed"] and not r["physically_impossible"])
        assert v["pass_rate_ci95"] == list(aggregate.wilson_interval(v["passed"], len(group)))


def test_shipped_threshold_is_the_issues_0_2_s():
    assert load_campaign().beyond_authority_s == 0.2
