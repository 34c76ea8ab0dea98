"""One sample in a worker process: the nominal controller (generated once, shipped as sources,
compiled once per worker), the flight, its judgement against [pass] and its error series."""
from __future__ import annotations

import hashlib
import math
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from firmware_sim.campaign.draws import Plan, draw_parameters, sample_flight
from firmware_sim.campaign.spec import AXES, CampaignSpec
from firmware_sim.sil.loop import WALL_CLOCK_US, metrics, run_closed_loop
from firmware_sim.sil.plant import Plant


class CampaignError(RuntimeError):
    """A campaign that cannot complete (a failed sample, a lost cluster); the CLI prints one line."""


# What a campaign row never holds: wall-clock times (machine-dependent) and the OSQP cross-check's
# fields (campaigns skip it).  The rows stay deterministic: a function of (seed, index) alone.
TIMING_KEYS = ("flight_s", *WALL_CLOCK_US, "osqp_max_abs_diff", "osqp_compared_steps")
# A needed torque counts as beyond the rotors' authority when it lies this far outside (N m):
# the polytope's faces are exact to float rounding (~1e-12 of their ~80 N m offsets).
AUTHORITY_MARGIN_NM = 1e-9


def deterministic_metrics(m: dict) -> dict:
    """`mpcgen simulate`'s metrics without what depends on the machine or on the OSQP
    cross-check: no solve times, no OSQP fields, statuses of the generated C only."""
    out = {k: v for k, v in m.items() if k not in TIMING_KEYS}
    out["status_counts"] = {k: v for k, v in m["status_counts"].items() if not k.startswith("osqp_")}
    return out


def judge(metrics: dict, spec: CampaignSpec, iteration_cap: int) -> tuple[bool, list[str], float | None]:
    """(passed, failed checks, worst RMS error over its threshold) against [pass]."""
    failures = []
    ratios = []
    for ax, limit in zip(AXES, spec.rms_error_deg):
        r = metrics["rms_error_deg"][ax]
        ratios.append(math.inf if r is None else r / limit)
        if r is None or r > limit:
            failures.append(f"rms_error_{ax}")
    if metrics["input_bound_violation"] > spec.input_bound_violation_n:
        failures.append("input_bound")
    cap = iteration_cap if spec.max_iterations is None else spec.max_iterations
    unsolved = sorted(k for k in metrics["status_counts"] if k not in ("solved", "diverged"))
    failures += [f"status_{k}" for k in unsolved]
    if metrics["iterations"]["max"] > cap:
        failures.append("iterations")
    if metrics["diverged"]:
        failures.append("diverged")
    worst = max(ratios)
    return not failures, failures, (None if math.isinf(worst) else worst)


