"""The worst case on the board (issue 14): a whole scenario's flight in order on the target, the
full cost of one solve that runs to the iteration cap, and the error against the exact optimum.

- scenario_samples: every step of a scenario's flight (or its first N), flown on the host with
  the float64 twin; the first solve cold, every later one warm-started from the one before, as in
  flight.
- instructions_at_cap: the same problem generated with tolerances 0, ρ fixed to the flown
  folder's (identical data, checked by hash) and a polish whose check never passes, cross-compiled,
  and run cold on the hardest sample of the run (most iterations): every polish attempt runs all
  the passes the budget pays for, ADMM runs to MPC_MAX_ITER - POLISH_RESERVE, and the solve returns
  through the cap's path (best in-bounds command) with the whole budget spent, so its instruction
  count includes everything the solver computes at the cap.
- exact_error: the target's first commands against each step's exact optimum of the hard QP
  (DAQP, cross-checked by OSQP on the constrained steps; firmware_sim.bench.sequence)."""
from __future__ import annotations

from pathlib import Path


def scenario_samples(config, prob, host_solver, name: str, count: int | None = None):
    """The first ``count`` steps (default: all) of scenario ``name``'s closed loop flown with
    ``host_solver``."""
    import numpy as np  # noqa: PLC0415

    from codegen.robot import ConfigError  # noqa: PLC0415

    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415

    from .runner import Samples  # noqa: PLC0415
    try:
        scen = scenario(name)
    except KeyError as err:
        raise ConfigError(f"--scenario: {err.args[0]}") from None
    steps = int(round(scen.seconds / prob.ts))
    if count is not None and not 1 <= count <= steps:
        raise ConfigError(f"--samples {count}: scenario {name} has {steps} steps")
    n = steps if count is None else count
    traj = run_closed_loop(host_solver, prob, config.robot, scen, cross_check=False, seconds=n * prob.ts)
    if len(traj.t) < n:
        raise ConfigError(f"scenario {name}: the closed loop diverged after {len(traj.t)} steps")
    x0 = np.array(traj.x[:n])
    ref = np.array([scen.reference.horizon(t, prob.ts, prob.horizon) for t in traj.t[:n]])
    reset = np.arange(n) == 0
    return Samples(x0=x0, ref=ref, reset=reset, origin=[{"scenario": name, "first_step": 0, "steps": n, "t0_s": 0.0}])


def hardest_sample(iterations, instructions) -> int:
    """The sample with the most iterations (the most instructions among those)."""
    import numpy as np  # noqa: PLC0415
    its, ins = np.asarray(iterations), np.asarray(instructions, dtype=float)
    return int(np.lexsort((ins, its))[-1])


def instructions_at_cap(config, settings: dict, target_name: str, float_type: str, samples, index: int,
                        data_sha256: str, out_dir: Path) -> dict:
    """One solve of sample ``index`` (cold) by the cap build of the flown solver on the target."""
    from dataclasses import replace  # noqa: PLC0415

    from firmware_sim.bench.sequence import cap_config, context_of  # noqa: PLC0415
    from firmware_sim.sil.build import STATUS_NAMES  # noqa: PLC0415

    from . import PilError  # noqa: PLC0415
    from .cross import cross_build  # noqa: PLC0415
    from .runner import run_on_target  # noqa: PLC0415

    polish = settings.get("polish")
    build, _ = cross_build(cap_config(config, settings), target_name, out_dir, float_type,
                           **({"polish_accepts": False} if polish else {"polish": False}))
    if context_of(build.solver_dir)["data_sha256"] != data_sha256:
        raise PilError("the iteration-cap build has different data from the flown solver")
    one = replace(samples, x0=samples.x0[index:index + 1], ref=samples.ref[index:index + 1],
                  reset=samples.reset[index:index + 1] | True, origin=[])
    run = run_on_target(build, one)
    max_iter = int(context_of(build.solver_dir)["settings"]["max_iter"])
    its, status = int(run.record.iterations[0]), int(run.record.status[0])
    passes = int(run.record.passes[0])
    kappa = int(polish["pass_cost"]) if polish else 0
    unit = int(polish.get("work_unit", 1)) if polish else 1
    work = its * unit + kappa * passes
    if (work <= max_iter * unit - kappa) if kappa else its != max_iter:
        raise PilError(f"the iteration-cap build stopped after {its} iterations and {passes} polish passes "
                       f"({work} of its budget of {max_iter * unit} units)")
    return {"instructions": float(run.instructions[0]), "iterations": its, "max_iter": max_iter,
            "polish_passes": passes, "pass_cost": kappa, "work_unit": unit, "budget_spent": work,
            "status": STATUS_NAMES.get(status, f"status_{status}"), "sample": index,
            "stack_bytes": int(run.stack_bytes[0]), "systick_wraps": int(run.wraps[0]),
            "stack_note": "painted on the target; SysTick interrupts that land during the solve (systick_wraps) "
                          "push their frames on the same stack",
            "how": "the flown solver's data generated with tolerances 0 (same ρ, same data hash), one cold solve "
                   "of the sample with the most iterations in this run, to MPC_MAX_ITER; where a solve of the "
                   "flown build itself reached the cap in this run (flown_build_at_cap), the larger count is taken",
            "limitation": "with tolerances 0 the primal test never passes, so the cap build forms the dual residual "
                          "only on ρ-adaptation checks and the last iteration; a flown solve whose primal test passes "
                          "on every check without converging also forms it there, and costs more (measured: M4F "
                          "float32 H = 10 sawing, 53.6 M against the cap build's 35.7 M on the same sample). Without "
                          "such a solve in the run this number is a lower bound of the worst solve at the cap."}


def exact_error(prob, samples, u_target, tolerance: float) -> dict:
    """|u_target − u*| of the first command against each step's exact optimum."""
    import numpy as np  # noqa: PLC0415

    from codegen.condense import condense  # noqa: PLC0415

    from firmware_sim.bench.sequence import Sequence, exact_solutions  # noqa: PLC0415
    seq = Sequence(horizon=prob.horizon, x0=np.asarray(samples.x0), ref=np.asarray(samples.ref), prob=prob,
                   qp=condense(prob))
    exact = exact_solutions(seq, strict=False)
    ok = exact.feasible
    err = np.abs(np.asarray(u_target) - prob.u_trim - exact.U[:, :prob.nu]).max(axis=1)
    err_ok = err[ok]
    return {"max_abs_diff": float(err_ok.max()) if err_ok.size else None,
            "worst_sample": int(np.flatnonzero(ok)[np.argmax(err_ok)]) if err_ok.size else None,
            "commands_over_tolerance": int((err_ok > tolerance).sum()),
            "constrained_samples": int(exact.active.sum()),
            "infeasible_samples": [int(k) for k in np.flatnonzero(~ok)],
            "reference": "exact optimum of the hard QP per sample (DAQP; OSQP eps 1e-10 polished where DAQP "
                         "fails, and as a cross-check on the constrained samples)",
            "daqp_vs_osqp_max_diff_on_active_samples": exact.osqp_cross_check}
