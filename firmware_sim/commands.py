"""`mpcgen simulate` and `mpcgen check`: the generated C in the loop, and against OSQP."""
from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import replace

import numpy as np

from codegen.cli import add_budget_argument, add_robot_arguments, config_from_args, write_json
from codegen.robot import ConfigError


def _parse_x0(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise ConfigError(f"--x0 {text}: expected 6 comma-separated numbers (deg, deg/s)") from None
    if len(vals) != 6 or not all(np.isfinite(vals)):
        raise ConfigError(f"--x0 {text}: expected 6 finite comma-separated numbers (deg, deg/s)")
    return vals


def add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    from firmware_sim.solver import add_solver_argument  # noqa: PLC0415
    add_robot_arguments(p)
    add_solver_argument(p)
    p.add_argument("--seconds", type=float, default=10.0, metavar="T", help="flight time (default 10 s)")
    p.add_argument("--scenario", default="tracking", help="scenario from firmware_sim/scenarios.toml (default tracking)")
    p.add_argument("--x0", metavar="LIST", help="initial [roll, pitch, yaw] deg and their rates deg/s, e.g. 30,0,0,0,0,0")
    p.add_argument("--float", dest="float_type", choices=("float", "double"),
                   help="float type of the generated solver (default double, with --target the board's; "
                        "with --solver: the folder's)")
    p.add_argument("--target", help="fly the solver generated for this board (its float type and iteration cap "
                                    "in time), compiled on the host (default: the host build)")
    add_budget_argument(p)
    p.add_argument("--no-osqp", action="store_true", help="skip the per-step OSQP cross-check")
    p.add_argument("--delay-steps", type=int, default=0, metavar="N",
                   help="the plant's true measurement delay, control steps (default 0)")
    p.add_argument("--noise", action="store_true",
                   help="measure with the shipped campaign.toml's sensor noise ([sensing] angle_noise_deg, rate_noise_deg_s)")
    p.add_argument("--noise-seed", type=int, default=0, metavar="S", help="seed of that noise (default 0)")
    p.add_argument("--campaign", metavar="FILE", help="replay one sample of a campaign.json")
    p.add_argument("--sample", type=int, metavar="I", help="the sample index to replay (with --campaign)")
    p.add_argument("--json", required=True, metavar="FILE", help="write the metrics here")


def _summary_line(m: dict) -> str:
    r = m["rms_error_deg"]          # None for flights shorter than the 1 s the RMS skips
    rms = ("n/a (it is taken over t >= 1 s)" if None in (r["roll"], r["pitch"], r["yaw"])
           else f"{r['roll']:.3f}/{r['pitch']:.3f}/{r['yaw']:.3f} deg")
    its = m["iterations"]
    return (f"{m['scenario']}: {m['steps']} steps, RMS error roll/pitch/yaw "
            f"{rms}, iterations max {its['max']} "
            f"median {its['median']:g}, solver call {m['solver_call_us']['median']:.1f} us median "
            f"(p99 {m['solver_call_us']['p99']:.1f}), flight {m['flight_s']:.2f} s, OSQP diff {m['osqp_max_abs_diff'] if m['osqp_max_abs_diff'] is not None else 'n/a'} N, "
            f"bound violation {m['input_bound_violation']:g} N, statuses {m['status_counts']}")


def solver_line(loaded) -> str:
    """Which solver flies: the folder given with --solver, or the one generated for the run."""
    doc = loaded.extra["document"]
    what = (f"prefix {doc['prefix']}, {doc['float']}, H={loaded.problem.horizon}, ts {loaded.problem.ts:g} s, "
            f"target {doc['target']}, MAX_ITER {loaded.settings['max_iter']}, "
            f"from {doc['robot_file']}, data sha256 {doc['data_sha256'][:12]}")
    if loaded.scratch is not None:
        return f"solver: generated for this run into a scratch folder ({what})"
    return f"solver: {loaded.folder} ({what})"


def _sensing(args: argparse.Namespace):
    """--delay-steps and --noise as the campaign's Sensing (noise levels of the shipped campaign.toml)."""
    import math  # noqa: PLC0415
    from firmware_sim.sil.loop import Sensing  # noqa: PLC0415
    angle = rate = 0.0
    if args.noise:
        import tomllib  # noqa: PLC0415
        from firmware_sim.campaign.spec import default_campaign_path  # noqa: PLC0415
        sensing = tomllib.loads(default_campaign_path().read_text())["sensing"]
        angle, rate = math.radians(sensing["angle_noise_deg"]), math.radians(sensing["rate_noise_deg_s"])
    return Sensing(angle_noise_std=angle, rate_noise_std=rate, delay_steps=args.delay_steps, seed=args.noise_seed)


def run_simulate(args: argparse.Namespace) -> int:
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    from firmware_sim.sil.loop import metrics, run_closed_loop  # noqa: PLC0415
    from firmware_sim.solver import from_args  # noqa: PLC0415
    if args.campaign is not None or args.sample is not None:
        if args.campaign is None or args.sample is None:
            raise ConfigError("--campaign and --sample go together")
        if args.solver is not None:
            raise ConfigError("--solver and --campaign: a campaign sample replays the campaign's own solver")
        from firmware_sim.campaign.replay import replay  # noqa: PLC0415
        return replay(args)
    if not args.seconds > 0:
        raise ConfigError(f"--seconds {args.seconds}: must be positive")
    try:
        scen = scenario(args.scenario)
    except KeyError as err:
        raise ConfigError(f"--scenario: {err.args[0]}") from None
    if args.delay_steps < 0:
        raise ConfigError(f"--delay-steps {args.delay_steps}: must be 0 or more")
    sensing = _sensing(args)
    x0 = _parse_x0(args.x0)
    if x0 is not None:
        scen = replace(scen, x0_deg=x0)
    float_type = args.float_type if args.solver or args.target else (args.float_type or "double")
    if args.solver and args.budget_us is not None:
        raise ConfigError(f"--solver {args.solver} flies the folder as generated: --budget-us would need a "
                          "regeneration (drop --budget-us, or drop --solver to generate)")
    board = {"target": args.target} if args.target else {}
    if args.budget_us is not None and not args.solver:
        board["budget_us"] = args.budget_us
    with from_args(args, float_type, **board) as loaded:
        if loaded.config is None:
            raise ConfigError(f"--solver {args.solver}: records no robot file (rendered from a bare problem): "
                              "no plant to fly")
        print(solver_line(loaded))
        doc = loaded.extra["document"]
        flown = {"folder": None if loaded.scratch is not None else str(loaded.folder),   # None: generated
                 "robot_file": doc["robot_file"], "float": doc["float"], "data_sha256": doc["data_sha256"],
                 "target": doc["target"], "max_iter": int(loaded.settings["max_iter"])}
        traj = run_closed_loop(loaded.solver, loaded.problem, loaded.config.robot, scen,
                               cross_check=not args.no_osqp, seconds=args.seconds, sensing=sensing)
        stepping = getattr(loaded.solver, "has_step", False)
        latency = loaded.solver.delay_estimate() if stepping else None   # identified within its band
    m = metrics(traj, loaded.problem)
    m["solver"] = flown
    m["controller"] = "step" if getattr(loaded.solver, "has_step", False) else "solve"   # <prefix>_step: issue 11
    m["sensing"] = {"angle_noise_std_rad": sensing.angle_noise_std, "rate_noise_std_rad_s": sensing.rate_noise_std,
                    "delay_steps": sensing.delay_steps, "seed": sensing.seed}
    if latency is not None:
        m["latency_flown_steps"] = latency
    write_json(args.json, m)
    print(_summary_line(m))
    if latency is not None:
        print(f"latency: {doc['prefix']}_step flew {latency} step(s) at the end (the plant's measurement delay: "
              f"{sensing.delay_steps})")
    return 0


def add_check_arguments(p: argparse.ArgumentParser) -> None:
    from firmware_sim.solver import add_solver_argument  # noqa: PLC0415
    add_robot_arguments(p)
    add_solver_argument(p)
    p.add_argument("--samples", type=int, default=200, metavar="N")
    p.add_argument("--state-range", type=float, default=0.5, metavar="F",
                   help="states uniform within F x the state bounds (default 0.5; above 1 some QPs are infeasible)")
    p.add_argument("--eps", type=float, metavar="E", help="eps_abs = eps_rel = E, for every float type, and the polish's trigger (default: the robot file's)")
    p.add_argument("--max-iter", type=int, metavar="K", help="iteration cap (default: the robot file's)")
    p.add_argument("--float", dest="float_type", choices=("float", "double", "both"),
                   help="float type of the generated C (default double; with --solver, the folder's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", required=True, metavar="FILE")


def _check_one(loaded, samples: int, seed: int, state_range: float) -> dict:
    """The generated solver against OSQP on ``samples`` random states: a sample whose hard QP OSQP
    solves is compared with that optimum, one whose hard QP OSQP finds primal infeasible with OSQP
    on the soft formulation the solver implements (its SOFT_WEIGHT); every C answer counts,
    the ones stopped at the iteration cap included."""
    from codegen.condense import condense  # noqa: PLC0415
    from codegen.tune import sample_instances  # noqa: PLC0415
    from firmware_sim.sil.loop import OsqpOracle  # noqa: PLC0415
    from firmware_sim.sil.soft_oracle import SoftOsqpOracle  # noqa: PLC0415
    solver, prob, settings = loaded.solver, loaded.problem, loaded.settings
    qp = condense(prob)
    hard, soft = OsqpOracle(qp, eps=1e-10), None
    diff = {"feasible": 0.0, "infeasible": 0.0}
    solved_diff = 0.0                       # over the samples the C calls solved (the exact-weight bar)
    count = {"feasible": 0, "infeasible": 0, "uncompared": 0}
    its, active, statuses, osqp_statuses = [], 0, {}, {}
    for inst in sample_instances(prob, samples, seed, state_range=state_range):
        solver.reset()
        _, info = solver.solve(inst.x0 + prob.x_trim, inst.ref + prob.x_trim)
        statuses[info.status_name] = statuses.get(info.status_name, 0) + 1
        its.append(info.iterations)
        U_ref, ostatus, y = hard.solve(inst.x0, inst.ref)
        kind = "feasible"
        if ostatus != "solved":
            U_ref = None
            if ostatus.startswith("primal infeasible"):
                soft = soft or SoftOsqpOracle(qp, settings["soft_weight"])
                U_ref, ostatus = soft.solve(inst.x0, inst.ref)
                kind, ostatus = "infeasible", ("soft " + ostatus)
        key = "osqp_" + ostatus.replace(" ", "_")
        osqp_statuses[key] = osqp_statuses.get(key, 0) + 1
        if U_ref is None:
            count["uncompared"] += 1
            continue
        count[kind] += 1
        if kind == "feasible":
            active += bool(np.abs(y).max() > 1e-6)
        err = float(np.abs(solver.input_sequence() - prob.u_trim - U_ref).max())
        err = err if np.isfinite(err) else np.inf
        diff[kind] = max(diff[kind], err)
        if info.status_name == "solved":
            solved_diff = max(solved_diff, err)
    return {"samples": samples, "state_range": state_range, "seed": seed,
            "eps_abs": settings["eps_abs"], "eps_rel": settings["eps_rel"], "max_iter": settings["max_iter"],
            "soft_weight": settings["soft_weight"], "folder": str(loaded.folder) if loaded.scratch is None else None,
            "max_abs_diff": max(diff.values()), "max_abs_diff_feasible": diff["feasible"],
            "max_abs_diff_infeasible": diff["infeasible"], "max_abs_diff_solved": solved_diff, "feasible": count["feasible"],
            "infeasible": count["infeasible"], "uncompared": count["uncompared"],
            "capped": statuses.get("max_iter", 0), "max_iterations": int(max(its)),
            "median_iterations": float(np.median(its)),
            "active_fraction": active / count["feasible"] if count["feasible"] else 0.0,
            "status_counts": statuses, "osqp_status_counts": osqp_statuses}


def run_check(args: argparse.Namespace) -> int:
    from firmware_sim.solver import from_args, obtain  # noqa: PLC0415
    if args.samples <= 0:
        raise ConfigError(f"--samples {args.samples}: must be positive")
    if not (np.isfinite(args.state_range) and args.state_range > 0):
        raise ConfigError(f"--state-range {args.state_range}: must be positive")
    if args.solver:
        given = [f"--{k.replace('_', '-')}" for k in ("robot", "horizon", "ts", "eps", "max_iter")
                 if getattr(args, k) is not None]
        if given:
            raise ConfigError(f"--solver {args.solver}: a generated folder fixes its robot and settings; "
                              f"drop {', '.join(given)} or generate a folder with them")
        if args.float_type is not None:
            raise ConfigError(f"--solver {args.solver}: the folder fixes the float type; drop --float")
        float_types: tuple[str | None, ...] = (None,)
    else:
        float_types = ("double", "float") if args.float_type == "both" else (args.float_type or "double",)
    changes = {}
    if args.eps is not None:
        if not args.eps > 0:
            raise ConfigError(f"--eps {args.eps}: must be positive")
        changes.update(eps_abs=args.eps, eps_rel=args.eps, eps_abs_float32=args.eps, eps_rel_float32=args.eps,
                       polish_eps=args.eps)
    if args.max_iter is not None:
        if args.max_iter <= 0:
            raise ConfigError(f"--max-iter {args.max_iter}: must be positive")
        changes["max_iter"] = args.max_iter
    config = config_from_args(args).replace("solver", **changes) if changes else None
    by_float = {}
    for ft in float_types:
        loaded = obtain(config, ft, tag="check") if config is not None else from_args(args, ft, tag="check")
        with loaded:
            section = _check_one(loaded, args.samples, args.seed, args.state_range)
        name = "double" if loaded.solver.double else "float"
        by_float[name] = section
        print(f"check ({name}): {args.samples} samples within {args.state_range:g} x the state bounds, "
              f"max |U_C - U_OSQP| = {section['max_abs_diff']:.3e} N ({section['feasible']} feasible, "
              f"{section['infeasible']} infeasible -> soft optimum, {section['uncompared']} not compared), "
              f"max iterations {section['max_iterations']}, capped {section['capped']}, "
              f"statuses {section['status_counts']}")
    report = {"float": "both" if len(by_float) > 1 else next(iter(by_float)), "by_float": by_float}
    if len(by_float) == 1:
        report.update(next(iter(by_float.values())))
    write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit("use: mpcgen simulate | check")