def error_series(traj, steps_total: int, window: int) -> np.ndarray:
    """max |attitude error| (deg) per window of ``window`` steps, shape (windows, 3); a flight
    stopped by divergence keeps its last error for the rest of the flight."""
    x = np.asarray(traj.x)
    ref = np.asarray(traj.ref)
    windows = max(1, steps_total // window)
    err = np.abs(np.rad2deg(x[:, :3] - ref[:, :3])) if len(x) else np.zeros((1, 3))
    need = windows * window
    if len(err) < need:
        err = np.vstack([err, np.repeat(err[-1:], need - len(err), axis=0)])
    return err[:need].reshape(windows, window, 3).max(axis=1).astype(np.float32)


@dataclass(frozen=True, eq=False)
class NominalController:
    """The nominal generated C of one robot file: its sources (shipped to every worker), the
    problem it was generated from, and what identifies it in campaign.json."""
    files: tuple[tuple[str, bytes], ...]
    sha256: str
    prob: object                    # codegen.condense.MpcProblem
    robot: object                   # codegen.robot.RobotParams
    max_iter: int
    record: dict


_NOMINAL: dict = {}                  # generated controllers of this process, by (config, float)
_WORKER_SOLVERS: dict = {}           # compiled solvers of this (worker) process, by sources hash
_FLIGHT_LOCK = threading.Lock()      # one static solver workspace per process: one flight at a time


def controller_of(loaded, record: dict | None = None) -> NominalController:
    """The nominal controller of a firmware_sim.solver.LoadedSolver: its folder's files (shipped to
    the workers), its problem and robot, and what identifies it in campaign.json."""
    files = tuple(sorted((p.name, p.read_bytes()) for p in Path(loaded.folder).iterdir() if p.is_file()))
    digest = hashlib.sha256()
    for name, data in files:
        digest.update(name.encode() + b"\0" + data + b"\0")
    solver = loaded.solver
    rec = {"float": "double" if solver.double else "float", "prefix": solver.prefix,
           "data_sha256": solver.context.get("data_sha256"), "sources_sha256": digest.hexdigest(),
           "robot": loaded.config.robot.name, "horizon": loaded.problem.horizon, "ts": loaded.problem.ts,
           "max_iter": loaded.settings["max_iter"]}
    return NominalController(files, digest.hexdigest(), loaded.problem, loaded.config.robot,
                             int(loaded.settings["max_iter"]), {**rec, **(record or {})})


def nominal_controller(config, float_type: str = "double", record: dict | None = None) -> NominalController:
    """The robot's nominal C, generated through firmware_sim.solver.obtain once per process and
    configuration (a test or a replay in the same process reuses it)."""
    key = (repr(config), float_type)
    if key not in _NOMINAL:
        from firmware_sim.solver import obtain  # noqa: PLC0415
        with obtain(config, float_type, tag="campaign") as loaded:
            _NOMINAL[key] = controller_of(loaded)
    c = _NOMINAL[key]
    return NominalController(c.files, c.sha256, c.prob, c.robot, c.max_iter, {**c.record, **(record or {})})


def compiled_solver(controller: NominalController):
    """This process's compiled solver for ``controller`` (built on first use, then reused)."""
    solver = _WORKER_SOLVERS.get(controller.sha256)
    if solver is None:
        from firmware_sim.sil.build import CompiledSolver  # noqa: PLC0415
        folder = Path(tempfile.mkdtemp(prefix="mpcgen-campaign-src-"))
        try:
            for name, data in controller.files:
                (folder / name).write_bytes(data)
            solver = CompiledSolver(folder)
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        _WORKER_SOLVERS[controller.sha256] = solver
    return solver


def fly(controller: NominalController, plan: Plan, index: int, cross_check: bool = False, plant_model=Plant):
    """Fly sample ``index`` (in this process): (row, error series, full metrics).  ``plant_model``:
    the plant (the reference plant only to check the fast one)."""
    params = draw_parameters(plan.spec, plan.seed, index)
    scen, sensing = sample_flight(plan, index, params)
    solver = compiled_solver(controller)
    with _FLIGHT_LOCK:              # run_closed_loop starts with <prefix>_reset()
        traj = run_closed_loop(solver, controller.prob, controller.robot, scen, cross_check=cross_check,
                               seconds=plan.seconds, sensing=sensing, plant_model=plant_model)
    full = metrics(traj, controller.prob)
    m = deterministic_metrics(full)
    passed, failures, worst = judge(m, plan.spec, controller.max_iter)
    ts = controller.prob.ts
    window = max(1, int(round(plan.spec.series_interval_s / ts)))
    series = error_series(traj, int(round(plan.seconds / ts)), window)
    row = {"index": int(index), "params": params, "metrics": m, "passed": passed, "failures": failures,
           "rms_over_threshold": worst, **authority(controller, scen, plan)}
    return row, series, full


def authority(controller: NominalController, scen, plan: Plan) -> dict:
    """Did the flight ask for more torque than its rotors have?  The torque its reference and
    disturbances needed at each control step of the whole flight (on the drawn plant's inertia;
    firmware_sim.sil.torque_authority.flight_needed_torque), against the authority polytope of the
    drawn plant's rotors (thrust and mass scales), all three axes at once:

    - ``beyond_authority_s``: cumulative time outside the polytope, s
    - ``authority_excess_nm``: the largest distance outside it, N m (negative: the closest the
      need came to the polytope's faces from inside)
    - ``physically_impossible``: beyond_authority_s >= [pass] beyond_authority_s; a failed sample
      that is not is a controller failure.  A deterministic function of (seed, index)."""
    from firmware_sim.sil.torque_authority import (flight_needed_torque, plant_polytope,  # noqa: PLC0415
                                                   time_beyond_authority)
    robot, ts = controller.robot, controller.prob.ts
    variation = scen.plant
    poly = plant_polytope(robot, variation)
    inertia = np.asarray(robot.inertia, dtype=float) * np.asarray(variation.inertia_scale, dtype=float)
    steps = int(round(plan.seconds / ts))
    needed = flight_needed_torque(scen, inertia, ts, steps)
    beyond = time_beyond_authority(poly, needed, ts, AUTHORITY_MARGIN_NM)
    excess = poly.excess(needed)
    return {"beyond_authority_s": round(beyond, 9),
            "authority_excess_nm": float(excess.max()) if excess.size else None,
            "physically_impossible": bool(beyond >= plan.spec.beyond_authority_s - 1e-9)}


def fly_sample(index: int, controller: NominalController, plan: Plan) -> dict:
    """The Dask task: one sample's row and its error series."""
    row, series, _ = fly(controller, plan, index)
    return {"row": row, "series": series}
