"""Target boards as data (codegen/targets.toml): compiler, flags, float type, memory, limits."""
from __future__ import annotations

import difflib
import tomllib
from dataclasses import dataclass
from importlib import resources

from .robot import ConfigError


@dataclass(frozen=True)
class SolverCost:
    """PIL-measured instructions of one solve on a board, for one float type and problem size:
    instructions ~ fixed(H) + per_iteration(H) x iterations + per_pass(H) x polish passes, each
    linear in the horizon H (written by `make target-costs`, firmware_sim/pil/costs.py; never
    measured by `generate`).  Without per_pass the board's solver has no polish."""
    nx: int
    nu: int
    fixed: tuple[float, float]           # a + b H: a solve that iterates, apart from its iterations
    per_iteration: tuple[float, float]   # a + b H: one ADMM iteration
    horizons: tuple[int, ...]            # the horizons measured
    solves: int                          # iterating solves the fit is over
    max_rel_error: float                 # largest |model - measured| / measured over them
    per_pass: tuple[float, float] | None = None   # a + b H: one polish pass (None: not measured)

    def fixed_at(self, horizon: int) -> float:
        return self.fixed[0] + self.fixed[1] * horizon

    def per_iteration_at(self, horizon: int) -> float:
        return self.per_iteration[0] + self.per_iteration[1] * horizon

    def per_pass_at(self, horizon: int) -> float | None:
        return None if self.per_pass is None else self.per_pass[0] + self.per_pass[1] * horizon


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
    cpi: float = 0.0         # assumed cycles per instruction on the board (cpi_note says why)
    cpi_note: str = ""
    cost: tuple[tuple[str, SolverCost], ...] = ()   # (float type, measured solver cost)

    def solver_cost(self, float_type: str) -> SolverCost | None:
        return dict(self.cost).get(float_type)


def targets_file():
    return resources.files("codegen") / "targets.toml"


def parse_targets(text: str) -> dict[str, Target]:
    raw = tomllib.loads(text)
    out = {}
    for name, fields in raw.items():
        cost = tuple(sorted((ft, SolverCost(**{**c, "fixed": tuple(c["fixed"]), "per_iteration": tuple(c["per_iteration"]),
                                             "horizons": tuple(c["horizons"]),
                                             "per_pass": tuple(c["per_pass"]) if "per_pass" in c else None}))
                            for ft, c in fields.pop("cost", {}).items()))
        out[name] = Target(name=name, **{**fields, "cflags": tuple(fields["cflags"]), "cost": cost})
    return out


def _load() -> dict[str, Target]:
    return parse_targets(targets_file().read_text(encoding="utf-8"))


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
