"""`mpcgen pil`: processor-in-the-loop.  The generated solver, cross-compiled for a Cortex-M
target board, runs on QEMU's emulation of it on states taken from the paper's closed loop, and
each command is compared with the host solver in float64.  This module: ``--mode solve`` (the QP
solver ``mpc_solve``), the CLI and the report parts both modes share; ``--mode step`` (the whole
controller ``mpc_step``, default when the robot file enables [estimator]): firmware_sim.pil.step.

1. Fly the ``tracking`` and ``pulse`` scenarios with the host float64 solver (SIL) and take
   two runs of consecutive steps: tracking from take-off (the saturated first steps) and pulse
   from the torque pulse on; the first solve of each run starts cold (reset), every other one
   is warm-started from the solve before it, as in flight.
2. Generate and cross-compile the solver for the target (firmware_sim.pil.cross), check its
   flash, RAM and stack, run the samples in order on QEMU (instruction clock: -icount shift=5,
   SysTick ticks x 1.25).
3. Replay the same samples, same order, same resets, on the host float64 solver (generated
   with the target's settings) and compare every command (tolerance 1e-2 N) and status; also
   on the host in the target's float type (same C, another compiler and ISA: reported, the
   commands are expected to be bit-identical).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

DEFAULT_TOLERANCE_N = 1e-2
DEFAULT_SAMPLES = 50          # --mode solve and step without --scenario
DEFAULT_TARGET = "cortex-m4f"
SCENARIOS = ("tracking", "pulse")


@dataclass(frozen=True)
class Samples:
    """States and references the solver sees, in the order it sees them."""
    x0: "np.ndarray"            # (S, nx) absolute
    ref: "np.ndarray"           # (S, H, nx) absolute
    reset: "np.ndarray"         # (S,) bool: reset (cold start) before this solve
    origin: list[dict]          # runs: scenario, first_step, steps

    def __len__(self) -> int:
        return len(self.reset)


def _steps(ts: float) -> tuple[int, int, int]:
    """(tracking steps, first pulse step, pulse steps from there) of the two scenarios."""
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    tracking, pulse = scenario(SCENARIOS[0]), scenario(SCENARIOS[1])
    pulse_step = int(round(min(p.start for p in pulse.pulses) / ts)) if pulse.pulses else 0
    return int(round(tracking.seconds / ts)), pulse_step, int(round(pulse.seconds / ts)) - pulse_step


def max_samples(config) -> int:
    tracking_steps, _, pulse_steps = _steps(config.mpc.ts)
    return tracking_steps + pulse_steps


def closed_loop_samples(config, prob, host_solver, count: int) -> Samples:
    """``count`` samples from the closed loop flown with ``host_solver``: consecutive pulse
    steps from the first pulse's start (count // 2 of them) and consecutive tracking steps
    from take-off (the rest, with the saturated first steps)."""
    import numpy as np  # noqa: PLC0415

    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415

    tracking, pulse = scenario(SCENARIOS[0]), scenario(SCENARIOS[1])
    tracking_steps, pulse_step, pulse_steps = _steps(prob.ts)
    if not 1 <= count <= tracking_steps + pulse_steps:
        raise ConfigError(f"--samples {count}: must be between 1 and {tracking_steps + pulse_steps}")
    n_pulse = min(count // 2, pulse_steps)
    n_tracking = count - n_pulse
    if n_tracking > tracking_steps:
        n_tracking, n_pulse = tracking_steps, count - tracking_steps
    x0, ref, reset, runs = [], [], [], []
    for scen, first, n in ((tracking, 0, n_tracking), (pulse, pulse_step, n_pulse)):
        if n == 0:
            continue
        traj = run_closed_loop(host_solver, prob, config.robot, scen, cross_check=False,
                               seconds=(first + n) * prob.ts)
        if len(traj.t) < first + n:
            raise ConfigError(f"scenario {scen.name}: the closed loop diverged after {len(traj.t)} steps")
        for k in range(first, first + n):
            x0.append(np.asarray(traj.x[k]))
            ref.append(scen.reference.horizon(traj.t[k], prob.ts, prob.horizon))
            reset.append(k == first)
        runs.append({"scenario": scen.name, "first_step": first, "steps": n, "t0_s": first * prob.ts})
    return Samples(x0=np.array(x0), ref=np.array(ref), reset=np.array(reset), origin=runs)


@dataclass(frozen=True)
class SolveRecord:
    """Per-sample outcome on one side (target or host)."""
    u: "np.ndarray"             # (S, nu) first commands, absolute
    status: "np.ndarray"        # (S,)
    iterations: "np.ndarray"    # (S,)
    passes: "np.ndarray | None" = None   # (S,) polish passes (the cap prices each, codegen/budget.py)


def replay_on_host(solver, samples: Samples) -> SolveRecord:
    """The samples, same order and resets, on a host CompiledSolver."""
    import numpy as np  # noqa: PLC0415
    u, status, its, passes = [], [], [], []
    for x0, ref, reset in zip(samples.x0, samples.ref, samples.reset):
        if reset:
            solver.reset()
        cmd, info = solver.solve(x0, ref)
        u.append(cmd)
        status.append(info.status)
        its.append(info.iterations)
        passes.append(info.polish_passes)
    return SolveRecord(u=np.array(u), status=np.array(status), iterations=np.array(its), passes=np.array(passes))


@dataclass(frozen=True)
class TargetRun:
    record: SolveRecord
    instructions: "np.ndarray"   # (S,) per solve
    stack_bytes: "np.ndarray"    # (S,) measured by stack painting
    wraps: "np.ndarray"          # (S,) SysTick wraps during the solve (interrupt frames on its stack)
    console: str

    def measured_stack(self) -> int | None:
        """Deepest stack of the solves no SysTick interrupt landed on (None if there is none)."""
        clean = self.stack_bytes[self.wraps == 0]
        return int(clean.max()) if clean.size else None


def run_on_target(build, samples: Samples, timeout_s: float | None = None) -> TargetRun:
    """Run the samples on QEMU with the cross-compiled firmware ``build``."""
    import numpy as np  # noqa: PLC0415

    from firmware_sim.pil.protocol import solve_vectors  # noqa: PLC0415
    from firmware_sim.pil.qemu import run_firmware  # noqa: PLC0415

    vectors = solve_vectors(build.layout, samples.x0, samples.ref, samples.reset)
    timeout = timeout_s if timeout_s is not None else 120.0 + 2.0 * len(samples)
    results, console = run_firmware(build.elf, build.machine, vectors, build.layout, len(samples), timeout)
    r = results.records
    rec = SolveRecord(u=r["u"].astype(float), status=r["status"].astype(int), iterations=r["iterations"].astype(int),
                      passes=r["passes"].astype(int))
    return TargetRun(record=rec, instructions=results.instructions, stack_bytes=r["stack_bytes"].astype(int),
                     wraps=r["wraps"].astype(int), console=console)


def instruction_summary(instructions, iterations) -> dict:
    """Median and max per solve; the cost of the unconstrained shortcut (0 iterations) and of
    one ADMM iteration on top of it (median over the solves that iterated)."""
    import numpy as np  # noqa: PLC0415
    instr = np.asarray(instructions, dtype=float)
    its = np.asarray(iterations)
    out = {"median": float(np.median(instr)), "max": float(instr.max()), "min": float(instr.min())}
    if (its == 0).any():
        base = float(np.median(instr[its == 0]))
        out["unconstrained_median"] = base
        if (its > 0).any():
            out["per_iteration"] = float(np.median((instr[its > 0] - base) / its[its > 0]))
    return out


def compare(target: TargetRun, host: SolveRecord, tolerance: float) -> dict:
    import numpy as np  # noqa: PLC0415

    from codegen.admm import MAX_ITER  # noqa: PLC0415
    diff = np.abs(target.record.u - host.u).max(axis=1)
    at_cap = (target.record.status == MAX_ITER) | (host.status == MAX_ITER)
    statuses = {}
    for s in target.record.status:
        name = _status_name(int(s))
        statuses[name] = statuses.get(name, 0) + 1
    return {
        "max_abs_diff": float(diff.max()),
        "worst_sample": int(diff.argmax()),
        "commands_over_tolerance": int((diff > tolerance).sum()),
        "status_mismatches": int((target.record.status != host.status).sum()),
        # other than at the iteration cap, where float32 and float64 (their own tolerances) may part
        "status_mismatches_off_cap": int(((target.record.status != host.status) & (target.record.status != MAX_ITER)
                                          & (host.status != MAX_ITER)).sum()),
        "iteration_mismatches": int((target.record.iterations != host.iterations).sum()),
        "status_counts": dict(sorted(statuses.items())),
        # commands where either side stopped at the iteration cap are each precision's iterate after
        # the same budget, not the same converged answer: shown apart
        "at_cap_samples": int(at_cap.sum()),
        "max_abs_diff_at_cap": float(diff[at_cap].max()) if at_cap.any() else None,
        "max_abs_diff_off_cap": float(diff[~at_cap].max()) if (~at_cap).any() else None,
        "commands_over_tolerance_at_cap": int((diff[at_cap] > tolerance).sum()),
    }


def _status_name(code: int) -> str:
    from firmware_sim.sil.build import STATUS_NAMES  # noqa: PLC0415
    return STATUS_NAMES.get(code, f"status_{code}")


MODES = ("step", "solve", "flight")


def resolve_mode(mode: str | None, config) -> str:
    """``--mode``: default step when the robot file enables [estimator] (the solver has
    ``mpc_step``), else solve."""
    from codegen.robot import ConfigError  # noqa: PLC0415
    has_step = config is not None and config.estimator.enabled
    if mode is None:
        return "step" if has_step else "solve"
    if mode not in MODES:
        raise ConfigError(f"--mode {mode}: one of {', '.join(MODES)}")
    if mode in ("step", "flight") and not has_step:
        raise ConfigError(f"--mode {mode}: the robot file's [estimator] is not enabled, so the solver has no "
                          "mpc_step: enable it or use --mode solve")
    return mode


def run_pil_experiment(config, target_name: str = "cortex-m4f", samples: int | None = DEFAULT_SAMPLES,
                       float_type: str | None = None,
                       build_dir: str | Path | None = None, tolerance: float = DEFAULT_TOLERANCE_N,
                       bounds=None, progress=None, solver=None, scenario: str | None = None,
                       mode: str | None = None) -> dict:
    """The whole PIL run; returns the report (the `mpcgen pil` JSON).  ``solver``: a LoadedSolver
    (``--solver DIR``) cross-built and flown as it is; otherwise the solver is generated for the
    target from ``config`` into ``build_dir``/solver.  Either way the target runs the folder's C,
    and the host's same-precision solver is that folder compiled on the host.  ``scenario``: fly
    that scenario's whole flight (or its first ``samples`` steps) instead of tracking + pulse.
    ``mode`` (resolve_mode): step runs the whole controller mpc_step (firmware_sim.pil.step),
    solve the QP solver mpc_solve on closed-loop states."""
    import numpy as np  # noqa: PLC0415

    from codegen.robot import ConfigError  # noqa: PLC0415
    from codegen.targets import get_target  # noqa: PLC0415

    from firmware_sim.pil.cross import Bounds, target_machine, violations  # noqa: PLC0415

    from .flown import check_flies_on, flown_solver  # noqa: PLC0415
    from .worst import exact_error, hardest_sample, instructions_at_cap, scenario_samples  # noqa: PLC0415

    say = progress or (lambda msg: None)
    bounds = bounds or Bounds()
    target = get_target(target_name)
    target_machine(target)
    if solver is not None:
        check_flies_on(solver, target)
        config = solver.config
    mode = resolve_mode(mode, config)
    if samples is None and scenario is None and mode != "flight":
        samples = DEFAULT_SAMPLES
    if mode in ("step", "flight"):
        from .board_loop import run_flight_experiment  # noqa: PLC0415
        from .step import run_step_experiment  # noqa: PLC0415
        run = run_step_experiment if mode == "step" else run_flight_experiment
        return run(config, target, samples, float_type, build_dir, tolerance, bounds, say, solver, scenario)
    most = max_samples(config)
    if scenario is None and not 1 <= samples <= most:
        raise ConfigError(f"--samples {samples}: must be between 1 and {most}")
    with flown_solver(config, target, float_type, build_dir, solver, say) as (build, size, flown, host64, build_dir):
        say("flying the closed loop on the host (float64) for the test states")
        chosen = (closed_loop_samples(config, flown.problem, host64, samples) if scenario is None
                  else scenario_samples(config, flown.problem, host64, scenario, samples))
        say(f"running {len(chosen)} solves on QEMU {build.machine}")
        on_target = run_on_target(build, chosen)
        on_host = replay_on_host(host64, chosen)
        same = on_host if build.layout.double else replay_on_host(flown.solver, chosen)
        prob = flown.problem
        digest = flown.extra["document"]["data_sha256"]
        hard = hardest_sample(on_target.record.iterations, on_target.instructions)
        say(f"running sample {hard} to the iteration cap on QEMU")
        at_cap = instructions_at_cap(config, flown.settings, target.name, size.float_type, chosen, hard, digest,
                                     build_dir / "at_cap")
        from codegen.admm import MAX_ITER  # noqa: PLC0415
        capped = np.flatnonzero((on_target.record.status == MAX_ITER) | (on_target.record.iterations >= at_cap["max_iter"]))
        if capped.size:       # a solve of the flown build itself reached the cap: its checks are all in it
            worst = int(capped[np.argmax(on_target.instructions[capped])])
            at_cap["flown_build_at_cap"] = {"sample": worst, "instructions": float(on_target.instructions[worst])}
        at_cap["cap_build_instructions"] = at_cap["instructions"]
        at_cap["instructions"] = max([at_cap["instructions"]] + [float(on_target.instructions[k]) for k in capped])
        say("solving every sample's QP exactly (DAQP) for the error against the optimum")
        exact = exact_error(prob, chosen, on_target.record.u, tolerance)
    result = compare(on_target, on_host, tolerance)
    failures = violations(size, bounds) + command_failures(result, on_target, same, tolerance, size.float_type)
    its = on_target.record.iterations
    same_diff = np.abs(on_target.record.u - same.u)
    if stack_over := [v for v in (at_cap["stack_bytes"],) if v > bounds.stack_bytes]:
        failures.append(f"the solve at the cap used {stack_over[0]} B of stack (bound {bounds.stack_bytes} B)")
    return {
        **report_head(target, build, size, config, solver, flown, "solve", len(chosen), chosen.origin, scenario),
        "instructions_at_cap": at_cap["instructions"],
        "at_cap": at_cap,
        "compared_with": "the host's generated C in float64: same settings, samples, order and warm start",
        "tolerance_n": tolerance,
        "passed": not failures,
        "failures": failures,
        **result,
        "same_precision": {
            "float": size.float_type,
            "max_abs_diff": float(same_diff.max()),
            "identical_commands": bool((same_diff == 0).all()),
            "iteration_mismatches": int((its != same.iterations).sum()),
            "status_mismatches": int((on_target.record.status != same.status).sum()),
        },
        "exact_optimum": exact,
        **report_tail(target, flown, size, bounds, on_target, on_host),
    }


def command_failures(result: dict, on_target: TargetRun, same: SolveRecord, tolerance: float, float_type: str):
    """Failures of the board's commands and statuses against the host builds."""
    failures = []
    if result["commands_over_tolerance"]:
        failures.append(f"{result['commands_over_tolerance']} commands differ from the host float64 solver "
                        f"by more than {tolerance:g} N (max {result['max_abs_diff']:.3g} N; "
                        f"{result['commands_over_tolerance_at_cap']} of them where a solve stopped at the "
                        "iteration cap)")
    if result["status_mismatches_off_cap"]:
        failures.append(f"{result['status_mismatches_off_cap']} statuses differ from the host float64 solver "
                        "(other than at the iteration cap)")
    if (on_target.record.status != same.status).any():
        failures.append(f"{int((on_target.record.status != same.status).sum())} statuses differ from the host's "
                        f"{float_type} build of the same solver")
    return failures


