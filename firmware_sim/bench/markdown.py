"""BENCHMARKS.md from a benchmark report (the dict that is also written as JSON): every number in
the text is read from that dict, so the Markdown and the JSON cannot disagree."""
from __future__ import annotations

from .adapters.osqp_codegen import RHO_GRID
from .spec import SOLVER_LABELS, SOLVER_NAMES, TOLERANCE, png_name, scenario_view


def fmt_us(v: float) -> str:
    if v >= 1000:
        return f"{v:,.0f}"
    if v >= 100:
        return f"{v:.0f}"
    return f"{v:.1f}" if v >= 10 else f"{v:.2f}"


def _fmt_opt(v) -> str:
    return "n/a" if v is None else f"{v:,.0f}"


def fmt_it(stats: dict) -> str:
    return f"{stats['median']:g} / {stats['p99']:g} / {stats['max']}"


def markdown(report: dict, png_name: str, json_name: str) -> str:
    if "scenarios" in report:
        return _scenarios_markdown(report, json_name)
    m = report["machine"]
    hs = sorted(report["horizons"], key=int)
    generated_rounds = report.get("generated_rounds", 1)
    lines = [
        "# Benchmarks", "",
        f"Written by `mpcgen bench` ({report['command']}); the numbers are those of `{json_name}` from the same run.",
        "",
        f"- Machine: {m['cpu']} ({m['logical_cpus']} logical CPUs, {m['cpu_flags']}), {m['os']}, "
        f"kernel {m['kernel']}; load average {m['load_average_at_start'][0]} at the start and "
        f"{m.get('load_average_at_end', ['?'])[0]} at the end (the machine is shared).",
        f"- Compiler: {m['compiler']}, `{m['cflags']}` for every C solver (no -march, never -ffast-math); "
        f"Python {m['python']}, numpy {m['numpy']}, OSQP {m['osqp']}, DAQP {m['daqp']}.",
        f"- QPs: the `{report['scenario']}` closed loop ({report.get('scenario_description') or 'see scenarios.toml'}), "
        f"{report['steps']} steps of {report['ts'] * 1e3:g} ms, flown once per horizon with "
        + (f"the generated folder `{report['solver_folder']}`" if report.get("solver_folder")
           else "the generated float64 solver")
        + "; every solver then solves that identical sequence, warm-started step to step.",
        f"- Time: each step's median over its timed passes of the sequence, {report['repeats']} per run after one "
        f"untimed warm-up pass (the generated solvers, whose whole sequence takes milliseconds: {generated_rounds} "
        "runs spread over the horizon's benchmark); the table gives the median, 99th percentile and maximum of those "
        "per-step times. C solvers are timed in a C loop (firmware_sim/bench/bench_main.c, CLOCK_MONOTONIC around "
        "the solve call only); Python solvers with time.perf_counter around the call.",
        f"- Error: the worst ‖U − U*‖∞ (N) over the steps against the exact optimum (DAQP; OSQP at eps 1e-10 "
        f"with polishing where DAQP fails); within tol = fraction of steps within {TOLERANCE:g} N.",
        "",
        "| H | solver | median µs | p99 µs | max µs | iterations median / p99 / max | max error (N) | within tol |",
        "|---|---|---:|---:|---:|---|---:|---:|",
    ]
    for h in hs:
        sol = report["horizons"][h]["solvers"]
        for name in SOLVER_NAMES:
            if name not in sol:
                continue
            s = sol[name]
            med = fmt_us(s["median_us"])
            if "internal_median_us" in s:
                med += f" (internal {fmt_us(s['internal_median_us'])})"
            lines.append(f"| {h} | {SOLVER_LABELS[name]} | {med} | {fmt_us(s['p99_us'])} | {fmt_us(s['max_us'])} | "
                         f"{fmt_it(s['iterations'])} | {s['max_error']:.1e} | {s['within_tol']:.3f} |")
    lines += ["", f"![solve time against horizon]({png_name})", ""]
    lines += _constrained(report, hs) + _goals(report, hs) + _cap(report, hs) + _osqp_rho(report, hs) + _pil(report)
    lines += ["## Caveats", ""]
    lines += [f"- {c}" for c in report["caveats"]]
    lines.append("")
    return "\n".join(lines)


