"""`mpcgen report`: the paper's experiments through the generated C, as figures, report.json and
report.md (the paper's claims beside our measurements).

One solver is generated and compiled for the robot; every scenario of firmware_sim/scenarios.toml
(or the ``--scenarios`` subset) flies the nonlinear plant with it, each step cross-checked
against OSQP.  Runs a metric needs but the user did not ask for are added: the undisturbed
flight a disturbed one is compared with (recovery time), the nominal plant a varied one is
plotted against (Fig 11), and one run with the cost of every ADMM iterate recorded (Fig 8),
kept apart so that recording does not slow the timed runs.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

DEFAULT_OUT = "out/report"
EARLY_S = 0.5                      # the paper's "first steps" / "steady state" split (s)
RECOVERY_TOLERANCE_DEG = 0.5       # recovery: back within this of the undisturbed run, every axis
OSQP_TOLERANCE_N = 1e-2            # acceptance: |U_C − U_OSQP| on every compared step
COST_MARGIN = 1.05                 # cost settled: at most this × the steady-state envelope
PAPER_FIRST_STEPS_ITERATIONS = 40  # "up to 40 iterations have been taken" (Sec. 4)
PAPER_STEADY_ITERATIONS = 8        # "remaining less than eight"
PAPER_COST_SETTLED_S = 0.5         # "converged ... just within 0.5 second"
RUN_TIME_BUDGET_S = 120.0          # the issue's "under 2 minutes on a 2-core machine"
MUST_SOLVE = ("tracking", "pulse", "inertia", "cutting_x", "cutting_z")  # the issue's acceptance set


def add_report_arguments(p: argparse.ArgumentParser) -> None:
    from codegen.cli import add_robot_arguments  # noqa: PLC0415
    add_robot_arguments(p)
    p.add_argument("--out", default=DEFAULT_OUT, metavar="DIR",
                   help=f"output folder for report.md, report.json, figures/ (default {DEFAULT_OUT})")
    p.add_argument("--scenarios", metavar="LIST",
                   help="comma-separated subset of firmware_sim/scenarios.toml (default: all)")
    p.add_argument("--seconds", type=float, metavar="T",
                   help="fly every scenario for T s instead of its own duration (quick looks, tests)")
    p.add_argument("--pil-json", metavar="FILE",
                   help="a JSON object of processor-in-the-loop numbers (mpcgen pil) to add to the report")


# -- the runs ---------------------------------------------------------------------------------

@dataclass
class FlownRun:
    """One closed-loop flight: what was flown, why, and what it recorded."""
    name: str
    scenario: object                 # firmware_sim.scenarios.Scenario
    role: str                        # "scenario" | "undisturbed" | "nominal" | "cost_trace"
    cross_check: bool
    trace: bool
    traj: object = None              # firmware_sim.sil.Trajectory
    wall_s: float = 0.0


def same_flight(a, b) -> bool:
    """Two scenarios fly the same experiment (names and descriptions aside)."""
    return replace(a, name="", description="") == replace(b, name="", description="")


def undisturbed(scen):
    return replace(scen, name=f"{scen.name}_undisturbed", pulses=(), saw=None)


def nominal_plant(scen):
    from firmware_sim.sil.plant import PlantVariation  # noqa: PLC0415
    return replace(scen, name=f"{scen.name}_nominal", plant=PlantVariation())


def is_disturbed(scen) -> bool:
    return bool(scen.pulses) or scen.saw is not None


def is_varied(scen) -> bool:
    from firmware_sim.sil.plant import PlantVariation  # noqa: PLC0415
    return scen.plant != PlantVariation()


def disturbance_end(scen) -> float | None:
    ends = [p.stop for p in scen.pulses] + ([scen.saw.stop] if scen.saw is not None else [])
    return max(ends) if ends else None


def plan_runs(selected: list) -> tuple[list[FlownRun], dict[str, str], dict[str, str], str]:
    """(runs, undisturbed run of each disturbed scenario, nominal run of each varied one,
    the traced run's name).  A helper run is only added when no selected scenario flies it."""
    runs = [FlownRun(s.name, s, "scenario", cross_check=True, trace=False) for s in selected]

    def find_or_add(scen, role: str) -> str:
        for r in runs:
            if r.role != "cost_trace" and same_flight(r.scenario, scen):
                return r.name
        runs.append(FlownRun(scen.name, scen, role, cross_check=False, trace=False))
        return scen.name

    baselines = {s.name: find_or_add(undisturbed(s), "undisturbed") for s in selected if is_disturbed(s)}
    nominals = {s.name: find_or_add(nominal_plant(s), "nominal") for s in selected if is_varied(s)}
    plain = [s for s in selected if not is_disturbed(s) and not is_varied(s)]
    traced = replace(plain[0] if plain else selected[0], name=f"{(plain or selected)[0].name}_traced")
    runs.append(FlownRun(traced.name, traced, "cost_trace", cross_check=False, trace=True))
    return runs, baselines, nominals, traced.name


# -- per-scenario numbers beyond sil.metrics ---------------------------------------------------

def admm_steps_after(traj, early_s: float = EARLY_S) -> dict:
    """The steps after ``early_s`` that ran ADMM (a bound was active), and their iterations."""
    import numpy as np  # noqa: PLC0415
    t, its = np.asarray(traj.t), np.asarray(traj.iterations)
    sel = (t >= early_s - 1e-9) & (its > 0)
    if not sel.any():
        return {"count": 0, "median_iterations": None, "max_iterations": None, "first_s": None, "last_s": None}
    return {"count": int(sel.sum()), "median_iterations": float(np.median(its[sel])),
            "max_iterations": int(its[sel].max()), "first_s": float(t[sel][0]), "last_s": float(t[sel][-1])}


def steady_period_s(scen) -> float:
    """The period of the slowest component of the reference (eq 34: 2π s)."""
    w = [abs(v) for v, a in zip(scen.reference.frequency_rad_s, scen.reference.amplitude_deg) if v and a]
    return 2 * math.pi / min(w) if w else 0.0


def cost_settled_s(traj, scen, margin: float = COST_MARGIN) -> float | None:
    """The first time from which the per-step eq (9) cost stays at or below ``margin`` × its
    steady-state envelope: the largest cost over the last full period of the reference (the
    loop is periodic there).  None if the run is shorter than one period, diverged, or only
    settles inside that last period."""
    import numpy as np  # noqa: PLC0415
    period = steady_period_s(scen)
    t, cost = np.asarray(traj.t), np.asarray(traj.objective)
    if traj.diverged or period <= 0 or len(t) == 0:
        return None
    end = t[-1] + traj.ts
    if end < period + traj.ts:
        return None
    envelope = cost[t >= end - period - 1e-9].max()
    above = np.nonzero(cost > margin * envelope)[0]
    settled = 0.0 if above.size == 0 else float(t[above[-1]] + traj.ts)
    return settled if settled <= end - period else None


def iteration_cap_replay(settings: dict, prob, run, cap: int = PAPER_FIRST_STEPS_ITERATIONS,
                         early_s: float = EARLY_S) -> dict:
    """What an iteration cap would cost in the first steps: the recorded states of the first
    ``early_s`` are replayed (open loop, from reset) through the numpy twin of the generated
    solver with its own settings and with ``max_iter = cap``; both are compared with OSQP."""
    import dataclasses  # noqa: PLC0415
    import numpy as np  # noqa: PLC0415
    from codegen.admm import MAX_ITER, AdmmReference, AdmmSettings, build_admm_data  # noqa: PLC0415
    from codegen.condense import condense  # noqa: PLC0415
    from firmware_sim.sil.loop import OsqpOracle  # noqa: PLC0415
    names = {f.name for f in dataclasses.fields(AdmmSettings)}
    base = AdmmSettings(**{k: v for k, v in settings.items() if k in names})
    full = AdmmReference(build_admm_data(prob, base))
    capped = AdmmReference(build_admm_data(prob, replace(base, max_iter=cap)))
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
        U_ref, _, _ = oracle.solve(x - prob.x_trim, r - prob.x_trim)
        steps += 1
        same_iterations &= a.iterations == traj.iterations[k]
        hit_cap += b.status == MAX_ITER
        if U_ref is not None:
            worst_full = max(worst_full, float(np.abs(a.U - prob.u_trim - U_ref).max()))
            worst_capped = max(worst_capped, float(np.abs(b.U - prob.u_trim - U_ref).max()))
    return {"scenario": scen.name, "cap": cap, "steps": steps, "steps_reaching_cap": int(hit_cap),
            "replay_matches_c_iterations": bool(same_iterations),
            "max_abs_diff_uncapped_n": worst_full, "max_abs_diff_capped_n": worst_capped}


def peak_disturbance_torque(scen) -> list[float]:
    """Largest |τ| per body axis (N m) the scenario applies over its duration."""
    import numpy as np  # noqa: PLC0415
    from firmware_sim.report.figures import sample_disturbance  # noqa: PLC0415
    _, tau = sample_disturbance(scen)
    return [float(v) for v in np.abs(tau).max(axis=0)] if len(tau) else [0.0, 0.0, 0.0]


def peak_rotor_torque(traj, robot) -> list[float]:
    """Largest |τ| per body axis (N m) of the commanded rotor forces, eq (6)."""
    import numpy as np  # noqa: PLC0415
    from codegen.model import rotor_torque_map  # noqa: PLC0415
    u = np.asarray(traj.u)
    return [float(v) for v in np.abs(u @ rotor_torque_map(robot).T).max(axis=0)] if len(u) else [0.0, 0.0, 0.0]


def first_steps_bounds(traj, prob, early_s: float = EARLY_S) -> dict:
    """Which bounds the first ``early_s`` touch: steps with a rotor at a force bound, and the
    peak Euler rates against their bounds."""
    import numpy as np  # noqa: PLC0415
    t = np.asarray(traj.t)
    early = t < early_s - 1e-9
    if not early.any():
        return {"steps": 0, "rotor_at_bound_steps": 0, "peak_rate_deg_s": None, "rate_bound_deg_s": None}
    u = np.asarray(traj.u)[early]
    lo, hi = prob.u_min + prob.u_trim, prob.u_max + prob.u_trim
    at_bound = (np.abs(u - lo) < 1e-6) | (np.abs(u - hi) < 1e-6)
    rates = np.rad2deg(np.abs(np.asarray(traj.x)[early, 3:])).max(axis=0)
    return {"steps": int(early.sum()), "rotor_at_bound_steps": int(at_bound.any(axis=1).sum()),
            "peak_rate_deg_s": [float(v) for v in rates],
            "rate_bound_deg_s": [float(v) for v in np.rad2deg(prob.x_max[3:])]}


def scenario_summary(run: FlownRun, prob, robot, baseline: FlownRun | None) -> dict:
    """sil.metrics plus the report's own: recovery, ADMM after 0.5 s, cost settling, torques."""
    import numpy as np  # noqa: PLC0415
    from firmware_sim.sil.loop import metrics, recovered_at  # noqa: PLC0415
    traj, scen = run.traj, run.scenario
    m = metrics(traj, prob)
    its = np.asarray(traj.iterations)
    out = {"description": scen.description, **m}
    out["diverged_at_s"] = float(traj.t[-1] + traj.ts) if traj.diverged else None
    out["exact_path_steps"] = int(((its == 0) & (np.asarray(traj.status) == "solved")).sum())
    out["admm_steps_after_0_5s"] = admm_steps_after(traj)
    out["first_0_5s_bounds"] = first_steps_bounds(traj, prob)
    out["cost_settled_s"] = cost_settled_s(traj, scen)
    out["peak_disturbance_torque_nm"] = peak_disturbance_torque(scen)
    out["peak_rotor_torque_nm"] = peak_rotor_torque(traj, robot)
    out["recovery_time_s"] = None
    out["recovery"] = None
    end = disturbance_end(scen)
    if baseline is not None and end is not None:
        at = recovered_at(traj, baseline.traj, end, RECOVERY_TOLERANCE_DEG)
        n = min(len(traj.t), len(baseline.traj.t))
        t = np.asarray(traj.t[:n])
        dev = np.rad2deg(np.abs(np.asarray(traj.x[:n])[:, :3] - np.asarray(baseline.traj.x[:n])[:, :3])).max(axis=1)
        out["recovery_time_s"] = None if at is None else round(float(at - end), 9)
        out["recovery"] = {
            "undisturbed_run": baseline.name,
            "disturbance_end_s": float(end),
            "tolerance_deg": RECOVERY_TOLERANCE_DEG,
            "recovered_at_s": at,
            "max_deviation_deg": float(dev.max()) if n else None,
            "max_deviation_at_s": float(t[dev.argmax()]) if n else None,
        }
    return out


# -- the paper's claims and the issue's acceptance ----------------------------------------------

def _fmt(v, spec: str = ".3f", none: str = "—") -> str:
    if v is None:
        return none
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    return format(v, spec)


def _rms(s: dict) -> str:
    r = s["rms_error_deg"]
    return "/".join(_fmt(r[a]) for a in ("roll", "pitch", "yaw"))


def _within(rms: dict, limit: float = 1.0) -> bool | None:
    """Every axis's RMS error ≤ limit; None when the run had no samples for t ≥ 1 s."""
    if any(v is None for v in rms.values()):
        return None
    return all(v <= limit for v in rms.values())


def _verdict(ok: bool | None) -> str:
    return "not measured" if ok is None else ("meets" if ok else "does not meet")


def paper_claims(summ: dict[str, dict]) -> list[dict]:
    """The paper's claims (Sec. 4) beside ours, each with a measured value and a verdict."""
    claims = []

    def get(name):
        return summ.get(name)

    tr = get("tracking")
    claims.append({
        "claim": "attitude tracking of eq (34) is satisfactory (Figs 3–5)",
        "paper": "satisfactory, errors within the prescribed bounds",
        "measured": None if tr is None else f"tracking RMS roll/pitch/yaw {_rms(tr)} deg (t ≥ 1 s)",
        "criterion": "RMS ≤ 1.0 deg on every axis",
        "meets": None if tr is None else _within(tr["rms_error_deg"]),
    })
    early = {n: s["iterations"]["max_first_0_5s"] for n, s in summ.items()}
    claims.append({
        "claim": "iterations in the first steps (Fig 10)",
        "paper": f"up to {PAPER_FIRST_STEPS_ITERATIONS}",
        "measured": ", ".join(f"{n} {v}" for n, v in early.items()) + " (max over t < 0.5 s)",
        "criterion": f"≤ {PAPER_FIRST_STEPS_ITERATIONS} at eq (33)'s tolerance (no cap)",
        "meets": all(v <= PAPER_FIRST_STEPS_ITERATIONS for v in early.values()) if early else None,
    })
    steady = {n: s["iterations"]["median_after_0_5s"] for n, s in summ.items()}
    admm = {n: s["admm_steps_after_0_5s"] for n, s in summ.items()}
    admm_text = "; ".join(f"{n}: {a['count']} step(s), median {_fmt(a['median_iterations'], 'g')}"
                          for n, a in admm.items() if a["count"])
    claims.append({
        "claim": "iterations at steady state (Fig 10)",
        "paper": f"< {PAPER_STEADY_ITERATIONS}",
        "measured": "median after 0.5 s: " + ", ".join(f"{n} {v:g}" for n, v in steady.items())
                    + " (exact unconstrained path)" + (f"; steps after 0.5 s that ran ADMM — {admm_text}" if admm_text else ""),
        "criterion": f"median after 0.5 s < {PAPER_STEADY_ITERATIONS}",
        "meets": (all(v < PAPER_STEADY_ITERATIONS for n, v in steady.items() if n in MUST_SOLVE)
                  if any(summ[n]["seconds"] > EARLY_S for n in steady) else None),
    })
    settled = None if tr is None else tr["cost_settled_s"]
    claims.append({
        "claim": "the cost converges to its steady-state value within 0.5 s (Fig 8)",
        "paper": f"{PAPER_COST_SETTLED_S} s",
        "measured": None if tr is None else ("tracking: " + (f"{settled:.2f} s" if settled is not None else "n/a (run too short to see a steady period)")),
        "criterion": f"per-step cost ≤ {COST_MARGIN:g} × its envelope over the last reference period",
        "meets": None if settled is None else settled <= PAPER_COST_SETTLED_S,
    })
    pu = get("pulse")
    rec = None if pu is None else pu["recovery"]
    claims.append({
        "claim": "pulse torques about Y and Z (3.00–3.25 s) are rejected (Fig 7)",
        "paper": "robust, tracking continues",
        "measured": None if pu is None or rec is None else
        f"max deviation from tracking {_fmt(rec['max_deviation_deg'], '.2f')} deg, back within "
        f"{RECOVERY_TOLERANCE_DEG} deg {_fmt(pu['recovery_time_s'], '.2f', 'never')} s after the pulse",
        "criterion": "recovery_time_s not null",
        "meets": None if pu is None else pu["recovery_time_s"] is not None,
    })
    cut = {n: s for n, s in summ.items() if n.startswith("cutting")}
    claims.append({
        "claim": "the robot performs satisfactorily while sawing (continuous forces along X, Y, Z)",
        "paper": "performed satisfactorily",
        "measured": "; ".join(f"{n}: " + (f"diverged at {s['diverged_at_s']:.2f} s" if s["diverged"] else f"RMS {_rms(s)} deg")
                              for n, s in cut.items()) or None,
        "criterion": "no divergence",
        "meets": None if not cut else not any(s["diverged"] for s in cut.values()),
    })
    inn = get("inertia")
    claims.append({
        "claim": "with Jx, Jy, Jz +25 % the controller still tracks, more slowly (Fig 11)",
        "paper": "still tracks",
        "measured": None if inn is None else
        f"RMS roll/pitch/yaw {_rms(inn)} deg" + ("" if tr is None else f" (nominal {_rms(tr)})"),
        "criterion": "no divergence, RMS ≤ 1.0 deg on every axis",
        "meets": None if inn is None else (False if inn["diverged"] else _within(inn["rms_error_deg"])),
    })
    return claims


def acceptance_checks(summ: dict[str, dict], run: dict) -> list[dict]:
    """The issue's "done when" numbers, each checked on this run."""
    checks = []
    for name in MUST_SOLVE:
        s = summ.get(name)
        if s is None:
            continue
        solved = s["status_counts"].get("solved", 0) == s["steps"] and not s["diverged"] and s["seconds"] > 0
        diff = s["osqp_max_abs_diff"]
        checks.append({"check": f"{name}: every step solved, OSQP diff ≤ {OSQP_TOLERANCE_N:g} N, bound violation 0, "
                                f"median after 0.5 s < {PAPER_STEADY_ITERATIONS}",
                       "value": f"{s['status_counts']}, diff {_fmt(diff, '.2e')} N, violation "
                                f"{s['input_bound_violation']:g} N, median {s['iterations']['median_after_0_5s']:g}",
                       "ok": bool(solved and diff is not None and diff <= OSQP_TOLERANCE_N
                                  and s["input_bound_violation"] == 0.0
                                  and s["iterations"]["median_after_0_5s"] < PAPER_STEADY_ITERATIONS)})
    if "tracking" in summ:
        r = summ["tracking"]["rms_error_deg"]
        checks.append({"check": "tracking: RMS error ≤ 1.0 deg on every axis", "value": _rms(summ["tracking"]),
                       "ok": all(v is not None and v <= 1.0 for v in r.values())})
    if "pulse" in summ:
        checks.append({"check": "pulse: recovery_time_s not null",
                       "value": _fmt(summ["pulse"]["recovery_time_s"], ".2f", "null"),
                       "ok": summ["pulse"]["recovery_time_s"] is not None})
    checks.append({"check": f"whole report under {RUN_TIME_BUDGET_S:g} s (wall clock)",
                   "value": f"wall {run['wall_s']:.1f} s, CPU {run['cpu_s']:.1f} s (one process), load average "
                            f"{run['loadavg_start'][0]:.1f} → {run['loadavg_end'][0]:.1f} on {run['cpu_count']} CPUs",
                   "ok": run["wall_s"] < RUN_TIME_BUDGET_S})
    return checks


# -- report.md ---------------------------------------------------------------------------------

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
    ("solve time median (µs)", lambda s: _fmt(s["solver_call_us"]["median"], ".1f")),
    ("solve time p99 (µs)", lambda s: _fmt(s["solver_call_us"]["p99"], ".1f")),
    ("solve time max (µs)", lambda s: _fmt(s["solver_call_us"]["max"], ".1f")),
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
}


