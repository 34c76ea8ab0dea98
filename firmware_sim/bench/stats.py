"""Statistics of one benchmark run: per solver the per-step time (each step's median over the
passes), iterations and error against the exact optimum; and the caveats, each derived from what
this run measured (its load, its constrained steps, the ρ OSQP was given)."""
from __future__ import annotations

import numpy as np

from .adapters import Result
from .sequence import Exact
from .spec import OSQP_EPS, TOLERANCE


def spread(v: np.ndarray) -> tuple[float, float, float]:
    """Median, 99th percentile and maximum."""
    return float(np.median(v)), float(np.percentile(v, 99)), float(np.max(v))


def summarise(result: Result, exact: Exact) -> dict:
    run = result.run
    per_step_us = np.median(run.times_ns, axis=0) / 1e3
    err = np.abs(result.U - exact.U).max(axis=1)
    err = np.where(np.isfinite(err), err, np.inf)
    med, p99, mx = spread(per_step_us)
    it = run.iterations.astype(float)
    out = {
        "median_us": med, "p99_us": p99, "max_us": mx,
        "iterations": {"median": float(np.median(it)), "p99": float(np.percentile(it, 99)), "max": int(it.max())},
        "max_error": float(err.max()),
        "within_tol": float(np.mean(err <= TOLERANCE)),
        "solved_fraction": float(np.mean(run.status == 0)),
        "timed_passes": int(run.times_ns.shape[0]),
        "slowest_step": int(np.argmax(per_step_us)),
        "active_steps": {"median_us": float(np.median(per_step_us[exact.active])) if exact.active.any() else None,
                         "max_iterations": int(it[exact.active].max()) if exact.active.any() else None},
    }
    internal = np.median(result.internal_ns, axis=0) / 1e3 if result.internal_ns is not None else None
    if internal is not None:
        out["internal_median_us"] = float(np.median(internal))
        out["internal_p99_us"] = float(np.percentile(internal, 99))
        out["internal_max_us"] = float(internal.max())
    out["constrained"] = constrained(per_step_us, it, internal, exact.active)
    out.update(result.extra)
    return out


def constrained(per_step_us: np.ndarray, iterations: np.ndarray, internal_us: np.ndarray | None,
                active: np.ndarray) -> dict:
    """The statistics over the constrained steps only (an active bound at the exact optimum)."""
    active = np.asarray(active, dtype=bool)
    out: dict = {"steps": int(active.sum())}
    if not active.any():
        return out
    med, p99, mx = spread(per_step_us[active])
    it = iterations[active]
    out.update({"median_us": med, "p99_us": p99, "max_us": mx,
                "iterations": {"median": float(np.median(it)), "p99": float(np.percentile(it, 99)),
                               "max": int(it.max())}})
    if internal_us is not None:
        imed, ip99, imx = spread(internal_us[active])
        out.update({"internal_median_us": imed, "internal_p99_us": ip99, "internal_max_us": imx})
    return out


def _load_text(m: dict) -> str:
    cpus = m["logical_cpus"] or 1
    start, end = m["load_average_at_start"][0], m.get("load_average_at_end", [None])[0]
    busiest = max(start, end if end is not None else start)
    if busiest >= cpus:
        verdict = (f"every CPU had other work waiting (load ≥ {cpus}): absolute times can be tens of percent slower "
                   "than on an idle machine and move between runs")
    elif busiest >= 0.5 * cpus:
        verdict = "about half the CPUs or more were busy with other jobs: expect absolute times to move by tens of percent"
    else:
        verdict = "the machine was mostly idle"
    return (f"One run on {cpus} logical CPU(s) with load average {start:g} at the start"
            + (f" and {end:g} at the end" if end is not None else "") + f": {verdict}. Each step's time is its "
            "median over the timed passes, which removes isolated interruptions, not a busy neighbour.")