def _scenarios_markdown(report: dict, json_name: str) -> str:
    """``--scenarios``: a summary of the constrained steps of every scenario, then each
    scenario's full section (the single-scenario text, its headings one level down)."""
    names = list(report["scenarios"])
    lines = ["# Benchmarks", "",
             f"Written by `mpcgen bench` ({report['command']}); the numbers are those of `{json_name}` from the same "
             f"run, scenarios {', '.join(f'`{n}`' for n in names)} (`scenarios.NAME` in the JSON).", "",
             "## Constrained steps of every scenario (an active bound at the exact optimum)", "",
             "| scenario | H | solver | constrained steps | median µs | p99 µs | max µs | iterations median / p99 / "
             "max |", "|---|---|---|---:|---:|---:|---:|---|"]
    for name in names:
        for h, hz in sorted(report["scenarios"][name]["horizons"].items(), key=lambda kv: int(kv[0])):
            lines += [f"| {name} | {h} | {row}" for row in _constrained_rows(hz["solvers"])]
    lines.append("")
    for name in names:
        view = scenario_view(report, name)
        body = markdown(view, png_name(report, name), json_name).splitlines()
        body = [("#" + line if line.startswith("## ") else line) for line in body[3:]]   # drop the run's title
        lines += [f"## Scenario `{name}`", ""] + body
    return "\n".join(lines) + "\n"


def _constrained_rows(sol: dict) -> list[str]:
    rows = []
    for name in SOLVER_NAMES:
        c = sol.get(name, {}).get("constrained")
        if not c or not c["steps"]:
            continue
        med, p99, mx = (fmt_us(c[k]) for k in ("median_us", "p99_us", "max_us"))
        if "internal_median_us" in c:
            med += f" (internal {fmt_us(c['internal_median_us'])})"
            p99 += f" ({fmt_us(c['internal_p99_us'])})"
            mx += f" ({fmt_us(c['internal_max_us'])})"
        rows.append(f"{SOLVER_LABELS[name]} | {c['steps']} | {med} | {p99} | {mx} | {fmt_it(c['iterations'])} |")
    return rows


def _constrained(report: dict, hs: list[str]) -> list[str]:
    lines = ["## Constrained steps only", "",
             "The steps whose exact optimum has an active bound (`constrained` per solver in the JSON); the "
             "activity line gives the share of steps with an input bound active and how often the active set "
             "changes from one constrained step to the next (firmware_sim/bench/activity.py).", "",
             "| H | solver | constrained steps | median µs | p99 µs | max µs | iterations median / p99 / max |",
             "|---|---|---:|---:|---:|---:|---|"]
    notes = []
    for h in hs:
        hz = report["horizons"][h]
        lines += [f"| {h} | {row}" for row in _constrained_rows(hz["solvers"])]
        a = hz.get("activity")
        if a:
            notes.append(f"- H = {h}: input bound active on {100 * a['input_active_fraction']:.1f} % of the steps, "
                         f"any bound on {100 * a['active_fraction']:.1f} %; the active set changes on "
                         f"{100 * a['change_fraction']:.1f} % of the constrained steps; hard QP feasible on every "
                         f"step: {'yes' if a['feasible'] else 'no'}.")
    return lines + [""] + notes + [""]