def write_markdown(path: Path, doc: dict) -> None:
    summ = doc["scenarios"]
    names = list(summ)
    L: list[str] = []
    s = doc["solver"]
    L += [f"# The paper's experiments through the generated C: `{doc['robot']}`", "",
          f"Robot file `{doc['robot_file']}`; horizon {s['horizon']}, ts {s['ts']} s, eps_abs {s['eps_abs']:g}, "
          f"eps_rel {s['eps_rel']:g}, max_iter {s['max_iter']}, {s['float']} on the host. Plant: the nonlinear "
          "model (RK4); controller model: nominal. Every step's QP is also solved by OSQP (eps 1e-9, polished).", "",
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
    path.write_text("\n".join(L).rstrip() + "\n")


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
              "bound, at eq (33)'s tolerance, our ADMM needs that many warm-started iterations.", ""]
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
         + " and ADMM has to find that active set; it "
         f"stops when eq (33) holds at eps_abs {s['eps_abs']:g}, eps_rel {s['eps_rel']:g} (max_iter {s['max_iter']} "
         "is not what stops it). Later steps are warm-started from the shifted previous solution.", ""]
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


# -- the command -------------------------------------------------------------------------------

def _parse_scenarios(text: str | None, known: dict) -> list:
    if text is None:
        return list(known.values())
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        from codegen.robot import ConfigError  # noqa: PLC0415
        raise ConfigError(f"--scenarios '{text}': name at least one of {', '.join(known)}")
    unknown = [n for n in names if n not in known]
    if unknown:
        from codegen.robot import ConfigError  # noqa: PLC0415
        raise ConfigError(f"--scenarios: unknown scenario '{unknown[0]}'; known: {', '.join(known)}")
    return [known[n] for n in dict.fromkeys(names)]


