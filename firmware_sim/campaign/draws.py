"""The draws: sample i of a campaign with seed S as a pure function of (S, i), and the flight it flies."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from codegen.robot import ConfigError

from firmware_sim.campaign.spec import CampaignSpec


@dataclass(frozen=True)
class Plan:
    """Everything a worker needs besides the controller to fly sample i: the campaign seed,
    the validated spec, the flight time and the base scenario's reference and pulse."""
    seed: int
    seconds: float
    spec: CampaignSpec
    base_name: str
    reference: object                # firmware_sim.scenarios.Reference
    x0_deg: tuple[float, ...]
    pulse_torque_nm: tuple[float, float, float]

    def record(self) -> dict:
        from dataclasses import asdict  # noqa: PLC0415
        return {"scenario": self.base_name, "seconds": self.seconds,
                "reference": {k: list(v) for k, v in asdict(self.reference).items()},
                "x0_deg": list(self.x0_deg), "pulse_torque_nm": list(self.pulse_torque_nm)}


def make_plan(spec: CampaignSpec, seed: int, seconds: float | None = None) -> Plan:
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    try:
        base = scenario(spec.scenario)
    except KeyError as err:
        raise ConfigError(f"campaign [flight] scenario: {err.args[0]}") from None
    if not base.pulses:
        raise ConfigError(f"campaign [flight] scenario '{spec.scenario}' has no torque pulse to move and resize")
    return Plan(seed=seed, seconds=spec.seconds if seconds is None else float(seconds), spec=spec,
                base_name=base.name, reference=base.reference, x0_deg=tuple(base.x0_deg),
                pulse_torque_nm=tuple(base.pulses[0].torque))


def plan_from_record(seed: int, spec: CampaignSpec, flight: dict) -> Plan:
    from firmware_sim.sil.scenarios import Reference  # noqa: PLC0415
    ref = Reference(**{k: tuple(float(x) for x in v) for k, v in flight["reference"].items()})
    return Plan(seed=seed, seconds=float(flight["seconds"]), spec=spec, base_name=flight["scenario"], reference=ref,
                x0_deg=tuple(float(v) for v in flight["x0_deg"]),
                pulse_torque_nm=tuple(float(v) for v in flight["pulse_torque_nm"]))


def draw_parameters(spec: CampaignSpec, seed: int, index: int) -> dict:
    """Sample ``index``'s parameters: one uniform number per parameter, in PARAMETERS order,
    from default_rng([seed, index]), then a 32-bit seed for its sensor noise."""
    rng = np.random.default_rng([seed, index])
    unit = rng.random(len(spec.draws))
    params: dict = {}
    for (name, d), u in zip(spec.draws, unit):
        v = d.value(float(u))
        params[name] = int(v) if name == "delay_steps" else float(v)
    params["noise_seed"] = int(rng.integers(0, 2 ** 32))
    return params


def _saw_direction(nominal, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float]:
    """The nominal direction tilted by pitch about body Y, then turned by yaw about body Z."""
    th, ps = math.radians(pitch_deg), math.radians(yaw_deg)
    ry = np.array([[math.cos(th), 0.0, math.sin(th)], [0.0, 1.0, 0.0], [-math.sin(th), 0.0, math.cos(th)]])
    rz = np.array([[math.cos(ps), -math.sin(ps), 0.0], [math.sin(ps), math.cos(ps), 0.0], [0.0, 0.0, 1.0]])
    d = np.asarray(nominal, dtype=float)
    return tuple(float(v) for v in rz @ ry @ (d / np.linalg.norm(d)))


def sample_flight(plan: Plan, index: int, params: dict):
    """(Scenario, Sensing) of one sample: the base reference with the drawn plant, pulse and saw."""
    from firmware_sim.sil.plant import PlantVariation  # noqa: PLC0415
    from firmware_sim.sil.scenarios import Pulse, Saw, Scenario  # noqa: PLC0415
    from firmware_sim.sil.loop import Sensing  # noqa: PLC0415
    s, p = plan.spec, params
    plant = PlantVariation(
        inertia_scale=(p["inertia_scale_x"], p["inertia_scale_y"], p["inertia_scale_z"]),
        mass_scale=p["mass_scale"], thrust_scale=tuple(p[f"thrust_scale_{i}"] for i in range(1, 7)),
        rotor_lag_s=p["rotor_lag_s"])
    pulse = Pulse(p["pulse_start_s"], p["pulse_start_s"] + p["pulse_duration_s"],
                  tuple(p["pulse_scale"] * t for t in plan.pulse_torque_nm))
    saw = Saw(start=s.saw_start_s, stop=s.saw_stop_s, position=s.saw_position_m,
              direction=_saw_direction(s.saw_direction, p["saw_pitch_deg"], p["saw_yaw_deg"]),
              steady=p["saw_steady_n"], amplitude=p["saw_amplitude_n"], frequency_hz=p["saw_frequency_hz"])
    scen = Scenario(name=f"campaign sample {index}", description=f"{plan.base_name} + saw, randomised",
                    seconds=plan.seconds, reference=plan.reference, pulses=(pulse,), saw=saw, plant=plant,
                    x0_deg=plan.x0_deg)
    sensing = Sensing(angle_noise_std=math.radians(p["angle_noise_deg"]),
                      rate_noise_std=math.radians(p["rate_noise_deg_s"]),
                      delay_steps=int(p["delay_steps"]), seed=int(p["noise_seed"]))
    return scen, sensing
