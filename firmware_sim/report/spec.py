"""What `mpcgen report` flies and judges: the paper's numbers, the runs a metric needs beside the
selected scenarios, the paper's claims and the issue's acceptance checks (each a criterion over
the measured summaries), and the validated request."""
from __future__ import annotations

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
RUN_TIME_BUDGET_S = 120.0          # the "under 2 minutes on a 2-core machine"
MUST_SOLVE = ("tracking", "pulse", "inertia", "cutting_x", "cutting_z")  # the acceptance set



@dataclass(frozen=True)
class ReportRequest:
    """One report request, validated."""
    out: Path                         # the output folder
    selected: tuple                   # the scenarios to fly (Scenario objects)
    known: dict                       # every scenario of scenarios.toml (the lateral-saw arithmetic reads them)
    config: object = None             # the robot file (None with solver_folder)
    solver_folder: Path | None = None # --solver DIR: fly this generated folder
    pil: dict | None = None           # --pil-json's object
    pil_source: str | None = None
    command: str = "mpcgen report"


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


# -- the paper's claims and the acceptance ----------------------------------------------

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
        "criterion": f"≤ {PAPER_FIRST_STEPS_ITERATIONS} to a checked answer (no cap)",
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


