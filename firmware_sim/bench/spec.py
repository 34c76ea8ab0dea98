"""What `mpcgen bench` measures: the solvers, their labels, the tolerance, and the validated
request (horizons, steps, passes, scenario, solver folder) every later stage reads.

Labels name the installed versions (importlib.metadata), never a version typed into the code."""
from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

from codegen.robot import ConfigError

SOLVER_NAMES = ("generated_f64", "generated_f32", "osqp_python", "osqp_codegen", "osqp_codegen_first_step_rho",
                "daqp")
GENERATED_KINDS = {"generated_f64": "f64", "generated_f32": "f32"}
TOLERANCE = 1e-2          # N: an answer is "exact enough" within this of the exact optimum
OSQP_EPS = 1e-5           # eps_abs = eps_rel of OSQP (Python and generated C)
MAX_HORIZON = 50          # the dense condensed QP of OSQP and DAQP grows with H^2 (H = 30: 0.85 MB workspace)
DEFAULT_HORIZONS = (10, 20, 30)
PNG_NAME = "bench_time_vs_horizon.png"
MD_NAME = "BENCHMARKS.md"
PIL_PERIOD_S = 0.01       # the control period the worst solve should fit on the Cortex-M4F (10 ms)


class BenchError(RuntimeError):
    """A stage of the benchmark failed (compiler, harness, a solver): one line for the user."""


def package_version(name: str) -> str:
    """The installed version of a distribution ("not installed" when it is absent)."""
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "not installed"


def solver_labels() -> dict[str, str]:
    osqp, daqp = package_version("osqp"), package_version("daqp")
    return {
        "generated_f64": "mpcgen C, float64",
        "generated_f32": "mpcgen C, float32",
        "osqp_python": f"OSQP {osqp} Python",
        "osqp_codegen": f"OSQP {osqp} generated C, swept fixed ρ",
        "osqp_codegen_first_step_rho": f"OSQP {osqp} generated C, ρ of its first step",
        "daqp": f"DAQP {daqp} (Python)",
    }


SOLVER_LABELS = solver_labels()


@dataclass(frozen=True)
class BenchSpec:
    """One benchmark request, validated: every field is usable as it is."""
    horizons: tuple[int, ...]          # ignored with a solver folder: the room benchmarks its horizon
    solvers: tuple[str, ...]           # in SOLVER_NAMES order
    steps: int                         # closed-loop steps recorded per horizon
    repeats: int                       # timed passes over the sequence
    scenario: str                      # scenario flown to record the QPs
    pil: bool                          # also count instructions on the emulated Cortex-M4F
    out: Path                          # folder for BENCHMARKS.md and the PNG
    json: Path                         # the results
    solver_folder: Path | None = None  # --solver DIR: benchmark this generated folder
    command: str = "mpcgen bench"
    scenarios: tuple[str, ...] | None = None   # --scenarios: the report's scenarios.NAME layout


def parse_list(text: str, flag: str, convert, allowed=None) -> list:
    """A comma-separated list, each item converted; unknown or repeated items are one-line errors."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ConfigError(f"{flag} {text!r}: empty list")
    out = []
    for t in items:
        try:
            v = convert(t)
        except ValueError:
            raise ConfigError(f"{flag} {text}: '{t}' is not valid") from None
        if allowed is not None and v not in allowed:
            raise ConfigError(f"{flag} {text}: unknown '{t}'; known: {', '.join(allowed)}")
        if v in out:
            raise ConfigError(f"{flag} {text}: '{t}' given twice")
        out.append(v)
    return out


def check_horizons(horizons: list[int], text: str) -> None:
    if any(h < 1 for h in horizons):
        raise ConfigError(f"--horizons {text}: horizons must be positive")
    if any(h > MAX_HORIZON for h in horizons):
        raise ConfigError(f"--horizons {text}: at most {MAX_HORIZON} (OSQP's generated C and DAQP work on the dense "
                          "condensed QP, whose size grows with H^2)")


def solvers_for_folder(requested: tuple[str, ...] | None, double: bool) -> tuple[str, ...]:
    """With --solver DIR only that folder's generated solver exists (its own float type): the
    other generated variant is dropped from the default list and refused when asked for."""
    own = "generated_f64" if double else "generated_f32"
    other = "generated_f32" if double else "generated_f64"
    if requested is None:
        return tuple(n for n in SOLVER_NAMES if n != other)
    if other in requested:
        raise ConfigError(f"--solvers {other}: the --solver folder is a {'float64' if double else 'float32'} "
                          f"solver ({own}); bench generates no other variant when --solver is given")
    return requested


def scenario_view(report: dict, name: str) -> dict:
    """One scenario of a ``--scenarios`` report in the single-scenario layout (what the Markdown,
    the plot and the caveats read)."""
    view = {k: v for k, v in report.items() if k != "scenarios"}
    view.update(report["scenarios"][name])
    return view


def png_name(report: dict, name: str | None = None) -> str:
    """The PNG of one scenario (``--scenarios``) or of the run."""
    return PNG_NAME if name is None or "scenarios" not in report else PNG_NAME.replace(".png", f"_{name}.png")
