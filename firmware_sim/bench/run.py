"""`mpcgen bench`: the generated solver against OSQP (Python and its own generated C) and DAQP,
on the identical sequence of QPs recorded from the paper's closed loop.

Stages, per horizon H:

1. record: fly the `pulse` scenario (eq-34 tracking + the 3.00–3.25 s torque pulses) with the
   generated float64 solver through cffi (firmware_sim.sil), 1000 steps; keep every step's
   measured state x0 and reference r_1 … r_H.  The same sequence is given to every solver.
2. exact: solve each step's condensed QP exactly with DAQP (an active-set method, exact up to
   rounding); steps DAQP does not solve fall back to OSQP at eps 1e-10 with polishing, and the
   constrained steps are cross-checked against that OSQP solve.
3. time, in C: the generated solver (float64 and float32) and OSQP's generated C are linked
   with firmware_sim/bench/bench_main.c, compiled with the host's -O2, and timed per solve
   with CLOCK_MONOTONIC over several passes of the whole sequence (warm starts step to step,
   no Python in the timed region).  The generated solver is also timed at its iteration cap.
4. time, in Python: OSQP (update + solve) and DAQP (a daqp.Model set up once, then update +
   solve per step: their wall time, and DAQP's own solve time), over the same passes.
5. with ``--pil``: the float32 solver cross-compiled for the Cortex-M4F and run over the same
   sequence on QEMU by the processor-in-the-loop harness (firmware_sim.pil): instructions per solve.
6. report: per solver the median/p99/max of the per-step time (each step's median over the
   passes), iterations, the worst ‖U − U*‖∞ (N) and the fraction of steps within 1e-2 N;
   ``--json``, BENCHMARKS.md and a PNG of time against horizon, all from the same run.

Everything compiled or generated lives in a scratch folder that is removed at the end.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from codegen.cli import add_robot_arguments, config_from_args, scratch_dir, write_json
from codegen.robot import ConfigError

SOLVER_NAMES = ("generated_f64", "generated_f32", "osqp_python", "osqp_codegen", "daqp")
SOLVER_LABELS = {
    "generated_f64": "mpcgen C, float64",
    "generated_f32": "mpcgen C, float32",
    "osqp_python": "OSQP 1.1.3 Python",
    "osqp_codegen": "OSQP generated C",
    "daqp": "DAQP (Python)",
}
TOLERANCE = 1e-2          # N: an answer is "exact enough" within this of the exact optimum
OSQP_EPS = 1e-5           # eps_abs = eps_rel of OSQP (Python and generated C), as in the issue
OSQP_SOLVED = 1           # OSQP's status_val for "solved"
BENCH_SOURCES = Path(__file__).resolve().parent
HOST_CFLAGS = ("-O2",)    # codegen/targets.toml, target host
STRICT_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
PNG_NAME = "bench_time_vs_horizon.png"
CAP_REPEATS = 5           # cold solves of the hardest step at the iteration cap, per pass
GENERATED_ROUNDS = 3      # runs of the generated solvers' harness, spread over a horizon's benchmark
MAX_HORIZON = 50          # the dense condensed QP of OSQP and DAQP grows with H^2 (H = 30: 0.85 MB workspace)
PIL_PERIOD_S = 0.01       # the control period the worst solve should fit on the Cortex-M4F (10 ms)


class BenchError(RuntimeError):
    """A stage of the benchmark failed (compiler, harness, a solver): one line for the user."""


# --------------------------------------------------------------------------- arguments

def add_bench_arguments(p: argparse.ArgumentParser) -> None:
    add_robot_arguments(p)
    p.add_argument("--horizons", metavar="LIST", help="comma-separated horizons (default 10,20,30; "
                   "--horizon H alone means --horizons H)")
    p.add_argument("--out", default="out/bench", metavar="DIR",
                   help="folder for BENCHMARKS.md and its PNG (default out/bench)")
    p.add_argument("--json", metavar="FILE", help="write the results here (default DIR/bench.json)")
    p.add_argument("--steps", type=int, default=1000, metavar="N",
                   help="closed-loop steps recorded per horizon (default 1000 = the paper's 10 s)")
    p.add_argument("--repeats", type=int, default=5, metavar="R",
                   help="timed passes over the sequence; each step's time is its median over them (default 5)")
    p.add_argument("--scenario", default="pulse",
                   help="scenario flown to record the QPs (default pulse: tracking + pulse torques)")
    p.add_argument("--solvers", metavar="LIST", help=f"subset of {','.join(SOLVER_NAMES)} (default all)")
    p.add_argument("--pil", action="store_true",
                   help="also count the generated float32 solver's instructions per solve on the "
                        "emulated Cortex-M4F (needs the firmware_sim.pil harness)")


def _parse_list(text: str, flag: str, convert, allowed=None) -> list:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise ConfigError(f"{flag} {text!r}: empty list")
    out = []
    for t in items:
        try:
            v = convert(t)
        except ValueError:
            raise ConfigError(f"{flag} {text}: '{t}' is not valid") from None
        if allowed is not None and v not in allowed:
            raise ConfigError(f"{flag} {text}: unknown '{t}'; known: {', '.join(allowed)}")
        if v in out:
            raise ConfigError(f"{flag} {text}: '{t}' given twice")
        out.append(v)
    return out


# --------------------------------------------------------------------------- stage 1: record

@dataclass
class Sequence:
    """The recorded QPs of one horizon: absolute x0 (steps×nx) and reference (steps×H×nx)."""
    horizon: int
    x0: np.ndarray
    ref: np.ndarray
    prob: object = None
    qp: object = None
    settings: object = None                 # AdmmSettings of the generated solver
    folders: dict = field(default_factory=dict)   # "f64"/"f32"/"cap_f64"/"cap_f32" -> generated folder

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


def _cap_config(cfg, settings):
    """The same solver run to its iteration cap: tolerances 0 (every float type), ρ fixed to the
    value the normal build chose, so the generated data is identical (checked by its hash)."""
    import dataclasses  # noqa: PLC0415
    changes = {"rho": [settings.rho_input, settings.rho_state]}
    for name in dataclasses.asdict(cfg.solver):
        if name.startswith("eps_abs"):
            changes[name] = 1e-300
        elif name.startswith("eps_rel"):
            changes[name] = 0.0
    return cfg.replace("solver", **changes)


def generate_solvers(config, horizon: int, scratch: Path, need_f32: bool) -> tuple[dict, object, object]:
    """The generated solver of this horizon in float64 (and float32), and copies of each that run
    to the iteration cap."""
    import json  # noqa: PLC0415
    from codegen.render import GenerateOptions, generate  # noqa: PLC0415
    cfg = config.replace("mpc", horizon=horizon)
    folders, settings = {}, None
    for kind, ft in (("f64", "double"), ("f32", "float")) if need_f32 else (("f64", "double"),):
        g = generate(cfg, scratch / f"h{horizon}_{kind}", GenerateOptions(float_type=ft))
        folders[kind] = g.out_dir
        folders[f"cap_{kind}"] = generate(_cap_config(cfg, g.data.settings), scratch / f"h{horizon}_cap_{kind}",
                                          GenerateOptions(float_type=ft)).out_dir
        if kind == "f64":
            prob, settings = g.data.prob, g.data.settings
        digest = [json.loads((folders[k] / "mpc_context.json").read_text())["data_sha256"]
                  for k in (kind, f"cap_{kind}")]
        if digest[0] != digest[1]:
            raise BenchError(f"H={horizon}: the iteration-cap build has different data from the {kind} build")
    return folders, prob, settings


def _settings_of(folder: Path) -> dict:
    """The offline choices of a generated folder (its context JSON), as the benchmark reports them."""
    import json  # noqa: PLC0415
    s = json.loads((folder / "mpc_context.json").read_text())["settings"]
    keys = ("rho_input", "rho_state", "alpha", "sigma", "eps_abs", "eps_rel", "check_interval", "max_iter",
            "adapt_interval", "rho_levels")
    return {k: s[k] for k in keys if k in s}


def record_sequence(config, horizon: int, scenario_name: str, steps: int, scratch: Path,
                    need_f32: bool) -> Sequence:
    from codegen.condense import condense  # noqa: PLC0415
    from firmware_sim.sil.build import CompiledSolver  # noqa: PLC0415
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    from firmware_sim.sil.loop import run_closed_loop  # noqa: PLC0415
    folders, prob, settings = generate_solvers(config, horizon, scratch, need_f32)
    try:
        scen = scenario(scenario_name)
    except KeyError as err:
        raise ConfigError(f"--scenario: {err.args[0]}") from None
    solver = CompiledSolver(folders["f64"])
    traj = run_closed_loop(solver, prob, config.robot, scen, cross_check=False, seconds=steps * prob.ts)
    if len(traj.t) < steps:
        raise BenchError(f"H={horizon}: the closed loop diverged after {len(traj.t)} of {steps} steps")
    x0 = np.array(traj.x)
    ref = np.array([scen.reference.horizon(t, prob.ts, horizon) for t in traj.t])
    return Sequence(horizon=horizon, x0=x0, ref=ref, prob=prob, qp=condense(prob), settings=settings,
                    folders=folders)


# --------------------------------------------------------------------------- stage 2: exact

@dataclass
class Exact:
    U: np.ndarray                  # steps × n, deviation from trim
    active: np.ndarray             # steps, bool: some bound active at the optimum
    source: list[str]              # per step: "daqp" or "osqp"
    osqp_cross_check: float        # worst |U_daqp − U_osqp| over the active steps


def _daqp_problem(qp):
    """DAQP's form: the first n rows of blower ≤ [U; ΓU] ≤ bupper are simple bounds on U."""
    H = np.ascontiguousarray(qp.P, dtype=np.float64)
    A = np.ascontiguousarray(qp.Gamma, dtype=np.float64)
    sense = np.zeros(qp.prob.m, dtype=np.int32)
    return H, A, sense


