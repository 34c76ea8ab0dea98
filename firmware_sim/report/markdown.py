"""report.md from the report document (the dict also written as report.json): every number in the
text is read from that dict."""
from __future__ import annotations

import json

from .spec import (COST_MARGIN, OSQP_TOLERANCE_N, PAPER_FIRST_STEPS_ITERATIONS, PAPER_STEADY_ITERATIONS,
                   RECOVERY_TOLERANCE_DEG, _fmt, _verdict)


TABLE_ROWS = (
    ("steps flown", lambda s: _fmt(s["steps"])),
    ("diverged", lambda s: "at " + _fmt(s["diverged_at_s"], ".2f") + " s" if s["diverged"] else "no"),
    ("RMS error roll (deg, t ≥ 1 s)", lambda s: _fmt(s["rms_error_deg"]["roll"])),
    ("RMS error pitch (deg)", lambda s: _fmt(s["rms_error_deg"]["pitch"])),
    ("RMS error yaw (deg)", lambda s: _fmt(s["rms_error_deg"]["yaw"])),
    ("max error roll (deg, t ≥ 1 s)", lambda s: _fmt(s["max_error_deg"]["roll"])),
    ("max error pitch (deg)", lambda s: _fmt(s["max_error_deg"]["pitch"])),
    ("max error yaw (deg)", lambda s: _fmt(s["max_error_deg"]["yaw"])),
    ("iterations max, t < 0.5 s (paper ≤ 40)", lambda s: _fmt(s["iterations"]["max_first_0_5s"])),
    ("iterations median, t ≥ 0.5 s (paper < 8)", lambda s: _fmt(s["iterations"]["median_after_0_5s"], "g")),
    ("iterations max", lambda s: _fmt(s["iterations"]["max"])),
    ("steps solved by the exact path", lambda s: f"{s['exact_path_steps']} / {s['steps']}"),
    ("steps after 0.5 s that ran ADMM", lambda s: _fmt(s["admm_steps_after_0_5s"]["count"])),
    ("… their median iterations", lambda s: _fmt(s["admm_steps_after_0_5s"]["median_iterations"], "g")),
    ("solver call median (µs, cffi)", lambda s: _fmt(s["solver_call_us"]["median"], ".1f")),
    ("solver call p99 (µs, cffi)", lambda s: _fmt(s["solver_call_us"]["p99"], ".1f")),
    ("solver call max (µs, cffi)", lambda s: _fmt(s["solver_call_us"]["max"], ".1f")),
    ("max abs diff to OSQP (N)", lambda s: _fmt(s["osqp_max_abs_diff"], ".2e")),
    ("steps compared with OSQP", lambda s: _fmt(s["osqp_compared_steps"])),
    ("input bound violation (N)", lambda s: _fmt(s["input_bound_violation"], "g")),
    ("peak disturbance torque x/y/z (N·m)", lambda s: "/".join(f"{v:.3g}" for v in s["peak_disturbance_torque_nm"])),
    ("peak rotor torque x/y/z (N·m)", lambda s: "/".join(f"{v:.3g}" for v in s["peak_rotor_torque_nm"])),
    ("recovery time after the disturbance (s)",
     lambda s: "—" if s["recovery"] is None else _fmt(s["recovery_time_s"], ".2f", "never")),
    ("cost settled (s, paper 0.5)", lambda s: _fmt(s["cost_settled_s"], ".2f")),
    ("status counts", lambda s: ", ".join(f"{k} {v}" for k, v in s["status_counts"].items())),
)


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    def cell(v: str) -> str:
        return str(v).replace("|", "\\|")
    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(cell(c) for c in r) + " |" for r in rows]
    return lines


def _flatten(obj, prefix: str = "", depth: int = 0) -> list[tuple[str, str]]:
    if isinstance(obj, dict) and depth < 3:
        out = []
        for k, v in obj.items():
            out += _flatten(v, f"{prefix}.{k}" if prefix else str(k), depth + 1)
        return out
    if isinstance(obj, list) and not (len(obj) <= 8 and all(isinstance(v, (int, float, str, bool)) for v in obj)):
        return [(prefix, f"list of {len(obj)}")]
    if isinstance(obj, float):
        return [(prefix, f"{obj:.6g}")]
    return [(prefix, json.dumps(obj) if not isinstance(obj, str) else obj)]


