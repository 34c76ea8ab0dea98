"""The report's numerics: fly every planned run through the generated C (with the per-step OSQP
cross-check where planned), summarise them, and replay the first steps through the numpy twin
at the paper's iteration cap.  Nothing here writes a file.

Progress: a tqdm bar on a terminal; in a pipe or a log, one plain line per run instead."""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field, replace

from .metrics import lateral_limit, scenario_summary
from .spec import EARLY_S, PAPER_FIRST_STEPS_ITERATIONS, FlownRun, ReportRequest, is_disturbed, is_varied, \
    plan_runs, same_flight


def fly(runs: list[FlownRun], solver, prob, robot, stream=None) -> None:
    """Fly every run; the progress goes to ``stream`` (stderr): a bar on a terminal, plain lines otherwise."""
    from tqdm import tqdm  # noqa: PLC0415
    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    stream = stream or sys.stderr
    interactive = hasattr(stream, "isatty") and stream.isatty()
    total = sum(int(round(r.scenario.seconds / prob.ts)) for r in runs)
    with tqdm(total=total, unit="step", file=stream, desc="report", dynamic_ncols=True,
              disable=not interactive) as bar:
        for i, r in enumerate(runs, 1):
            what = f"{r.name}{' +OSQP' if r.cross_check else ''}"
            steps = int(round(r.scenario.seconds / prob.ts))
            bar.set_description(what)
            before = bar.n
            start = time.perf_counter()
            r.traj = run_closed_loop(solver, prob, robot, r.scenario, cross_check=r.cross_check, trace=r.trace,
                                     progress=bar.update if interactive else None)
            r.wall_s = time.perf_counter() - start
            if interactive:
                bar.update(before + steps - bar.n)   # a diverged run stops early
            else:
                print(f"report: run {i}/{len(runs)} {what}: {len(r.traj.t)} of {steps} steps in {r.wall_s:.1f} s",
                      file=stream, flush=True)


def iteration_cap_replay(settings: dict, prob, run, cap: int = PAPER_FIRST_STEPS_ITERATIONS,
                         early_s: float = EARLY_S, config=None) -> dict:
    """What an iteration cap would cost in the first steps: the recorded states of the first
    ``early_s`` are replayed (open loop, from reset) through the numpy twin of the generated
    solver with its own settings and with ``max_iter = cap``; both are compared with OSQP.  A
    solver with [estimator] (``config``) is replayed through the twin of ``<prefix>_step`` (the
    recorded attitude as its noise-free, undelayed measurement) and OSQP solves that step's QP."""
    import dataclasses  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415
    from codegen.admm import MAX_ITER, AdmmReference, AdmmSettings, build_admm_data  # noqa: PLC0415
    from codegen.condense import condense  # noqa: PLC0415
    from firmware_sim.sil.loop import OsqpOracle  # noqa: PLC0415
    names = {f.name for f in dataclasses.fields(AdmmSettings)}
    base = AdmmSettings(**{k: v for k, v in settings.items() if k in names})
    from codegen.offset_step import StepTwin, offset_for_config  # noqa: PLC0415
    off = offset_for_config(config, prob)
    if off is None:
        full = AdmmReference(build_admm_data(prob, base))
        capped = AdmmReference(build_admm_data(prob, replace(base, max_iter=cap)))
    else:
        full = StepTwin(off, build_admm_data(prob, base))
        capped = StepTwin(off, build_admm_data(prob, replace(base, max_iter=cap)))
        full.solve, capped.solve = full.step, capped.step
    oracle = OsqpOracle(condense(prob))
    traj, scen = run.traj, run.scenario
    worst_full = worst_capped = 0.0
    same_iterations, hit_cap, steps = True, 0, 0
    for k, t in enumerate(traj.t):
        if t >= early_s - 1e-9:
            break
        x = np.asarray(traj.x[k])
        r = scen.reference.horizon(t, traj.ts, prob.horizon)
        a, b = full.solve(x, r), capped.solve(x, r)
        if off is None:
            U_ref, _, _ = oracle.solve(x - prob.x_trim, r - prob.x_trim)
        else:                  # each twin's own v-QP (its estimate saw its own commands), in u
            def step_qp(twin):
                x0, ut, d = twin.last_qp
                U, _, _ = oracle.solve(x0, r - prob.x_trim, (ut, ut @ prob.B.T + off.Ed @ d))
                return None if U is None else U + ut
            U_ref, U_ref_capped = step_qp(full), step_qp(capped)
        steps += 1
        same_iterations &= a.iterations == traj.iterations[k]
        hit_cap += b.status == MAX_ITER
        if off is None:
            U_ref_capped = U_ref
        if U_ref is not None:
            worst_full = max(worst_full, float(np.abs(a.U - prob.u_trim - U_ref).max()))
        if U_ref_capped is not None:
            worst_capped = max(worst_capped, float(np.abs(b.U - prob.u_trim - U_ref_capped).max()))
    return {"scenario": scen.name, "cap": cap, "steps": steps, "steps_reaching_cap": int(hit_cap),
            "replay_matches_c_iterations": bool(same_iterations),
            "max_abs_diff_uncapped_n": worst_full, "max_abs_diff_capped_n": worst_capped}




