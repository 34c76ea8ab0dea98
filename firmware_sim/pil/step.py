"""`mpcgen pil --mode step`: the whole controller, ``mpc_step``, on the emulated board.

1. Fly a SIL flight with the host float64 build of the solver's ``mpc_step`` (estimator reset at
   take-off) and record what the controller saw: the measurement y and the reference r_1..r_H of
   every step, and the commands it sent.  Default: ``tracking`` from take-off and ``cutting_z``
   from shortly before the saw starts (half the steps each); ``--scenario NAME``: that flight from
   take-off.
2. Send those (y, ref) to the board in order: each run starts with ``mpc_reset`` and
   ``mpc_estimator_reset``, after which the disturbance estimate and the buffer of sent commands
   evolve on the board, from the board's own commands, exactly as in flight.
3. Replay the same sequence, same resets, through the host float64 ``mpc_step`` (the converged
   controller the SIL flies: the robot file's host iteration cap, same problem and rho) and
   through the host's build of the board's folder (same float type and cap: bit for bit), and
   compare commands (tolerance 1e-2 N, at the board's cap and off it), statuses, disturbance
   estimates and the QPs themselves (``mpc_last_qp``), and each command with the exact optimum of
   the QP the board solved.

The board and the host are fed the same y, not the same closed loop: the board's commands do
not fly the plant, so a difference cannot grow through the plant, only through the estimator
state each side carries, which is what the comparison is about."""
from __future__ import annotations

from dataclasses import dataclass

SCENARIOS = ("tracking", "cutting_z")


@dataclass(frozen=True)
class StepSamples:
    """Measurements and references ``mpc_step`` saw in a SIL flight, in flight order."""
    y: "np.ndarray"             # (S, nx) absolute measurement
    ref: "np.ndarray"           # (S, H, nx) absolute
    reset: "np.ndarray"         # (S,) bool: solver and estimator reset before this step
    flight_u: "np.ndarray"      # (S, nu) the commands the host flew with
    origin: list[dict]          # runs: scenario, first_step, steps

    def __len__(self) -> int:
        return len(self.reset)


class _Recorder:
    """A CompiledSolver that remembers every (y, ref, u) of its ``step`` calls."""

    def __init__(self, solver):
        self._solver, self.calls = solver, []

    def step(self, y, ref, trace: bool = False):
        out = self._solver.step(y, ref, trace=trace)
        self.calls.append((y.copy(), ref.copy(), out[0].copy()))
        return out

    def __getattr__(self, name):
        return getattr(self._solver, name)


def _fly(config, prob, host_solver, name: str, steps: int):
    """The (y, ref, u) of the first ``steps`` steps of ``name`` flown with ``host_solver.step``."""
    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    rec = _Recorder(host_solver)
    traj = run_closed_loop(rec, prob, config.robot, scenario(name), cross_check=False, seconds=steps * prob.ts)
    if len(traj.t) < steps or len(rec.calls) < steps:
        raise ConfigError(f"scenario {name}: the closed loop diverged after {len(traj.t)} steps")
    return rec.calls[:steps]


def _scenario_steps(name: str, ts: float) -> int:
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    return int(round(scenario(name).seconds / ts))


def max_step_samples(ts: float) -> int:
    return _scenario_steps(SCENARIOS[0], ts) + _scenario_steps(SCENARIOS[1], ts)