def _read_pil(path: str | None):
    from codegen.robot import ConfigError  # noqa: PLC0415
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


def _prepare_out(out: Path) -> Path:
    """A fresh partial folder beside ``out`` (moved into place at the end)."""
    from codegen.robot import ConfigError  # noqa: PLC0415
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        partial = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.partial-"))
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(partial, 0o777 & ~umask)          # mkdtemp's 0700 would become the output's mode
        return partial
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot write: {err.strerror}") from None


def _publish(partial: Path, out: Path) -> None:
    """Move the finished files into ``out`` (only the report's own files are replaced)."""
    if not out.exists():
        os.rename(partial, out)
        return
    if (out / "report.json").is_file() and (out / "figures").is_dir():   # an earlier report: drop its figures
        for old in (out / "figures").glob("*.png"):
            if not (partial / "figures" / old.name).exists():
                old.unlink()
    for src in sorted(partial.rglob("*")):
        if src.is_file():
            dst = out / src.relative_to(partial)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    shutil.rmtree(partial, ignore_errors=True)


def _fly(runs: list[FlownRun], solver, prob, robot) -> None:
    from tqdm import tqdm  # noqa: PLC0415
    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    total = sum(int(round(r.scenario.seconds / prob.ts)) for r in runs)
    with tqdm(total=total, unit="step", file=sys.stderr, desc="report", dynamic_ncols=True) as bar:
        for r in runs:
            bar.set_description(f"{r.name}{' +OSQP' if r.cross_check else ''}")
            steps = int(round(r.scenario.seconds / prob.ts))
            before = bar.n
            start = time.perf_counter()
            r.traj = run_closed_loop(solver, prob, robot, r.scenario, cross_check=r.cross_check, trace=r.trace,
                                     progress=bar.update)
            r.wall_s = time.perf_counter() - start
            bar.update(before + steps - bar.n)   # a diverged run stops early


