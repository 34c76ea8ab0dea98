"""`mpcgen campaign`: Monte Carlo robustness campaigns on Dask.

Thousands of closed-loop flights of the nominal generated C under randomised plants,
sensors and disturbances (ranges and pass thresholds: firmware_sim/campaign.toml), run on a
Dask ``LocalCluster`` or on any running scheduler.

- The client generates the nominal C once and scatters its sources to every worker; each
  worker process compiles them once (cffi, cached by content hash) and reuses that module for
  all its samples.  The solver's workspace is static, so a worker process runs one flight at
  a time, and every flight starts from ``<prefix>_reset()``.
- Sample i of seed S is a pure function of (S, i): its parameters come from
  ``default_rng([S, i])``, so results do not depend on which worker ran what, and
  ``mpcgen simulate --campaign OUT/campaign.json --sample I`` replays one flight alone.
- Per-sample metrics carry the names of ``mpcgen simulate``'s JSON, deterministic fields only
  (no solve times).  The per-step OSQP cross-check is skipped in campaigns: at eps 1e-9 with
  polishing it costs 3-15 times the flight itself (measured on 2.5 s flights) and says nothing
  about robustness; the replay of one sample runs it (`mpcgen simulate` without --no-osqp).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import shutil
import sys
import tempfile
import threading
import time
import tomllib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from codegen.cli import add_robot_arguments, config_from_args, write_json
from codegen.robot import ConfigError

AXES = ("roll", "pitch", "yaw")
CONNECT_TIMEOUT_S = 10.0          # reaching a --scheduler
WORKER_WAIT_S = 60.0              # for the first worker to join a --scheduler
Z95 = 1.959963984540054           # two-sided 95 % normal quantile (Wilson interval)


class CampaignError(RuntimeError):
    """A campaign that cannot complete (a failed sample, a lost cluster); the CLI prints one line."""


# --------------------------------------------------------------------------- what varies
# Every drawn parameter, in the fixed order of the draws: (name in a sample's params,
# campaign.toml table, key, lowest allowed value, is the lowest value itself excluded).
PARAMETERS: tuple[tuple[str, str, str, float, bool], ...] = (
    ("inertia_scale_x", "plant", "inertia_scale", 0.0, True),
    ("inertia_scale_y", "plant", "inertia_scale", 0.0, True),
    ("inertia_scale_z", "plant", "inertia_scale", 0.0, True),
    ("mass_scale", "plant", "mass_scale", 0.0, True),
    *((f"thrust_scale_{i}", "plant", "thrust_scale", 0.0, True) for i in range(1, 7)),
    ("rotor_lag_s", "plant", "rotor_lag_s", 0.0, False),
    ("angle_noise_deg", "sensing", "angle_noise_deg", 0.0, False),
    ("rate_noise_deg_s", "sensing", "rate_noise_deg_s", 0.0, False),
    ("delay_steps", "sensing", "delay_steps", 0.0, False),
    ("pulse_start_s", "pulse", "start_s", 0.0, False),
    ("pulse_duration_s", "pulse", "duration_s", 0.0, True),
    ("pulse_scale", "pulse", "scale", -math.inf, False),
    ("saw_steady_n", "saw", "steady_n", -math.inf, False),
    ("saw_amplitude_n", "saw", "amplitude_n", 0.0, False),
    ("saw_frequency_hz", "saw", "frequency_hz", 0.0, False),
    ("saw_pitch_deg", "saw", "pitch_deg", -90.0, False),
    ("saw_yaw_deg", "saw", "yaw_deg", -180.0, False),
)
# Fixed (never drawn) keys of campaign.toml: table -> key -> kind.
FIXED_KEYS = {
    "flight": {"scenario": "str", "seconds": "float", "series_interval_s": "float"},
    "saw": {"start_s": "float", "stop_s": "float", "position_m": "vec3", "direction": "vec3"},
    "pass": {"rms_error_deg": "vec3", "input_bound_violation_n": "float", "max_iterations": "cap"},
}


@dataclass(frozen=True)
class Draw:
    """How one parameter is drawn: uniform in [low, high] (fixed when equal) or a choice."""
    low: float = 0.0
    high: float = 0.0
    choice: tuple[float, ...] = ()

    def value(self, u: float) -> float:
        """The parameter for the unit draw u in [0, 1)."""
        if self.choice:
            return self.choice[min(int(u * len(self.choice)), len(self.choice) - 1)]
        return self.low + (self.high - self.low) * u

    @property
    def varies(self) -> bool:
        return len(set(self.choice)) > 1 if self.choice else self.high > self.low

    def describe(self) -> str:
        if self.choice:
            return "one of " + ", ".join(f"{v:g}" for v in self.choice)
        return f"{self.low:g}" if not self.varies else f"uniform [{self.low:g}, {self.high:g}]"


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign file: the draws, the fixed flight and the pass thresholds."""
    draws: tuple[tuple[str, Draw], ...]          # in PARAMETERS order
    scenario: str
    seconds: float
    series_interval_s: float
    saw_start_s: float
    saw_stop_s: float
    saw_position_m: tuple[float, float, float]
    saw_direction: tuple[float, float, float]
    rms_error_deg: tuple[float, float, float]
    input_bound_violation_n: float
    max_iterations: int | None                   # None: the solver's own cap
    record: dict                                 # the merged tables, as written to campaign.json

    def draw(self, name: str) -> Draw:
        return dict(self.draws)[name]