def exact_solutions(seq: Sequence) -> Exact:
    import daqp  # noqa: PLC0415
    from firmware_sim.sil.loop import OsqpOracle  # noqa: PLC0415
    qp, prob = seq.qp, seq.prob
    Hm, A, sense = _daqp_problem(qp)
    oracle = None
    U = np.zeros((seq.steps, prob.n))
    active = np.zeros(seq.steps, dtype=bool)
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
            active[k] = bool(np.abs(lam).max() > 0.0) if lam.size else False
        if not ok or active[k]:
            if oracle is None:
                oracle = OsqpOracle(qp, eps=1e-10)
            U_osqp, status, y = oracle.solve(x0, r)
            if not ok:
                if U_osqp is None:
                    raise BenchError(f"H={seq.horizon} step {k}: neither DAQP (exit {flag}) nor OSQP ({status}) "
                                     "solved the QP exactly")
                U[k], src = U_osqp.ravel(), "osqp"
                active[k] = bool(np.abs(y).max() > 1e-8)
            elif U_osqp is not None:
                cross = max(cross, float(np.abs(U_osqp.ravel() - x).max()))
        source.append(src)
    return Exact(U=U, active=active, source=source, osqp_cross_check=cross)


# --------------------------------------------------------------------------- stage 3: C harness

def _run(cmd: list[str], what: str, cwd: Path | None = None) -> str:
    try:
        out = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    except OSError as err:
        raise BenchError(f"{what}: cannot run {cmd[0]}: {err.strerror}") from None
    if out.returncode != 0:
        lines = (out.stderr or out.stdout).strip().splitlines()
        raise BenchError(f"{what} failed (exit {out.returncode}): {lines[0] if lines else ''}"
                         + (f" ... ({len(lines)} lines)" if len(lines) > 1 else ""))
    return out.stdout