def report_head(target, build, size, config, solver, flown, mode: str, count: int, runs: list, scenario) -> dict:
    return {
        "target": target.name,
        "machine": build.machine,
        "float": size.float_type,
        "mode": mode,
        "robot": config.robot.name,
        "solver": {"folder": None if solver is None else str(solver.folder),
                   "generated": solver is None, "data_sha256": flown.extra["document"]["data_sha256"]},
        "horizon": flown.problem.horizon,
        "samples": count,
        "scenario": scenario,
        "sample_runs": runs,
    }


def report_tail(target, flown, size, bounds, on_target: TargetRun, on_host: SolveRecord, step: bool = False) -> dict:
    """Iterations, instructions, memory and the per-sample records of either mode (``step``: the
    stack of the controller's entries, mpc_step, which the step mode flies)."""
    import numpy as np  # noqa: PLC0415

    from firmware_sim.pil.protocol import INSTRUCTIONS_PER_TICK  # noqa: PLC0415
    its = on_target.record.iterations
    return {
        "iterations": {"median": float(np.median(its)), "max": int(its.max())},
        "max_iter": int(flown.settings["max_iter"]),
        "instructions": instruction_summary(on_target.instructions, its),
        "instruction_clock": f"QEMU -icount shift=5, SysTick on the 25 MHz processor clock: "
                             f"instructions = ticks x {INSTRUCTIONS_PER_TICK:g}",
        "board_clock_hz": target.clock_hz,
        "flash_bytes": size.flash_bytes,
        "ram_bytes": size.ram_bytes,
        "stack_bytes": size.step_stack_bytes if step else size.stack_bytes,
        "stack_measured_bytes": on_target.measured_stack(),
        "stack_measured_note": "stack painting on the target, over the solves no SysTick interrupt landed on",
        "bounds": {"flash_bytes": bounds.flash_bytes, "ram_bytes": bounds.ram_bytes, "stack_bytes": bounds.stack_bytes},
        "size_report": size.to_json(),
        "per_sample": {
            "target_u": on_target.record.u.tolist(), "host_u": on_host.u.tolist(),
            "target_status": on_target.record.status.tolist(), "host_status": on_host.status.tolist(),
            "target_iterations": its.tolist(), "host_iterations": on_host.iterations.tolist(),
            "instructions": on_target.instructions.tolist(), "stack_bytes": on_target.stack_bytes.tolist(),
            "systick_wraps": on_target.wraps.tolist(),
        },
    }


