"""The campaign file (campaign.toml): what varies from one flight to the next, and when a flight passes.

All validation of a campaign file lives here (parse_campaign), one line per error naming the file,
table and key, through the TOML-validation helper the robot file uses (codegen.tomlcheck)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from codegen.tomlcheck import (ConfigError, WordOr, at_least, check_names, coerce, get_float, get_floats, ordered,
                               read_toml)

AXES = ("roll", "pitch", "yaw")


# Every drawn parameter, in the fixed order of the draws: (name in a sample's params,
# campaign.toml table, key, lowest allowed value, is the lowest value itself excluded).
PARAMETERS: tuple[tuple[str, str, str, float, bool], ...] = (
    ("inertia_scale_x", "plant", "inertia_scale", 0.0, True),
    ("inertia_scale_y", "plant", "inertia_scale", 0.0, True),
    ("inertia_scale_z", "plant", "inertia_scale", 0.0, True),
    ("mass_scale", "plant", "mass_scale", 0.0, True),
    *((f"thrust_scale_{i}", "plant", "thrust_scale", 0.0, True) for i in range(1, 7)),
    ("rotor_lag_s", "plant", "rotor_lag_s", 0.0, False),
    ("angle_noise_deg", "sensing", "angle_noise_deg", 0.0, False),
    ("rate_noise_deg_s", "sensing", "rate_noise_deg_s", 0.0, False),
    ("delay_steps", "sensing", "delay_steps", 0.0, False),
    ("pulse_start_s", "pulse", "start_s", 0.0, False),
    ("pulse_duration_s", "pulse", "duration_s", 0.0, True),
    ("pulse_scale", "pulse", "scale", -math.inf, False),
    ("saw_steady_n", "saw", "steady_n", -math.inf, False),
    ("saw_amplitude_n", "saw", "amplitude_n", 0.0, False),
    ("saw_frequency_hz", "saw", "frequency_hz", 0.0, False),
    ("saw_pitch_deg", "saw", "pitch_deg", -90.0, False),
    ("saw_yaw_deg", "saw", "yaw_deg", -180.0, False),
)
# Fixed (never drawn) keys of campaign.toml: table -> key -> kind.
VEC3 = ("floats", 3)
FIXED_KEYS = {
    "flight": {"scenario": "str", "seconds": "float", "series_interval_s": "float"},
    "saw": {"start_s": "float", "stop_s": "float", "position_m": VEC3, "direction": VEC3},
    "pass": {"rms_error_deg": VEC3, "input_bound_violation_n": "float",
             "max_iterations": WordOr("cap", "int"), "beyond_authority_s": "float"},
}


@dataclass(frozen=True)
class Draw:
    """How one parameter is drawn: uniform in [low, high] (fixed when equal) or a choice."""
    low: float = 0.0
    high: float = 0.0
    choice: tuple[float, ...] = ()

    def value(self, u: float) -> float:
        """The parameter for the unit draw u in [0, 1)."""
        if self.choice:
            return self.choice[min(int(u * len(self.choice)), len(self.choice) - 1)]
        return self.low + (self.high - self.low) * u

    @property
    def varies(self) -> bool:
        return len(set(self.choice)) > 1 if self.choice else self.high > self.low

    def describe(self) -> str:
        if self.choice:
            return "one of " + ", ".join(f"{v:g}" for v in self.choice)
        return f"{self.low:g}" if not self.varies else f"uniform [{self.low:g}, {self.high:g}]"


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign file: the draws, the fixed flight and the pass thresholds."""
    draws: tuple[tuple[str, Draw], ...]          # in PARAMETERS order
    scenario: str
    seconds: float
    series_interval_s: float
    saw_start_s: float
    saw_stop_s: float
    saw_position_m: tuple[float, float, float]
    saw_direction: tuple[float, float, float]
    rms_error_deg: tuple[float, float, float]
    input_bound_violation_n: float
    max_iterations: int | None                   # None: the solver's own cap
    beyond_authority_s: float                    # a failed flight whose needed torque left the rotors'
                                                 # authority this long (cumulative) was impossible
    record: dict                                 # the merged tables, as written to campaign.json

    def draw(self, name: str) -> Draw:
        return dict(self.draws)[name]


def default_campaign_path() -> Path:
    return Path(str(resources.files("firmware_sim.campaign") / "campaign.toml"))