def host_compiler() -> str:
    from codegen.targets import get_target  # noqa: PLC0415
    return get_target("host").cc


def compile_generated_harness(folder: Path, exe: Path) -> Path:
    """bench_main.c + adapter_generated.c + the generated solver, strict C99 at -O2."""
    cc = host_compiler()
    objs = []
    for src, inc in ((BENCH_SOURCES / "bench_main.c", BENCH_SOURCES),
                     (BENCH_SOURCES / "adapter_generated.c", folder),
                     (folder / "mpc_solver.c", folder), (folder / "mpc_data.c", folder)):
        obj = exe.parent / f"{exe.name}.{src.stem}.o"
        _run([cc, *STRICT_CFLAGS, *HOST_CFLAGS, "-I", str(BENCH_SOURCES), "-I", str(inc), "-c", str(src),
              "-o", str(obj)], f"compiling {src.name}")
        objs.append(obj)
    _run([cc, *HOST_CFLAGS, "-o", str(exe), *map(str, objs)], "linking the benchmark")
    return exe


def section_sizes(obj: Path) -> dict[str, int]:
    """Bytes per section group of an object: flash-like (text, rodata) and RAM (data, bss)."""
    out = _run(["size", "-A", str(obj)], f"size {obj.name}")
    sizes = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[0].startswith(".") and parts[1].isdigit():
            for key in sizes:
                if parts[0] == f".{key}" or parts[0].startswith(f".{key}."):
                    sizes[key] += int(parts[1])
    return sizes


@dataclass
class HarnessRun:
    status: np.ndarray       # steps
    iterations: np.ndarray   # steps
    times_ns: np.ndarray     # passes × steps
    answers: np.ndarray      # steps × output length


def write_inputs(path: Path, rows: np.ndarray) -> None:
    rows = np.ascontiguousarray(rows, dtype="<f8")
    header = np.array([0x4250434D, rows.shape[0], rows.shape[1]], dtype="<i4")
    with open(path, "wb") as fh:
        fh.write(header.tobytes())
        fh.write(rows.tobytes())


def run_harness(exe: Path, inputs: np.ndarray, passes: int, work: Path, cold: bool = False) -> HarnessRun:
    inp, outp = work / f"{exe.name}.in", work / f"{exe.name}.out"
    write_inputs(inp, inputs)
    _run([str(exe), str(inp), str(outp), str(passes)] + (["cold"] if cold else []), f"benchmark {exe.name}")
    raw = outp.read_bytes()
    magic, steps, out_len, npass = np.frombuffer(raw[:16], dtype="<i4")
    if magic != 0x4250434D or steps != inputs.shape[0] or npass != passes:
        raise BenchError(f"benchmark {exe.name}: unexpected output header")
    off = 16
    status = np.frombuffer(raw, dtype="<i4", count=steps, offset=off)
    off += 4 * steps
    iterations = np.frombuffer(raw, dtype="<i4", count=steps, offset=off)
    off += 4 * steps
    times = np.frombuffer(raw, dtype="<i8", count=steps * passes, offset=off).reshape(passes, steps)
    off += 8 * steps * passes
    answers = np.frombuffer(raw, dtype="<f8", count=steps * out_len, offset=off).reshape(steps, out_len)
    return HarnessRun(status.copy(), iterations.copy(), times.astype(float), answers.copy())


def generated_inputs(seq: Sequence) -> np.ndarray:
    return np.hstack([seq.x0, seq.ref.reshape(seq.steps, -1)])


def bench_generated(seq: Sequence, kind: str, passes: int, work: Path) -> dict:
    """Time the generated solver (kind "f64" or "f32") over the sequence, and at its cap."""
    prob = seq.prob
    exe = compile_generated_harness(seq.folders[kind], work / f"bench_h{seq.horizon}_{kind}")
    run = run_harness(exe, generated_inputs(seq), passes, work)
    U = run.answers - np.tile(prob.u_trim, prob.horizon)
    result = {"run": run, "U": U, "exe": exe}
    # Time at the iteration cap: the hardest step (most iterations), solved cold, eps = 0.
    hardest = int(np.argmax(run.iterations))
    cap_exe = compile_generated_harness(seq.folders[f"cap_{kind}"], work / f"bench_h{seq.horizon}_cap_{kind}")
    cap_in = np.repeat(generated_inputs(seq)[hardest:hardest + 1], CAP_REPEATS, axis=0)
    cap = run_harness(cap_exe, cap_in, max(1, min(passes, 3)), work, cold=True)
    result["cap"] = {"exe": cap_exe, "inputs": cap_in, "times_ns": [cap.times_ns.ravel()]}
    result["at_cap"] = {"max_iter": int(seq.settings.max_iter), "iterations_run": int(cap.iterations.max()),
                        "step": hardest}
    _cap_time(result)
    solver_obj = exe.parent / f"{exe.name}.mpc_solver.o"
    data_obj = exe.parent / f"{exe.name}.mpc_data.o"
    s, d = section_sizes(solver_obj), section_sizes(data_obj)
    result["memory_bytes"] = {"flash": s["text"] + s["rodata"] + d["rodata"] + d["data"],
                              "ram": s["data"] + s["bss"] + d["data"] + d["bss"], "note": "host object sizes"}
    return result


def _cap_time(result: dict) -> None:
    """Median time of the cold solves at the cap, over every run so far."""
    cap_us = float(np.median(np.concatenate(result["cap"]["times_ns"]))) / 1e3
    result["at_cap"]["time_us"] = cap_us
    result["at_cap"]["per_iteration_us"] = cap_us / max(result["at_cap"]["iterations_run"], 1)