def _goals(report: dict, hs: list[str]) -> list[str]:
    lines = ["## Against the goals of the issue", "",
             "| H | generated median / OSQP generated C median (swept ρ) | / first-step ρ | / DAQP internal median | "
             "p99 / median (generated) | all answers within tol |", "|---|---:|---:|---:|---:|---|"]
    for h in hs:
        sol = report["horizons"][h]["solvers"]
        g = sol.get("generated_f64") or sol.get("generated_f32")
        if not g:
            continue

        def ratio(name, key="median_us", spec=".4f"):
            return format(g["median_us"] / sol[name][key], spec) if name in sol else "n/a"
        ok = all(s["within_tol"] == 1.0 for s in sol.values())
        lines.append(f"| {h} | {ratio('osqp_codegen')} | {ratio('osqp_codegen_first_step_rho')} | "
                     f"{ratio('daqp', 'internal_median_us', '.2f')} | {g['p99_us'] / g['median_us']:.2f} | "
                     f"{'yes' if ok else 'no'} |")
    return lines + [""]


def _cap(report: dict, hs: list[str]) -> list[str]:
    lines = ["## Worst case: the iteration cap", "",
             "| H | solver | worst iterations in the run | at the cap: iterations | time at the cap µs | "
             "per iteration µs | flash / RAM bytes (host objects) |", "|---|---|---:|---:|---:|---:|---|"]
    for h in hs:
        for name in ("generated_f64", "generated_f32"):
            s = report["horizons"][h]["solvers"].get(name)
            if not s or "at_cap" not in s:
                continue
            c = s["at_cap"]
            mem = s.get("memory_bytes", {})
            lines.append(f"| {h} | {SOLVER_LABELS[name]} | {s['iterations']['max']} | {c['iterations_run']} "
                         f"(cap {c['max_iter']}) | {fmt_us(c['time_us'])} | {c['per_iteration_us']:.3f} | "
                         f"{mem.get('flash', 0):,} / {mem.get('ram', 0):,} |")
    lines.append("")
    for h in hs:
        gs = report["horizons"][h].get("generated_settings", {})
        parts = [f"{kind} ρ {g['rho_input']:g} / {g['rho_state']:g}, eps {g['eps_abs']:g} / {g['eps_rel']:g}"
                 for kind, g in gs.items()]
        if parts:
            first = next(iter(gs.values()))
            lines.append(f"- H = {h}: the generated solver ({'; '.join(parts)}; α {first['alpha']:g}, "
                         f"cap {first['max_iter']} iterations), ρ chosen at generation "
                         "(codegen/tune.py, recorded in mpc_config.h).")
    return lines + [""]


def _osqp_rho(report: dict, hs: list[str]) -> list[str]:
    """How OSQP's generated C got its ρ: the sweep's table, and the old first-step choice."""
    rows, old = [], []
    for h in hs:
        sol = report["horizons"][h]["solvers"]
        if "osqp_codegen" in sol:
            sw = sol["osqp_codegen"]["osqp"]["rho_sweep"]
            for t in sw["tried"]:
                mark = " **(chosen)**" if t["rho"] == sw["rho"] else ""
                if t["complete"]:
                    rows.append(f"| {h} | {t['rho']:g}{mark} | {t['total_iterations']:,} | {t['median_iterations']:g} / "
                                f"{t['max_iterations']} | {t['max_error']:.1e} | {'yes' if t['within_tol'] else 'no'} |")
                else:
                    rows.append(f"| {h} | {t['rho']:g} | stopped at step {t['stopped_at_step']}: "
                                f"{t['stopped_because']} ({t['iterations_so_far']:,} so far) | — | — | "
                                f"{'—' if t['stopped_because'].startswith('more') else 'no'} |")
        if "osqp_codegen_first_step_rho" in sol:
            o = sol["osqp_codegen_first_step_rho"]
            old.append(f"- H = {h}: ρ = {o['osqp']['rho']:.3g}, chosen by OSQP's adaptive rule in "
                       f"{o['osqp']['rho_choice_iterations']} iterations of the first step; "
                       f"median {o['iterations']['median']:g} iterations per step, {fmt_us(o['median_us'])} µs.")
    if not rows and not old:
        return []
    lines = ["## OSQP's generated C: which ρ", ""]
    if rows:
        lines += [f"Embedded mode 1 fixes ρ at generation. Each ρ of the grid ({', '.join(f'{r:g}' for r in RHO_GRID)}) "
                  "runs OSQP over the whole sequence (Python interface, the same C library and settings, adaptive ρ "
                  "off, warm-started); the one with the fewest iterations among those whose every step is solved "
                  f"and within {TOLERANCE:g} N of the exact optimum is generated (`rho_sweep` in the JSON). A ρ is "
                  "stopped at its first step that is not solved within the tolerance, or once its iterations pass the "
                  "best total so far; the sweep starts at the grid value nearest the ρ of OSQP's adaptive rule.", "",
                  "| H | ρ | iterations over the sequence | median / max per step | max error (N) | every step within tol |",
                  "|---|---:|---:|---|---:|---|"] + rows + [""]
    if old:
        lines += ["The old baseline, kept beside it (`osqp_codegen_first_step_rho`):", ""] + old + [""]
    return lines