def pil_section(pil: dict, source: str) -> list[str]:
    """report.md's PIL section: the hook for the processor-in-the-loop numbers (``--pil-json``).

    Any JSON object is accepted and shown key by key; ``mpcgen pil`` may shape it as it likes."""
    lines = ["## Processor in the loop (PIL)", "",
             f"Numbers read from `{source}` (`--pil-json`), shown as given:", ""]
    rows = [[f"`{k}`", v] for k, v in _flatten(pil)]
    return lines + (_md_table(["quantity", "value"], rows) if rows else ["(the file is an empty object)"]) + [""]


FIGURE_CAPTIONS = {
    "attitude": "Roll, pitch and yaw against the eq (34) reference (dashed) and the tracking error, every run "
                "on the nominal plant that stayed in the envelope (paper Figs 3–5).",
    "body_rates": "Body angular velocities ω = W(η) η̇ with the desired ones from the reference (paper Fig 6).",
    "disturbances": "Disturbance torques the scenarios apply, body frame: the pulses and the saw's r × F "
                    "(paper Fig 7).",
    "rotor_forces": "Rotor forces commanded by the generated C, with their bounds and the hover force.",
    "cost_iterates": "The eq (9) cost of every ADMM iterate, one column per step; steps solved by the exact "
                     "unconstrained path are marked separately (paper Fig 8).",
    "solve_time": "Solve time per step on this host (paper Fig 9).",
    "iterations": "ADMM iterations per step with the paper's 40 and 8 (paper Fig 10).",
    "osqp_difference": "Per-step difference between the generated C's input sequence and OSQP's.",
    "plant_variation": "Nominal plant vs +25 % inertia, same controller (paper Fig 11).",
    "diverged": "A run beyond the robot's authority: the disturbance torque asked of the rotors vs what they can give.",
    "disturbance_estimate": "The estimate d̂ of the generated `<prefix>_step` (its observer's disturbance, after each "
                            "step's measurement) beside the true external torque on the plant (dashed), body frame; "
                            "right: d̂ minus the true torque. d̂ lumps every torque the nominal linear model lacks: "
                            "besides the external torque, a varied plant's inertia and the nonlinear terms of the "
                            "hover linearisation (in yaw, the roll and pitch motion coupled through W(η), eq 4), "
                            "so it moves without any external torque too; it lags a step by the observer's time "
                            "constant and smooths oscillations faster than it (the saw's strokes).",
}