def extra_generated_rounds(results: dict, seq: Sequence, passes: int, work: Path) -> None:
    """The generated solvers' whole sequence takes milliseconds, so all their passes would fall in
    one instant of a shared machine: replay it GENERATED_ROUNDS - 1 more times, after the other
    solvers ran, and pool the passes (each must reproduce the first run's answers exactly)."""
    for _ in range(GENERATED_ROUNDS - 1):
        for name, res in results.items():
            if "exe" not in res:
                continue
            run = run_harness(res["exe"], generated_inputs(seq), passes, work)
            first = res["run"]
            if not (np.array_equal(run.iterations, first.iterations) and np.array_equal(run.answers, first.answers)):
                raise BenchError(f"H={seq.horizon} {name}: a later run of the benchmark gave different answers")
            first.times_ns = np.vstack([first.times_ns, run.times_ns])
            cap = res["cap"]
            cap_run = run_harness(cap["exe"], cap["inputs"], max(1, min(passes, 3)), work, cold=True)
            cap["times_ns"].append(cap_run.times_ns.ravel())
            _cap_time(res)


def generate_osqp_codegen(seq: Sequence, folder: Path):
    """OSQP set up on the condensed QP, one solve of the first step so that its adaptive rule
    chooses ρ (embedded mode freezes ρ at generation), then osqp.codegen (embedded mode 1)."""
    import osqp  # noqa: PLC0415
    import scipy.sparse as sps  # noqa: PLC0415
    from firmware_sim.sil.loop import _quiet_stdout  # noqa: PLC0415
    qp = seq.qp
    q, l, u = qp.vectors(*seq.deviations(0))
    solver = osqp.OSQP()
    with _quiet_stdout():
        solver.setup(sps.csc_matrix(np.triu(qp.P)), q, sps.csc_matrix(qp.C), l, u, eps_abs=OSQP_EPS,
                     eps_rel=OSQP_EPS, verbose=False)
        res = solver.solve(raise_error=False)
        solver.codegen(str(folder), parameters="vectors", extension_name=None, force_rewrite=True,
                       prefix="bench_")
    rho = solver._solver.get_settings().rho      # the ρ frozen into the generated workspace
    return {"rho": float(rho), "rho_choice_iterations": int(res.info.iter),
            "rho_choice_status": res.info.status}


def compile_osqp_harness(folder: Path, seq: Sequence, exe: Path) -> Path:
    """OSQP's generated sources (its own flags: -O2) + bench_main.c + adapter_osqp.c."""
    cc = host_compiler()
    inc = ["-I", str(folder / "inc" / "public"), "-I", str(folder / "inc" / "private"), "-I", str(folder),
           "-I", str(BENCH_SOURCES)]
    objs = []
    sources = sorted((folder / "src").glob("*.c")) + [folder / "bench_workspace.c"]
    for src in sources:
        obj = exe.parent / f"{exe.name}.{src.stem}.o"
        _run([cc, *HOST_CFLAGS, *inc, "-c", str(src), "-o", str(obj)], f"compiling OSQP's {src.name}")
        objs.append(obj)
    defines = [f"-DBENCH_QP_N={seq.prob.n}", f"-DBENCH_QP_M={seq.prob.m}"]
    for src in (BENCH_SOURCES / "bench_main.c", BENCH_SOURCES / "adapter_osqp.c"):
        obj = exe.parent / f"{exe.name}.{src.stem}.o"
        _run([cc, *STRICT_CFLAGS, *HOST_CFLAGS, *defines, *inc, "-c", str(src), "-o", str(obj)],
             f"compiling {src.name}")
        objs.append(obj)
    _run([cc, *HOST_CFLAGS, "-o", str(exe), *map(str, objs), "-lm"], "linking the OSQP benchmark")
    return exe


def bench_osqp_codegen(seq: Sequence, passes: int, work: Path) -> dict:
    folder = work / f"osqp_h{seq.horizon}"
    info = generate_osqp_codegen(seq, folder)
    exe = compile_osqp_harness(folder, seq, work / f"bench_h{seq.horizon}_osqp")
    run = run_harness(exe, seq.qp_vectors(), passes, work)
    run.status = np.where(run.status == OSQP_SOLVED, 0, 1)
    ws = section_sizes(exe.parent / f"{exe.name}.bench_workspace.o")
    return {"run": run, "U": run.answers, "osqp": info,
            "memory_bytes": {"ram": ws["data"] + ws["bss"], "flash": ws["rodata"],
                             "note": "workspace object, host (8-byte pointers)"}}


# --------------------------------------------------------------------------- stage 4: Python solvers

def bench_osqp_python(seq: Sequence, passes: int) -> dict:
    import osqp  # noqa: PLC0415
    import scipy.sparse as sps  # noqa: PLC0415
    from firmware_sim.sil.loop import _quiet_stdout  # noqa: PLC0415
    qp = seq.qp
    vecs = [qp.vectors(*seq.deviations(k)) for k in range(seq.steps)]
    P, C = sps.csc_matrix(np.triu(qp.P)), sps.csc_matrix(qp.C)
    times = np.zeros((passes + 1, seq.steps))
    U = np.zeros((seq.steps, seq.prob.n))
    iters = np.zeros(seq.steps, dtype=int)
    status = []
    with _quiet_stdout():
        for p in range(passes + 1):              # pass 0: warm-up, not timed
            solver = osqp.OSQP()
            q, l, u = vecs[0]
            solver.setup(P, q, C, l, u, eps_abs=OSQP_EPS, eps_rel=OSQP_EPS, verbose=False)
            for k, (q, l, u) in enumerate(vecs):
                t0 = time.perf_counter()
                solver.update(q=q, l=l, u=u)
                res = solver.solve(raise_error=False)
                times[p, k] = (time.perf_counter() - t0) * 1e9
                if p == 0:
                    U[k] = res.x if res.x is not None else np.nan
                    iters[k] = res.info.iter
                    status.append(res.info.status)
    return {"run": HarnessRun(np.array([0 if s == "solved" else 1 for s in status]), iters, times[1:], U),
            "U": U, "statuses": status}


