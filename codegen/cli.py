"""mpcgen: the command line.  generate | simulate | check | report | pil | bench | campaign.

Every user error becomes one line on stderr, ``mpcgen: error: …``, and exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
from pathlib import Path

from . import progress
from .robot import ConfigError, RobotConfig, load_robot
from .targets import check_horizon, get_target

# Subcommands implemented outside this module: name -> (module, help).  Each module has
# add_arguments(parser) and run(args) -> int.  firmware_sim imports codegen, never the reverse;
# the CLI is the one place that wires the two together, importing lazily.
EXTERNAL_COMMANDS = {
    "simulate": ("firmware_sim.commands", "run the closed loop through the generated C and report"),
    "check": ("firmware_sim.commands", "compare the generated C with OSQP on random states"),
    "report": ("firmware_sim.report.command", "reproduce the paper's experiments: figures, report.json, report.md"),
    "pil": ("firmware_sim.pil.runner", "cross-compile and run the solver on an emulated Cortex-M (QEMU)"),
    "bench": ("firmware_sim.bench.command", "benchmark the generated solver against OSQP, OSQP codegen and DAQP"),
    "campaign": ("firmware_sim.campaign.command", "Monte Carlo robustness campaign on Dask"),
}


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", metavar="FILE", help="robot TOML file (default: the shipped pruning robot)")
    p.add_argument("--horizon", type=int, metavar="H", help="override mpc.horizon")
    p.add_argument("--ts", type=float, metavar="S", help="override mpc.ts (sample time, s)")


def add_generate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", default="host", help="host | cortex-m4f | cortex-m7 (default host)")
    p.add_argument("--float", dest="float_type", choices=("float", "double"),
                   help="float type of the generated C (default: the target's; double on host)")
    p.add_argument("--prefix", default="mpc", help="prefix of every exported C symbol (default mpc)")
    add_budget_argument(p)


def add_budget_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--budget-us", type=float, metavar="B",
                   help="run time of one solve on the board, microseconds: MPC_MAX_ITER is derived from it "
                        "and the board's measured cost (default: one control period, mpc.ts; host: the robot "
                        "file's cap)")


def config_from_args(args: argparse.Namespace) -> RobotConfig:
    """The robot file with the CLI's overrides applied (validated like the file)."""
    config = load_robot(args.robot)
    changes = {}
    if getattr(args, "horizon", None) is not None:
        changes["horizon"] = args.horizon
    if getattr(args, "ts", None) is not None:
        changes["ts"] = args.ts
    if changes:
        try:
            config = config.replace("mpc", **changes)
        except ConfigError as err:
            flag = "--horizon" if "horizon" in str(err) else "--ts"
            raise ConfigError(f"{flag}: {str(err).split(': ', 2)[-1]}") from None
    return config


def generate_options(args: argparse.Namespace):
    from .render import GenerateOptions  # noqa: PLC0415
    return GenerateOptions(target=args.target, float_type=args.float_type, prefix=args.prefix, budget_us=args.budget_us)


def cmd_generate(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    # Refused before numpy is even imported (the target's max_horizon); render._check_fit then
    # refuses, before condensing, what the board or the generator's memory cannot hold.
    check_horizon(get_target(args.target), config.mpc.horizon, config.source)
    from .render import generate  # noqa: PLC0415
    with progress.on_terminal():
        g = generate(config, args.out, generate_options(args))
    print(f"mpcgen: wrote {len(g.files)} files to {g.out_dir} "
          f"(prefix {g.prefix}, target {g.target.name}, {'double' if g.double else 'float'}, "
          f"H={g.data.prob.horizon}, rho {g.data.settings.rho_input:g}/{g.data.settings.rho_state:g})")
    return 0


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser; with ``only`` a command name, the other commands' modules are not imported
    (their help line stays), so `mpcgen generate` starts without loading firmware_sim."""
    parser = argparse.ArgumentParser(prog="mpcgen", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    p = sub.add_parser("generate", help="generate the static C99 solver for a robot")
    add_robot_arguments(p)
    add_generate_arguments(p)
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=cmd_generate)
    for name, (module, help_text) in EXTERNAL_COMMANDS.items():
        p = sub.add_parser(name, help=help_text)
        p.set_defaults(module=module, command=name)
        if only is not None and name != only:
            continue
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name and module.startswith(err.name):
                p.set_defaults(func=lambda a, m=module: _missing(m))
                continue
            raise
        (getattr(mod, f"add_{name}_arguments", None) or mod.add_arguments)(p)
        p.set_defaults(func=getattr(mod, f"run_{name}", getattr(mod, "run", None)))
    return parser


def _missing(module: str) -> int:
    raise ConfigError(f"this installation has no {module}")


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    parser = build_parser(only=words[0] if words and words[0] in ("generate", *EXTERNAL_COMMANDS) else None)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as err:
        print(f"mpcgen: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mpcgen: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # a known failure mode of a later stage, named in one line
        name = type(err).__name__
        if name in ("BuildError", "PilError", "CampaignError", "BenchError"):
            print(f"mpcgen: error: {err}", file=sys.stderr)
            return 2
        raise


def write_json(path: str | Path, obj) -> None:
    """Write a JSON report (the parent folder is created)."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n")
    except OSError as err:
        raise ConfigError(f"--json {path}: cannot write: {err.strerror}") from None


def scratch_dir(tag: str) -> Path:
    return Path(tempfile.mkdtemp(prefix=f"mpcgen-{tag}-"))


if __name__ == "__main__":
    sys.exit(main())