def render_markdown(doc: dict) -> str:
    summ = doc["scenarios"]
    names = list(summ)
    L: list[str] = []
    s = doc["solver"]
    L += [f"# The paper's experiments through the generated C: `{doc['robot']}`", "",
          f"Robot file `{doc['robot_file']}`; horizon {s['horizon']}, ts {s['ts']} s, eps_abs {s['eps_abs']:g}, "
          f"eps_rel {s['eps_rel']:g}, max_iter {s['max_iter']}, {s['float']} on the host. Plant: the nonlinear "
          "model (RK4); controller model: nominal. Every step's QP is also solved by OSQP (eps 1e-9, polished).", "",
          (f"Solver: the generated folder `{s['folder']}` (`--solver`), flown as it is." if s.get("folder")
           else "Solver: generated from the robot file for this run into a scratch folder."), "",
          f"Command: `{doc['run']['command']}`", "",
          f"**Run time {doc['run']['wall_s']:.1f} s** wall ({doc['run']['cpu_s']:.1f} s CPU, one process) on "
          f"{doc['run']['cpu_count']} CPU(s), load average "
          f"{doc['run']['loadavg_start'][0]:.2f} at the start and {doc['run']['loadavg_end'][0]:.2f} at the end "
          "(the machine may be shared; solve times and the run time are measured, not idealised). "
          f"Solver generation and compilation {doc['run']['build_s']:.1f} s, flights "
          f"{sum(doc['run']['flights_s'].values()):.1f} s, figures {doc['run']['figures_s']:.1f} s.", ""]
    L += ["## The paper's claims beside ours", ""]
    L += _md_table(["claim", "paper", "ours", "criterion", "verdict"],
                   [[c["claim"], c["paper"], c["measured"] or "not run", c["criterion"], _verdict(c["meets"])]
                    for c in doc["paper_claims"]])
    L += ["", "## Acceptance checks (the issue's \"done when\")", ""]
    L += _md_table(["check", "measured", "ok"], [[c["check"], c["value"], "yes" if c["ok"] else "**no**"]
                                               for c in doc["acceptance"]])
    L += ["", "## Metrics per scenario", ""]
    L += _md_table(["metric"] + names, [[label] + [fn(summ[n]) for n in names] for label, fn in TABLE_ROWS])
    L += ["", "Errors are actual − desired attitude for t ≥ 1 s (the first second is the transient from rest, "
          "10° off the reference in roll and pitch). Solve times are measured around the cffi call in this "
          "process. The OSQP difference is the largest |U_C − U_OSQP| over the whole input sequence; steps whose "
          "QP OSQP finds infeasible (`osqp_primal_infeasible`) or that hit the iteration cap (`max_iter`) are "
          "counted in the status counts and left out of it. Recovery time: from the end of the disturbance "
          f"until the attitude stays within {RECOVERY_TOLERANCE_DEG}° of the undisturbed run on every axis.", ""]
    for n in names:
        d = summ[n]["description"]
        if d:
            L.append(f"- `{n}`: {d}")
    L.append("")
    L += _steady_state_text(doc)
    L += _first_steps_text(doc)
    L += _cost_text(doc)
    L += _yaw_text(doc)
    L += _lateral_text(doc)
    L += ["## Figures", ""]
    for fig in doc["figures"]:
        key = fig["topic"]
        L += [f"### {fig['title']}", "", f"![{fig['title']}]({fig['file']})", "",
              FIGURE_CAPTIONS.get(key, ""), ""]
    if doc.get("pil") is not None:
        L += pil_section(doc["pil"], doc["pil_source"])
    return "\n".join(L).rstrip() + "\n"


def _steady_state_text(doc: dict) -> list[str]:
    summ = doc["scenarios"]
    ran = {n: s["admm_steps_after_0_5s"] for n, s in summ.items() if s["admm_steps_after_0_5s"]["count"]}
    L = ["## Steady state: 0 iterations, and why that is honest", "",
         f"The paper reports fewer than {PAPER_STEADY_ITERATIONS} ADMM iterations per step at steady state. The "
         "generated solver first solves the QP without its bounds (one Riccati sweep over the horizon). When that "
         "solution already satisfies every input and state bound it *is* the QP's exact solution (all constraints "
         "inactive, the KKT conditions hold with zero multipliers), so it is returned with 0 iterations and ADMM "
         "does not run. The paper's solver has no such path; ours takes it on "
         + ", ".join(f"{n} {s['exact_path_steps']}/{s['steps']}" for n, s in summ.items())
         + " steps, which is why the medians after 0.5 s are 0. The OSQP cross-check covers these steps too.", ""]
    if ran:
        L += ["The steps after 0.5 s in which a bound is active do run ADMM: "
              + "; ".join(f"{n}: {a['count']} steps between {a['first_s']:.2f} and {a['last_s']:.2f} s, median "
                          f"{a['median_iterations']:g}, max {a['max_iterations']} iterations" for n, a in ran.items())
              + f". Those are the honest counterpart of the paper's < {PAPER_STEADY_ITERATIONS}: with an active "
              "bound our solver needs that many warm-started iterations before an answer passes its check "
              "(a step that ends at the cap is a state the rotors cannot hold: its QP is infeasible, and the "
              "solver returns its best in-bounds iterate with max_iter, never an unchecked `solved`).", ""]
    tr = doc.get("cost_trace")
    if tr:
        L += [f"The cost figure comes from a separate run of `{tr['scenario']}` with the cost of every iterate "
              f"recorded (`p_solve_trace`): {tr['admm_steps']} steps ran ADMM and {tr['exact_path_steps']} took the "
              "exact path. Recording does not change the iterates: its commands differ from the timed run's by "
              f"{tr['max_abs_command_diff_n']:.3g} N at most.", ""]
    return L


