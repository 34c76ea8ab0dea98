"""`mpcgen campaign`: the arguments, checked, handed to the campaign room (firmware_sim.campaign.run).

    mpcgen campaign --samples N --seed S [--workers K | --scheduler tcp://HOST:PORT] --out DIR

The same command with the same --out resumes a campaign that was stopped (killed client, lost
scheduler), and with a larger --samples extends a finished one."""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from codegen.cli import add_robot_arguments, config_from_args
from codegen.robot import ConfigError

_SCHEDULER_RE = re.compile(r"^[a-z][a-z0-9+]*://\S+:\d+$")


def add_campaign_arguments(p: argparse.ArgumentParser) -> None:
    from firmware_sim.solver import add_solver_argument  # noqa: PLC0415
    add_robot_arguments(p)
    add_solver_argument(p)
    p.add_argument("--samples", type=int, default=100, metavar="N", help="number of flights (default 100)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed (default 0)")
    p.add_argument("--scheduler", default="local", metavar="ADDR",
                   help="'local' (a LocalCluster, default) or a running scheduler, tcp://HOST:PORT")
    p.add_argument("--workers", type=int, metavar="K",
                   help="worker processes of the local cluster, one thread each (default: the CPU count)")
    p.add_argument("--seconds", type=float, metavar="T", help="flight time (default: the campaign file's, 10 s)")
    p.add_argument("--campaign-toml", metavar="FILE",
                   help="ranges and pass thresholds overriding firmware_sim/campaign/campaign.toml key by key")
    p.add_argument("--float", dest="float_type", choices=("float", "double"),
                   help="float type of the generated C (default double)")
    p.add_argument("--quiet", action="store_true", help="no progress (bar or lines) on stderr")
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output folder (samples.jsonl as it runs; campaign.json, campaign.md, figures at the end); "
                        "the same folder resumes or extends")


def _check(args: argparse.Namespace) -> None:
    if args.samples <= 0:
        raise ConfigError(f"--samples {args.samples}: must be positive")
    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed}: must be >= 0")
    if args.workers is not None and args.workers <= 0:
        raise ConfigError(f"--workers {args.workers}: must be positive")
    if args.scheduler != "local":
        if not _SCHEDULER_RE.match(args.scheduler):
            raise ConfigError(f"--scheduler {args.scheduler}: expected 'local' or tcp://HOST:PORT")
        if args.workers is not None:
            raise ConfigError("--workers sets the local cluster's size; a --scheduler brings its own workers")
    if args.seconds is not None and not args.seconds > 1.0:
        raise ConfigError(f"--seconds {args.seconds}: must be more than 1 s (the RMS error is taken after the first second)")
    if args.solver:
        for flag, value in (("--robot", args.robot), ("--horizon", args.horizon), ("--ts", args.ts),
                            ("--float", args.float_type)):
            if value is not None:
                raise ConfigError(f"{flag}: not used with --solver (the folder was generated for its own robot)")


def _controller(args: argparse.Namespace):
    """The nominal controller through firmware_sim.solver: the --solver folder loaded, or the robot
    file generated (once per process)."""
    from firmware_sim.campaign.sample import controller_of, nominal_controller  # noqa: PLC0415
    if args.solver:
        from firmware_sim.solver import from_args  # noqa: PLC0415
        with from_args(args, tag="campaign") as loaded:
            return controller_of(loaded, {"solver_folder": str(Path(args.solver).resolve()), "robot_file": None,
                                          "horizon_override": None, "ts_override": None})
    robot = None if args.robot is None else str(Path(args.robot).resolve())
    return nominal_controller(config_from_args(args), args.float_type or "double",
                              {"robot_file": robot, "horizon_override": args.horizon, "ts_override": args.ts})


def run_campaign(args: argparse.Namespace) -> int:
    from firmware_sim.campaign.draws import make_plan  # noqa: PLC0415
    from firmware_sim.campaign.run import run_campaign as run, summary_line  # noqa: PLC0415
    from firmware_sim.campaign.spec import load_campaign  # noqa: PLC0415
    from firmware_sim.campaign.store import check_folder  # noqa: PLC0415
    _check(args)
    check_folder(Path(args.out))
    spec = load_campaign(args.campaign_toml)
    plan = make_plan(spec, args.seed, args.seconds)
    controller = _controller(args)
    doc = run(Path(args.out), args.samples, plan, controller, args.scheduler, args.workers, progress=not args.quiet)
    print(summary_line(doc, Path(args.out)))
    return 0


if __name__ == "__main__":
    sys.exit("use: mpcgen campaign (see mpcgen campaign --help)")