def _pil(report: dict) -> list[str]:
    pil = report.get("pil")
    lines = ["## Emulated Cortex-M4F (float32, processor-in-the-loop)", ""]
    if pil and pil.get("horizons"):
        budget = pil["budget_instructions"]
        lines += [f"The generated float32 solver cross-compiled for {pil['target']} and run on QEMU over the same "
                  f"sequence ({pil['instruction_clock']}). Goal: the worst step fits one 10 ms period at "
                  f"{pil['clock_hz'] / 1e6:g} MHz, {budget / 1e6:.2f} M instructions at one per cycle.", "",
                  "| H | median instructions | p99 | max (step, iterations) | unconstrained solve | per ADMM iteration "
                  "| steps above the period | flash / RAM / stack bytes |",
                  "|---|---:|---:|---:|---:|---:|---|---|"]
        for h, p in sorted(pil["horizons"].items(), key=lambda kv: int(kv[0])):
            over = p["steps_over_budget"]
            named = ", ".join(f"step {o['step']} ({o['iterations']} it, {o['instructions'] / 1e6:.2f} M)"
                              for o in over[:8]) + (f" and {len(over) - 8} more" if len(over) > 8 else "")
            lines.append(f"| {h} | {p['median']:,.0f} | {p['p99']:,.0f} | {p['max']:,.0f} (step {p['max_step']}, "
                         f"{p['max_step_iterations']} it) | {_fmt_opt(p['unconstrained_median'])} | "
                         f"{_fmt_opt(p['per_iteration'])} | {named if over else 'none'} | "
                         f"{p['flash_bytes']:,} / {p['ram_bytes']:,} / {p['stack_bytes']:,} |")
    else:
        lines.append(pil["note"] if pil else "Not measured in this run: `mpcgen bench --pil` adds the instruction "
                     "counts from the processor-in-the-loop harness (QEMU).")
    return lines + [""]


def table(report: dict) -> str:
    """The short table printed on stdout at the end of a run."""
    if "scenarios" in report:
        return "\n".join(f"scenario {name}\n" + table(scenario_view(report, name)) for name in report["scenarios"])
    rows = [f"{'H':>3} {'solver':<27} {'median us':>10} {'p99 us':>10} {'max us':>10} {'it med/p99/max':>16} "
            f"{'max err N':>10} {'within':>7}"]
    for h in sorted(report["horizons"], key=int):
        for name, s in report["horizons"][h]["solvers"].items():
            rows.append(f"{h:>3} {name:<27} {s['median_us']:>10.2f} {s['p99_us']:>10.2f} {s['max_us']:>10.1f} "
                        f"{fmt_it(s['iterations']):>16} {s['max_error']:>10.1e} {s['within_tol']:>7.3f}")
    return "\n".join(rows)