def caveats(report: dict) -> list[str]:
    """Caveats of this run, computed from it."""
    hs = sorted(report["horizons"], key=int)
    out = [_load_text(report["machine"])]
    steps = report["steps"]
    active = {h: len(report["horizons"][h]["active_steps"]) for h in hs}
    frac = {h: active[h] / steps for h in hs}
    parts = ", ".join(f"H = {h}: {active[h]} of {steps} ({100 * frac[h]:.1f} %)" for h in hs)
    if all(f < 0.5 for f in frac.values()):
        out.append(f"Steps with an active bound at the exact optimum: {parts}. On the others the unconstrained "
                   "optimum is the answer, so the median measures that path; the constrained steps decide the "
                   "maximum (`active_steps` in the JSON, `active_steps` per solver for their median).")
    else:
        out.append(f"Steps with an active bound at the exact optimum: {parts}: the median is a constrained step.")
    gen = [n for n in ("generated_f64", "generated_f32") if any(n in report["horizons"][h]["solvers"] for h in hs)]
    if gen:
        out.append("The generated solver's time includes forming its QP from (x0, reference) (free response, "
                   "q = Γᵀc, shifted bounds); OSQP and DAQP are handed q, l, u computed in numpy outside the timed "
                   "region.")
    osqp = [n for n in ("osqp_python", "osqp_codegen", "osqp_codegen_first_step_rho")
            if any(n in report["horizons"][h]["solvers"] for h in hs)]
    if osqp:
        out.append(f"OSQP ({', '.join(osqp)}) solves the QP with hard state bounds, scaled, eps_abs = eps_rel = "
                   f"{OSQP_EPS:g}, warm-started from the previous (unshifted) solution; the generated solver uses soft "
                   "state bounds (exact ℓ1 penalty, the same optimum whenever the hard QP is feasible) and a shifted "
                   "warm start.")
    out += _osqp_rho_caveats(report, hs)
    dq = [report["horizons"][h]["solvers"]["daqp"] for h in hs if "daqp" in report["horizons"][h]["solvers"]]
    cross = max(report["horizons"][h]["exact_reference"]["daqp_vs_osqp_max_diff_on_active_steps"] for h in hs)
    osqp_steps = sum(report["horizons"][h]["exact_reference"]["osqp_steps"] for h in hs)
    out.append(f"The exact reference is DAQP solved cold per step (daqp.solve); on the constrained steps it agrees "
               f"with OSQP at eps 1e-10 with polishing within {cross:.1e} N; {osqp_steps} step(s) fell back to that "
               "OSQP solve" + (", so DAQP's own error below only shows rounding." if dq else "."))
    if dq:
        out.append("DAQP is used as an MPC would use it: one daqp.Model set up with P and Γ outside the timing, then "
                   "update(q, bounds) + solve per step, warm-started from the previous active set; its wall time is "
                   "those two Python calls, its internal time the solve_time DAQP reports (it excludes the update of "
                   "its dense constraint data).")
    stage_w = report.get("stage_weight")
    if stage_w and [float(v) for v in stage_w] != [2000.0, 2000.0, 2000.0, 20.0, 20.0, 20.0]:
        out.append(f"Weights are the robot file's (stage weight {stage_w}), not issue 14's "
                   "diag(2000, 2000, 2000, 20, 20, 20): its numbers are not directly comparable.")
    if report.get("solver_folder"):
        out.append(f"Solver: the generated folder `{report['solver_folder']}` as it is (--solver): no float32 "
                   "variant and no iteration-cap build were generated, so the cap table is empty.")
    return out


def _osqp_rho_caveats(report: dict, hs: list[str]) -> list[str]:
    out = []
    sweeps = {h: report["horizons"][h]["solvers"]["osqp_codegen"]["osqp"] for h in hs
              if "osqp_codegen" in report["horizons"][h]["solvers"]}
    if sweeps:
        text = "; ".join(f"H = {h}: ρ = {s['rho']:g} ({s['rho_sweep']['chosen']['total_iterations']:,} iterations over "
                         f"the sequence, {sum(t['complete'] for t in s['rho_sweep']['tried'])} of "
                         f"{len(s['rho_sweep']['tried'])} grid values ran the whole sequence within the tolerance"
                         + ("" if s.get("c_iterations_match_sweep") else "; the generated C's iterations differ from "
                            "the sweep's") + ")" for h, s in sweeps.items())
        out.append("OSQP's generated C (embedded mode 1 cannot refactor, so ρ is fixed at generation) gets the fixed ρ "
                   f"of a sweep over {len(next(iter(sweeps.values()))['rho_sweep']['grid'])} values "
                   f"{_grid_text(next(iter(sweeps.values()))['rho_sweep']['grid'])} on this sequence with OSQP's Python "
                   "interface (the same C library, adaptive ρ off): the fewest iterations with every step within "
                   f"{TOLERANCE:g} N of the exact optimum; {text}. The sweep chooses ρ knowing the sequence, "
                   "which a deployed OSQP could not: an upper bound on its tuning.")
    firsts = {h: report["horizons"][h]["solvers"]["osqp_codegen_first_step_rho"] for h in hs
              if "osqp_codegen_first_step_rho" in report["horizons"][h]["solvers"]}
    if firsts:
        text = "; ".join(f"H = {h}: ρ = {s['osqp']['rho']:.3g}, median {s['iterations']['median']:g} iterations"
                         for h, s in firsts.items())
        out.append("The old OSQP generated C baseline, kept beside it: ρ picked by OSQP's adaptive rule in one solve "
                   f"of the first (saturated) step and frozen ({text}). OSQP's adaptive_rho_interval is chosen from "
                   "its own timing, so that ρ can change from run to run.")
    return out


def _grid_text(grid: list[float]) -> str:
    return f"{grid[0]:g} … {grid[-1]:g}"