def bench_daqp(seq: Sequence, passes: int) -> dict:
    """DAQP as an MPC uses it: one daqp.Model set up with P and Γ (outside the timing), then per
    step update(q, bounds) + solve, warm-started from the previous active set.  Wall time is
    both Python calls; the internal time is DAQP's own solve_time."""
    import daqp  # noqa: PLC0415
    qp = seq.qp
    Hm, A, sense = _daqp_problem(qp)
    vecs = [tuple(np.ascontiguousarray(v) for v in qp.vectors(*seq.deviations(k))) for k in range(seq.steps)]
    wall = np.zeros((passes + 1, seq.steps))
    internal = np.zeros((passes + 1, seq.steps))
    U = np.zeros((seq.steps, seq.prob.n))
    iters = np.zeros(seq.steps, dtype=int)
    flags = np.zeros(seq.steps, dtype=int)
    for p in range(passes + 1):                  # pass 0: warm-up, not timed
        model = daqp.Model()
        q, l, u = vecs[0]
        flag, _ = model.setup(Hm, q, A, u, l, sense.copy())
        if flag < 0:
            raise BenchError(f"H={seq.horizon}: DAQP setup failed (exit {flag})")
        for k, (q, l, u) in enumerate(vecs):
            t0 = time.perf_counter()
            model.update(f=q, bupper=u, blower=l)
            x, _, flag, info = model.solve()
            wall[p, k] = (time.perf_counter() - t0) * 1e9
            internal[p, k] = info["solve_time"] * 1e9
            if p == 0:
                U[k], iters[k], flags[k] = x, info["iterations"], flag
    run = HarnessRun(np.where(flags == 1, 0, 1), iters, wall[1:], U)
    return {"run": run, "U": U, "internal_ns": internal[1:]}


# --------------------------------------------------------------------------- stage 5: report

def _stats(v: np.ndarray) -> tuple[float, float, float]:
    return float(np.median(v)), float(np.percentile(v, 99)), float(np.max(v))


def summarise(result: dict, exact: Exact) -> dict:
    run = result["run"]
    per_step_us = np.median(run.times_ns, axis=0) / 1e3
    err = np.abs(result["U"] - exact.U).max(axis=1)
    err = np.where(np.isfinite(err), err, np.inf)
    med, p99, mx = _stats(per_step_us)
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
    if "internal_ns" in result:
        out["internal_median_us"] = float(np.median(np.median(result["internal_ns"], axis=0))) / 1e3
        out["internal_p99_us"] = float(np.percentile(np.median(result["internal_ns"], axis=0), 99)) / 1e3
    for key in ("at_cap", "memory_bytes", "osqp"):
        if key in result:
            out[key] = result[key]
    return out


def _first_line(cmd: list[str]) -> str:
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, check=False)
        return (out.stdout or out.stderr).strip().splitlines()[0]
    except (OSError, IndexError):
        return "unknown"


def machine_info() -> dict:
    import daqp  # noqa: PLC0415
    import osqp  # noqa: PLC0415
    cpu = platform.processor() or "unknown"
    flags = ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
            if line.startswith("flags") and not flags:
                have = set(line.split(":", 1)[1].split())
                flags = " ".join(f for f in ("sse4_2", "avx", "avx2", "fma", "avx512f") if f in have)
    except OSError:
        pass
    os_name = platform.system()
    try:
        for line in Path("/etc/os-release").read_text().splitlines():
            if line.startswith("PRETTY_NAME="):
                os_name = line.split("=", 1)[1].strip('"')
    except OSError:
        pass
    return {
        "cpu": cpu, "cpu_flags": flags, "logical_cpus": os.cpu_count(), "os": os_name,
        "kernel": platform.release(), "compiler": _first_line([host_compiler(), "--version"]),
        "cflags": " ".join(HOST_CFLAGS), "python": platform.python_version(),
        "numpy": np.__version__, "osqp": osqp.__version__, "daqp": getattr(daqp, "__version__", "0.11.0"),
        "load_average_at_start": [round(v, 2) for v in os.getloadavg()],
    }


def _fmt_us(v: float) -> str:
    if v >= 1000:
        return f"{v:,.0f}"
    if v >= 100:
        return f"{v:.0f}"
    return f"{v:.1f}" if v >= 10 else f"{v:.2f}"


def _fmt_opt(v) -> str:
    return "n/a" if v is None else f"{v:,.0f}"


def _fmt_it(stats: dict) -> str:
    med = stats["median"]
    return f"{med:g} / {stats['p99']:g} / {stats['max']}"