def add_pil_arguments(p: argparse.ArgumentParser) -> None:
    from codegen.cli import add_robot_arguments  # noqa: PLC0415

    from firmware_sim.pil.cross import add_bound_arguments  # noqa: PLC0415
    from firmware_sim.solver import add_solver_argument  # noqa: PLC0415
    add_robot_arguments(p)
    add_solver_argument(p)
    p.add_argument("--target", help=f"cortex-m4f | cortex-m7 (default {DEFAULT_TARGET}; with --solver: the "
                                    f"folder's target if it is a board, else {DEFAULT_TARGET})")
    p.add_argument("--float", dest="float_type", choices=("float", "double"),
                   help="float type on the target (default: the target's: float on cortex-m4f, double on cortex-m7)")
    p.add_argument("--mode", choices=MODES, default=None,
                   help="step: the whole controller mpc_step (estimator, delay compensation, QP) on the measurements "
                        "of a SIL flight (tracking + cutting_z); solve: the QP solver mpc_solve on closed-loop states "
                        "(tracking + pulse), with the cost of one solve at the iteration cap; flight: mpc_step on the "
                        "board flies the plant (tracking and cutting_z, whole flights), compared with the SIL's "
                        "flights (default: step when the robot file enables [estimator], else solve)")
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help="closed-loop states to run (default 50; with --scenario, and in --mode flight: the whole "
                        "flight, N = its first N steps)")
    p.add_argument("--scenario", metavar="NAME",
                   help="run every step of this scenario's flight in order (e.g. sawing, tracking) instead of "
                        "the mode's two runs")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE_N, metavar="NEWTON",
                   help=f"largest allowed |u_target - u_host| (default {DEFAULT_TOLERANCE_N:g} N)")
    p.add_argument("--build-dir", metavar="DIR", help="keep the generated solver and firmware here (default: a temporary folder)")
    add_bound_arguments(p)
    p.add_argument("--json", required=True, metavar="FILE", help="write the report here")