def _first_steps_text(doc: dict) -> list[str]:
    summ = doc["scenarios"]
    if not summ:
        return []
    worst_name = max(summ, key=lambda n: summ[n]["iterations"]["max_first_0_5s"])
    worst = summ[worst_name]["iterations"]["max_first_0_5s"]
    s = doc["solver"]
    L = ["## The first steps: what sets the iteration count", "",
         f"The largest count in the first 0.5 s is {worst} ({worst_name}), against the paper's "
         f"{PAPER_FIRST_STEPS_ITERATIONS}. The robot starts at rest 10° from the reference in roll and pitch, so the "
         "first steps drive actuators and rates to their bounds"
         + _bounds_clause(summ[worst_name]["first_0_5s_bounds"])
         + " and ADMM has to find that active set; "
         + (f"from eq (33) at {s['eps_abs']:g} (and at every rho step) the polish tries the active set the iterate "
            "suggests and stops the solve when its exact answer passes the KKT check"
            if s.get("polish") else
            f"it stops when eq (33) holds at eps_abs {s['eps_abs']:g}, eps_rel {s['eps_rel']:g}")
         + f" (max_iter {s['max_iter']} is not what stops it). Later steps are warm-started from the shifted "
         "previous solution.", ""]
    cap = doc.get("iteration_cap_replay")
    if cap and cap["steps"]:
        L += [f"What a cap of {cap['cap']} would cost, measured: the {cap['steps']} recorded states of the first "
              f"0.5 s of `{cap['scenario']}` replayed through the numpy twin of the generated solver "
              f"(it {'reproduces' if cap['replay_matches_c_iterations'] else 'does not reproduce'} the C's iteration "
              f"counts) differ from OSQP by at most {cap['max_abs_diff_uncapped_n']:.2e} N uncapped and "
              f"{cap['max_abs_diff_capped_n']:.2e} N with max_iter = {cap['cap']} "
              f"({cap['steps_reaching_cap']} steps stop at the cap)."]
        if worst > PAPER_FIRST_STEPS_ITERATIONS:
            if cap["max_abs_diff_capped_n"] > OSQP_TOLERANCE_N:
                L += [f"So the cap would break the {OSQP_TOLERANCE_N:g} N agreement: the accuracy, not the "
                      "algorithm's speed, sets the count above the paper's number."]
            else:
                L += [f"Capped, the commands still agree with OSQP within {OSQP_TOLERANCE_N:g} N: the count above the "
                      f"paper's {PAPER_FIRST_STEPS_ITERATIONS} is set by the tight eq (33) tolerance of the robot file, "
                      "which asks for more accuracy than the commands need."]
        L.append("")
    return L


def _bounds_clause(b: dict) -> str:
    if not b or not b["steps"]:
        return ""
    rates = ", ".join(f"{n} {v:.1f}/{m:g}" for n, v, m in zip(("roll", "pitch", "yaw"), b["peak_rate_deg_s"],
                                                             b["rate_bound_deg_s"]))
    return (f" (in {b['rotor_at_bound_steps']} of its first {b['steps']} steps a rotor force is at a bound; peak rate / "
            f"bound, deg/s: {rates})")


def _yaw_text(doc: dict) -> list[str]:
    tr = doc["scenarios"].get("tracking")
    lat = doc.get("lateral_saw_limit")
    if tr is None or not lat:
        return []
    used = tr["peak_rotor_torque_nm"][2]
    return ["## Why yaw has the largest tracking error", "",
            f"In `tracking` the rotors' yaw torque peaks at {used:.2f} N·m, {100 * used / lat['yaw_authority_nm']:.0f} % "
            f"of the {lat['yaw_authority_nm']:.2f} N·m they can give while hovering (below): yaw (Jz = "
            f"{doc['robot_inertia'][2]:g} kg·m²) is driven by rotor drag alone, so its tracking error "
            f"(RMS {_fmt(tr['rms_error_deg']['yaw'], '.2f')}°, max {_fmt(tr['max_error_deg']['yaw'], '.2f')}°) is the largest of the three "
            "axes, and it is the axis a lateral saw force breaks.", ""]


