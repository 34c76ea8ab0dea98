"""`mpcgen report`: the paper's experiments through the generated C, as figures, report.json and
report.md (the paper's claims beside our measurements).  This module only parses the arguments
into a ReportRequest and calls the room (run.report).

The room: spec.py (plan, claims, checks), flights.py (fly, replay), metrics.py (per-scenario
numbers), figures.py / markdown.py / output.py (PNG, report.md, report.json), run.py (the order)."""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from pathlib import Path

from codegen.robot import ConfigError

from .spec import DEFAULT_OUT, ReportRequest, _fmt


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    from codegen.cli import add_robot_arguments  # noqa: PLC0415
    from firmware_sim.solver import add_solver_argument  # noqa: PLC0415
    add_robot_arguments(p)
    add_solver_argument(p)
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder for report.md, report.json, figures/ (default {DEFAULT_OUT})")
    p.add_argument("--scenarios", metavar="LIST",
                   help="comma-separated subset of firmware_sim/sil/scenarios.toml "
                        "(default: all but the benchmark-only ones, e.g. sawing)")
    p.add_argument("--seconds", type=float, metavar="T",
                   help="fly every scenario for T s instead of its own duration (quick looks, tests)")
    p.add_argument("--pil-json", metavar="FILE",
                   help="a JSON object of processor-in-the-loop numbers (mpcgen pil) to add to the report")


def _parse_scenarios(text: str | None, known: dict) -> list:
    if text is None:
        return [s for s in known.values() if not s.benchmark_only]
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise ConfigError(f"--scenarios '{text}': name at least one of {', '.join(known)}")
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ConfigError(f"--scenarios: unknown scenario '{unknown[0]}'; known: {', '.join(known)}")
    return [known[n] for n in dict.fromkeys(names)]


def _read_pil(path: str | None):
    if path is None:
        return None
    try:
        data = json.loads(Path(path).read_text())
    except OSError as err:
        raise ConfigError(f"--pil-json {path}: cannot read: {err.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"--pil-json {path}: not JSON: {err}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"--pil-json {path}: expected a JSON object, got {type(data).__name__}")
    return data




def _command(args: argparse.Namespace) -> str:
    argv = ["mpcgen", "report", "--out", str(args.out)]
    for flag, v in (("--robot", args.robot), ("--horizon", args.horizon), ("--ts", args.ts),
                    ("--solver", args.solver), ("--scenarios", args.scenarios), ("--seconds", args.seconds),
                    ("--pil-json", args.pil_json)):
        if v is not None:
            argv += [flag, str(v)]
    return " ".join(argv)


def request_from_args(args: argparse.Namespace) -> ReportRequest:
    """The validated request; nothing is written or compiled yet."""
    from codegen.cli import config_from_args  # noqa: PLC0415
    from codegen.output import check_out_dir  # noqa: PLC0415
    from firmware_sim.sil.scenarios import load_scenarios  # noqa: PLC0415
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ConfigError(f"--seconds {args.seconds}: must be a positive number of seconds")
    config, folder = None, getattr(args, "solver", None)
    if folder:
        given = [f for f, v in (("--robot", args.robot), ("--horizon", args.horizon), ("--ts", args.ts))
                 if v is not None]
        if given:
            raise ConfigError(f"--solver and {given[0]}: the generated folder fixes the robot, horizon and ts")
        if not Path(folder).is_dir():
            raise ConfigError(f"--solver {folder}: not a folder")
    else:
        config = config_from_args(args)
    known = load_scenarios()
    selected = _parse_scenarios(args.scenarios, known)
    if args.seconds is not None:
        selected = [replace(s, seconds=args.seconds) for s in selected]
    pil = _read_pil(args.pil_json)
    check_out_dir(args.out)
    return ReportRequest(out=Path(args.out), selected=tuple(selected), known=known, config=config,
                         solver_folder=Path(folder) if folder else None, pil=pil, pil_source=args.pil_json,
                         command=_command(args))


def run_report(args: argparse.Namespace) -> int:
    from .run import report  # noqa: PLC0415
    req = request_from_args(args)
    doc = report(req)
    for name, s in doc["scenarios"].items():
        r = s["rms_error_deg"]
        its = s["iterations"]
        print(f"{name}: RMS roll/pitch/yaw {_fmt(r['roll'])}/{_fmt(r['pitch'])}/{_fmt(r['yaw'])} deg, iterations "
              f"max {its['max']} (first 0.5 s {its['max_first_0_5s']}, median after {its['median_after_0_5s']:g}), "
              f"OSQP diff {_fmt(s['osqp_max_abs_diff'], '.2e')} N, recovery {_fmt(s['recovery_time_s'], '.2f')} s, "
              f"{'diverged at ' + format(s['diverged_at_s'], '.2f') + ' s, ' if s['diverged'] else ''}"
              f"statuses {s['status_counts']}")
    failed = [c["check"] for c in doc["acceptance"] if not c["ok"]]
    solver = doc["solver"]
    print(f"mpcgen: wrote {req.out / 'report.md'}, {req.out / 'report.json'} and {len(doc['figures'])} figures in "
          f"{doc['run']['wall_s']:.1f} s (solver: {solver['folder'] or 'generated into a scratch folder'})"
          + (f"; acceptance checks not met: {len(failed)}" if failed else ""))
    return 0


if __name__ == "__main__":
    sys.exit("use: mpcgen report")
