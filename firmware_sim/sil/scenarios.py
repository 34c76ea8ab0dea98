"""Scenarios (the paper's experiments) as data: scenarios.toml, loaded into frozen dataclasses."""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources

import numpy as np

from firmware_sim.sil.plant import PlantVariation


@dataclass(frozen=True)
class Reference:
    """Eq (34): angle_d = A sin(w t + phase) per axis; the rate reference is its derivative."""
    amplitude_deg: tuple[float, float, float] = (10.0, 10.0, 2.0)
    frequency_rad_s: tuple[float, float, float] = (1.0, 2.0, 1.0)
    phase_rad: tuple[float, float, float] = (-np.pi / 2, np.pi / 2, 0.0)

    def at(self, t: np.ndarray) -> np.ndarray:
        """Full-state reference [φ, θ, ψ, φ̇, θ̇, ψ̇] at the times t (shape len(t)×6)."""
        t = np.atleast_1d(np.asarray(t, dtype=float))[:, None]
        A = np.deg2rad(np.asarray(self.amplitude_deg))
        w = np.asarray(self.frequency_rad_s)
        ph = np.asarray(self.phase_rad)
        return np.hstack([A * np.sin(w * t + ph), A * w * np.cos(w * t + ph)])

    def horizon(self, t: float, ts: float, steps: int) -> np.ndarray:
        """r_1 … r_H for a solve at time t: the reference at t + ts, …, t + H ts."""
        return self.at(t + ts * np.arange(1, steps + 1))


@dataclass(frozen=True)
class Pulse:
    start: float
    stop: float
    torque: tuple[float, float, float]       # body frame, N m


@dataclass(frozen=True)
class Saw:
    start: float
    stop: float
    position: tuple[float, float, float]     # saw contact point, body frame, m
    direction: tuple[float, float, float]    # unit force direction, body frame
    steady: float                            # N
    amplitude: float                         # N
    frequency_hz: float

    def force(self, t: float) -> np.ndarray:
        return np.array(self.force_components(t))

    def force_components(self, t: float) -> tuple[float, float, float]:
        """The body-frame force at time t as three floats (zero outside [start, stop))."""
        if not self.start <= t < self.stop:
            return 0.0, 0.0, 0.0
        dx, dy, dz = self.direction
        k = (self.steady + self.amplitude * math.sin(2 * math.pi * self.frequency_hz * t)) \
            / math.sqrt(dx * dx + dy * dy + dz * dz)
        return dx * k, dy * k, dz * k


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str = ""
    seconds: float = 10.0
    reference: Reference = field(default_factory=Reference)
    pulses: tuple[Pulse, ...] = ()
    saw: Saw | None = None
    plant: PlantVariation = field(default_factory=PlantVariation)
    x0_deg: tuple[float, ...] = (0.0,) * 6   # initial [φ, θ, ψ] deg and their rates deg/s
    benchmark_only: bool = False            # a benchmark's scenario: `mpcgen report` flies it only when named

    def disturbance(self, t: float, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body-frame (torque N m, force N) at time t: pulses plus the saw's r × F.  Scalar
        arithmetic: the plant samples it 4 times a control step."""
        tx = ty = tz = 0.0
        for p in self.pulses:
            if p.start <= t < p.stop:
                tx, ty, tz = tx + p.torque[0], ty + p.torque[1], tz + p.torque[2]
        fx = fy = fz = 0.0
        if self.saw is not None:
            fx, fy, fz = self.saw.force_components(t)
            rx, ry, rz = self.saw.position
            tx, ty, tz = tx + (ry * fz - rz * fy), ty + (rz * fx - rx * fz), tz + (rx * fy - ry * fx)
        return np.array((tx, ty, tz)), np.array((fx, fy, fz))


def _tuple(v):
    return tuple(float(x) for x in v)


def load_scenarios(path=None) -> dict[str, Scenario]:
    text = (resources.files("firmware_sim.sil") / "scenarios.toml").read_text() if path is None else open(path).read()
    raw = tomllib.loads(text)
    ref = Reference(**{k: _tuple(v) for k, v in raw.get("reference", {}).items()})
    out = {}
    for name, table in raw["scenario"].items():
        pulses = tuple(Pulse(p["start"], p["stop"], _tuple(p["torque"])) for p in table.get("pulses", []))
        saw = table.get("saw")
        saw = Saw(**{k: (_tuple(v) if isinstance(v, list) else float(v)) for k, v in saw.items()}) if saw else None
        plant = table.get("plant", {})
        plant = PlantVariation(**{k: (_tuple(v) if isinstance(v, list) else float(v)) for k, v in plant.items()})
        out[name] = Scenario(name=name, description=table.get("description", ""), seconds=float(table.get("seconds", 10.0)),
                             reference=ref, pulses=pulses, saw=saw, plant=plant,
                             x0_deg=_tuple(table.get("x0_deg", [0.0] * 6)),
                             benchmark_only=bool(table.get("benchmark_only", False)))
    return out


def scenario(name: str, **changes) -> Scenario:
    all_ = load_scenarios()
    if name not in all_:
        raise KeyError(f"unknown scenario '{name}'; known: {', '.join(all_)}")
    return replace(all_[name], **changes)
