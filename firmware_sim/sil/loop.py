"""Software-in-the-loop: the generated C (via cffi) flies the nonlinear plant; every step's QP is
also solved by OSQP (eps 1e-9, polished) and the two input sequences are compared."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import osqp
import scipy.sparse as sp

from codegen.osqp_quiet import quiet_stdout
from codegen.condense import CondensedQP, MpcProblem, condense
from codegen.estimator import offset_free_vectors
from codegen.model import euler_rate_matrix
from codegen.robot import RobotParams

from firmware_sim.sil.build import CompiledSolver
from firmware_sim.sil.plant import Plant
from firmware_sim.sil.scenarios import Scenario

DIVERGED_TILT_DEG = 80.0
DIVERGED_YAW_ERROR_DEG = 90.0
# Per-step wall times (µs) in the metrics, {median, p99, max} over the flight, with `flight_s` the
# whole flight's wall time: machine-dependent, never in a campaign's rows.
#   solver_call_us  one CompiledSolver.solve call from Python: the C solve plus the cffi call,
#                   the numpy argument conversion and the result copy (the C alone: mpcgen bench)
#   plant_step_us   one Plant.step (RK4 over the nonlinear plant, 4 sub-steps)
#   loop_glue_us    the rest of the step's Python: measurement, reference, bookkeeping (the OSQP
#                   cross-check excluded)
WALL_CLOCK_US = ("solver_call_us", "plant_step_us", "loop_glue_us")


_quiet_stdout = quiet_stdout  # used by tests


class OsqpOracle:
    """The condensed QP solved by OSQP to high accuracy (the independent cross-check)."""

    def __init__(self, qp: CondensedQP, eps: float = 1e-9, polish: bool = True):
        self.qp = qp
        q, l, u = qp.vectors(np.zeros(qp.prob.nx), np.zeros((qp.prob.horizon, qp.prob.nx)))
        self.solver = osqp.OSQP()
        with quiet_stdout():
            self.solver.setup(sp.csc_matrix(np.triu(qp.P)), q, sp.csc_matrix(qp.C), l, u, eps_abs=eps, eps_rel=eps,
                              polishing=polish, max_iter=200000, verbose=False, polish_refine_iter=10)

    def solve(self, x0_dev: np.ndarray, ref_dev: np.ndarray, offset=None) -> tuple[np.ndarray | None, str, np.ndarray | None]:
        """(U deviation H×nu or None, status, y) for the deviation state and reference.  ``offset =
        (u_target H×nu, aff H×nx)``: the offset-free QP of ``<prefix>_step`` in v = u − u_target
        (free response with x_k = A x_{k-1} + aff_k, input rows u_min − u_target,k …); U is then v."""
        q, l, u = self.qp.vectors(x0_dev, ref_dev)
        if offset is not None:
            prob, (ut, aff) = self.qp.prob, offset
            F, f = [], np.zeros(prob.nx)
            for a in np.asarray(aff).reshape(prob.horizon, prob.nx):
                f = prob.A @ f + a
                F.append(f)
            q, l, u = offset_free_vectors(self.qp, x0_dev, ref_dev, np.zeros_like(ut), np.concatenate(F))
            l[:prob.n] -= np.asarray(ut).ravel()
            u[:prob.n] -= np.asarray(ut).ravel()
        self.solver.update(q=q, l=l, u=u)
        with quiet_stdout():
            res = self.solver.solve(raise_error=False)
        status = res.info.status
        if status not in ("solved", "solved inaccurate") or res.x is None or not np.all(np.isfinite(res.x)):
            return None, status, None
        return res.x.reshape(self.qp.prob.horizon, self.qp.prob.nu), status, res.y


def initial_state(x0_deg) -> np.ndarray:
    """12-state plant state at rest in position with the attitude and Euler rates given in deg."""
    x = np.deg2rad(np.asarray(x0_deg, dtype=float))
    state = np.zeros(12)
    state[6:9] = x[:3]
    state[9:12] = euler_rate_matrix(x[:3]) @ x[3:]
    return state


@dataclass
class Trajectory:
    """Per-step record of a closed-loop flight."""
    scenario: str
    ts: float
    t: list[float] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)        # measured MPC state
    ref: list[np.ndarray] = field(default_factory=list)      # r at the step's time
    u: list[np.ndarray] = field(default_factory=list)        # command applied
    status: list[str] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    solver_call_us: list[float] = field(default_factory=list)  # wall time of CompiledSolver.solve from Python
    plant_step_us: list[float] = field(default_factory=list)   # wall time of Plant.step
    loop_glue_us: list[float] = field(default_factory=list)    # the rest of the step's Python (no OSQP)
    objective: list[float] = field(default_factory=list)
    osqp_diff: list[float] = field(default_factory=list)     # NaN where not compared
    osqp_status: list[str] = field(default_factory=list)
    disturbance: list[np.ndarray] = field(default_factory=list)  # body torque, N m
    d_hat: list[np.ndarray] = field(default_factory=list)    # <prefix>_step's estimate of it (0 without)
    position: list[np.ndarray] = field(default_factory=list)
    cost_trace: list[np.ndarray] = field(default_factory=list)
    diverged: bool = False
    flight_s: float = 0.0                                    # wall time of the steps (OSQP setup aside)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in
                ("t", "x", "ref", "u", "iterations", "solver_call_us", "plant_step_us", "loop_glue_us", "objective",
                 "osqp_diff", "disturbance", "d_hat", "position")}


@dataclass(frozen=True)
class Sensing:
    """How the controller sees the plant: Gaussian noise on the measured angles (rad) and
    rates (rad/s), and a measurement delay in whole control steps."""
    angle_noise_std: float = 0.0
    rate_noise_std: float = 0.0
    delay_steps: int = 0
    seed: int = 0


def run_closed_loop(solver: CompiledSolver, prob: MpcProblem, robot: RobotParams, scen: Scenario,
                    *, cross_check: bool = True, trace: bool = False, seconds: float | None = None,
                    sensing: Sensing = Sensing(), progress=None, plant_model=Plant) -> Trajectory:
    """Fly ``scen`` with the generated solver in the loop (starts from ``reset``).

    The metrics use the true attitude; the controller gets it through ``sensing``.  A solver
    generated with [estimator] flies ``<prefix>_step`` (estimator reset first), and the OSQP
    cross-check solves the QP the C solved (its x0, input targets and disturbance, ``last_qp``).
    ``plant_model(robot, variation)`` builds the plant (the fast Plant; tests pass the reference).
    The references of the whole flight and the sensor noise are computed before the first step
    (the same numbers as step by step: numpy draws and evaluates them in the same order)."""
    if solver.horizon != prob.horizon or solver.nx != prob.nx:
        raise ValueError("the compiled solver and the problem disagree on dimensions")
    solver.reset()
    stepping = getattr(solver, "has_step", False)
    if stepping:
        solver.estimator_reset()
    plant = plant_model(robot, scen.plant)
    plant.state = initial_state(scen.x0_deg)
    oracle = OsqpOracle(condense(prob)) if cross_check else None
    ts, H = prob.ts, prob.horizon
    steps = int(round((scen.seconds if seconds is None else seconds) / ts))
    traj = Trajectory(scenario=scen.name, ts=ts)
    t_grid = np.arange(steps) * ts
    horizons = scen.reference.at((t_grid[:, None] + ts * np.arange(1, H + 1)).ravel()).reshape(steps, H, 6)
    ref_now = scen.reference.at(t_grid)
    noise_std = np.array([sensing.angle_noise_std] * 3 + [sensing.rate_noise_std] * 3)
    noise = noise_std * np.random.default_rng(sensing.seed).standard_normal((steps, 6)) if noise_std.any() else None
    history: list[np.ndarray] = []
    max_tilt, max_yaw_err = math.radians(DIVERGED_TILT_DEG), DIVERGED_YAW_ERROR_DEG
    clock = time.perf_counter
    flight_start = clock()
    x = plant.attitude()
    for k in range(steps):
        step_start = clock()
        t = k * ts
        measured = x + noise[k] if noise is not None else x
        history.append(measured)
        measured = history[max(0, len(history) - 1 - sensing.delay_steps)]
        r = horizons[k]
        call_start = clock()
        out = solver.step(measured, r, trace=trace) if stepping else solver.solve(measured, r, trace=trace)
        call_us = (clock() - call_start) * 1e6
        u, info = out[0], out[1]
        diff, ostatus, oracle_us = float("nan"), "skipped", 0.0
        if oracle is not None:
            oracle_start = clock()
            if stepping:
                x0d, ut, dd = solver.last_qp()
                aff = ut @ prob.B.T + solver.Ed @ dd
                U_ref, ostatus, _ = oracle.solve(x0d, r - prob.x_trim, (ut, aff))
                U_ref = None if U_ref is None else U_ref + ut
            else:
                U_ref, ostatus, _ = oracle.solve(measured - prob.x_trim, r - prob.x_trim)
            if U_ref is not None and info.status == 0:
                diff = float(np.abs(solver.input_sequence() - prob.u_trim - U_ref).max())
            oracle_us = (clock() - oracle_start) * 1e6
        traj.t.append(t)
        traj.x.append(x)
        traj.ref.append(ref_now[k])
        traj.u.append(u)
        traj.status.append(info.status_name)
        traj.iterations.append(info.iterations)
        traj.solver_call_us.append(call_us)
        traj.objective.append(info.objective)
        traj.osqp_diff.append(diff)
        traj.osqp_status.append(ostatus)
        traj.disturbance.append(scen.disturbance(t, plant.state)[0])
        traj.d_hat.append(solver.disturbance() if stepping else np.zeros(3))
        traj.position.append(plant.position())
        if trace:
            traj.cost_trace.append(out[2])
        plant_start = clock()
        plant.step(t, u, ts, scen.disturbance)
        plant_us = (clock() - plant_start) * 1e6
        x = plant.attitude()
        att = x.tolist()
        roll, pitch, yaw = att[0], att[1], att[2]
        yaw_err = abs(math.degrees(yaw) - math.degrees(horizons[k, 0, 2]))
        if abs(roll) > max_tilt or abs(pitch) > max_tilt or yaw_err > max_yaw_err or not all(map(math.isfinite, att)):
            traj.diverged = True
        traj.plant_step_us.append(plant_us)
        traj.loop_glue_us.append((clock() - step_start) * 1e6 - call_us - plant_us - oracle_us)
        if traj.diverged:
            break
        if progress is not None:
            progress(1)
    traj.flight_s = clock() - flight_start
    return traj


def _stats(v: np.ndarray) -> tuple[float, float, float]:
    if v.size == 0:
        return 0.0, 0.0, 0.0
    return float(np.median(v)), float(np.percentile(v, 99)), float(v.max())


def metrics(traj: Trajectory, prob: MpcProblem) -> dict:
    """The summary reported by `mpcgen simulate` (and per scenario by `mpcgen report`)."""
    a = traj.arrays()
    t, x, ref, u = a["t"], a["x"], a["ref"], a["u"]
    late = t >= 1.0 - 1e-9
    err = np.rad2deg(x[:, :3] - ref[:, :3]) if len(t) else np.zeros((0, 3))
    axes = ("roll", "pitch", "yaw")
    rms = {ax: float(np.sqrt(np.mean(err[late, i] ** 2))) if late.any() else None for i, ax in enumerate(axes)}
    mx = {ax: float(np.abs(err[late, i]).max()) if late.any() else None for i, ax in enumerate(axes)}
    lo, hi = prob.u_min + prob.u_trim, prob.u_max + prob.u_trim
    violation = float(np.max(np.maximum(np.maximum(lo - u, u - hi), 0.0))) if len(u) else 0.0
    its = a["iterations"]
    early = t < 0.5 - 1e-9
    counts: dict[str, int] = {}
    for s, o in zip(traj.status, traj.osqp_status):
        counts[s] = counts.get(s, 0) + 1
        if o not in ("solved", "skipped"):        # the hard-constrained QP per OSQP
            key = "osqp_" + o.replace(" ", "_")
            counts[key] = counts.get(key, 0) + 1
    if traj.diverged:
        counts["diverged"] = 1
    diffs = a["osqp_diff"]
    compared = diffs[np.isfinite(diffs)] if diffs.size else diffs
    return {
        "scenario": traj.scenario,
        "steps": int(len(t)),
        "seconds": float(len(t) * traj.ts),
        "diverged": traj.diverged,
        "rms_error_deg": rms,
        "max_error_deg": mx,
        "iterations": {
            "max": int(its.max()) if its.size else 0,
            "median": float(np.median(its)) if its.size else 0.0,
            "max_first_0_5s": int(its[early].max()) if early.any() else 0,
            "median_after_0_5s": float(np.median(its[~early])) if (~early).any() else 0.0,
        },
        "flight_s": traj.flight_s,
        **{key: dict(zip(("median", "p99", "max"), _stats(a[key]))) for key in WALL_CLOCK_US},
        "osqp_max_abs_diff": float(compared.max()) if compared.size else None,
        "osqp_compared_steps": int(compared.size),
        "input_bound_violation": violation,
        "status_counts": dict(sorted(counts.items())),
    }


def recovered_at(traj: Trajectory, undisturbed: Trajectory, after_s: float,
                 tolerance_deg: float = 0.5) -> float | None:
    """The first time t ≥ ``after_s`` from which the attitude (roll, pitch, yaw) of ``traj``
    stays within ``tolerance_deg`` of the ``undisturbed`` run on every axis until the end of
    ``traj``; None if it never does (or the run diverged or ended before ``after_s``).

    Both runs must share the time grid (same ts, from t = 0)."""
    if traj.diverged or traj.ts != undisturbed.ts:
        return None
    n = len(traj.t)
    if n == 0 or len(undisturbed.t) < n:
        return None
    t = np.asarray(traj.t)
    dev = np.rad2deg(np.abs(np.asarray(traj.x)[:, :3] - np.asarray(undisturbed.x)[:n, :3])).max(axis=1)
    window = np.nonzero(t >= after_s - 1e-9)[0]
    if window.size == 0:
        return None
    outside = window[dev[window] > tolerance_deg]
    if outside.size == 0:
        return float(t[window[0]])
    last = int(outside[-1])
    return float(t[last + 1]) if last + 1 < n else None
