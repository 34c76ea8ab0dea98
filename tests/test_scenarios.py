"""The scenarios' physics: what each experiment really applies to the plant, checked against
the scenario file read independently and against hand-written mechanics."""
from __future__ import annotations

import tomllib
from importlib import resources

import numpy as np
import pytest

from codegen.model import euler_rate_matrix
from firmware_sim.sil.plant import Plant, PlantVariation
from firmware_sim.sil.scenarios import load_scenarios, scenario
from firmware_sim.sil.loop import run_closed_loop

RAW = tomllib.loads((resources.files("firmware_sim.sil") / "scenarios.toml").read_text())["scenario"]
HOVER_STEPS_TS = 0.01


def hover(robot) -> np.ndarray:
    return np.array([robot.hover_lift] * 4 + [0.0, 0.0])


def test_every_scenario_of_the_issue_is_data():
    assert {"tracking", "pulse", "cutting_x", "cutting_y", "cutting_z", "inertia"} <= set(load_scenarios())


def test_pulse_torque_acts_only_in_its_window():
    (p,) = RAW["pulse"]["pulses"]
    scen = scenario("pulse")
    torque = np.array(p["torque"], dtype=float)
    assert (p["start"], p["stop"]) == (3.0, 3.25)
    for t in (0.0, 2.99, np.nextafter(3.0, 0.0), 3.25, 3.2500001, 5.0):
        tau, force = scen.disturbance(t, np.zeros(12))
        assert np.array_equal(tau, np.zeros(3)), t
        assert np.array_equal(force, np.zeros(3))
    for t in (3.0, 3.1, 3.2, np.nextafter(3.25, 0.0)):
        tau, _ = scen.disturbance(t, np.zeros(12))
        assert np.array_equal(tau, torque), t


def test_pulse_delivers_its_impulse_to_the_plant_and_nothing_outside(config):
    """Hovering at rest, the plant gets no torque before the pulse, exactly the impulse
    τ·0.25 s during it (|J ω| is the angular momentum's norm), and none after."""
    robot = config.robot
    scen = scenario("pulse")
    (p,) = scen.pulses
    impulse = np.linalg.norm(np.asarray(p.torque)) * (p.stop - p.start)
    plant = Plant(robot)
    J = np.asarray(robot.inertia)
    momentum = {}
    for k in range(280, 340):
        t = k * HOVER_STEPS_TS
        plant.step(t, hover(robot), HOVER_STEPS_TS, scen.disturbance)
        momentum[k + 1] = np.linalg.norm(J * plant.state[9:12])
    # nothing up to t = 3.00 s: the plant samples a disturbance at each sub-step's midpoint
    assert momentum[300] == 0.0
    # The whole impulse by t = 3.25 s (to the body's rotation during the pulse, ~1e-9):
    assert momentum[325] == pytest.approx(impulse, rel=1e-7)
    for k in range(326, 341):                                 # torque-free afterwards
        assert momentum[k] == pytest.approx(momentum[325], rel=1e-12)


def test_saw_torque_is_r_cross_f_and_only_while_sawing():
    for name, axis in (("cutting_x", 0), ("cutting_y", 1), ("cutting_z", 2)):
        raw = RAW[name]["saw"]
        scen = scenario(name)
        r = np.array(raw["position"], dtype=float)
        for t in (2.0, 2.03, 3.7, 5.55, np.nextafter(8.0, 0.0)):
            magnitude = raw["steady"] + raw["amplitude"] * np.sin(2 * np.pi * raw["frequency_hz"] * t)
            F = np.zeros(3)
            F[axis] = magnitude
            expected = np.array([r[1] * F[2] - r[2] * F[1], r[2] * F[0] - r[0] * F[2], r[0] * F[1] - r[1] * F[0]])
            tau, force = scen.disturbance(t, np.zeros(12))
            np.testing.assert_allclose(force, F, rtol=0, atol=1e-12)
            np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-12)
        for t in (0.0, 1.999, 8.0, 9.5):
            tau, force = scen.disturbance(t, np.zeros(12))
            assert not tau.any() and not force.any(), (name, t)


def test_lateral_saw_makes_16_to_32_nm_of_yaw_torque():
    scen = scenario("cutting_y")
    yaw = [scen.disturbance(t, np.zeros(12))[0][2] for t in np.arange(2.0, 8.0, 0.001)]
    assert min(yaw) == pytest.approx(1.6 * 10.0, rel=1e-4)
    assert max(yaw) == pytest.approx(1.6 * 20.0, rel=1e-4)


def test_saw_force_and_torque_reach_the_plant(config):
    """Level and at rest at hover, a short step under the vertical saw force accelerates the
    body by F/m upward and spins it by τ_y / Jy about the pitch axis."""
    robot = config.robot
    scen = scenario("cutting_z")
    plant = Plant(robot)
    t, dt = 4.0, 1e-5
    tau, F = scen.disturbance(t, plant.state)
    plant.step(t, hover(robot), dt, scen.disturbance)
    np.testing.assert_allclose(plant.state[5] / dt, F[2] / robot.mass, rtol=1e-4)
    np.testing.assert_allclose(plant.state[10] / dt, tau[1] / robot.inertia[1], rtol=1e-4)


def test_inertia_scenario_scales_the_plant_by_a_quarter():
    raw = RAW["inertia"]["plant"]["inertia_scale"]
    assert raw == [1.25, 1.25, 1.25]
    scen = scenario("inertia")
    assert scen.plant.inertia_scale == (1.25, 1.25, 1.25)
    assert scen.pulses == () and scen.saw is None
    assert scen.plant.mass_scale == 1.0 and scen.plant.thrust_scale == (1.0,) * 6


def test_inertia_reaches_the_plant_and_not_the_controller(config, prob, solver):
    """Same controller, same start: the first commands are identical; the +25 % plant turns the
    same torque into 1/1.25 of the angular acceleration."""
    robot = config.robot
    nominal = run_closed_loop(solver, prob, robot, scenario("tracking"), cross_check=False, seconds=0.02)
    heavy = run_closed_loop(solver, prob, robot, scenario("inertia"), cross_check=False, seconds=0.02)
    np.testing.assert_array_equal(nominal.u[0], heavy.u[0])
    body = [euler_rate_matrix(tr.x[1][:3]) @ tr.x[1][3:] for tr in (nominal, heavy)]
    # Roll and pitch carry the first step's torque; yaw (5e-4 rad/s) is mostly ω × Jω coupling.
    np.testing.assert_allclose(body[1][:2], body[0][:2] / 1.25, rtol=1e-3)
    # The plant itself: J ω̇ = τ with the scaled inertia, for a command off hover.
    for variation, scale in ((PlantVariation(), 1.0), (scenario("inertia").plant, 1.25)):
        plant = Plant(robot, variation)
        command = hover(robot) + np.array([2.0, -1.0, 0.5, 1.5, 3.0, -2.0])
        from codegen.model import rotor_torque_map  # noqa: PLC0415
        tau = rotor_torque_map(robot) @ command
        dt = 1e-6
        plant.step(0.0, command, dt)
        np.testing.assert_allclose(plant.state[9:12] / dt, tau / (np.asarray(robot.inertia) * scale), rtol=1e-4)