def _cost_text(doc: dict) -> list[str]:
    tr = doc["scenarios"].get("tracking")
    if tr is None:
        return []
    v = tr["cost_settled_s"]
    return ["## The cost's convergence", "",
            "The paper says the per-step cost converges to around its steady-state value within 0.5 s. With the "
            "moving eq (34) reference our steady state is periodic (the cost swings with the reference), so we measure the first time from which the per-step cost stays at or below "
            f"{COST_MARGIN:g} × its largest value over the last reference period (2π s): "
            + (f"**{v:.2f} s** in `tracking`." if v is not None else "not measurable (the run is shorter than one period, or settles only inside the last one).")
            + " Inside each ADMM step the cost of the iterates converges geometrically (bottom right of the cost "
              "figure).", ""]


def _lateral_text(doc: dict) -> list[str]:
    lat = doc.get("lateral_saw_limit")
    if not lat:
        return []
    f = lat["yaw_forces_n"]
    L = ["## The largest lateral saw force the robot can hold", "",
         f"A force F along body Y at the saw (x = {lat['arm_x_m']:g} m ahead of the centre of mass) makes the yaw "
         f"torque (r × F)_z = {lat['arm_x_m']:g}·F. The rotors' yaw torque is eq (6): (km/kf)·(−f1 + f2 − f3 + f4).",
         "",
         f"- km/kf = {lat['km']:.3g} / {lat['kf']:.3g} = {lat['km_over_kf_m']:.6f} m",
         f"- hover: each lift rotor carries m·g/4 = {lat['mass']:g}·{lat['gravity']:g}/4 = {lat['hover_lift_n']:.2f} N; "
         f"bounds {lat['lift_bounds_n'][0]:g}…{lat['lift_bounds_n'][1]:g} N",
         f"- keeping the weight (f1+f2+f3+f4 = {4 * lat['hover_lift_n']:.2f} N) and roll/pitch torques zero, the "
         f"largest difference is f = [{', '.join(f'{v:.2f}' for v in f)}] N: −f1 + f2 − f3 + f4 = "
         f"{lat['lift_difference_n']:.2f} N",
         f"- yaw authority = {lat['km_over_kf_m']:.6f} · {lat['lift_difference_n']:.2f} = "
         f"**{lat['yaw_authority_nm']:.3f} N·m** (with the bounds alone, giving up altitude: "
         f"{lat['yaw_authority_without_lift_nm']:.3f} N·m)",
         f"- largest lateral force: {lat['yaw_authority_nm']:.3f} / {lat['arm_x_m']:g} = "
         f"**{lat['max_lateral_force_n']:.3f} N** (steady plus oscillation peak)", ""]
    if lat.get("scenario"):
        L += [f"The default sawing force in `{lat['scenario']}` is {lat['saw_steady_n']:g} ± {lat['saw_amplitude_n']:g} N, "
              f"i.e. {lat['saw_yaw_torque_nm'][0]:.1f}–{lat['saw_yaw_torque_nm'][1]:.1f} N·m of yaw torque, "
              f"{lat['saw_yaw_torque_nm'][0] / lat['yaw_authority_nm']:.0f}–{lat['saw_yaw_torque_nm'][1] / lat['yaw_authority_nm']:.0f}× "
              "the authority: the default robot cannot hold yaw against lateral sawing, and that run leaves the "
              "envelope (its QPs become infeasible, then the yaw error passes 90°). It is reported as the physics "
              "gives it, not retuned. Holding it would take a yaw actuator: e.g. tilted rotors or a saw reaction "
              "arm.", ""]
    b = doc.get("torque_budget")
    if b:
        L += ["Torque the rotors can give about each axis while hovering (same LP):", ""]
        L += _md_table(["axis", "min (N·m)", "max (N·m)"],
                       [[ax, f"{v['min']:.2f}", f"{v['max']:.2f}"] for ax, v in b.items()])
        L.append("")
    return L