def default_campaign_path() -> Path:
    return Path(str(resources.files("firmware_sim.campaign") / "campaign.toml"))


def _parse_draw(where: str, value) -> Draw:
    if isinstance(value, bool):
        raise ConfigError(f"{where}: expected a number, [low, high] or {{ choice = [...] }}, got {value!r}")
    if isinstance(value, (int, float)):
        v = float(value)
        if not math.isfinite(v):
            raise ConfigError(f"{where}: {value} is not finite")
        return Draw(v, v)
    if isinstance(value, list):
        if len(value) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
            raise ConfigError(f"{where}: a range is [low, high] (two numbers), got {value!r}")
        lo, hi = float(value[0]), float(value[1])
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ConfigError(f"{where}: {value!r} is not finite")
        if lo > hi:
            raise ConfigError(f"{where}: low {lo:g} is above high {hi:g}")
        return Draw(lo, hi)
    if isinstance(value, dict) and set(value) == {"choice"}:
        vals = value["choice"]
        if not isinstance(vals, list) or not vals or not all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in vals):
            raise ConfigError(f"{where}: choice needs a non-empty list of finite numbers, got {vals!r}")
        return Draw(choice=tuple(float(v) for v in vals))
    raise ConfigError(f"{where}: expected a number, [low, high] or {{ choice = [...] }}, got {value!r}")


def _check_low(where: str, draw: Draw, lowest: float, strict: bool) -> None:
    vals = draw.choice or (draw.low,)
    bad = [v for v in vals if v < lowest or (strict and v == lowest)]
    if bad:
        op = ">" if strict else ">="
        raise ConfigError(f"{where}: every value must be {op} {lowest:g}, got {bad[0]:g}")


