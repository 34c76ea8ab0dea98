"""Target boards as data (codegen/targets.toml): compiler, flags, float type, memory, limits."""
from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass
from importlib import resources

from .robot import ConfigError


@dataclass(frozen=True)
class Target:
    name: str
    description: str
    cc: str
    cflags: tuple[str, ...]
    float: str               # default float type: "float" or "double"
    flash_bytes: int
    ram_bytes: int
    clock_hz: int = 0
    qemu_machine: str = ""
    max_horizon: int = 0     # 0: no stated maximum (flash_bytes / ram_bytes decide)


def _load() -> dict[str, Target]:
    raw = tomllib.loads((resources.files("codegen") / "targets.toml").read_text(encoding="utf-8"))
    return {name: Target(name=name, **{**fields, "cflags": tuple(fields["cflags"])}) for name, fields in raw.items()}


TARGETS: dict[str, Target] = _load()


def get_target(name: str) -> Target:
    if name not in TARGETS:
        close = difflib.get_close_matches(name, list(TARGETS), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise ConfigError(f"--target {name}: unknown target{hint}; known: {', '.join(TARGETS)}")
    return TARGETS[name]


def check_horizon(target: Target, horizon: int, source: str = "") -> None:
    """A ConfigError when ``horizon`` is over the target's stated max_horizon (numpy-free, so the
    CLI refuses it before importing the numerics)."""
    if target.max_horizon and horizon > target.max_horizon:
        where = f"{source}: " if source else ""
        raise ConfigError(f"{where}mpc.horizon: horizon {horizon} above the maximum {target.max_horizon} "
                          f"of target {target.name} (codegen/targets.toml max_horizon)")
