"""`mpcgen bench`: the generated solver against OSQP (Python and its own generated C) and DAQP on
the identical sequence of QPs recorded from the paper's closed loop.  This module only parses the
arguments into a BenchSpec and calls the room (run.bench, then output.publish).

The room: spec.py (what is measured), sequence.py (record the QPs, exact optima), adapters/ (one
per peer solver), harness.py (the C timing harness), stats.py (statistics, caveats), pil_hook.py
(--pil), markdown.py / plot.py / output.py (BENCHMARKS.md, PNG, JSON)."""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from codegen.cli import add_robot_arguments, config_from_args
from codegen.output import check_out_dir
from codegen.robot import ConfigError

from .spec import (DEFAULT_HORIZONS, SOLVER_NAMES, BenchError, BenchSpec, check_horizons,  # noqa: F401
                   parse_list)


def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    from firmware_sim.solver import add_solver_argument  # noqa: PLC0415
    add_robot_arguments(p)
    add_solver_argument(p)
    p.add_argument("--horizons", metavar="LIST", help="comma-separated horizons (default 10,20,30; "
                   "--horizon H alone means --horizons H; with --solver: that folder's horizon)")
    p.add_argument("--out", default="out/bench", metavar="DIR",
                   help="folder for BENCHMARKS.md and its PNG (default out/bench)")
    p.add_argument("--json", metavar="FILE", help="write the results here (default DIR/bench.json)")
    p.add_argument("--steps", type=int, default=1000, metavar="N",
                   help="closed-loop steps recorded per horizon (default 1000 = the paper's 10 s)")
    p.add_argument("--repeats", type=int, default=5, metavar="R",
                   help="timed passes over the sequence; each step's time is its median over them (default 5)")
    p.add_argument("--scenario", default=None,
                   help="scenario flown to record the QPs (default pulse: tracking + pulse torques)")
    p.add_argument("--scenarios", metavar="LIST",
                   help="comma-separated scenarios (e.g. tracking,sawing): every solver on each one's sequence, "
                        "the JSON under scenarios.NAME (replaces --scenario)")
    p.add_argument("--solvers", metavar="LIST", help=f"subset of {','.join(SOLVER_NAMES)} (default all; with "
                   "--solver: all but the other float type)")
    p.add_argument("--pil", action="store_true",
                   help="also count the generated float32 solver's instructions per solve on the "
                        "emulated Cortex-M4F (needs the firmware_sim.pil harness)")


def _horizons(args: argparse.Namespace) -> tuple[int, ...]:
    if args.horizons is not None:
        if args.horizon is not None:
            raise ConfigError("--horizon and --horizons: give one of them")
        horizons = parse_list(args.horizons, "--horizons", int)
        check_horizons(horizons, args.horizons)
        return tuple(horizons)
    if args.horizon is not None:
        check_horizons([args.horizon], str(args.horizon))
        return (args.horizon,)
    return DEFAULT_HORIZONS


def _command_line() -> str:
    return "mpcgen bench " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["bench"] else "mpcgen bench"


def spec_from_args(args: argparse.Namespace) -> tuple[BenchSpec, object]:
    """The validated request and the robot file (None with --solver), before any work."""
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    from .harness import host_compiler  # noqa: PLC0415
    from .spec import solvers_for_folder  # noqa: PLC0415
    folder = getattr(args, "solver", None)
    horizons = _horizons(args)
    requested = None if args.solvers is None else tuple(parse_list(args.solvers, "--solvers", str, SOLVER_NAMES))
    if args.steps < 1:
        raise ConfigError(f"--steps {args.steps}: must be positive")
    if args.repeats < 1:
        raise ConfigError(f"--repeats {args.repeats}: must be positive")
    scenarios = None
    if args.scenarios is not None:
        if args.scenario is not None:
            raise ConfigError("--scenario and --scenarios: give one of them")
        scenarios = tuple(parse_list(args.scenarios, "--scenarios", str))
        for name in scenarios:
            try:
                scenario(name)
            except KeyError as err:
                raise ConfigError(f"--scenarios: {err.args[0]}") from None
    name = args.scenario or "pulse"
    try:
        scenario(name)
    except KeyError as err:
        raise ConfigError(f"--scenario: {err.args[0]}") from None
    config = None
    if folder:
        given = [f for f, v in (("--robot", args.robot), ("--horizon", args.horizon), ("--horizons", args.horizons),
                                ("--ts", args.ts)) if v is not None]
        if given:
            raise ConfigError(f"--solver and {given[0]}: the generated folder fixes the robot, horizon and ts")
        if args.pil:
            raise ConfigError("--solver and --pil: the PIL cross-builds its own solver; run `mpcgen pil` on the folder")
        if not Path(folder).is_dir():
            raise ConfigError(f"--solver {folder}: not a folder")
        double = _folder_is_double(Path(folder))
        solvers = solvers_for_folder(requested, double)
    else:
        solvers = requested or SOLVER_NAMES
        args_h, args.horizon = args.horizon, None
        config = config_from_args(args)          # --ts and --robot; horizons are applied per run
        args.horizon = args_h
        for h in horizons:
            config.replace("mpc", horizon=h)     # validates every horizon before any work
    out = Path(args.out)
    json_path = Path(args.json) if args.json else out / "bench.json"
    check_out_dir(out)
    check_out_dir(json_path.parent, "--json")
    if json_path.is_dir():
        raise ConfigError(f"--json {json_path}: is a folder")
    if shutil.which(host_compiler()) is None:
        raise ConfigError(f"the host compiler {host_compiler()} is not installed (Debian package gcc)")
    solvers = tuple(n for n in SOLVER_NAMES if n in solvers)
    return BenchSpec(horizons=horizons, solvers=solvers, steps=args.steps, repeats=args.repeats,
                     scenario=scenarios[0] if scenarios else name, scenarios=scenarios, pil=args.pil,
                     out=out, json=json_path,
                     solver_folder=Path(folder) if folder else None, command=_command_line()), config


def _folder_is_double(folder: Path) -> bool:
    """The float type a generated folder records (its context JSON), read before loading it."""
    from .sequence import context_of  # noqa: PLC0415
    try:
        return context_of(folder)["float"] == "double"
    except (BenchError, OSError, ValueError, KeyError) as err:
        raise ConfigError(f"--solver {folder}: not a generated folder ({err})") from None


def run_bench(args: argparse.Namespace) -> int:
    from .markdown import table  # noqa: PLC0415
    from .output import publish  # noqa: PLC0415
    from .run import bench  # noqa: PLC0415
    spec, config = spec_from_args(args)
    report = bench(spec, config)
    paths = publish(report, spec.out, spec.json)
    print(table(report))
    print(f"bench: wrote {', '.join(map(str, paths))}")
    return 0


if __name__ == "__main__":
    sys.exit("use: mpcgen bench")