def _fixed(where: str, kind: str, value):
    if kind == "str":
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where}: expected a name, got {value!r}")
        return value
    if kind == "cap":
        if value == "cap":
            return None
        if isinstance(value, int) and not isinstance(value, bool) and value >= 0:
            return int(value)
        raise ConfigError(f"{where}: expected \"cap\" or a whole number of iterations >= 0, got {value!r}")
    if kind == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if (not isinstance(value, list) or len(value) != 3
            or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ConfigError(f"{where}: expected 3 finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def parse_campaign(raw: dict, shown: str = "campaign") -> CampaignSpec:
    """Validate campaign tables (already merged over the defaults) into a CampaignSpec."""
    drawn_keys: dict[str, set[str]] = {}
    for _, table, key, _, _ in PARAMETERS:
        drawn_keys.setdefault(table, set()).add(key)
    tables = set(drawn_keys) | set(FIXED_KEYS)
    for table, body in raw.items():
        if table not in tables:
            raise ConfigError(f"{shown}: unknown table [{table}]; known: {', '.join(sorted(tables))}")
        if not isinstance(body, dict):
            raise ConfigError(f"{shown}: [{table}] must be a table")
        known = drawn_keys.get(table, set()) | set(FIXED_KEYS.get(table, {}))
        for key in body:
            if key not in known:
                raise ConfigError(f"{shown}: [{table}] unknown key '{key}'; known: {', '.join(sorted(known))}")
    for table in tables:
        for key in drawn_keys.get(table, set()) | set(FIXED_KEYS.get(table, {})):
            if key not in raw.get(table, {}):
                raise ConfigError(f"{shown}: [{table}] {key} is missing")
    draws = []
    for name, table, key, lowest, strict in PARAMETERS:
        where = f"{shown}: [{table}] {key}"
        d = _parse_draw(where, raw[table][key])
        _check_low(where, d, lowest, strict)
        if name == "delay_steps":
            vals = d.choice or (d.low, d.high)
            if any(v != int(v) or v > 100 for v in vals) or (not d.choice and d.varies):
                raise ConfigError(f"{where}: whole control steps (0-100), as a number or {{ choice = [...] }}")
        draws.append((name, d))
    fx = {table: {key: _fixed(f"{shown}: [{table}] {key}", kind, raw[table][key]) for key, kind in keys.items()}
          for table, keys in FIXED_KEYS.items()}
    f, saw, thr = fx["flight"], fx["saw"], fx["pass"]
    if not f["seconds"] > 1.0:
        raise ConfigError(f"{shown}: [flight] seconds must be more than 1 s (the RMS error is taken after the first second)")
    if not 0 < f["series_interval_s"] <= f["seconds"]:
        raise ConfigError(f"{shown}: [flight] series_interval_s must be in (0, seconds]")
    if not 0 <= saw["start_s"] <= saw["stop_s"]:
        raise ConfigError(f"{shown}: [saw] needs 0 <= start_s <= stop_s")
    if not np.linalg.norm(saw["direction"]) > 0:
        raise ConfigError(f"{shown}: [saw] direction must not be zero")
    if not all(v > 0 for v in thr["rms_error_deg"]) or thr["input_bound_violation_n"] < 0:
        raise ConfigError(f"{shown}: [pass] thresholds must be positive")
    return CampaignSpec(
        draws=tuple(draws), scenario=f["scenario"], seconds=f["seconds"], series_interval_s=f["series_interval_s"],
        saw_start_s=saw["start_s"], saw_stop_s=saw["stop_s"], saw_position_m=saw["position_m"],
        saw_direction=saw["direction"], rms_error_deg=thr["rms_error_deg"],
        input_bound_violation_n=thr["input_bound_violation_n"], max_iterations=thr["max_iterations"],
        record=json.loads(json.dumps(raw)))


def _read_toml(path: Path, shown: str) -> dict:
    if not path.is_file():
        raise ConfigError(f"{shown}: campaign file not found")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{shown}: not valid TOML: {err}") from None


def load_campaign(path: str | Path | None = None) -> CampaignSpec:
    """The shipped campaign.toml, overridden key by key by the file at ``path`` if given."""
    merged = _read_toml(default_campaign_path(), "campaign.toml")
    shown = "campaign.toml"
    if path is not None:
        shown = str(path)
        user = _read_toml(Path(path), shown)
        for table, body in user.items():
            if not isinstance(body, dict):
                raise ConfigError(f"{shown}: [{table}] must be a table")
            merged.setdefault(table, {}).update(body)
    return parse_campaign(merged, shown)


# --------------------------------------------------------------------------- one sample
@dataclass(frozen=True)
class Plan:
    """Everything a worker needs besides the controller to fly sample i: the campaign seed,
    the validated spec, the flight time and the base scenario's reference and pulse."""
    seed: int
    seconds: float
    spec: CampaignSpec
    base_name: str
    reference: object                # firmware_sim.scenarios.Reference
    x0_deg: tuple[float, ...]
    pulse_torque_nm: tuple[float, float, float]

    def record(self) -> dict:
        from dataclasses import asdict  # noqa: PLC0415
        return {"scenario": self.base_name, "seconds": self.seconds,
                "reference": {k: list(v) for k, v in asdict(self.reference).items()},
                "x0_deg": list(self.x0_deg), "pulse_torque_nm": list(self.pulse_torque_nm)}


def make_plan(spec: CampaignSpec, seed: int, seconds: float | None = None) -> Plan:
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    try:
        base = scenario(spec.scenario)
    except KeyError as err:
        raise ConfigError(f"campaign [flight] scenario: {err.args[0]}") from None
    if not base.pulses:
        raise ConfigError(f"campaign [flight] scenario '{spec.scenario}' has no torque pulse to move and resize")
    return Plan(seed=seed, seconds=spec.seconds if seconds is None else float(seconds), spec=spec,
                base_name=base.name, reference=base.reference, x0_deg=tuple(base.x0_deg),
                pulse_torque_nm=tuple(base.pulses[0].torque))


def plan_from_record(seed: int, spec: CampaignSpec, flight: dict) -> Plan:
    from firmware_sim.sil.scenarios import Reference  # noqa: PLC0415
    ref = Reference(**{k: tuple(float(x) for x in v) for k, v in flight["reference"].items()})
    return Plan(seed=seed, seconds=float(flight["seconds"]), spec=spec, base_name=flight["scenario"], reference=ref,
                x0_deg=tuple(float(v) for v in flight["x0_deg"]),
                pulse_torque_nm=tuple(float(v) for v in flight["pulse_torque_nm"]))


def draw_parameters(spec: CampaignSpec, seed: int, index: int) -> dict:
    """Sample ``index``'s parameters: one uniform number per parameter, in PARAMETERS order,
    from default_rng([seed, index]), then a 32-bit seed for its sensor noise."""
    rng = np.random.default_rng([seed, index])
    unit = rng.random(len(spec.draws))
    params: dict = {}
    for (name, d), u in zip(spec.draws, unit):
        v = d.value(float(u))
        params[name] = int(v) if name == "delay_steps" else float(v)
    params["noise_seed"] = int(rng.integers(0, 2 ** 32))
    return params


def _saw_direction(nominal, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float]:
    """The nominal direction tilted by pitch about body Y, then turned by yaw about body Z."""
    th, ps = math.radians(pitch_deg), math.radians(yaw_deg)
    ry = np.array([[math.cos(th), 0.0, math.sin(th)], [0.0, 1.0, 0.0], [-math.sin(th), 0.0, math.cos(th)]])
    rz = np.array([[math.cos(ps), -math.sin(ps), 0.0], [math.sin(ps), math.cos(ps), 0.0], [0.0, 0.0, 1.0]])
    d = np.asarray(nominal, dtype=float)
    return tuple(float(v) for v in rz @ ry @ (d / np.linalg.norm(d)))


def sample_flight(plan: Plan, index: int, params: dict):
    """(Scenario, Sensing) of one sample: the base reference with the drawn plant, pulse and saw."""
    from firmware_sim.sil.plant import PlantVariation  # noqa: PLC0415
    from firmware_sim.sil.scenarios import Pulse, Saw, Scenario  # noqa: PLC0415
    from firmware_sim.sil.loop import Sensing  # noqa: PLC0415
    s, p = plan.spec, params
    plant = PlantVariation(
        inertia_scale=(p["inertia_scale_x"], p["inertia_scale_y"], p["inertia_scale_z"]),
        mass_scale=p["mass_scale"], thrust_scale=tuple(p[f"thrust_scale_{i}"] for i in range(1, 7)),
        rotor_lag_s=p["rotor_lag_s"])
    pulse = Pulse(p["pulse_start_s"], p["pulse_start_s"] + p["pulse_duration_s"],
                  tuple(p["pulse_scale"] * t for t in plan.pulse_torque_nm))
    saw = Saw(start=s.saw_start_s, stop=s.saw_stop_s, position=s.saw_position_m,
              direction=_saw_direction(s.saw_direction, p["saw_pitch_deg"], p["saw_yaw_deg"]),
              steady=p["saw_steady_n"], amplitude=p["saw_amplitude_n"], frequency_hz=p["saw_frequency_hz"])
    scen = Scenario(name=f"campaign sample {index}", description=f"{plan.base_name} + saw, randomised",
                    seconds=plan.seconds, reference=plan.reference, pulses=(pulse,), saw=saw, plant=plant,
                    x0_deg=plan.x0_deg)
    sensing = Sensing(angle_noise_std=math.radians(p["angle_noise_deg"]),
                      rate_noise_std=math.radians(p["rate_noise_deg_s"]),
                      delay_steps=int(p["delay_steps"]), seed=int(p["noise_seed"]))
    return scen, sensing


TIMING_KEYS = ("solve_time_us", "osqp_max_abs_diff", "osqp_compared_steps")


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


def nominal_controller(config, float_type: str = "double", record: dict | None = None,
                       folder: str | Path | None = None) -> NominalController:
    """The robot's nominal C and its problem, generated once per process and configuration.

    ``folder``: a folder already generated from exactly this config and float type (host
    target, as `mpcgen generate --float F` writes it), read instead of generating again."""
    key = (repr(config), float_type)
    if key not in _NOMINAL:
        from codegen.condense import problem_from_config  # noqa: PLC0415
        if folder is not None:
            files = tuple(sorted((p.name, p.read_bytes()) for p in Path(folder).iterdir() if p.is_file()))
        else:
            from codegen.cli import scratch_dir  # noqa: PLC0415
            from codegen.render import GenerateOptions, generate  # noqa: PLC0415
            tmp = scratch_dir("campaign")
            try:
                g = generate(config, tmp / "solver", GenerateOptions(float_type=float_type))
                files = tuple(sorted((p.name, p.read_bytes()) for p in g.out_dir.iterdir() if p.is_file()))
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
        digest = hashlib.sha256()
        for name, data in files:
            digest.update(name.encode() + b"\0" + data + b"\0")
        ctx = json.loads(next(data for name, data in files if name.endswith("_context.json")))
        if ctx["float"] != float_type or ctx["robot"] != config.robot.name:
            raise CampaignError(f"{folder}: generated for {ctx['robot']} in {ctx['float']}, "
                                f"not {config.robot.name} in {float_type}")
        _NOMINAL[key] = (files, digest.hexdigest(), problem_from_config(config), config.robot,
                         int(ctx["settings"]["max_iter"]),
                         {"float": float_type, "prefix": ctx["prefix"], "data_sha256": ctx["data_sha256"],
                          "sources_sha256": digest.hexdigest(), "robot": ctx["robot"],
                          "horizon": ctx["horizon"], "ts": ctx["ts"], "max_iter": ctx["settings"]["max_iter"]})
    files, sha, prob, robot, max_iter, rec = _NOMINAL[key]
    return NominalController(files, sha, prob, robot, max_iter, {**rec, **(record or {})})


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


def fly(controller: NominalController, plan: Plan, index: int, cross_check: bool = False):
    """Fly sample ``index`` (in this process): (row, error series, trajectory)."""
    from firmware_sim.sil.loop import metrics, run_closed_loop  # noqa: PLC0415
    params = draw_parameters(plan.spec, plan.seed, index)
    scen, sensing = sample_flight(plan, index, params)
    solver = compiled_solver(controller)
    with _FLIGHT_LOCK:              # run_closed_loop starts with <prefix>_reset()
        traj = run_closed_loop(solver, controller.prob, controller.robot, scen, cross_check=cross_check,
                               seconds=plan.seconds, sensing=sensing)
    full = metrics(traj, controller.prob)
    m = deterministic_metrics(full)
    passed, failures, worst = judge(m, plan.spec, controller.max_iter)
    ts = controller.prob.ts
    window = max(1, int(round(plan.spec.series_interval_s / ts)))
    series = error_series(traj, int(round(plan.seconds / ts)), window)
    row = {"index": int(index), "params": params, "metrics": m, "passed": passed, "failures": failures,
           "rms_over_threshold": worst}
    return row, series, full


def fly_sample(index: int, controller: NominalController, plan: Plan) -> dict:
    """The Dask task: one sample's row and its error series."""
    row, series, _ = fly(controller, plan, index)
    return {"row": row, "series": series}


# --------------------------------------------------------------------------- running on Dask
def run_samples(client, controller: NominalController, plan: Plan, indices, on_result=None,
                progress: bool = True) -> list[dict]:
    """Fly ``indices`` on the cluster behind ``client``; the results in completion order.

    The controller and plan are scattered to every worker once; one task per sample.  A worker
    lost mid-flight has its samples rerun elsewhere by the scheduler.  ``on_result(result, done)``
    is called on the client as each sample arrives."""
    import uuid  # noqa: PLC0415

    from distributed import as_completed  # noqa: PLC0415
    from tqdm import tqdm  # noqa: PLC0415
    indices = [int(i) for i in indices]
    controller_f, plan_f = client.scatter([controller, plan], broadcast=True, hash=False)
    token = uuid.uuid4().hex[:8]
    futures = client.map(fly_sample, indices, key=[f"campaign-{token}-sample-{i}" for i in indices],
                         controller=controller_f, plan=plan_f)
    index_of = {f.key: i for f, i in zip(futures, indices)}
    results: list[dict] = []
    tty = progress and sys.stderr.isatty()
    bar = tqdm(total=len(indices), desc="campaign", unit="flight", file=sys.stderr, disable=not tty,
               smoothing=0.05, dynamic_ncols=True)
    started, step, failed = time.perf_counter(), max(1, len(indices) // 10), 0
    try:
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except Exception as err:  # the sample's own error, or KilledWorker
                raise CampaignError(f"sample {index_of[fut.key]} failed on the cluster: "
                                    f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}") from None
            results.append(res)
            fut.release()
            failed += not res["row"]["passed"]
            bar.update(1)
            if failed:
                bar.set_postfix_str(f"failed {failed}", refresh=False)
            if progress and not tty and (len(results) % step == 0 or len(results) == len(indices)):
                print(f"campaign: {len(results)}/{len(indices)} flights, {failed} failed, "  # a log line, not a bar
                      f"{time.perf_counter() - started:.0f} s", file=sys.stderr, flush=True)
            if on_result is not None:
                on_result(res, len(results))
    finally:
        bar.close()
        for f in futures:
            if not f.done():
                f.cancel()
        controller_f.release()
        plan_f.release()
    return results


def _local_cluster(workers: int):
    import logging  # noqa: PLC0415

    from distributed import LocalCluster  # noqa: PLC0415
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                        host="127.0.0.1", silence_logs=logging.CRITICAL)


def connect(scheduler: str, workers: int | None):
    """(client, cluster or None, worker count) for ``--scheduler`` and ``--workers``."""
    from distributed import Client  # noqa: PLC0415
    if scheduler == "local":
        k = workers if workers is not None else (os.cpu_count() or 1)
        cluster = _local_cluster(k)
        try:
            return Client(cluster), cluster, k
        except BaseException:
            cluster.close()
            raise
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as err:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect ({str(err).splitlines()[0][:120]})") from None
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except (TimeoutError, OSError):
        client.close()
        raise ConfigError(f"--scheduler {scheduler}: no worker joined within {WORKER_WAIT_S:g} s") from None
    info = client.scheduler_info()["workers"]
    for addr, w in info.items():
        if w.get("nthreads", 1) > 1:
            print(f"mpcgen: note: worker {addr} has {w['nthreads']} threads; its samples run one at a time "
                  "(one static solver workspace per process): start workers with --nthreads 1", file=sys.stderr)
    return client, None, len(info)


def check_complete(results: list[dict], n: int) -> None:
    seen: dict[int, int] = {}
    for r in results:
        seen[r["row"]["index"]] = seen.get(r["row"]["index"], 0) + 1
    missing = [i for i in range(n) if i not in seen]
    twice = [i for i, c in seen.items() if c != 1]
    if missing or twice or len(seen) != n:
        raise CampaignError(f"campaign incomplete: {len(missing)} samples missing (e.g. {missing[:5]}), "
                            f"{len(twice)} present more than once (e.g. {twice[:5]})")


# --------------------------------------------------------------------------- aggregate
def wilson_interval(passed: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default)."""
    if n <= 0:
        return 0.0, 1.0
    p = passed / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)


METRIC_FIELDS = tuple([("rms_error_deg", ax) for ax in AXES] + [("max_error_deg", ax) for ax in AXES]
                      + [("iterations", k) for k in ("max", "median", "max_first_0_5s", "median_after_0_5s")]
                      + [("input_bound_violation", None)])
PERCENTILES = (50, 90, 95, 99)


def _metric(row: dict, field: tuple[str, str | None]) -> float | None:
    v = row["metrics"][field[0]]
    return v if field[1] is None else v[field[1]]


def _field_name(field) -> str:
    return field[0] if field[1] is None else f"{field[0]}.{field[1]}"


def influence(rows: list[dict], spec: CampaignSpec) -> list[dict]:
    """Rank the varied parameters by how much of the spread of the outcome each explains alone.

    Outcome: each sample's rank of its worst RMS error over threshold (diverged flights rank
    worst).  Influence: the first-order sensitivity index (correlation ratio eta^2) of that rank
    over equal-count bins of the parameter, minus its expected value for an unrelated parameter
    ((bins - 1) / (n - 1) of the unexplained part), so noise scores about 0.  Unlike a
    correlation it sees effects that are not monotonic (a sideways saw hurts in both directions);
    Spearman's rho is given beside it for the direction of monotonic effects."""
    from scipy.stats import rankdata, spearmanr  # noqa: PLC0415
    n = len(rows)
    if n < 4:
        return []
    score = np.array([math.inf if r["rms_over_threshold"] is None else r["rms_over_threshold"] for r in rows])
    outcome = rankdata(score)
    total = float(((outcome - outcome.mean()) ** 2).sum())
    if total == 0.0:
        return []
    bins = int(min(10, max(3, n // 20)))
    out = []
    for name, d in spec.draws:
        if not d.varies:
            continue
        values = np.array([r["params"][name] for r in rows], dtype=float)
        distinct = np.unique(values)
        if distinct.size < 2:
            continue
        if distinct.size <= bins:          # a discrete parameter: one group per value
            groups = np.searchsorted(distinct, values)
            k = distinct.size
        else:
            order = np.argsort(values, kind="stable")
            groups = np.empty(n, dtype=int)
            groups[order] = np.arange(n) * bins // n
            k = bins
        between = sum(float((groups == g).sum()) * (outcome[groups == g].mean() - outcome.mean()) ** 2
                      for g in range(k) if (groups == g).any())
        eta2 = between / total
        adjusted = eta2 - (k - 1) / (n - 1) * (1 - eta2)
        rho = float(spearmanr(values, outcome).statistic)
        out.append({"parameter": name, "influence": float(adjusted), "eta2": float(eta2), "bins": int(k),
                    "spearman_rho": rho})
    out.sort(key=lambda e: -e["influence"])
    return out


def envelopes(series: np.ndarray, interval_s: float) -> dict:
    """Percentiles over samples of each window's max |error|, per axis."""
    windows = series.shape[1]
    env: dict = {"t_s": [round((j + 0.5) * interval_s, 9) for j in range(windows)]}
    for a, ax in enumerate(AXES):
        v = series[:, :, a].astype(float)
        env[ax] = {f"p{q}": [float(x) for x in np.percentile(v, q, axis=0)] for q in PERCENTILES}
        env[ax]["max"] = [float(x) for x in v.max(axis=0)]
    return env


def aggregate(rows: list[dict], spec: CampaignSpec, series: np.ndarray, worst_count: int = 5) -> dict:
    n = len(rows)
    passed = sum(r["passed"] for r in rows)
    lo, hi = wilson_interval(passed, n)
    pct: dict = {}
    worst: dict = {}
    for field in METRIC_FIELDS:
        vals = [_metric(r, field) for r in rows]
        present = np.array([v for v in vals if v is not None], dtype=float)
        stats = {f"p{q}": float(np.percentile(present, q)) for q in PERCENTILES} if present.size else {}
        if present.size:
            stats["max"] = float(present.max())
        stats["missing"] = n - int(present.size)           # flights that diverged within the first second
        if field[1] is None:
            pct[field[0]] = stats
        else:
            pct.setdefault(field[0], {})[field[1]] = stats
        ranked = sorted(rows, key=lambda r: (-(math.inf if _metric(r, field) is None else _metric(r, field)),
                                             r["index"]))
        worst[_field_name(field)] = [{"index": r["index"], "value": _metric(r, field)} for r in ranked[:worst_count]]
    reasons: dict[str, int] = {}
    statuses: dict[str, int] = {}
    for r in rows:
        for f in r["failures"]:
            reasons[f] = reasons.get(f, 0) + 1
        for k, v in r["metrics"]["status_counts"].items():
            statuses[k] = statuses.get(k, 0) + v
    return {
        "samples": n,
        "passed": int(passed),
        "pass_rate": passed / n if n else 0.0,
        "pass_rate_ci95": [lo, hi],
        "pass_rate_ci95_method": "Wilson score interval",
        "diverged": sum(bool(r["metrics"]["diverged"]) for r in rows),
        "failure_counts": dict(sorted(reasons.items())),
        "failed_indices": [r["index"] for r in rows if not r["passed"]],
        "status_counts": dict(sorted(statuses.items())),
        "percentiles": pct,
        "worst": worst,
        "influence": influence(rows, spec),
        "error_envelope_deg": envelopes(series, spec.series_interval_s) if len(series) else {},
    }


# --------------------------------------------------------------------------- outputs
def _prepare_out(out: Path) -> Path:
    """A fresh temporary folder beside ``out``; ``out`` must be absent, empty or a campaign folder."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / "campaign.json").is_file():
        raise ConfigError(f"--out {out}: folder is not empty and holds no campaign.json; not overwriting it")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    except OSError as err:
        raise ConfigError(f"--out {out}: cannot write there: {err.strerror}") from None


def _commit_out(tmp: Path, out: Path) -> None:
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _fmt(v, digits: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.0f}"
    return str(v)


def campaign_markdown(doc: dict, figures: list[str]) -> str:
    agg, run = doc["aggregate"], doc["run"]
    lo, hi = agg["pass_rate_ci95"]
    spec = parse_campaign(doc["campaign"])
    lines = [
        f"# Monte Carlo campaign: {agg['samples']} flights of the nominal controller",
        "",
        f"Robot `{doc['controller']['robot']}`, generated C `{doc['controller']['float']}` "
        f"(sources sha256 `{doc['controller']['sources_sha256'][:16]}`), seed {doc['seed']}, "
        f"{doc['flight']['seconds']:g} s flights of `{doc['flight']['scenario']}` + saw.",
        f"Ran on {run['workers']} worker(s) ({run['scheduler']}) in {run['flights_s']:.1f} s: "
        f"{run['samples_per_s']:.2f} samples/s.",
        "",
        f"**Pass rate {agg['pass_rate']:.3f}** ({agg['passed']}/{agg['samples']}), "
        f"95 % CI [{lo:.3f}, {hi:.3f}] (Wilson); {agg['diverged']} flights diverged.",
        "",
        "A flight passes when its RMS attitude error after the first second is at most "
        + "/".join(f"{v:g}" for v in spec.rms_error_deg) + " deg (roll/pitch/yaw), no command leaves the actuator "
        f"bounds by more than {spec.input_bound_violation_n:g} N, and every step is solved within "
        + ("the iteration cap" if spec.max_iterations is None else f"{spec.max_iterations} iterations")
        + f" ({doc['controller']['max_iter']}).",
        "",
        "## What varied",
        "",
        "| parameter | drawn |",
        "| --- | --- |",
    ]
    lines += [f"| {name} | {d.describe()} |" for name, d in spec.draws]
    lines += ["", "## Failures", ""]
    if agg["failure_counts"]:
        lines += ["| check | failed samples |", "| --- | --- |"]
        lines += [f"| {k} | {v} |" for k, v in agg["failure_counts"].items()]
    else:
        lines.append("None.")
    lines += ["", "## Percentiles over samples", "", "| metric | p50 | p90 | p95 | p99 | max |",
              "| --- | --- | --- | --- | --- | --- |"]
    for field in METRIC_FIELDS:
        p = agg["percentiles"][field[0]] if field[1] is None else agg["percentiles"][field[0]][field[1]]
        lines.append(f"| {_field_name(field)} | " + " | ".join(_fmt(p.get(k)) for k in
                                                               ("p50", "p90", "p95", "p99", "max")) + " |")
    lines += ["", "## Most influential parameters", "",
              "Influence = share of the spread of the samples' outcome (rank of the worst RMS error over its "
              "threshold) explained by the parameter alone: the correlation ratio over equal-count bins, "
              "less what an unrelated parameter scores. Spearman's rho gives the sign of a monotonic effect.", "",
              "| parameter | influence | Spearman rho |", "| --- | --- | --- |"]
    lines += [f"| {e['parameter']} | {e['influence']:.3f} | {e['spearman_rho']:+.3f} |" for e in agg["influence"][:8]]
    lines += ["", "## Worst cases", "", "| metric | worst samples (index: value) |", "| --- | --- |"]
    for name, cases in agg["worst"].items():
        lines.append(f"| {name} | " + ", ".join(f"{c['index']}: {_fmt(c['value'])}" for c in cases) + " |")
    worst_idx = agg["worst"]["rms_error_deg.yaw"][0]["index"] if agg["worst"] else 0
    lines += ["", "Replay one flight (with the OSQP cross-check and solve times):", "",
              f"    mpcgen simulate --campaign campaign.json --sample {worst_idx} --json sample_{worst_idx}.json", ""]
    if figures:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({f})" for f in figures] + [""]
    return "\n".join(lines)


def write_outputs(out: Path, tmp: Path, doc: dict, series: np.ndarray) -> list[str]:
    from firmware_sim.campaign.figures import write_figures  # noqa: PLC0415
    np.savez_compressed(tmp / "error_series.npz", index=np.array([r["index"] for r in doc["samples"]]),
                        t_s=np.array(doc["aggregate"]["error_envelope_deg"]["t_s"]), error_deg=series)
    figures = write_figures(tmp, doc)
    write_json(tmp / "campaign.json", doc)
    (tmp / "campaign.md").write_text(campaign_markdown(doc, figures))
    _commit_out(tmp, out)
    return figures


# --------------------------------------------------------------------------- CLI
_SCHEDULER_RE = re.compile(r"^[a-z][a-z0-9+]*://\S+:\d+$")


def add_campaign_arguments(p: argparse.ArgumentParser) -> None:
    add_robot_arguments(p)
    p.add_argument("--samples", type=int, default=100, metavar="N", help="number of flights (default 100)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="campaign seed (default 0)")
    p.add_argument("--scheduler", default="local", metavar="ADDR",
                   help="'local' (a LocalCluster, default) or a running scheduler, tcp://HOST:PORT")
    p.add_argument("--workers", type=int, metavar="K",
                   help="worker processes of the local cluster, one thread each (default: the CPU count)")
    p.add_argument("--seconds", type=float, metavar="T", help="flight time (default: the campaign file's, 10 s)")
    p.add_argument("--campaign-toml", metavar="FILE",
                   help="ranges and pass thresholds overriding firmware_sim/campaign.toml key by key")
    p.add_argument("--float", dest="float_type", choices=("float", "double"), default="double",
                   help="float type of the generated C (default double)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (campaign.json, campaign.md, figures)")


def _controller_record(args: argparse.Namespace) -> dict:
    robot = None if args.robot is None else str(Path(args.robot).resolve())
    return {"robot_file": robot, "horizon_override": args.horizon, "ts_override": args.ts}


def run_campaign(args: argparse.Namespace) -> int:
    if args.samples <= 0:
        raise ConfigError(f"--samples {args.samples}: must be positive")
    if args.seed < 0:
        raise ConfigError(f"--seed {args.seed}: must be >= 0")
    if args.workers is not None and args.workers <= 0:
        raise ConfigError(f"--workers {args.workers}: must be positive")
    if args.scheduler != "local":
        if not _SCHEDULER_RE.match(args.scheduler):
            raise ConfigError(f"--scheduler {args.scheduler}: expected 'local' or tcp://HOST:PORT")
        if args.workers is not None:
            raise ConfigError("--workers sets the local cluster's size; a --scheduler brings its own workers")
    if args.seconds is not None and not args.seconds > 1.0:
        raise ConfigError(f"--seconds {args.seconds}: must be more than 1 s (the RMS error is taken after the first second)")
    spec = load_campaign(args.campaign_toml)
    plan = make_plan(spec, args.seed, args.seconds)
    config = config_from_args(args)
    out = Path(args.out)
    tmp = _prepare_out(out)
    client = cluster = None
    try:
        started = time.perf_counter()
        client, cluster, workers = connect(args.scheduler, args.workers)
        controller = nominal_controller(config, args.float_type, _controller_record(args))
        if cluster is not None:
            compiled_solver(controller)        # compile once here: the local workers find it in the build cache
        print(f"campaign: {args.samples} flights of {plan.seconds:g} s on {workers} worker(s) "
              f"({'LocalCluster' if cluster is not None else args.scheduler}), seed {args.seed}", file=sys.stderr)
        t0 = time.perf_counter()
        results = run_samples(client, controller, plan, range(args.samples))
        flights_s = time.perf_counter() - t0
        check_complete(results, args.samples)
        results.sort(key=lambda r: r["row"]["index"])
        rows = [r["row"] for r in results]
        series = np.stack([r["series"] for r in results])
        doc = {
            "generator": "mpcgen campaign",
            "seed": args.seed,
            "aggregate": aggregate(rows, spec, series),
            "campaign": spec.record,
            "flight": plan.record(),
            "controller": controller.record,
            "run": {"scheduler": "local" if cluster is not None else args.scheduler, "workers": workers,
                    "threads_per_worker": 1 if cluster is not None else None,
                    "flights_s": flights_s, "samples_per_s": args.samples / flights_s,
                    "total_s": time.perf_counter() - started},
            "error_series": {"file": "error_series.npz", "interval_s": spec.series_interval_s,
                             "what": "max |attitude error| (deg) per window, roll/pitch/yaw; a diverged flight "
                                     "keeps its last error"},
            "samples": rows,
        }
        write_outputs(out, tmp, doc, series)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    agg = doc["aggregate"]
    lo, hi = agg["pass_rate_ci95"]
    print(f"campaign: {args.samples} flights in {flights_s:.1f} s ({args.samples / flights_s:.2f} samples/s) on "
          f"{workers} worker(s): pass rate {agg['pass_rate']:.3f} ({agg['passed']}/{agg['samples']}, 95% CI "
          f"{lo:.3f}-{hi:.3f}), {agg['diverged']} diverged; wrote {out}/campaign.json, campaign.md and figures")
    return 0


# --------------------------------------------------------------------------- replay
def load_campaign_json(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--campaign {path}: file not found")
    try:
        doc = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"--campaign {path}: not JSON: {err}") from None
    if not isinstance(doc, dict) or not {"seed", "samples", "campaign", "flight", "controller"} <= set(doc):
        raise ConfigError(f"--campaign {path}: not a campaign.json from mpcgen campaign")
    return doc


def replay(args: argparse.Namespace) -> int:
    """`mpcgen simulate --campaign FILE --sample I --json OUT`: fly sample I again, alone, and
    write its metrics (plus this machine's solve times and the OSQP cross-check unless --no-osqp)."""
    from codegen.robot import load_robot  # noqa: PLC0415
    for flag, value in (("--robot", args.robot), ("--horizon", args.horizon), ("--ts", args.ts),
                        ("--x0", getattr(args, "x0", None))):
        if value is not None:
            raise ConfigError(f"{flag}: not used with --campaign (the campaign file records its controller and flight)")
    doc = load_campaign_json(args.campaign)
    rows = {r["index"]: r for r in doc["samples"]}
    if args.sample not in rows:
        raise ConfigError(f"--sample {args.sample}: {args.campaign} has samples 0..{len(doc['samples']) - 1}")
    spec = parse_campaign(doc["campaign"], f"{args.campaign} [campaign]")
    plan = plan_from_record(int(doc["seed"]), spec, doc["flight"])
    rec = doc["controller"]
    config = load_robot(rec["robot_file"])
    changes = {k: rec[f"{k}_override"] for k in ("horizon", "ts") if rec.get(f"{k}_override") is not None}
    if changes:
        config = config.replace("mpc", **changes)
    controller = nominal_controller(config, rec["float"],
                                    {k: rec.get(k) for k in ("robot_file", "horizon_override", "ts_override")})
    if controller.sha256 != rec["sources_sha256"]:
        raise CampaignError(f"--campaign {args.campaign}: the robot file now generates a different controller "
                            f"(sources sha256 {controller.sha256[:16]}, the campaign flew {rec['sources_sha256'][:16]})")
    row, _, full = fly(controller, plan, args.sample, cross_check=not args.no_osqp)
    stored = rows[args.sample]
    same = json.loads(json.dumps(row["metrics"])) == stored["metrics"] and row["params"] == stored["params"]
    out = dict(row["metrics"])
    out["solve_time_us"] = full["solve_time_us"]
    out["osqp_max_abs_diff"] = full["osqp_max_abs_diff"]
    out["osqp_compared_steps"] = full["osqp_compared_steps"]
    out["osqp_status_counts"] = {k: v for k, v in full["status_counts"].items() if k.startswith("osqp_")}
    out["campaign"] = {"file": str(args.campaign), "seed": doc["seed"], "index": args.sample,
                       "params": row["params"], "passed": row["passed"], "failures": row["failures"],
                       "matches_campaign": same}
    write_json(args.json, out)
    r = row["metrics"]["rms_error_deg"]
    osqp = out["osqp_max_abs_diff"]
    print(f"sample {args.sample}: {'passed' if row['passed'] else 'FAILED ' + ','.join(row['failures'])}; "
          f"RMS error roll/pitch/yaw {_fmt(r['roll'])}/{_fmt(r['pitch'])}/{_fmt(r['yaw'])} deg, iterations max "
          f"{row['metrics']['iterations']['max']}, OSQP diff {'n/a' if osqp is None else f'{osqp:.2e}'} N; "
          + ("identical to the campaign's row" if same else "DIFFERS from the campaign's row"))
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit("use: mpcgen campaign | mpcgen simulate --campaign FILE --sample I")
