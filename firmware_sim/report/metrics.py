"""Per-scenario numbers of the report beyond firmware_sim.sil's metrics: recovery, ADMM after the
first steps, cost settling, peak torques, the bounds the first steps touch, and the lateral-saw
arithmetic.  Pure functions of the recorded trajectories and the robot file."""
from __future__ import annotations

import math

from .spec import COST_MARGIN, EARLY_S, RECOVERY_TOLERANCE_DEG, FlownRun, disturbance_end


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


def lateral_limit(robot, all_scenarios: dict) -> dict | None:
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


