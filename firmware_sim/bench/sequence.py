"""The sequence every solver solves: the generated solvers of one horizon, the QPs recorded from
the closed loop they fly, and the exact optimum of each step.

1. solvers: the generated float64 (and float32) solver of the horizon and copies of each that
   run to the iteration cap (same data, checked by hash), obtained through firmware_sim.solver --
   or, with ``--solver DIR``, that folder alone (firmware_sim.solver.load);
2. record: fly the scenario with the generated solver through cffi (firmware_sim.sil), keep
   every step's measured state x0 and reference r_1 ... r_H;
3. exact: each step's condensed QP solved exactly by DAQP (active set, exact up to rounding);
   steps DAQP does not solve fall back to OSQP at eps 1e-10 with polishing, and the constrained
   steps are cross-checked against that OSQP solve.
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codegen.robot import ConfigError

from .spec import BenchError


@dataclass
class Sequence:
    """The recorded QPs of one horizon: absolute x0 (steps×nx) and reference (steps×H×nx)."""
    horizon: int
    x0: np.ndarray
    ref: np.ndarray
    prob: object = None
    qp: object = None
    settings: dict = field(default_factory=dict)   # the generated solver's settings (its context JSON)
    folders: dict = field(default_factory=dict)    # "f64"/"f32"/"cap_f64"/"cap_f32" -> generated folder
    description: str = ""                          # the scenario flown
    exact: "Exact | None" = None                   # the exact optimum of every step (set by the room)

    @property
    def steps(self) -> int:
        return self.x0.shape[0]

    def deviations(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        return self.x0[k] - self.prob.x_trim, self.ref[k] - self.prob.x_trim

    def qp_vectors(self) -> np.ndarray:
        """q, l, u of every step, stacked per step (the input of OSQP's generated C)."""
        rows = []
        for k in range(self.steps):
            q, l, u = self.qp.vectors(*self.deviations(k))
            rows.append(np.concatenate([q, l, u]))
        return np.array(rows)


def context_of(folder: Path) -> dict:
    """The rendering context a generated folder carries (``<prefix>_context.json``)."""
    files = sorted(Path(folder).glob("*_context.json"))
    if len(files) != 1:
        raise BenchError(f"{folder}: expected one *_context.json, found {len(files)}")
    return json.loads(files[0].read_text())


def settings_of(folder: Path) -> dict:
    """The offline choices of a generated folder, as the benchmark reports them."""
    s = context_of(folder)["settings"]
    keys = ("rho_input", "rho_state", "alpha", "sigma", "eps_abs", "eps_rel", "check_interval", "max_iter",
            "adapt_interval", "rho_levels")
    return {k: s[k] for k in keys if k in s}


def cap_config(cfg, settings: dict):
    """The same solver run to its iteration cap: tolerances 0 (every float type), ρ fixed to the
    value the normal build chose (``settings``: its context's), so the generated data is
    identical (checked by its hash)."""
    changes = {"rho": [settings["rho_input"], settings["rho_state"]]}
    for name in dataclasses.asdict(cfg.solver):
        if name.startswith("eps_abs"):
            changes[name] = 1e-300
        elif name.startswith("eps_rel"):
            changes[name] = 0.0
    return cfg.replace("solver", **changes)


def check_scenario(name: str):
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    try:
        return scenario(name)
    except KeyError as err:
        raise ConfigError(f"--scenario: {err.args[0]}") from None


def fly(solver, prob, robot, scenario_name: str, steps: int, folders: dict, settings: dict) -> Sequence:
    """Fly ``steps`` steps of the scenario with ``solver`` (a CompiledSolver) and record them."""
    from codegen.condense import condense  # noqa: PLC0415
    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    scen = check_scenario(scenario_name)
    traj = run_closed_loop(solver, prob, robot, scen, cross_check=False, seconds=steps * prob.ts)
    if len(traj.t) < steps:
        raise BenchError(f"H={prob.horizon}: the closed loop diverged after {len(traj.t)} of {steps} steps")
    x0 = np.array(traj.x)
    ref = np.array([scen.reference.horizon(t, prob.ts, prob.horizon) for t in traj.t])
    return Sequence(horizon=prob.horizon, x0=x0, ref=ref, prob=prob, qp=condense(prob), settings=settings,
                    folders=folders, description=scen.description)


def plain_qp_config(config, horizon: int):
    """The robot file at ``horizon`` with the offset-free estimator off: the benchmark flies and
    compares the plain QP (eqs 15-25), the one every peer solver solves identically (issue 11: with
    the estimator and feedforward off the QP is exactly the plain one)."""
    cfg = config.replace("mpc", horizon=horizon)
    est = getattr(cfg, "estimator", None)
    if est is not None and (est.enabled or est.feedforward):
        cfg = cfg.replace("estimator", enabled=False, feedforward=False, max_delay_steps="nominal")
    return cfg


def record_sequence(config, horizon: int, scenario_name: str, steps: int, need_f32: bool, opened: list) -> Sequence:
    """Obtain this horizon's generated solvers through firmware_sim.solver (float64, float32 when
    ``need_f32``, and the cap build of each) and fly the loop with the float64 one.  Every
    LoadedSolver is appended to ``opened``; the caller closes them."""
    from firmware_sim.solver import obtain  # noqa: PLC0415
    check_scenario(scenario_name)
    cfg = plain_qp_config(config, horizon)
    folders, flyer = {}, None
    for kind, ft in (("f64", "double"), ("f32", "float")) if need_f32 else (("f64", "double"),):
        normal = obtain(cfg, ft, tag="bench")
        opened.append(normal)
        # the polish runs there too, but never passes its check: every attempt is paid, to the cap
        cap = obtain(cap_config(cfg, normal.settings), ft, tag="bench", polish_accepts=False)
        opened.append(cap)
        folders[kind], folders[f"cap_{kind}"] = Path(normal.folder), Path(cap.folder)
        digest = [context_of(folders[k])["data_sha256"] for k in (kind, f"cap_{kind}")]
        if digest[0] != digest[1]:
            raise BenchError(f"H={horizon}: the iteration-cap build has different data from the {kind} build")
        flyer = flyer or normal
    return fly(flyer.solver, flyer.problem, config.robot, scenario_name, steps, folders, settings_of(folders["f64"]))


def record_from_folder(loaded, scenario_name: str, steps: int) -> Sequence:
    """The sequence flown by an already loaded generated folder (``--solver DIR``)."""
    kind = "f64" if loaded.solver.double else "f32"
    folder = Path(loaded.folder)
    return fly(loaded.solver, loaded.problem, loaded.config.robot, scenario_name, steps, {kind: folder},
               settings_of(folder))


# --------------------------------------------------------------------------- the exact optimum

@dataclass
class Exact:
    U: np.ndarray                  # steps × n, deviation from trim
    active: np.ndarray             # steps, bool: some bound active at the optimum
    source: list[str]              # per step: "daqp" or "osqp" ("none": infeasible, only with strict=False)
    osqp_cross_check: float        # worst |U_daqp − U_osqp| over the active steps
    active_set: np.ndarray = None  # steps × m, int8: −1 lower / +1 upper bound active at the optimum, 0 not
    feasible: np.ndarray = None    # steps, bool: the hard QP (hard state bounds) has a solution

    @property
    def active_fraction(self) -> float:
        return float(np.mean(self.active)) if self.active.size else 0.0


def daqp_problem(qp):
    """DAQP's form: the first n rows of blower ≤ [U; ΓU] ≤ bupper are simple bounds on U."""
    H = np.ascontiguousarray(qp.P, dtype=np.float64)
    A = np.ascontiguousarray(qp.Gamma, dtype=np.float64)
    sense = np.zeros(qp.prob.m, dtype=np.int32)
    return H, A, sense


def _signs(mult: np.ndarray, threshold: float) -> np.ndarray:
    return (np.sign(mult) * (np.abs(mult) > threshold)).astype(np.int8)


def exact_solutions(seq: Sequence, strict: bool = True) -> Exact:
    """The exact optimum of every step's hard QP.  ``strict``: a step neither DAQP nor OSQP
    solves is an error; otherwise it is marked infeasible (U = NaN) and the rest goes on."""
    import daqp  # noqa: PLC0415
    from firmware_sim.sil.loop import OsqpOracle  # noqa: PLC0415
    qp, prob = seq.qp, seq.prob
    Hm, A, sense = daqp_problem(qp)
    oracle = None
    U = np.zeros((seq.steps, prob.n))
    active = np.zeros(seq.steps, dtype=bool)
    active_set = np.zeros((seq.steps, prob.m), dtype=np.int8)
    feasible = np.ones(seq.steps, dtype=bool)
    source = []
    cross = 0.0
    for k in range(seq.steps):
        x0, r = seq.deviations(k)
        q, l, u = qp.vectors(x0, r)
        x, _, flag, info = daqp.solve(Hm, q, A, u.copy(), l.copy(), sense.copy())
        lam = np.asarray(info["lam"])
        ok = flag == 1 and np.all(np.isfinite(x))
        if ok:
            U[k], src = x, "daqp"
            active_set[k] = _signs(lam, 0.0)
            active[k] = bool(active_set[k].any())
        if not strict and flag == -1:
            # DAQP certifies primal infeasibility (a dual ray); OSQP would spend its whole
            # iteration limit on it at eps 1e-10
            U[k], feasible[k] = np.nan, False
            source.append("none")
            continue
        if not ok or active[k]:
            if oracle is None:
                oracle = OsqpOracle(qp, eps=1e-10)
            U_osqp, status, y = oracle.solve(x0, r)
            if not ok:
                if U_osqp is None and not strict:
                    U[k], feasible[k] = np.nan, False
                    source.append("none")
                    continue
                if U_osqp is None:
                    raise BenchError(f"H={seq.horizon} step {k}: neither DAQP (exit {flag}) nor OSQP ({status}) "
                                     "solved the QP exactly")
                U[k], src = U_osqp.ravel(), "osqp"
                active_set[k] = _signs(np.asarray(y), 1e-8)
                active[k] = bool(active_set[k].any())
            elif U_osqp is not None:
                cross = max(cross, float(np.abs(U_osqp.ravel() - x).max()))
        source.append(src)
    return Exact(U=U, active=active, source=source, osqp_cross_check=cross, active_set=active_set,
                 feasible=feasible)