def _cut_first_step(ts: float, n: int) -> int:
    """Where the cutting_z run of n steps starts: a quarter of it before the saw, so the board's
    estimate starts at hover and meets the saw's onset; never past the flight's end."""
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    scen = scenario(SCENARIOS[1])
    saw = int(round(scen.saw.start / ts)) if scen.saw is not None else 0
    return max(0, min(saw - n // 4, _scenario_steps(SCENARIOS[1], ts) - n))


def step_samples(config, prob, host_solver, count: int | None, scenario_name: str | None = None) -> StepSamples:
    """``count`` steps (see the module's doc): tracking from take-off and cutting_z around the
    saw's onset, or the first ``count`` (default all) steps of ``scenario_name``."""
    import numpy as np  # noqa: PLC0415

    from codegen.robot import ConfigError  # noqa: PLC0415
    ts = prob.ts
    if scenario_name is not None:
        steps = _scenario_steps(scenario_name, ts)
        if count is not None and not 1 <= count <= steps:
            raise ConfigError(f"--samples {count}: scenario {scenario_name} has {steps} steps")
        plan = [(scenario_name, 0, steps if count is None else count)]
    else:
        most = max_step_samples(ts)
        if not 1 <= count <= most:
            raise ConfigError(f"--samples {count}: must be between 1 and {most}")
        n_cut = min(count // 2, _scenario_steps(SCENARIOS[1], ts))
        n_track = count - n_cut
        if n_track > _scenario_steps(SCENARIOS[0], ts):
            n_track = _scenario_steps(SCENARIOS[0], ts)
            n_cut = count - n_track
        plan = [(SCENARIOS[0], 0, n_track), (SCENARIOS[1], _cut_first_step(ts, n_cut), n_cut)]
    y, ref, reset, u, runs = [], [], [], [], []
    for name, first, n in plan:
        if n == 0:
            continue
        for k, (yk, rk, uk) in enumerate(_fly(config, prob, host_solver, name, first + n)[first:]):
            y.append(yk)
            ref.append(rk)
            u.append(uk)
            reset.append(k == 0)
        runs.append({"scenario": name, "first_step": first, "steps": n, "t0_s": first * ts})
    return StepSamples(y=np.array(y, dtype=float), ref=np.array(ref, dtype=float).reshape(len(y), prob.horizon, -1),
                       reset=np.array(reset), flight_u=np.array(u, dtype=float), origin=runs)


def replay_steps_on_host(solver, samples: StepSamples, qps: list | None = None):
    """(SolveRecord, d (S, nd)) of the samples through a host CompiledSolver's ``step``; ``qps``:
    a list that receives each step's QP (``last_qp``: x0, u_target, d, deviations)."""
    import numpy as np  # noqa: PLC0415

    from .runner import SolveRecord  # noqa: PLC0415
    u, status, its, d = [], [], [], []
    for y, ref, reset in zip(samples.y, samples.ref, samples.reset):
        if reset:
            solver.reset()
            solver.estimator_reset()
        cmd, info = solver.step(y, ref)
        u.append(cmd)
        status.append(info.status)
        its.append(info.iterations)
        d.append(solver.disturbance())
        if qps is not None:
            qps.append(solver.last_qp())
    return SolveRecord(u=np.array(u), status=np.array(status), iterations=np.array(its)), np.array(d)


def qp_difference(qps, qps64, tolerance: float) -> dict:
    """What the board's QPs (``qps``: the host build it matches bit for bit) and the host float64's
    differ in, step by step: initial state (the delay-compensated estimate), input targets and
    disturbance.  A command difference with equal QPs is the solver's; with different targets
    it is the controller's."""
    import numpy as np  # noqa: PLC0415
    x0, ut, d = (np.array([q[i] for q in qps]) for i in range(3))
    x64, ut64, d64 = (np.array([q[i] for q in qps64]) for i in range(3))
    dut = np.abs(ut - ut64).reshape(len(qps), -1).max(axis=1)
    over = np.flatnonzero(dut > tolerance)
    return {"initial_state_max_abs_diff": float(np.abs(x0 - x64).max()),
            "input_target_max_abs_diff_n": float(dut.max()),
            "input_target_steps_over_tolerance": int(over.size),
            "input_target_first_over_tolerance": int(over[0]) if over.size else None,
            "disturbance_max_abs_diff_nm": float(np.abs(d - d64).max()),
            "compared": "last_qp() after each step: the board's QP (its host build, bit-identical) against the host "
                        "float64's; x0 in the model's units, input targets N over the horizon, d N m"}


def exact_step_error(prob, Ed, samples: StepSamples, qps: list, u_board, at_cap, tolerance: float) -> dict:
    """|u_board − u*| of the board's commands against the exact optimum of the QP each step
    solved (``qps``: from the host build the board matches bit for bit; OSQP eps 1e-10,
    polished, as the SIL's cross-check solves the offset-free QP)."""
    import numpy as np  # noqa: PLC0415

    from codegen.condense import condense  # noqa: PLC0415

    from firmware_sim.sil.loop import OsqpOracle  # noqa: PLC0415
    oracle = OsqpOracle(condense(prob), eps=1e-10)
    err = np.full(len(samples), np.nan)
    for k, ((x0, ut, d), ref) in enumerate(zip(qps, samples.ref)):
        V, _, _ = oracle.solve(x0, ref - prob.x_trim, (ut, ut @ prob.B.T + np.asarray(Ed) @ d))
        if V is not None:
            err[k] = np.abs(np.asarray(u_board[k]) - prob.u_trim - (V[0] + ut[0])).max()
    ok = np.isfinite(err)
    at_cap = np.asarray(at_cap, dtype=bool)

    def worst(mask):
        return float(err[mask & ok].max()) if (mask & ok).any() else None
    return {"max_abs_diff": worst(np.ones_like(ok)), "max_abs_diff_at_cap": worst(at_cap),
            "max_abs_diff_off_cap": worst(~at_cap),
            "worst_sample": int(np.nanargmax(err)) if ok.any() else None,
            "commands_over_tolerance": int((err[ok] > tolerance).sum()),
            "unsolved_samples": [int(k) for k in np.flatnonzero(~ok)],
            "reference": "OSQP (eps 1e-10, polished) on each step's offset-free QP as the board solved it "
                         "(x0, input targets and disturbance of the host build it matches bit for bit)"}


def run_steps_on_target(build, samples: StepSamples, timeout_s: float | None = None):
    """(TargetRun, d (S, nd): the board's estimate after each step) on QEMU."""
    from firmware_sim.pil.protocol import MODE_STEP, solve_vectors  # noqa: PLC0415
    from firmware_sim.pil.qemu import run_firmware  # noqa: PLC0415

    from .runner import SolveRecord, TargetRun  # noqa: PLC0415
    vectors = solve_vectors(build.layout, samples.y, samples.ref, samples.reset, mode=MODE_STEP)
    timeout = timeout_s if timeout_s is not None else 120.0 + 2.0 * len(samples)
    results, console = run_firmware(build.elf, build.machine, vectors, build.layout, len(samples), timeout, step=True)
    r = results.records
    rec = SolveRecord(u=r["u"].astype(float), status=r["status"].astype(int), iterations=r["iterations"].astype(int))
    run = TargetRun(record=rec, instructions=results.instructions, stack_bytes=r["stack_bytes"].astype(int),
                    wraps=r["wraps"].astype(int), console=console)
    return run, r["d"].astype(float)


def flight_reproduced(samples: StepSamples, host) -> dict:
    """Whether the host float64 replay of each run that starts at take-off gives the flight's
    commands bit for bit (it must: same C, same inputs, same resets)."""
    import numpy as np  # noqa: PLC0415
    out, start = [], 0
    for run in samples.origin:
        sl = slice(start, start + run["steps"])
        start += run["steps"]
        if run["first_step"] == 0:
            out.append({"scenario": run["scenario"],
                        "identical": bool(np.array_equal(samples.flight_u[sl], host.u[sl]))})
    return {"runs_from_take_off": out, "all_identical": all(r["identical"] for r in out)}


def step_report(samples: StepSamples, on_target, d_target, host64, d_host64, same, d_same, float_type: str) -> dict:
    """The step-mode part of the pil JSON (beside compare()'s command statistics)."""
    import numpy as np  # noqa: PLC0415
    d_diff = np.abs(d_target - d_host64).max(axis=1)
    same_diff = np.abs(on_target.record.u - same.u)
    return {
        "disturbance_estimate": {
            "max_abs_diff_nm": float(d_diff.max()),
            "worst_sample": int(d_diff.argmax()),
            "max_abs_estimate_nm": float(np.abs(d_host64).max()),
            "compared_with": "mpc_disturbance() after each step, board against the host float64 build",
        },
        "flight_replay": flight_reproduced(samples, host64),
        "same_precision": {
            "float": float_type,
            "max_abs_diff": float(same_diff.max()),
            "identical_commands": bool((same_diff == 0).all()),
            "identical_estimates": bool((d_target == d_same).all()),
            "iteration_mismatches": int((on_target.record.iterations != same.iterations).sum()),
            "status_mismatches": int((on_target.record.status != same.status).sum()),
        },
        "per_sample_step": {"y": samples.y.tolist(), "flight_u": samples.flight_u.tolist(),
                            "target_d": d_target.tolist(), "host_d": d_host64.tolist()},
    }


def run_step_experiment(config, target, samples: int | None, float_type: str | None, build_dir, tolerance: float,
                        bounds, say, solver=None, scenario: str | None = None) -> dict:
    """`mpcgen pil --mode step` (runner.run_pil_experiment's arguments, the target resolved)."""
    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.pil.cross import violations  # noqa: PLC0415

    from codegen.admm import MAX_ITER  # noqa: PLC0415

    from .flown import flown_solver  # noqa: PLC0415
    from .runner import command_failures, compare, report_head, report_tail  # noqa: PLC0415
    ts = config.mpc.ts
    if scenario is None and not 1 <= samples <= max_step_samples(ts):
        raise ConfigError(f"--samples {samples}: must be between 1 and {max_step_samples(ts)}")
    if scenario is not None and samples is not None and not 1 <= samples <= _scenario_steps(scenario, ts):
        raise ConfigError(f"--samples {samples}: scenario {scenario} has {_scenario_steps(scenario, ts)} steps")
    with flown_solver(config, target, float_type, build_dir, solver, say, host_cap=True) as (build, size, flown,
                                                                                            host64, _):
        if not build.layout.nd or not host64.has_step:
            raise ConfigError(f"{flown.folder}: generated without [estimator]: no mpc_step; use --mode solve")
        say("flying the closed loop on the host (float64 mpc_step) for the measurements")
        chosen = step_samples(config, flown.problem, host64, samples, scenario)
        say(f"running {len(chosen)} mpc_step samples on QEMU {build.machine}")
        on_target, d_target = run_steps_on_target(build, chosen)
        qps64: list = []
        on_host, d_host = replay_steps_on_host(host64, chosen, qps64)
        qps: list = []
        same, d_same = replay_steps_on_host(flown.solver, chosen, qps)
        at_cap = (on_target.record.status == MAX_ITER) | (on_host.status == MAX_ITER)
        say("solving every step's QP exactly (OSQP) for the error against the optimum")
        exact = exact_step_error(flown.problem, host64.Ed, chosen, qps, on_target.record.u, at_cap, tolerance)
    result = compare(on_target, on_host, tolerance)
    failures = violations(size, bounds, step=True) + command_failures(result, on_target, same, tolerance, size.float_type)
    part = step_report(chosen, on_target, d_target, on_host, d_host, same, d_same, size.float_type)
    part["qp_difference"] = qp_difference(qps, qps64, tolerance)
    if part["qp_difference"]["input_target_steps_over_tolerance"]:
        q = part["qp_difference"]
        failures.append(f"the QP's input targets differ from the host float64's by more than {tolerance:g} N on "
                        f"{q['input_target_steps_over_tolerance']} steps (max {q['input_target_max_abs_diff_n']:.3g} N, "
                        f"first at sample {q['input_target_first_over_tolerance']})")
    if not part["flight_replay"]["all_identical"]:
        failures.append("the host float64 mpc_step, replayed from take-off, did not reproduce the flight's commands")
    return {
        **report_head(target, build, size, config, solver, flown, "step", len(chosen), chosen.origin, scenario),
        "compared_with": "the host's generated C in float64 with the robot file's host iteration cap (the converged "
                         "controller the SIL flies; same problem and rho), mpc_step on the same measurements, "
                         "references, order and resets (estimator state carried on each side)",
        "tolerance_n": tolerance,
        "passed": not failures,
        "failures": failures,
        **result,
        **{k: v for k, v in part.items() if k != "per_sample_step"},
        "exact_optimum": exact,
        "delay_steps": int(host64.delay_steps),
        **report_tail(target, flown, size, bounds, on_target, on_host, step=True),
        "per_sample_step": part["per_sample_step"],
        "instructions_note": "per mpc_step call: estimator update, delay prediction, input targets and the QP solve",
    }