def _save_trajectories(path: Path, runs: list[FlownRun]) -> None:
    import numpy as np  # noqa: PLC0415
    arrays = {}
    for r in runs:
        for k, v in r.traj.arrays().items():
            arrays[f"{r.name}/{k}"] = v
        arrays[f"{r.name}/status"] = np.asarray(r.traj.status, dtype=str)
    np.savez_compressed(path, **arrays)


def _figures(fig_dir: Path, runs: list[FlownRun], by_name: dict, selected: list, nominals: dict,
             traced: str, robot, lat: dict | None) -> list[dict]:
    from firmware_sim.report import figures  # noqa: PLC0415
    fig_dir.mkdir()
    names = [s.name for s in selected]
    main = {n: by_name[n] for n in names}
    done: list[dict] = []

    def add(topic: str, title: str, path: Path):
        done.append({"topic": topic, "title": title, "file": f"figures/{path.name}"})

    flat = {n: r for n, r in main.items() if not is_varied(r.scenario) and not r.traj.diverged}
    if not flat:
        flat = {n: r for n, r in main.items() if not r.traj.diverged} or main
    add("attitude", "Attitude tracking", figures.attitude(flat, fig_dir / "attitude.png"))
    add("body_rates", "Body angular velocities", figures.body_rates(flat, fig_dir / "body_rates.png"))
    disturbed = {n: r for n, r in main.items() if is_disturbed(r.scenario)}
    if disturbed:
        add("disturbances", "Disturbance torques",
            figures.disturbances(disturbed, fig_dir / "disturbances.png", names))
    add("rotor_forces", "Rotor forces", figures.rotor_forces(main, robot, fig_dir / "rotor_forces.png"))
    add("cost_iterates", "Cost of every ADMM iterate", figures.cost_iterates(by_name[traced], fig_dir / "cost_iterates.png"))
    add("solve_time", "Solve time per step", figures.solve_time(main, fig_dir / "solve_time.png"))
    add("iterations", "Iterations per step", figures.iterations(main, fig_dir / "iterations.png", EARLY_S))
    checked = {n: r for n, r in main.items() if r.cross_check}
    add("osqp_difference", "Generated C vs OSQP",
        figures.osqp_difference(checked, fig_dir / "osqp_difference.png", names, OSQP_TOLERANCE_N))
    for n, nom in nominals.items():
        add("plant_variation", f"Nominal vs varied plant: {n}",
            figures.plant_variation(by_name[n], by_name[nom], fig_dir / f"plant_variation_{n}.png"))
    authority = lat["yaw_authority_nm"] if lat else 0.0
    for n, r in main.items():
        if r.traj.diverged:
            add("diverged", f"Diverged: {n}", figures.diverged(r, robot, authority, fig_dir / f"diverged_{n}.png"))
    return done


