"""Robot file → validated, frozen parameters.

One TOML file holds the physical robot (``[robot]``), the MPC tuning (``[mpc]``) and the
solver settings (``[solver]``).  :func:`load_robot` reads and validates it once (with the
shared helper :mod:`codegen.tomlcheck`); every problem is reported as a :class:`ConfigError`
whose message names the file, the field and the reason on one line.  The schema is versioned
(``schema = N`` at the top, absent = 1): see ``_SCHEMA`` and ``RETIRED`` below.
"""
from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from .tomlcheck import (REQUIRED, ConfigError, Field, Retired, WordOr, check_names, interval, nonneg,
                        open_interval, positive, read_table, read_toml, retire, schema_version)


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
    polish_eps: float = 1e-3


@dataclass(frozen=True)
class EstimatorFileSettings:
    """[estimator] (optional, issue 11): the offset-free, delay-aware <prefix>_step; absent = off."""
    enabled: bool = False
    feedforward: bool = False
    delay_steps: int = 0
    max_delay_steps: Any = "nominal"
    angle_noise_deg: float = 0.1
    rate_noise_deg_s: float = 0.5
    state_process_std: float = 1e-2
    disturbance_accel_std: float = 0.1


@dataclass(frozen=True)
class RobotConfig:
    robot: RobotParams
    mpc: MpcSettings
    solver: SolverSettings
    estimator: EstimatorFileSettings = EstimatorFileSettings()
    source: str = field(default="<memory>", compare=False)
    notices: tuple[str, ...] = field(default=(), compare=False)   # retired keys read (load_robot)

    def replace(self, section: str, **changes: Any) -> "RobotConfig":
        """A copy with fields of one section changed, validated like the file."""
        current = dataclasses.asdict(getattr(self, section))
        current.update(changes)
        raw = {name: dataclasses.asdict(getattr(self, name)) for name in ("robot", "mpc", "solver", "estimator")}
        raw[section] = current
        raw["schema"] = SCHEMA_VERSION       # the fields are today's: no retired-key mapping
        return _build(raw, self.source)


# --------------------------------------------------------------------------- schema
# The robot file's schema, version SCHEMA_VERSION.  A file may say `schema = N` at the top; a
# file without it is schema 1 (every file written before versions existed).  Rules that keep
# old files working (README "Robot file schema"):
# - a new key gets a default (Field.default), documented in its doc string;
# - a key that is renamed, dropped or changes meaning is listed in RETIRED with the version
#   that retires it (bump SCHEMA_VERSION then): files of an older schema get the mapping and a
#   one-line notice, files of the new schema read the key with its new meaning (or as unknown).

SCHEMA_VERSION = 1

_alpha = open_interval(0.0, 2.0)

_SCHEMA: dict[str, dict[str, Field]] = {
    "robot": {
        "name": Field("str"),
        "mass": Field("float", positive),
        "inertia": Field(("floats", 3), positive),
        "gravity": Field("float", positive),
        "kf": Field("float", positive),
        "km": Field("float", nonneg),     # 0: no reaction torque, yaw unsteerable (stabilisability check)
        "rotor_inertia": Field("float", nonneg),
        "air_density": Field("float", nonneg),
        "drag_coefficient": Field("float", nonneg),
        "drag_area": Field("float", nonneg),
        "arm_length": Field("float", positive),
        "booster_arm": Field("float", positive),
        "lift_force": Field(("floats", 2), interval),
        "booster_force": Field(("floats", 2), interval),
    },
    "mpc": {
        "ts": Field("float", positive),
        "horizon": Field("int", positive),
        "angle_bound_deg": Field(("floats", 3), positive),
        "rate_bound_deg": Field(("floats", 3), positive),
        "stage_weight": Field(("floats", 6)),
        "input_weight": Field(("floats", 6)),
        "terminal_weight": Field(WordOr("dare", ("floats", 6)), None, "dare",
                                 "the discrete algebraic Riccati solution (infinite-horizon cost-to-go)"),
    },
    "solver": {
        "max_iter": Field("int", positive, 2000, "iteration cap"),
        "eps_abs": Field("float", positive, 1e-7, "eq (33) absolute tolerance, double solver generated without the polish"),
        "eps_rel": Field("float", nonneg, 1e-8, "eq (33) relative tolerance, double solver without the polish"),
        "polish_eps": Field("float", positive, 1e-3, "eq (33) tolerance (abs = rel) at which the solvers try their KKT-checked polish"),
        "alpha": Field("float", _alpha, 1.6, "over-relaxation"),
        "sigma": Field("float", positive, 1e-6, "proximal weight on the primal"),
        "rho": Field(WordOr("auto", ("floats", 2)), positive, "auto", "tuned at generation"),
        "check_interval": Field("int", positive, 1, "stopping test every iteration"),
        "eps_abs_float32": Field("float", positive, 1e-5, "eq (33) absolute tolerance, float solver generated without the polish"),
        "eps_rel_float32": Field("float", nonneg, 1e-6, "eq (33) relative tolerance, float solver without the polish"),
        "rho_levels": Field("int", positive, 5, "rho ladder x 10^-2 ... 10^2"),
        "adapt_interval": Field("int", positive, 25, "ladder step every 25 iterations"),
    },
    "estimator": {
        "enabled": Field("bool", None, False, "off: no <prefix>_step, today's solver exactly"),
        "feedforward": Field("bool", None, False, "input weight centred on hover, not on the reference's inputs"),
        "delay_steps": Field("int", nonneg, 0, "nominal measurement delay of the flight computer, steps"),
        "max_delay_steps": Field(WordOr("nominal", "int"), nonneg, "nominal",
                                 "the delay is delay_steps exactly; a number: the delay lies in [delay_steps, "
                                 "max_delay_steps] and <prefix>_step identifies it from the measurements"),
        "angle_noise_deg": Field("float", positive, 0.1, "measurement noise on the angles (1 sigma), deg"),
        "rate_noise_deg_s": Field("float", positive, 0.5, "measurement noise on the rates (1 sigma), deg/s"),
        "state_process_std": Field("float", positive, 1e-2, "model error per step on each state, rad, rad/s"),
        "disturbance_accel_std": Field("float", positive, 0.1,
                                       "disturbance random walk per step, as angular acceleration, rad/s^2"),
    },
}