def run_pil(args: argparse.Namespace) -> int:
    from codegen.cli import config_from_args, write_json  # noqa: PLC0415
    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.pil.cross import bounds_from_args, check_toolchain  # noqa: PLC0415
    from firmware_sim.pil.qemu import check_qemu  # noqa: PLC0415
    from firmware_sim.solver import from_args  # noqa: PLC0415

    if not args.tolerance > 0:
        raise ConfigError(f"--tolerance {args.tolerance}: must be positive")
    if args.samples is not None and args.samples <= 0:
        raise ConfigError(f"--samples {args.samples}: must be positive")
    if args.scenario is not None:
        from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
        try:
            scenario(args.scenario)
        except KeyError as err:
            raise ConfigError(f"--scenario: {err.args[0]}") from None
    samples = args.samples          # None: each mode's default (run_pil_experiment)
    bounds = bounds_from_args(args)
    check_toolchain()
    check_qemu()

    def say(msg: str) -> None:
        print(f"pil: {msg}", file=sys.stderr, flush=True)

    if args.solver is None:
        report = run_pil_experiment(config_from_args(args), args.target or DEFAULT_TARGET, samples,
                                    args.float_type, args.build_dir, args.tolerance, bounds, progress=say,
                                    scenario=args.scenario, mode=args.mode)
    else:
        with from_args(args, args.float_type) as solver:
            target = args.target or folder_board(solver.extra["document"]["target"]) or DEFAULT_TARGET
            print(f"pil: flying {solver.folder} on {target}", flush=True)
            report = run_pil_experiment(None, target, samples, None, args.build_dir, args.tolerance,
                                        bounds, progress=say, solver=solver, scenario=args.scenario, mode=args.mode)
    write_json(args.json, report)
    print(summary(report))
    for failure in report["failures"]:
        print(f"pil: FAILED: {failure}", file=sys.stderr)
    return 0 if report["passed"] else 1