def _lateral_limit(robot, all_scenarios: dict) -> dict | None:
    """The yaw-authority arithmetic for the saw of the scenario that pushes along body Y."""
    import numpy as np  # noqa: PLC0415
    from firmware_sim.sil.torque_authority import lateral_saw_limit  # noqa: PLC0415
    saws = [s for s in all_scenarios.values() if s.saw is not None]
    lateral = [s for s in saws if np.allclose(np.asarray(s.saw.direction) / np.linalg.norm(s.saw.direction), (0, 1, 0))]
    pick = (lateral or saws or [None])[0]
    if pick is None:
        return None
    lat = lateral_saw_limit(robot, pick.saw.position)
    lat.update(km=robot.km, kf=robot.kf, mass=robot.mass, gravity=robot.gravity)
    if lateral:
        saw = pick.saw
        lo, hi = saw.steady - abs(saw.amplitude), saw.steady + abs(saw.amplitude)
        lat.update(scenario=pick.name, saw_steady_n=saw.steady, saw_amplitude_n=saw.amplitude,
                   saw_yaw_torque_nm=[abs(saw.position[0]) * lo, abs(saw.position[0]) * hi])
    return lat


def run_report(args: argparse.Namespace) -> int:
    from codegen.cli import config_from_args  # noqa: PLC0415
    from codegen.robot import ConfigError  # noqa: PLC0415
    start = time.perf_counter()
    cpu_start = time.process_time()
    load_start = os.getloadavg()
    if args.seconds is not None and not (math.isfinite(args.seconds) and args.seconds > 0):
        raise ConfigError(f"--seconds {args.seconds}: must be a positive number of seconds")
    config = config_from_args(args)
    from firmware_sim.sil.scenarios import load_scenarios  # noqa: PLC0415
    known = load_scenarios()
    selected = _parse_scenarios(args.scenarios, known)
    if args.seconds is not None:
        selected = [replace(s, seconds=args.seconds) for s in selected]
    pil = _read_pil(args.pil_json)
    out = Path(args.out)
    partial = _prepare_out(out)
    try:
        doc = _build_report(config, selected, known, pil, args, partial, (start, cpu_start), load_start)
        _publish(partial, out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    for name, s in doc["scenarios"].items():
        r = s["rms_error_deg"]
        its = s["iterations"]
        print(f"{name}: RMS roll/pitch/yaw {_fmt(r['roll'])}/{_fmt(r['pitch'])}/{_fmt(r['yaw'])} deg, iterations "
              f"max {its['max']} (first 0.5 s {its['max_first_0_5s']}, median after {its['median_after_0_5s']:g}), "
              f"OSQP diff {_fmt(s['osqp_max_abs_diff'], '.2e')} N, recovery {_fmt(s['recovery_time_s'], '.2f')} s, "
              f"{'diverged at ' + format(s['diverged_at_s'], '.2f') + ' s, ' if s['diverged'] else ''}"
              f"statuses {s['status_counts']}")
    failed = [c["check"] for c in doc["acceptance"] if not c["ok"]]
    print(f"mpcgen: wrote {out / 'report.md'}, {out / 'report.json'} and {len(doc['figures'])} figures in "
          f"{doc['run']['wall_s']:.1f} s" + (f"; acceptance checks not met: {len(failed)}" if failed else ""))
    return 0


def _build_report(config, selected, known, pil, args, partial: Path, clocks: tuple[float, float], load_start) -> dict:
    import numpy as np  # noqa: PLC0415
    from firmware_sim.commands import build_solver  # noqa: PLC0415
    from firmware_sim.sil.torque_authority import torque_budget  # noqa: PLC0415
    runs, baselines, nominals, traced = plan_runs(selected)
    t0 = time.perf_counter()
    solver, prob, scratch = build_solver(config, tag="report")
    build_s = time.perf_counter() - t0
    try:
        _fly(runs, solver, prob, config.robot)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    by_name = {r.name: r for r in runs}
    summ = {s.name: scenario_summary(by_name[s.name], prob, config.robot, by_name.get(baselines.get(s.name)))
            for s in selected}
    lat = _lateral_limit(config.robot, known)
    t0 = time.perf_counter()
    figs = _figures(partial / "figures", runs, by_name, selected, nominals, traced, config.robot, lat)
    figures_s = time.perf_counter() - t0
    tr = by_name[traced]
    twin = next((r for r in runs if r.role != "cost_trace" and same_flight(r.scenario, tr.scenario)), None)
    cmd_diff = None
    if twin is not None:
        n = min(len(tr.traj.u), len(twin.traj.u))
        cmd_diff = float(np.abs(np.asarray(tr.traj.u[:n]) - np.asarray(twin.traj.u[:n])).max()) if n else 0.0
    its = np.asarray(tr.traj.iterations)
    _save_trajectories(partial / "trajectories.npz", runs)
    plain = next((by_name[x.name] for x in selected if not is_disturbed(x) and not is_varied(x)), by_name[selected[0].name])
    cap = iteration_cap_replay(solver.context["settings"], prob, plain)
    argv = ["mpcgen", "report", "--out", str(args.out)]
    for flag, v in (("--robot", args.robot), ("--horizon", args.horizon), ("--ts", args.ts),
                    ("--scenarios", args.scenarios), ("--seconds", args.seconds), ("--pil-json", args.pil_json)):
        if v is not None:
            argv += [flag, str(v)]
    doc = {
        "robot": config.robot.name,
        "robot_file": config.source,
        "robot_inertia": list(config.robot.inertia),
        "solver": {"horizon": prob.horizon, "ts": prob.ts, "eps_abs": config.solver.eps_abs,
                   "eps_rel": config.solver.eps_rel, "max_iter": config.solver.max_iter,
                   "float": "double" if solver.double else "float", "target": "host"},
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
        "figures": figs,
        "pil": pil,
        "pil_source": args.pil_json,
    }
    doc["paper_claims"] = paper_claims(summ)
    wall = time.perf_counter() - clocks[0]
    cpu = time.process_time() - clocks[1]
    doc["run"] = {"command": " ".join(argv), "wall_s": wall, "cpu_s": cpu, "build_s": build_s,
                  "flights_s": {r.name: r.wall_s for r in runs}, "figures_s": figures_s,
                  "cpu_count": os.cpu_count(), "loadavg_start": list(load_start), "loadavg_end": list(os.getloadavg())}
    doc["acceptance"] = acceptance_checks(summ, doc["run"])
    _write_json(partial / "report.json", doc)
    write_markdown(partial / "report.md", doc)
    return doc


def _write_json(path: Path, doc: dict) -> None:
    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v
    path.write_text(json.dumps(clean(doc), indent=2) + "\n")


if __name__ == "__main__":
    sys.exit("use: mpcgen report")
