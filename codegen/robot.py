"""Robot file → validated, frozen parameters.

One TOML file holds the physical robot (``[robot]``), the MPC tuning (``[mpc]``) and the
solver settings (``[solver]``).  :func:`load_robot` reads and validates it once; every
problem is reported as a :class:`ConfigError` whose message names the file, the field and
the reason on one line.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """Invalid robot file or settings; ``str(err)`` is a one-line message for users."""


DEFAULT_ROBOT = "pruning_robot"


def default_robot_path() -> Path:
    return Path(str(resources.files("codegen") / "robots" / f"{DEFAULT_ROBOT}.toml"))


@dataclass(frozen=True)
class RobotParams:
    name: str
    mass: float                      # kg
    inertia: tuple[float, float, float]   # Jx, Jy, Jz kg m^2
    gravity: float                   # m/s^2
    kf: float                        # N/(rad/s)^2
    km: float                        # N m/(rad/s)^2
    rotor_inertia: float             # JP kg m^2
    air_density: float               # kg/m^3
    drag_coefficient: float          # -
    drag_area: float                 # m^2
    arm_length: float                # L, m
    booster_arm: float               # L_bst, m
    lift_force: tuple[float, float]  # N, per lift rotor
    booster_force: tuple[float, float]  # N, per booster

    @property
    def hover_lift(self) -> float:
        """Force of each lift rotor at hover, N."""
        return self.mass * self.gravity / 4.0


@dataclass(frozen=True)
class MpcSettings:
    ts: float
    horizon: int
    angle_bound_deg: tuple[float, float, float]
    rate_bound_deg: tuple[float, float, float]
    stage_weight: tuple[float, ...]
    input_weight: tuple[float, ...]
    terminal_weight: str | tuple[float, ...]   # "dare" or diagonal entries


@dataclass(frozen=True)
class SolverSettings:
    max_iter: int
    eps_abs: float
    eps_rel: float
    alpha: float
    sigma: float
    rho: str | tuple[float, float]      # "auto" or (rho_input_rows, rho_state_rows)
    check_interval: int
    rho_levels: int = 5
    adapt_interval: int = 25
    eps_abs_float32: float = 1e-5
    eps_rel_float32: float = 1e-6


@dataclass(frozen=True)
class RobotConfig:
    robot: RobotParams
    mpc: MpcSettings
    solver: SolverSettings
    source: str = field(default="<memory>", compare=False)

    def replace(self, section: str, **changes: Any) -> "RobotConfig":
        """A copy with fields of one section changed, validated like the file."""
        current = dataclasses.asdict(getattr(self, section))
        current.update(changes)
        raw = {name: dataclasses.asdict(getattr(self, name)) for name in ("robot", "mpc", "solver")}
        raw[section] = current
        return _build(raw, self.source)


# --------------------------------------------------------------------------- schema
# Each field: (kind, check) where kind is "float", "int", "str", ("floats", n) or a union
# handled by the check.  Checks return an error reason or None.

def _positive(v: Any) -> str | None:
    vals = v if isinstance(v, (list, tuple)) else [v]
    return None if all(x > 0 for x in vals) else "must be positive"


def _nonneg(v: Any) -> str | None:
    vals = v if isinstance(v, (list, tuple)) else [v]
    return None if all(x >= 0 for x in vals) else "must be non-negative"


def _interval(v: Any) -> str | None:
    return None if v[0] < v[1] else f"lower bound {v[0]} is not below upper bound {v[1]}"


def _alpha(v: float) -> str | None:
    return None if 0 < v < 2 else "must lie in (0, 2)"


_SCHEMA: dict[str, dict[str, tuple[Any, Any]]] = {
    "robot": {
        "name": ("str", None),
        "mass": ("float", _positive),
        "inertia": (("floats", 3), _positive),
        "gravity": ("float", _positive),
        "kf": ("float", _positive),
        "km": ("float", _nonneg),     # 0: no reaction torque, yaw unsteerable (stabilisability check)
        "rotor_inertia": ("float", _nonneg),
        "air_density": ("float", _nonneg),
        "drag_coefficient": ("float", _nonneg),
        "drag_area": ("float", _nonneg),
        "arm_length": ("float", _positive),
        "booster_arm": ("float", _positive),
        "lift_force": (("floats", 2), _interval),
        "booster_force": (("floats", 2), _interval),
    },
    "mpc": {
        "ts": ("float", _positive),
        "horizon": ("int", _positive),
        "angle_bound_deg": (("floats", 3), _positive),
        "rate_bound_deg": (("floats", 3), _positive),
        "stage_weight": (("floats", 6), None),
        "input_weight": (("floats", 6), None),
        "terminal_weight": ("dare|floats6", None),
    },
    "solver": {
        "max_iter": ("int", _positive),
        "eps_abs": ("float", _positive),
        "eps_rel": ("float", _nonneg),
        "alpha": ("float", _alpha),
        "sigma": ("float", _positive),
        "rho": ("auto|floats2", _positive),
        "check_interval": ("int", _positive),
        "eps_abs_float32": ("float", _positive),
        "eps_rel_float32": ("float", _nonneg),
        "rho_levels": ("int", _positive),
        "adapt_interval": ("int", _positive),
    },
}

_CLASSES = {"robot": RobotParams, "mpc": MpcSettings, "solver": SolverSettings}


def _suggest(name: str, options: list[str]) -> str:
    close = difflib.get_close_matches(name, options, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _coerce(where: str, kind: Any, value: Any) -> Any:
    if kind == "str":
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {type(value).__name__}")
        return value
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if kind == "float":
        if not _is_number(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if isinstance(kind, tuple) and kind[0] == "floats":
        n = kind[1]
        if not isinstance(value, (list, tuple)) or len(value) != n or not all(_is_number(x) for x in value):
            raise ConfigError(f"{where}: expected a list of {n} finite numbers, got {value!r}")
        return tuple(float(x) for x in value)
    if kind in ("dare|floats6", "auto|floats2"):
        word, n = ("dare", 6) if kind.startswith("dare") else ("auto", 2)
        if value == word:
            return value
        if isinstance(value, str):
            raise ConfigError(f"{where}: expected \"{word}\" or a list of {n} numbers, got {value!r}")
        return _coerce(where, ("floats", n), value)
    raise AssertionError(kind)


def _build(raw: dict[str, Any], source: str) -> RobotConfig:
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: not a TOML table")
    for section in raw:
        if section not in _SCHEMA:
            raise ConfigError(f"{source}: unknown section [{section}]{_suggest(section, list(_SCHEMA))}")
    built = {}
    for section, fields in _SCHEMA.items():
        table = raw.get(section)
        if table is None:
            raise ConfigError(f"{source}: missing section [{section}]")
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: [{section}] must be a table")
        for key in table:
            if key not in fields:
                raise ConfigError(f"{source}: {section}.{key}: unknown key{_suggest(key, list(fields))}")
        values = {}
        for key, (kind, check) in fields.items():
            where = f"{source}: {section}.{key}"
            if key not in table:
                raise ConfigError(f"{where}: missing")
            value = _coerce(where, kind, table[key])
            if check is not None and not isinstance(value, str):
                reason = check(value)
                if reason:
                    raise ConfigError(f"{where}: {reason}")
            values[key] = value
        built[section] = _CLASSES[section](**values)
    config = RobotConfig(source=source, **built)
    _check_consistency(config)
    return config


def _check_consistency(config: RobotConfig) -> None:
    """Checks that involve more than one field (physics, not types)."""
    r, src = config.robot, config.source
    lo, hi = r.lift_force
    if not lo <= r.hover_lift <= hi:
        raise ConfigError(
            f"{src}: robot.lift_force: hover infeasible: weight {r.mass * r.gravity:.2f} N needs "
            f"{r.hover_lift:.2f} N per lift rotor, outside [{lo}, {hi}] N")
    blo, bhi = r.booster_force
    if not blo <= 0.0 <= bhi:
        raise ConfigError(f"{src}: robot.booster_force: hover infeasible: needs 0 N from each booster, outside [{blo}, {bhi}] N")


def config_from_tables(raw: dict[str, Any], source: str) -> RobotConfig:
    """A RobotConfig from the robot file's tables (``dataclasses.asdict`` of each section reads
    back equal), validated like the file; errors name ``source``."""
    return _build(raw, source)


def load_robot(path: str | Path | None = None) -> RobotConfig:
    """Read and validate a robot file (the shipped default when ``path`` is None)."""
    p = Path(path) if path is not None else default_robot_path()
    shown = str(path) if path is not None else p.name
    if not p.is_file():
        raise ConfigError(f"{shown}: robot file not found")
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{shown}: not valid TOML: {err}") from None
    return _build(raw, shown)