def folder_board(target_name: str) -> str | None:
    """The folder's target if it is a board PIL can emulate (None for host)."""
    from codegen.targets import get_target  # noqa: PLC0415
    return target_name if get_target(target_name).qemu_machine else None


def summary(report: dict) -> str:
    """What `mpcgen pil` prints: the verdict and the numbers behind it."""
    if report.get("mode") == "flight":
        from .board_loop import flight_summary_text  # noqa: PLC0415
        return flight_summary_text(report)
    ins, its, same = report["instructions"], report["iterations"], report["same_precision"]
    step = report.get("mode") == "step"
    per_it = f" ({ins['per_iteration']:.0f} per ADMM iteration)" if "per_iteration" in ins else ""
    same_text = (f"bit-identical to the host's {same['float']} build" if same["identical_commands"]
                 else f"max {same['max_abs_diff']:.2e} N from the host's {same['float']} build")
    runs = " + ".join(r["scenario"] for r in report["sample_runs"])
    lines = [
        f"pil {report['target']} ({report['float']} on QEMU {report['machine']}), {report['samples']} "
        + (f"mpc_step samples ({runs}, the estimator on the board)" if step else "closed-loop solves")
        + f": {'PASSED' if report['passed'] else 'FAILED'}",
        f"  commands  max |u_target - u_host64| {report['max_abs_diff']:.2e} N (tolerance {report['tolerance_n']:g} N), "
        f"status mismatches {report['status_mismatches']} ({report['status_mismatches_off_cap']} other than at the "
        f"cap {report['max_iter']}); {same_text}",
        f"  per {'step' if step else 'solve'} iterations median {its['median']:g} max {its['max']}; instructions "
        f"median {ins['median']:.0f} max {ins['max']:.0f}{per_it}",
    ]
    if step:
        d = report["disturbance_estimate"]
        ex = report["exact_optimum"]
        lines.append(f"  estimate  max |d_target - d_host64| {d['max_abs_diff_nm']:.2e} N m (estimates up to "
                     f"{d['max_abs_estimate_nm']:.3g} N m)")
        if report["at_cap_samples"]:
            lines.append(f"  at the cap {report['at_cap_samples']} steps stopped at the cap {report['max_iter']}: "
                         f"max |u_target - u_host64| there {report['max_abs_diff_at_cap']:.2e} N, elsewhere "
                         + (f"{report['max_abs_diff_off_cap']:.2e} N" if report["max_abs_diff_off_cap"] is not None
                            else "n/a"))
        if ex["max_abs_diff"] is not None:
            lines.append(f"  optimum   vs the exact optimum of each step's QP max {ex['max_abs_diff']:.2e} N ("
                         + (f"off the cap {ex['max_abs_diff_off_cap']:.2e} N, " if ex["max_abs_diff_off_cap"]
                            is not None else "") + f"{ex['commands_over_tolerance']} over tolerance)")
    else:
        lines.append(
            f"  at the cap {report['instructions_at_cap']:.0f} instructions ({report['at_cap']['iterations']} "
            f"iterations, sample {report['at_cap']['sample']}); vs the exact optimum max "
            + (f"{report['exact_optimum']['max_abs_diff']:.2e} N" if report['exact_optimum']['max_abs_diff'] is not None
               else "n/a") + f" ({report['exact_optimum']['commands_over_tolerance']} over tolerance)")
    lines.append(f"  memory    flash {report['flash_bytes']} B, RAM {report['ram_bytes']} B, stack "
                 f"{report['stack_bytes']} B (painted on the target: {report['stack_measured_bytes']} B)")
    return "\n".join(lines)
