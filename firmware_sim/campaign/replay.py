"""Replay of one campaign sample (`mpcgen simulate --campaign FILE --sample I`): the same
controller, draws and plant, alone, with the OSQP cross-check; its row must come out identical."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from codegen.cli import write_json
from codegen.robot import ConfigError, load_robot

from firmware_sim.campaign.draws import plan_from_record
from firmware_sim.campaign.markdown import _fmt
from firmware_sim.campaign.sample import TIMING_KEYS, CampaignError, controller_of, fly, nominal_controller
from firmware_sim.campaign.spec import parse_campaign


def _controller(rec: dict):
    """The controller a campaign flew, from its record: the --solver folder it named, or its
    robot file (and overrides) generated again."""
    keep = {k: rec.get(k) for k in ("robot_file", "horizon_override", "ts_override", "solver_folder")}
    if rec.get("solver_folder"):
        from firmware_sim.solver import load  # noqa: PLC0415
        with load(rec["solver_folder"]) as loaded:
            return controller_of(loaded, keep)
    config = load_robot(rec["robot_file"])
    changes = {k: rec[f"{k}_override"] for k in ("horizon", "ts") if rec.get(f"{k}_override") is not None}
    if changes:
        config = config.replace("mpc", **changes)
    return nominal_controller(config, rec["float"], keep)


def load_campaign_json(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--campaign {path}: file not found")
    try:
        doc = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"--campaign {path}: not JSON: {err}") from None
    if not isinstance(doc, dict) or not {"seed", "samples", "campaign", "flight", "controller"} <= set(doc):
        raise ConfigError(f"--campaign {path}: not a campaign.json from mpcgen campaign")
    return doc


def replay(args: argparse.Namespace) -> int:
    """`mpcgen simulate --campaign FILE --sample I --json OUT`: fly sample I again, alone, through
    the same plant, and write its metrics (plus this machine's wall times and the OSQP cross-check
    unless --no-osqp)."""
    for flag, value in (("--robot", args.robot), ("--horizon", args.horizon), ("--ts", args.ts),
                        ("--x0", getattr(args, "x0", None))):
        if value is not None:
            raise ConfigError(f"{flag}: not used with --campaign (the campaign file records its controller and flight)")
    doc = load_campaign_json(args.campaign)
    rows = {r["index"]: r for r in doc["samples"]}
    if args.sample not in rows:
        raise ConfigError(f"--sample {args.sample}: {args.campaign} has samples 0..{len(doc['samples']) - 1}")
    spec = parse_campaign(doc["campaign"], f"{args.campaign} [campaign]")
    plan = plan_from_record(int(doc["seed"]), spec, doc["flight"])
    rec = doc["controller"]
    controller = _controller(rec)
    if controller.sha256 != rec["sources_sha256"]:
        raise CampaignError(f"--campaign {args.campaign}: the robot file now generates a different controller "
                            f"(sources sha256 {controller.sha256[:16]}, the campaign flew {rec['sources_sha256'][:16]})")
    row, _, full = fly(controller, plan, args.sample, cross_check=not args.no_osqp)
    stored = rows[args.sample]
    keys = ("params", "metrics", "passed", "beyond_authority_s", "authority_excess_nm", "physically_impossible")
    same = json.loads(json.dumps({k: row[k] for k in keys})) == {k: stored.get(k) for k in keys}
    out = dict(row["metrics"])
    out.update({k: full[k] for k in TIMING_KEYS if k.endswith("_us") or k == "flight_s"})
    out["osqp_max_abs_diff"] = full["osqp_max_abs_diff"]
    out["osqp_compared_steps"] = full["osqp_compared_steps"]
    out["osqp_status_counts"] = {k: v for k, v in full["status_counts"].items() if k.startswith("osqp_")}
    out["campaign"] = {"file": str(args.campaign), "seed": doc["seed"], "index": args.sample,
                       "params": row["params"], "passed": row["passed"], "failures": row["failures"],
                       **{k: row[k] for k in keys[3:]},
                       "matches_campaign": same}
    write_json(args.json, out)
    r = row["metrics"]["rms_error_deg"]
    osqp = out["osqp_max_abs_diff"]
    beyond = (f" (needed torque beyond the rotors' authority for {row['beyond_authority_s']:g} s"
              + (": physically impossible)" if row["physically_impossible"] else ")")
              if row["beyond_authority_s"] else "")
    print(f"sample {args.sample}: {'passed' if row['passed'] else 'FAILED ' + ','.join(row['failures'])}{beyond}; "
          f"RMS error roll/pitch/yaw {_fmt(r['roll'])}/{_fmt(r['pitch'])}/{_fmt(r['yaw'])} deg, iterations max "
          f"{row['metrics']['iterations']['max']}, OSQP diff {'n/a' if osqp is None else f'{osqp:.2e}'} N; "
          + ("identical to the campaign's row" if same else "DIFFERS from the campaign's row"))
    return 0 if same else 1