@dataclass
class Measured:
    """Everything the report shows, before figures and files."""
    doc: dict                                   # report.json without figures, run times, acceptance
    runs: list[FlownRun]
    by_name: dict
    selected: list
    nominals: dict
    traced: str
    robot: object
    lateral: dict | None
    build_s: float = 0.0
    clocks: dict = field(default_factory=dict)


def measure(req: ReportRequest) -> Measured:
    """Obtain the solver (``--solver DIR`` loaded, otherwise generated into a scratch folder through
    firmware_sim.solver), fly the plan and summarise it."""
    import numpy as np  # noqa: PLC0415
    from firmware_sim.sil.torque_authority import torque_budget  # noqa: PLC0415
    from firmware_sim.solver import load, obtain  # noqa: PLC0415
    clocks = {"start": time.perf_counter(), "cpu_start": time.process_time(), "load_start": os.getloadavg()}
    selected = list(req.selected)
    runs, baselines, nominals, traced = plan_runs(selected)
    t0 = time.perf_counter()
    loaded = load(req.solver_folder) if req.solver_folder is not None else obtain(req.config, tag="report")
    try:
        build_s = time.perf_counter() - t0
        config, solver, prob, settings = loaded.config, loaded.solver, loaded.problem, dict(loaded.settings)
        fly(runs, solver, prob, config.robot)
        by_name = {r.name: r for r in runs}
        plain = next((by_name[x.name] for x in selected if not is_disturbed(x) and not is_varied(x)),
                     by_name[selected[0].name])
        cap = iteration_cap_replay(settings, prob, plain, config=config)
        folder = str(loaded.folder) if req.solver_folder is not None else None
        estimator = bool(getattr(solver, "has_step", False))   # flown through <prefix>_step, d̂ recorded
        context = getattr(solver, "context", {})
    finally:
        loaded.close()
    summ = {s.name: scenario_summary(by_name[s.name], prob, config.robot, by_name.get(baselines.get(s.name)))
            for s in selected}
    lat = lateral_limit(config.robot, req.known)
    tr = by_name[traced]
    twin = next((r for r in runs if r.role != "cost_trace" and same_flight(r.scenario, tr.scenario)), None)
    cmd_diff = None
    if twin is not None:
        n = min(len(tr.traj.u), len(twin.traj.u))
        cmd_diff = float(np.abs(np.asarray(tr.traj.u[:n]) - np.asarray(twin.traj.u[:n])).max()) if n else 0.0
    its = np.asarray(tr.traj.iterations)
    doc = {
        "robot": config.robot.name,
        "robot_file": config.source,
        "robot_inertia": list(config.robot.inertia),
        "solver": {"horizon": prob.horizon, "ts": prob.ts, "eps_abs": settings["eps_abs"],
                   "eps_rel": settings["eps_rel"], "max_iter": settings["max_iter"],
                   "float": "double" if solver.double else "float", "target": context.get("target", "host"),
                   "folder": folder, "estimator": estimator, "polish": settings.get("polish") is not None},
        "scenarios": summ,
        "runs": {r.name: {"role": r.role, "scenario_seconds": r.scenario.seconds, "osqp_cross_check": r.cross_check,
                          "trace": r.trace, "steps": len(r.traj.t), "wall_s": r.wall_s} for r in runs},
        "undisturbed_runs": baselines,
        "nominal_runs": nominals,
        "cost_trace": {"scenario": tr.scenario.name.removesuffix("_traced"), "run": traced,
                       "steps": len(tr.traj.t), "admm_steps": int((its > 0).sum()),
                       "exact_path_steps": int((its == 0).sum()),
                       "iterates_recorded": int(sum(len(c) for c in tr.traj.cost_trace)),
                       "max_abs_command_diff_n": cmd_diff},
        "iteration_cap_replay": cap,
        "lateral_saw_limit": lat,
        "torque_budget": torque_budget(config.robot),
        "pil": req.pil,
        "pil_source": req.pil_source,
    }
    return Measured(doc=doc, runs=runs, by_name=by_name, selected=selected, nominals=nominals, traced=traced,
                    robot=config.robot, lateral=lat, build_s=build_s, clocks=clocks)
