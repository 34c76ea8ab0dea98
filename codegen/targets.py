"""Target boards as data (codegen/targets.toml): compiler, flags, float type, memory."""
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
