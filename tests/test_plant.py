"""The fast plant (scalar math, what every command flies) against the reference plant (codegen.model's
numpy dynamics, term by term): over whole closed-loop flights of every scenario of scenarios.toml,
and of campaign-like plants (rotor lag, thrust and mass scales), each step is flown by both from
the same state and rotor forces under the same command and disturbance.

Both evaluate the same formulas in double precision; they differ in rounding only (np.linalg.solve
against the closed-form W(η)⁻¹, BLAS products against written-out sums), a few ulp per
operation, so 1e-12 relative to the state's size per step is a bound with room to spare that a
wrong term (a sign, a missing factor, a swapped axis) breaks by many orders of magnitude."""
from __future__ import annotations

import numpy as np
import pytest

from firmware_sim.sil.loop import metrics, run_closed_loop
from firmware_sim.sil.plant import Plant, PlantVariation
from firmware_sim.sil.plant_reference import ReferencePlant
from firmware_sim.sil.scenarios import load_scenarios, scenario

PER_STEP = 1e-12


class CheckedPlant:
    """The fast plant in the loop; each step (and each attitude read) is checked against the
    reference plant started from the fast plant's state."""

    def __init__(self, robot, variation):
        self.fast = Plant(robot, variation)
        self.ref = ReferencePlant(robot, variation)
        self.steps, self.worst_state, self.worst_force, self.worst_attitude = 0, 0.0, 0.0, 0.0

    @property
    def state(self):
        return self.fast.state

    @state.setter
    def state(self, value):
        self.fast.state = value

    def position(self):
        return self.fast.position()

    def attitude(self):
        self.ref.state = self.fast.state
        a, b = self.fast.attitude(), self.ref.attitude()
        self.worst_attitude = max(self.worst_attitude, float(np.max(np.abs(a - b) / (1.0 + np.abs(b)))))
        return a

    def step(self, t, command, ts, disturbance):
        self.ref.state = self.fast.state
        self.ref.rotor_force = self.fast.rotor_force
        self.fast.step(t, command, ts, disturbance)
        self.ref.step(t, command, ts, disturbance)
        s, r = self.fast.state, self.ref.state
        self.worst_state = max(self.worst_state, float(np.max(np.abs(s - r) / (1.0 + np.abs(r)))))
        f, g = self.fast.rotor_force, self.ref.rotor_force
        self.worst_force = max(self.worst_force, float(np.max(np.abs(f - g) / (1.0 + np.abs(g)))))
        self.steps += 1


def _fly_checked(solver, prob, robot, scen, seconds=None):
    plants = []

    def factory(robot, variation):
        plants.append(CheckedPlant(robot, variation))
        return plants[-1]

    traj = run_closed_loop(solver, prob, robot, scen, cross_check=False, seconds=seconds, plant_model=factory)
    return traj, plants[0]


@pytest.mark.parametrize("name", list(load_scenarios()))
def test_fast_plant_equals_reference_every_step_of_every_scenario(name, solver, prob, config):
    scen = scenario(name)
    traj, checked = _fly_checked(solver, prob, config.robot, scen)
    # every step checked; cutting_y is beyond the yaw authority and stops when it diverges
    assert traj.diverged == (name == "cutting_y")
    assert checked.steps == len(traj.t) and (traj.diverged or len(traj.t) == int(round(scen.seconds / prob.ts)))
    assert checked.worst_state <= PER_STEP, checked.worst_state
    assert checked.worst_attitude <= PER_STEP, checked.worst_attitude
    assert checked.worst_force == 0.0           # no lag: the force is the command, exactly


@pytest.mark.parametrize("variation", [
    PlantVariation(inertia_scale=(0.7, 1.3, 1.1), mass_scale=1.1, thrust_scale=(0.9, 1.1, 1.0, 0.95, 1.05, 0.9),
                   rotor_lag_s=0.04),
    PlantVariation(thrust_scale=(1.1, 0.9, 0.9, 1.1, 1.0, 1.0), rotor_lag_s=1e-4),
])
def test_fast_plant_equals_reference_with_lag_and_scales(variation, solver, prob, config):
    """The campaign's plants: lagged rotors (the closed-form lag inside every sub-step), scaled
    thrust, mass and inertia, under cutting_x's saw."""
    from dataclasses import replace  # noqa: PLC0415
    scen = replace(scenario("cutting_x"), plant=variation)
    traj, checked = _fly_checked(solver, prob, config.robot, scen, seconds=4.0)
    assert checked.steps == len(traj.t) == 400
    assert checked.worst_state <= PER_STEP and checked.worst_attitude <= PER_STEP
    assert checked.worst_force <= PER_STEP


def test_whole_flight_metrics_agree_with_the_reference_plant(solver, prob, config):
    """Closed loops flown entirely by each plant: the rounding differences stay at rounding level
    in the metrics a campaign judges (RMS error within 1e-9 deg, same iterations and statuses)."""
    scen = scenario("pulse")
    fast = metrics(run_closed_loop(solver, prob, config.robot, scen, cross_check=False, seconds=5.0), prob)
    ref = metrics(run_closed_loop(solver, prob, config.robot, scen, cross_check=False, seconds=5.0,
                                  plant_model=ReferencePlant), prob)
    for ax in ("roll", "pitch", "yaw"):
        assert abs(fast["rms_error_deg"][ax] - ref["rms_error_deg"][ax]) <= 1e-9
        assert abs(fast["max_error_deg"][ax] - ref["max_error_deg"][ax]) <= 1e-9
    assert fast["iterations"] == ref["iterations"] and fast["status_counts"] == ref["status_counts"]


def test_state_round_trips_and_attitude_matches_euler_rates(config):
    from codegen.model import euler_rates  # noqa: PLC0415
    plant = Plant(config.robot)
    state = np.array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3, 0.4, -0.3, 2.0, 0.5, -0.7, 0.9])
    plant.state = state
    np.testing.assert_array_equal(plant.state, state)
    np.testing.assert_allclose(plant.attitude()[3:], euler_rates(state[6:9], state[9:12]), rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(plant.position(), state[:3])