def _parse_draw(where: str, value) -> Draw:
    """A number (fixed), [low, high] (uniform) or { choice = [...] }."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        v = get_float(where, value)
        return Draw(v, v)
    if isinstance(value, list):
        lo, hi = get_floats(where, value, 2)
        reason = ordered((lo, hi))
        if reason:
            raise ConfigError(f"{where}: {reason}")
        return Draw(lo, hi)
    if isinstance(value, dict):
        check_names(value, ["choice"], lambda k: f"{where}: unknown key '{k}' in a choice")
        return Draw(choice=get_floats(where, value.get("choice")))
    raise ConfigError(f"{where}: expected a number, [low, high] or {{ choice = [...] }}, got {value!r}")


def _check_low(where: str, draw: Draw, lowest: float, strict: bool) -> None:
    reason = at_least(lowest, strict)(list(draw.choice or (draw.low,)))
    if reason:
        raise ConfigError(f"{where}: {reason}")


def _fixed(where: str, kind, value):
    out = coerce(where, kind, value)
    if kind == "str" and not out:
        raise ConfigError(f"{where}: expected a name, got {value!r}")
    if isinstance(kind, WordOr):
        if out == "cap":
            return None
        if out < 0:
            raise ConfigError(f"{where}: expected \"cap\" or a whole number of iterations >= 0, got {value!r}")
    return out


def parse_campaign(raw: dict, shown: str = "campaign") -> CampaignSpec:
    """Validate campaign tables (already merged over the defaults) into a CampaignSpec."""
    drawn_keys: dict[str, set[str]] = {}
    for _, table, key, _, _ in PARAMETERS:
        drawn_keys.setdefault(table, set()).add(key)
    tables = set(drawn_keys) | set(FIXED_KEYS)
    check_names(raw, sorted(tables), lambda t: f"{shown}: unknown table [{t}]")
    for table, body in raw.items():
        if not isinstance(body, dict):
            raise ConfigError(f"{shown}: [{table}] must be a table")
        known = sorted(drawn_keys.get(table, set()) | set(FIXED_KEYS.get(table, {})))
        check_names(body, known, lambda k, t=table: f"{shown}: [{t}] unknown key '{k}'")
    for table in tables:
        for key in drawn_keys.get(table, set()) | set(FIXED_KEYS.get(table, {})):
            if key not in raw.get(table, {}):
                raise ConfigError(f"{shown}: [{table}] {key} is missing")
    draws = []
    for name, table, key, lowest, strict in PARAMETERS:
        where = f"{shown}: [{table}] {key}"
        d = _parse_draw(where, raw[table][key])
        _check_low(where, d, lowest, strict)
        if name == "delay_steps":
            vals = d.choice or (d.low, d.high)
            if any(v != int(v) or v > 100 for v in vals) or (not d.choice and d.varies):
                raise ConfigError(f"{where}: whole control steps (0-100), as a number or {{ choice = [...] }}")
        draws.append((name, d))
    fx = {table: {key: _fixed(f"{shown}: [{table}] {key}", kind, raw[table][key]) for key, kind in keys.items()}
          for table, keys in FIXED_KEYS.items()}
    f, saw, thr = fx["flight"], fx["saw"], fx["pass"]
    if not f["seconds"] > 1.0:
        raise ConfigError(f"{shown}: [flight] seconds must be more than 1 s (the RMS error is taken after the first second)")
    if not 0 < f["series_interval_s"] <= f["seconds"]:
        raise ConfigError(f"{shown}: [flight] series_interval_s must be in (0, seconds]")
    if not 0 <= saw["start_s"] <= saw["stop_s"]:
        raise ConfigError(f"{shown}: [saw] needs 0 <= start_s <= stop_s")
    if not np.linalg.norm(saw["direction"]) > 0:
        raise ConfigError(f"{shown}: [saw] direction must not be zero")
    if not all(v > 0 for v in thr["rms_error_deg"]) or thr["input_bound_violation_n"] < 0:
        raise ConfigError(f"{shown}: [pass] thresholds must be positive")
    if not thr["beyond_authority_s"] > 0:
        raise ConfigError(f"{shown}: [pass] beyond_authority_s must be positive (seconds)")
    return CampaignSpec(
        draws=tuple(draws), scenario=f["scenario"], seconds=f["seconds"], series_interval_s=f["series_interval_s"],
        saw_start_s=saw["start_s"], saw_stop_s=saw["stop_s"], saw_position_m=saw["position_m"],
        saw_direction=saw["direction"], rms_error_deg=thr["rms_error_deg"],
        input_bound_violation_n=thr["input_bound_violation_n"], max_iterations=thr["max_iterations"],
        beyond_authority_s=thr["beyond_authority_s"],
        record=json.loads(json.dumps(raw)))


def load_campaign(path: str | Path | None = None) -> CampaignSpec:
    """The shipped campaign.toml, overridden key by key by the file at ``path`` if given."""
    merged = read_toml(default_campaign_path(), "campaign.toml", "campaign file")
    shown = "campaign.toml"
    if path is not None:
        shown = str(path)
        user = read_toml(Path(path), shown, "campaign file")
        for table, body in user.items():
            if not isinstance(body, dict):
                raise ConfigError(f"{shown}: [{table}] must be a table")
            merged.setdefault(table, {}).update(body)
    return parse_campaign(merged, shown)