# Retired keys, oldest first: Retired(table, key, since=the schema version that retires it,
# replacement=key of the same table or None, reason, convert=old value -> new).  None yet in
# schema 1.  Example (a rename in schema 2):
#   Retired("solver", "eps_abs_f32", 2, "eps_abs_float32", "renamed"),
RETIRED: tuple[Retired, ...] = ()

_CLASSES = {"robot": RobotParams, "mpc": MpcSettings, "solver": SolverSettings, "estimator": EstimatorFileSettings}


def _notify(message: str) -> None:
    print(f"mpcgen: notice: {message}", file=sys.stderr)


def _build(raw: dict[str, Any], source: str, notices: list[str] | None = None) -> RobotConfig:
    if not isinstance(raw, dict):
        raise ConfigError(f"{source}: not a TOML table")
    version = schema_version(raw, SCHEMA_VERSION, source)
    notices = [] if notices is None else notices
    raw = retire(raw, RETIRED, version, source, notices.append)
    check_names((k for k in raw if k != "schema"), [*_SCHEMA, "schema"], lambda k: f"{source}: unknown section [{k}]")
    built = {}
    for section, fields in _SCHEMA.items():
        required = any(f.default is REQUIRED for f in fields.values())
        if section not in raw and required:
            raise ConfigError(f"{source}: missing section [{section}]")
        values = read_table(raw.get(section, {}), fields, lambda k, s=section: f"{source}: {s}.{k}",
                            f"{source}: [{section}]")
        built[section] = _CLASSES[section](**values)
    config = RobotConfig(source=source, notices=tuple(notices), **built)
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
    e = config.estimator
    if e.feedforward and not e.enabled:
        raise ConfigError(f"{src}: estimator.feedforward: needs estimator.enabled = true (both run in <prefix>_step)")
    if e.delay_steps and not e.enabled:
        raise ConfigError(f"{src}: estimator.delay_steps: needs estimator.enabled = true (delay compensation runs in <prefix>_step)")
    if e.delay_steps > 20:
        raise ConfigError(f"{src}: estimator.delay_steps: {e.delay_steps} steps, at most 20")
    if e.max_delay_steps != "nominal":
        if not e.enabled:
            raise ConfigError(f"{src}: estimator.max_delay_steps: needs estimator.enabled = true "
                              "(the delay is identified in <prefix>_step)")
        if not e.delay_steps <= e.max_delay_steps <= 20:
            raise ConfigError(f"{src}: estimator.max_delay_steps: {e.max_delay_steps}, must lie in "
                              f"[delay_steps = {e.delay_steps}, 20]")


def config_from_tables(raw: dict[str, Any], source: str) -> RobotConfig:
    """A RobotConfig from the robot file's tables (``dataclasses.asdict`` of each section reads
    back equal), validated like the file; errors name ``source``."""
    return _build(raw, source)


def load_robot(path: str | Path | None = None, notify: Callable[[str], None] | None = _notify) -> RobotConfig:
    """Read and validate a robot file (the shipped default when ``path`` is None).  Notices (a
    retired key read as its replacement) go to ``notify`` (default: one line each on stderr;
    None: silent) and stay in ``config.notices``."""
    p = Path(path) if path is not None else default_robot_path()
    shown = str(path) if path is not None else p.name
    raw = read_toml(p, shown, "robot file")
    config = _build(raw, shown)
    if notify is not None:
        for message in config.notices:
            notify(message)
    return config