def write_plot(report: dict, path: Path) -> None:
    import matplotlib  # noqa: PLC0415
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415
    horizons = sorted(int(h) for h in report["horizons"])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    styles = {"generated_f64": ("C0", "o-"), "generated_f32": ("C0", "s--"), "osqp_python": ("C1", "^-"),
              "osqp_codegen": ("C3", "v-"), "daqp": ("C2", "D-"), "daqp_internal": ("C2", "d:")}
    for ax, key, title in ((axes[0], "median_us", "median over the steps"), (axes[1], "max_us", "worst step")):
        for name in SOLVER_NAMES + ("daqp_internal",):
            src = "daqp" if name == "daqp_internal" else name
            ks = "internal_median_us" if name == "daqp_internal" else key
            if name == "daqp_internal" and key != "median_us":
                continue
            pts = [(h, report["horizons"][str(h)]["solvers"][src].get(ks)) for h in horizons
                   if src in report["horizons"][str(h)]["solvers"]]
            pts = [(h, v) for h, v in pts if v is not None]
            if not pts:
                continue
            color, style = styles[name]
            label = "DAQP internal solve time" if name == "daqp_internal" else SOLVER_LABELS[name]
            ax.plot([p[0] for p in pts], [p[1] for p in pts], style, color=color, label=label)
        ax.set_yscale("log")
        ax.set_xlabel("horizon H (steps)")
        ax.set_title(f"solve time, {title}")
        ax.set_xticks(horizons)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("time per solve (µs)")
    axes[0].legend(fontsize=8, loc="upper left")
    m = report["machine"]
    fig.suptitle(f"{report['scenario']} closed loop, {report['steps']} steps per horizon — {m['cpu']}, "
                 f"{m['compiler'].split(' (')[0]} {m['cflags']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(report: dict, png_name: str, json_name: str) -> str:
    m = report["machine"]
    hs = sorted(report["horizons"], key=int)
    lines = [
        "# Benchmarks",
        "",
        f"Written by `mpcgen bench` ({report['command']}); the numbers are those of `{json_name}` from the same run.",
        "",
        f"- Machine: {m['cpu']} ({m['logical_cpus']} logical CPUs, {m['cpu_flags']}), {m['os']}, "
        f"kernel {m['kernel']}; load average {m['load_average_at_start'][0]} at the start "
        f"(the machine is shared).",
        f"- Compiler: {m['compiler']}, `{m['cflags']}` for every C solver (no -march, never -ffast-math); "
        f"Python {m['python']}, numpy {m['numpy']}, OSQP {m['osqp']}, DAQP {m['daqp']}.",
        f"- QPs: the `{report['scenario']}` closed loop (eq-34 tracking + the 3.00–3.25 s torque pulses), "
        f"{report['steps']} steps of {report['ts'] * 1e3:g} ms, flown once per horizon with the generated float64 "
        "solver; every solver then solves that identical sequence, warm-started step to step.",
        f"- Time: each step's median over its timed passes of the sequence, {report['repeats']} per run after one "
        f"untimed warm-up pass (the generated solvers, whose whole sequence takes milliseconds: {GENERATED_ROUNDS} "
        "runs spread over the horizon's benchmark); the table gives the median, 99th percentile and maximum of those "
        "per-step times. C solvers are "
        "timed in a C loop (firmware_sim/bench/bench_main.c, CLOCK_MONOTONIC around the solve call only); "
        "Python solvers with time.perf_counter around the call.",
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
            label = SOLVER_LABELS[name]
            med = _fmt_us(s["median_us"])
            if name == "daqp":
                med += f" (internal {_fmt_us(s['internal_median_us'])})"
            lines.append(f"| {h} | {label} | {med} | {_fmt_us(s['p99_us'])} | {_fmt_us(s['max_us'])} | "
                         f"{_fmt_it(s['iterations'])} | {s['max_error']:.1e} | {s['within_tol']:.3f} |")
    lines += ["", f"![solve time against horizon]({png_name})", ""]
    # Speed-ups and goals at each horizon.
    lines += ["## Against the goals of the issue", "",
              "| H | generated f64 median / OSQP generated C median | / DAQP internal median | p99 / median (f64) | "
              "all answers within tol |", "|---|---:|---:|---:|---|"]
    for h in hs:
        sol = report["horizons"][h]["solvers"]
        g = sol.get("generated_f64")
        if not g:
            continue
        oc = sol.get("osqp_codegen")
        dq = sol.get("daqp")
        r1 = f"{g['median_us'] / oc['median_us']:.4f}" if oc else "n/a"
        r2 = f"{g['median_us'] / dq['internal_median_us']:.2f}" if dq else "n/a"
        ok = all(s["within_tol"] == 1.0 for s in sol.values())
        lines.append(f"| {h} | {r1} | {r2} | {g['p99_us'] / g['median_us']:.2f} | {'yes' if ok else 'no'} |")
    lines += ["", "## Worst case: the iteration cap", ""]
    lines += ["| H | solver | worst iterations in the run | at the cap: iterations | time at the cap µs | "
              "per iteration µs | flash / RAM bytes (host objects) |", "|---|---|---:|---:|---:|---:|---|"]
    for h in hs:
        for name in ("generated_f64", "generated_f32"):
            s = report["horizons"][h]["solvers"].get(name)
            if not s or "at_cap" not in s:
                continue
            c = s["at_cap"]
            mem = s.get("memory_bytes", {})
            lines.append(f"| {h} | {SOLVER_LABELS[name]} | {s['iterations']['max']} | {c['iterations_run']} "
                         f"(cap {c['max_iter']}) | {_fmt_us(c['time_us'])} | {c['per_iteration_us']:.3f} | "
                         f"{mem.get('flash', 0):,} / {mem.get('ram', 0):,} |")
    lines += [""]
    for h in hs:
        gs = report["horizons"][h].get("generated_settings", {})
        parts = [f"{kind} ρ {g['rho_input']:g} / {g['rho_state']:g}, eps {g['eps_abs']:g} / {g['eps_rel']:g}"
                 for kind, g in gs.items()]
        if parts:
            lines.append(f"- H = {h}: the generated solver ({'; '.join(parts)}; α {next(iter(gs.values()))['alpha']:g}, "
                         f"cap {next(iter(gs.values()))['max_iter']} iterations), ρ chosen at generation "
                         "(codegen/tune.py, recorded in mpc_config.h).")
    for h in hs:
        oc = report["horizons"][h]["solvers"].get("osqp_codegen")
        if oc and "osqp" in oc:
            lines.append(f"- H = {h}: OSQP's generated C uses ρ = {oc['osqp']['rho']:.3g}, chosen by its adaptive "
                         f"rule in one solve of the first step before generating; its workspace takes "
                         f"{oc['memory_bytes']['ram']:,} bytes of RAM (host object, 8-byte pointers).")
    pil = report.get("pil")
    lines += ["", "## Emulated Cortex-M4F (float32, processor-in-the-loop)", ""]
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
    lines += ["", "## Caveats", ""]
    lines += [f"- {c}" for c in report["caveats"]]
    lines.append("")
    return "\n".join(lines)


def caveats(report: dict) -> list[str]:
    out = [
        "One machine, one run, shared with other jobs: absolute times move by tens of percent from run to run; "
        "the per-step median over the passes removes isolated interruptions, not a busy neighbour.",
        "The generated solver's time includes forming its QP from (x0, reference) (free response, q = Γᵀc, "
        "shifted bounds); OSQP and DAQP are handed q, l, u computed in numpy outside the timed region.",
        "OSQP (Python and generated C) solves the QP with hard state bounds, scaled, eps_abs = eps_rel = "
        f"{OSQP_EPS:g}, warm-started from the previous (unshifted) solution, as shipped; the generated solver "
        "uses soft state bounds (exact ℓ1 penalty, the same optimum whenever the hard QP is feasible) and a "
        "shifted warm start.",
        "OSQP's generated C runs with the ρ its adaptive rule picked on the first step and frozen at generation "
        "(embedded mode 1 cannot refactor). OSQP's default adaptive_rho_interval is chosen from its own timing, so "
        "that ρ, and with it the generated C's iteration count, can change from run to run.",
        "DAQP is used as an MPC would use it: one daqp.Model set up with P and Γ outside the timing, then "
        "update(q, bounds) + solve per step, warm-started from the previous active set; its wall time is those two "
        "Python calls, its internal time the solve_time DAQP reports (it excludes the update of its dense "
        "constraint data). The exact reference is DAQP too, solved cold per step with daqp.solve (cross-checked "
        "against OSQP at eps 1e-10 with polishing on the constrained steps, `exact_reference` in the JSON), so "
        "DAQP's own error only shows rounding.",
        "Most steps of this loop have no active bound (see `active_steps` in the JSON): the unconstrained "
        "optimum is the answer there, and the median measures that path; the few constrained steps at the start "
        "decide the maximum.",
    ]
    stage_w = report.get("stage_weight")
    if stage_w:
        out.append(f"Weights are the default robot file's (stage weight {stage_w}), not the issue's "
                   "diag(2000, 2000, 2000, 20, 20, 20): the robot file weights yaw ×10.")
    return out


# --------------------------------------------------------------------------- PIL hook

def pil_instructions(seqs: list[Sequence], config, exact: dict, scratch: Path) -> dict:
    """Instructions per solve of the generated float32 solver on the emulated Cortex-M4F, over the
    same recorded sequence (cold first step, then warm), through the processor-in-the-loop harness
    (firmware_sim.pil: cross_build, run_on_target; QEMU -icount, instructions = SysTick ticks x 1.25).
    The solver is generated for cortex-m4f with the ρ the host float32 build chose."""
    import json  # noqa: PLC0415
    try:
        from firmware_sim.pil import PilError  # noqa: PLC0415
        from firmware_sim.pil.cross import check_toolchain, cross_build  # noqa: PLC0415
        from firmware_sim.pil.qemu import check_qemu  # noqa: PLC0415
        from firmware_sim.pil.runner import Samples, run_on_target  # noqa: PLC0415
    except ImportError as err:
        return {"note": f"--pil: the processor-in-the-loop harness is not available ({err}); not measured."}
    try:
        check_toolchain()
        check_qemu()
    except PilError as err:
        return {"note": f"--pil: not measured: {err}"}
    from codegen.targets import get_target  # noqa: PLC0415
    target = get_target("cortex-m4f")
    budget = PIL_PERIOD_S * target.clock_hz         # instructions in one control period at one per cycle
    out = {}
    for seq in seqs:
        folder = seq.folders.get("f32") or seq.folders["f64"]
        s = json.loads((folder / "mpc_context.json").read_text())["settings"]
        cfg = config.replace("mpc", horizon=seq.horizon).replace("solver", rho=[s["rho_input"], s["rho_state"]])
        _log(f"H={seq.horizon}: PIL, {seq.steps} solves on QEMU")
        build, size = cross_build(cfg, target.name, scratch / f"pil_h{seq.horizon}", "float")
        samples = Samples(x0=seq.x0, ref=seq.ref, reset=np.arange(seq.steps) == 0,
                          origin=[{"scenario": "bench", "first_step": 0, "steps": seq.steps}])
        run = run_on_target(build, samples)
        ins = np.asarray(run.instructions, dtype=float)
        its = np.asarray(run.record.iterations)
        err = np.abs(run.record.u - seq.prob.u_trim - exact[seq.horizon].U[:, :seq.prob.nu]).max(axis=1)
        over = np.nonzero(ins > budget)[0]
        out[str(seq.horizon)] = {
            "median": float(np.median(ins)), "p99": float(np.percentile(ins, 99)), "max": float(ins.max()),
            "max_step": int(np.argmax(ins)), "max_step_iterations": int(its[np.argmax(ins)]),
            "unconstrained_median": float(np.median(ins[its == 0])) if (its == 0).any() else None,
            "per_iteration": (float(np.median((ins[its > 0] - np.median(ins[its == 0])) / its[its > 0]))
                              if (its > 0).any() and (its == 0).any() else None),
            "steps_over_budget": [{"step": int(k), "iterations": int(its[k]), "instructions": float(ins[k])}
                                  for k in over],
            "max_error_first_command": float(err.max()),
            "flash_bytes": size.flash_bytes, "ram_bytes": size.ram_bytes, "stack_bytes": size.stack_bytes,
        }
    return {"target": target.name, "clock_hz": target.clock_hz, "budget_instructions": budget,
            "instruction_clock": "QEMU -icount shift=5, SysTick ticks x 1.25 (firmware_sim.pil)", "horizons": out}


# --------------------------------------------------------------------------- the command

def _log(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def run_bench(args: argparse.Namespace) -> int:
    if args.horizons is not None:
        horizons = _parse_list(args.horizons, "--horizons", int)
        if args.horizon is not None:
            raise ConfigError("--horizon and --horizons: give one of them")
    else:
        horizons = [args.horizon] if args.horizon is not None else [10, 20, 30]
    text = args.horizons if args.horizons is not None else str(args.horizon)
    if any(h < 1 for h in horizons):
        raise ConfigError(f"--horizons {text}: horizons must be positive")
    if any(h > MAX_HORIZON for h in horizons):
        raise ConfigError(f"--horizons {text}: at most {MAX_HORIZON} (OSQP's generated C and DAQP work on the dense "
                          "condensed QP, whose size grows with H^2)")
    solvers = SOLVER_NAMES if args.solvers is None else tuple(_parse_list(args.solvers, "--solvers", str, SOLVER_NAMES))
    if args.steps < 1:
        raise ConfigError(f"--steps {args.steps}: must be positive")
    if args.repeats < 1:
        raise ConfigError(f"--repeats {args.repeats}: must be positive")
    args_h = args.horizon
    args.horizon = None
    config = config_from_args(args)          # --ts and --robot; horizons are applied per run
    args.horizon = args_h
    for h in horizons:
        config.replace("mpc", horizon=h)     # validates every horizon before any work
    from firmware_sim.sil.scenarios import scenario  # noqa: PLC0415
    try:
        scenario(args.scenario)
    except KeyError as err:
        raise ConfigError(f"--scenario: {err.args[0]}") from None
    out_dir = Path(args.out)
    json_path = Path(args.json) if args.json else out_dir / "bench.json"
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    if shutil.which(host_compiler()) is None:
        raise ConfigError(f"the host compiler {host_compiler()} is not installed (Debian package gcc)")

    report = {"machine": machine_info(), "scenario": args.scenario, "steps": args.steps, "repeats": args.repeats,
              "ts": config.mpc.ts, "tolerance_N": TOLERANCE, "stage_weight": list(config.mpc.stage_weight),
              "command": "mpcgen bench " + " ".join(sys.argv[2:]) if sys.argv[1:2] == ["bench"] else "mpcgen bench",
              "horizons": {}}
    scratch = scratch_dir("bench")
    seqs, exacts = [], {}
    try:
        for h in horizons:
            t0 = time.perf_counter()
            _log(f"H={h}: generating and flying {args.steps} steps of '{args.scenario}'")
            seq = record_sequence(config, h, args.scenario, args.steps, scratch, "generated_f32" in solvers)
            seqs.append(seq)
            exact = exact_solutions(seq)
            exacts[h] = exact
            entry = {"active_steps": [int(k) for k in np.nonzero(exact.active)[0]],
                     "exact_reference": {"daqp_steps": exact.source.count("daqp"),
                                         "osqp_steps": exact.source.count("osqp"),
                                         "daqp_vs_osqp_max_diff_on_active_steps": exact.osqp_cross_check},
                     "generated_settings": {kind: _settings_of(folder) for kind, folder in seq.folders.items()
                                            if not kind.startswith("cap_")},
                     "solvers": {}}
            results = {}
            for name in solvers:
                _log(f"H={h}: {name}")
                if name == "generated_f64":
                    results[name] = bench_generated(seq, "f64", args.repeats, scratch)
                elif name == "generated_f32":
                    results[name] = bench_generated(seq, "f32", args.repeats, scratch)
                elif name == "osqp_codegen":
                    results[name] = bench_osqp_codegen(seq, args.repeats, scratch)
                elif name == "osqp_python":
                    results[name] = bench_osqp_python(seq, args.repeats)
                else:
                    results[name] = bench_daqp(seq, args.repeats)
            extra_generated_rounds(results, seq, args.repeats, scratch)
            for name in solvers:
                entry["solvers"][name] = summarise(results[name], exact)
            report["horizons"][str(h)] = entry
            _log(f"H={h}: done in {time.perf_counter() - t0:.0f} s: " + ", ".join(
                f"{n} {s['median_us']:.1f} us" for n, s in entry["solvers"].items()))
        report["pil"] = pil_instructions(seqs, config, exacts, scratch) if args.pil else None
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    report["machine"]["load_average_at_end"] = [round(v, 2) for v in os.getloadavg()]
    report["caveats"] = caveats(report)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out {out_dir}: cannot create: {err.strerror}") from None
    write_json(json_path, report)
    png = out_dir / PNG_NAME
    write_plot(report, png)
    try:
        json_rel = os.path.relpath(json_path, out_dir)
    except ValueError:
        json_rel = str(json_path)
    md = markdown(report, PNG_NAME, json_rel)
    (out_dir / "BENCHMARKS.md").write_text(md)
    _print_table(report)
    print(f"bench: wrote {out_dir / 'BENCHMARKS.md'}, {png} and {json_path}")
    return 0


def _print_table(report: dict) -> None:
    print(f"{'H':>3} {'solver':<15} {'median us':>10} {'p99 us':>10} {'max us':>10} {'it med/p99/max':>16} "
          f"{'max err N':>10} {'within':>7}")
    for h in sorted(report["horizons"], key=int):
        for name, s in report["horizons"][h]["solvers"].items():
            print(f"{h:>3} {name:<15} {s['median_us']:>10.2f} {s['p99_us']:>10.2f} {s['max_us']:>10.1f} "
                  f"{_fmt_it(s['iterations']):>16} {s['max_error']:>10.1e} {s['within_tol']:>7.3f}")


if __name__ == "__main__":
    sys.exit("use: mpcgen bench")
