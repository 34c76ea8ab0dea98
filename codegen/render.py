"""Rendering: ADMM data → C files.  The only module that writes generated files.

Stages (one call, :func:`generate`): validated config → MPC problem → condensed QP →
offline choices (ρ, soft weight) → ADMM data → jinja2 rendering into a temporary folder →
atomic move into place.  A failure at any stage leaves the output folder untouched.
"""
from __future__ import annotations

import hashlib
import json
import re
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path

import jinja2
import numpy as np

from . import __version__, progress
from .admm import AdmmData, AdmmSettings, build_admm_data
from .polish import POLISH_PASSES, POLISH_SCHUR_PASSES, polish_arrays, polish_settings
from .budget import IterationCap, iteration_cap
from .condense import MpcProblem, condense, problem_from_config
from .robot import ConfigError, RobotConfig
from .targets import Target, check_horizon, get_target
from .tune import choose_rho, choose_soft_weight, tuning_batch_size
from .estimator import BLS_REG, BLS_TOL_EPS, DELAY_SCORE_WINDOW_S, bls_tol
from .offset_step import offset_arrays, offset_document, offset_for_config, offset_note, settings_from_file
from .output import check_out_dir, write_files
from .problem_file import problem_document, problem_name

# (template, output) pairs; "mpc" in the output name is replaced by the prefix.
MANIFEST = (
    ("mpc_config.h.j2", "mpc_config.h"),
    ("mpc_data.h.j2", "mpc_data.h"),
    ("mpc_data.c.j2", "mpc_data.c"),
    ("mpc_solver.h.j2", "mpc_solver.h"),
    ("mpc_solver.c.j2", "mpc_solver.c"),
    ("mpc.mk.j2", "mpc.mk"),
    ("mpc_example.c.j2", "mpc_example.c"),   # a minimal main: the first thing an integrator builds
)

_PREFIX_RE = re.compile(r"^[a-z][a-z0-9_]{0,30}$")
CODE_BYTES_ESTIMATE = 8192          # solver code, for the fit check before compiling
STACK_BYTES_ESTIMATE = 1024


def templates_dir() -> Path:
    """templates/ ships inside the package as codegen/templates (see pyproject)."""
    packaged = resources.files("codegen") / "templates"
    if packaged.is_dir():
        return Path(str(packaged))
    return Path(__file__).resolve().parent.parent / "templates"


@dataclass(frozen=True)
class GenerateOptions:
    target: str = "host"
    float_type: str | None = None      # None: the target's default
    prefix: str = "mpc"
    budget_us: float | None = None     # run-time budget of one solve on the board; None: one period Ts
    cap_in_time: bool = True           # False: the robot file's cap (make target-costs measures with it)
    polish: bool | None = None         # None: the host polishes, a board when its measured cost prices
    #                                    the passes (codegen/budget.py); False: never
    polish_accepts: bool = True        # False: the polish runs but its check never passes (benchmark
    #                                    only: the cost of a solve that runs to the cap, polish included)
    polish_pricing: tuple[int, int, int] | None = None   # (pass_cost, reserve, work_unit) of another build: the
    #                                    float64 twin of a board's solver spends its cap as the board does


# P_INPUT_LIMIT: at most this, whatever the problem (see input_limit).
INPUT_LIMIT_CAP = {False: 1e6, True: 1e9}
OVERFLOW_HEADROOM = 1e-6     # the largest value a solve may form, as a fraction of the type's maximum


def input_limit(prob: MpcProblem, double: bool, source: str = "") -> float:
    """The largest |x0|, |ref| entry the generated solver accepts (P_INPUT_LIMIT); larger ones,
    NaN and Inf are rejected before any arithmetic, with the safe command.

    The largest number a solve forms grows with the square of the input.  With L the limit,
    G = max_k ||A^k||, E = (G + 1)(L + |x_trim|) + sum_k ||A^k B|| |u|max bounds every
    stage error x_k - r_k of a clamped input sequence, and the eq (9) cost is at most
    1/2 H nx ||W|| E^2 + 1/2 H nu ||2N|| |u|max^2 (W = 2M, 2L; infinity norms); the residual
    products of the rho rule are of the same order.  The limit keeps this bound below
    OVERFLOW_HEADROOM of the float type's largest value, and at most INPUT_LIMIT_CAP: 1e6 in
    float (its spacing there is 0.06, so larger states carry no digit on the scale of the
    bounds; and below 2^24) or 1e9 in double.  On the pruning robot (H = 20) the float bound
    allows 5.4e11, so at 1e6 the bound is 3e11 below the budget (3e17 below FLT_MAX; README,
    Reliability); measured with the limit
    lifted, a float32 solve stays finite up to |x0| = 1e15 and overflows from 1e17 on
    (tests/test_reliability.py), so the bound is conservative.  A solver that could not even
    accept states 100 times its bounds is refused."""
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    with np.errstate(over="ignore", invalid="ignore"):
        Ak, growth, input_gain = np.eye(nx), 1.0, 0.0
        for _ in range(H):
            input_gain += float(np.abs(Ak @ prob.B).sum(axis=1).max())
            Ak = prob.A @ Ak
            growth = max(growth, float(np.abs(Ak).sum(axis=1).max()))
        weight = max(float(np.abs(2.0 * prob.Q).sum(axis=1).max()), float(np.abs(2.0 * prob.QN).sum(axis=1).max()))
        u_big = float(np.max(np.maximum(np.abs(prob.u_min), np.abs(prob.u_max))))
        input_cost = 0.5 * H * nu * float(np.abs(2.0 * prob.R).sum(axis=1).max()) * u_big ** 2
        budget = OVERFLOW_HEADROOM * float(np.finfo(np.float64 if double else np.float32).max) - input_cost
        trim = float(np.abs(prob.x_trim).max())
        if weight > 0:
            safe = (np.sqrt(2.0 * budget / (H * nx * weight)) - input_gain * u_big) / (growth + 1.0) - trim
        else:
            safe = np.inf
    cap = INPUT_LIMIT_CAP[double]
    needed = 100.0 * float(np.max(np.maximum(np.abs(prob.x_min), np.abs(prob.x_max))))
    if not (np.isfinite(growth) and safe >= needed):
        kind = "double" if double else "float"
        raise ConfigError(
            f"{source}: mpc.stage_weight, mpc.terminal_weight: too large for a {kind} solver: "
            f"states 100x the bounds ({needed:g}) would overflow mid-solve (largest safe |x0|, |ref| "
            f"{max(float(safe), 0.0):.1e}); use smaller weights or a shorter horizon"
            + ("" if double else ", or --float double"))
    return float(min(cap, 10.0 ** np.floor(np.log10(safe))))


def solver_settings(config: RobotConfig, qp, double: bool, polish_allowed: bool = True) -> tuple[AdmmSettings, tuple[str, ...]]:
    """Settings from the robot file, with ρ and the soft weight chosen offline.  No polish when
    not ``polish_allowed``: a board whose measured cost does not price polish passes
    (codegen/budget.py), and the float64 twin of a solver without one."""
    s = config.solver
    base = AdmmSettings(rho_input=1e-2, rho_state=100.0, sigma=s.sigma, alpha=s.alpha,
                        eps_abs=s.eps_abs if double else s.eps_abs_float32,
                        eps_rel=s.eps_rel if double else s.eps_rel_float32, max_iter=s.max_iter, check_interval=s.check_interval,
                        rho_levels=s.rho_levels, adapt_interval=s.adapt_interval,
                        input_limit=input_limit(qp.prob, double, config.source))
    polish = polish_settings(qp.prob, double) if polish_allowed else None
    if polish is not None:      # eq (33) only decides when to try the polish; its check decides `solved`
        base = replace(base, eps_abs=s.polish_eps, eps_rel=s.polish_eps)
    soft = choose_soft_weight(qp, full_range=polish is not None)   # first: rho is tuned with the weight the solver ships
    base = replace(base, soft_weight=soft.weight, polish=polish)
    if s.rho == "auto":
        choice = choose_rho(qp, base)   # with the polish, for iterations alone (its check decides accuracy)
        settings = replace(base, rho_input=choice.rho_input, rho_state=choice.rho_state)
        note = choice.note
    else:
        settings = replace(base, rho_input=s.rho[0], rho_state=s.rho[1])
        note = ("set in the robot file (solver.rho).",)
    note = note + soft.note + (
        f"stopping test every {settings.check_interval} iteration(s) (solver.check_interval): its primal part",
        "comes with the iteration's forward pass, its dual part (two adjoint passes) is formed only when",
        "the primal part passes, at a rho step and at the cap.")
    return settings, note


def data_arrays(data: AdmmData, P: str) -> list[dict]:
    """The const arrays of <prefix>_data.c: (name, values, size expression, row length, doc)."""
    prob = data.prob
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    lo_abs = prob.u_min + prob.u_trim
    hi_abs = prob.u_max + prob.u_trim
    # Layout for speed (templates/mpc_solver.c.j2): every matrix-vector product runs over
    # contiguous rows, y += M'x (A for A'x, A_T for Ax), so no product needs a reduction; the
    # symmetric weights are stored full for the same reason.  The ladder's G^-1 (most of the
    # flash after K) is stored as its lower triangle: the same products in the same order
    # (mpc_kernels.c.j2 acc_sym_packed), 15 of 36 numbers fewer per stage and level.
    il = np.tril_indices(nu)
    spec = [
        ("A", prob.A.ravel(), f"{P}_NX * {P}_NX", nx, "discrete dynamics A (ZOH), row-major (for A'x)"),
        ("A_T", prob.A.T.ravel(), f"{P}_NX * {P}_NX", nx, "A' row-major, i.e. A by columns (for Ax)"),
        ("B", prob.B.ravel(), f"{P}_NX * {P}_NU", nu, "discrete input matrix B (ZOH), row-major (for B'x)"),
        ("B_T", prob.B.T.ravel(), f"{P}_NU * {P}_NX", nx, "B' row-major, i.e. B by columns (for Bu)"),
        ("stage2", data.stage2.ravel(), f"{P}_NX * {P}_NX", nx, "2M, stage weight (symmetric, full)"),
        ("terminal2", data.terminal2.ravel(), f"{P}_NX * {P}_NX", nx, "2L, terminal weight (symmetric, full)"),
        ("input2", data.input2.ravel(), f"{P}_NU * {P}_NU", nu, "2N, input weight (symmetric, full)"),
        ("K_admm", np.concatenate([f.K.ravel() for f in data.admm]), f"{P}_RHO_LEVELS * {P}_H * {P}_NU * {P}_NX", nx,
         "per rho level: Riccati gains K_k of K = P + sigma I + C' diag(rho) C, k = 0..H-1"),
        ("Ginv_admm", np.concatenate([f.Ginv[:, il[0], il[1]].ravel() for f in data.admm]),
         f"{P}_RHO_LEVELS * {P}_H * {P}_NU_PACKED", nu * (nu + 1) // 2,
         "per rho level: (R' + B'S_{k+1}B)^-1 of the ADMM factor (symmetric: its lower triangle by rows), k = 0..H-1"),
        ("K_exact", data.exact.K.ravel(), f"{P}_H * {P}_NU * {P}_NX", nx,
         "Riccati gains of P alone (the exact unconstrained optimum)"),
        ("Acl_exact", data.exact.Acl.ravel(), f"{P}_H * {P}_NX * {P}_NX", nx,
         "closed loop A - B K_k of the exact factor, row-major (backward pass: Acl's)"),
        ("LbT_exact", data.exact.LbT.ravel(), f"{P}_H * {P}_NX * {P}_NU", nu,
         "B G_k^-1 of the exact factor, row-major (backward pass: d_k = (B G_k^-1)'s)"),
        ("x_min", prob.x_min, f"{P}_NX", None, "state lower bounds (deviation)"),
        ("x_max", prob.x_max, f"{P}_NX", None, "state upper bounds (deviation)"),
        ("u_min", prob.u_min, f"{P}_NU", None, "input lower bounds (deviation from trim)"),
        ("u_max", prob.u_max, f"{P}_NU", None, "input upper bounds (deviation from trim)"),
        ("u_lo_abs", lo_abs, f"{P}_NU", None, "input lower bounds (absolute, N)"),
        ("u_hi_abs", hi_abs, f"{P}_NU", None, "input upper bounds (absolute, N)"),
        ("u_trim", prob.u_trim, f"{P}_NU", None, "trim input (hover), absolute"),
        ("x_trim", prob.x_trim, f"{P}_NX", None, "trim state"),
        ("rho_u", data.rho_u.ravel(), f"{P}_RHO_LEVELS * {P}_NU", nu, "ADMM rho of the input rows, per level"),
        ("rho_x", data.rho_x.ravel(), f"{P}_RHO_LEVELS * {P}_NX", nx, "ADMM rho of the state rows, per level"),
        ("rho_u_inv", data.rho_u_inv.ravel(), f"{P}_RHO_LEVELS * {P}_NU", nu, "1/rho of the input rows, per level"),
        ("rho_x_inv", data.rho_x_inv.ravel(), f"{P}_RHO_LEVELS * {P}_NX", nx, "1/rho of the state rows, per level"),
        ("soft_step", data.soft_step.ravel(), f"{P}_RHO_LEVELS * {P}_NX", nx,
         "prox step SOFT_WEIGHT/rho of the soft state rows, per level"),
        ("safe_u", data.safe_u, f"{P}_NU", None, "command returned on invalid input (absolute)"),
    ]
    return [dict(name=n, values=np.asarray(v, dtype=float), size_expr=e, row=r, doc=d) for n, v, e, r, d in spec]


def _format_number(v: float, double: bool) -> str:
    if double:
        return f"{v:.17e}"
    return f"{float(np.float32(v)):.9e}f"


def _rows(values: np.ndarray, row: int | None, double: bool) -> list[str]:
    row = row or 4
    items = [_format_number(float(v), double) for v in values]
    return [", ".join(items[i:i + row]) + "," for i in range(0, len(items), row)]


def memory_estimate(prob: MpcProblem, double: bool, levels: int = 5, offset=None, polish: bool = False,
                    cache: bool = True, cg: bool = False) -> dict[str, int]:
    """Flash and RAM the solver will need (data + code estimate; workspace + stack); ``offset``:
    with <prefix>_step (its arrays, workspace and estimator state, templates/mpc_step.c.j2);
    ``polish``: with the polish (its free tail's data and its workspace, templates/mpc_polish.c.j2;
    ``cache``: with its restart cache, the host's; ``cg``: with the host float32's multiplier
    corrections and measured S, mpc_polish.c.j2 pd and mpc_polish_check.c.j2 pc)."""
    size = 8 if double else 4
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    L = levels
    # data_arrays: A, A', 2M, 2L; B, B'; 2N; per level K_k, G_k^-1; exact K_k, Acl_k, B G_k^-1;
    # vectors: 2 state bounds + trim + 3 per level (state); 6 input vectors + 3 per level.
    data = (4 * nx * nx + 2 * nx * nu + nu * nu + L * H * (nu * nx + nu * (nu + 1) // 2) + H * (2 * nu * nx + nx * nx)
            + (3 + 3 * L) * nx + (6 + 2 * L) * nu)
    n, nxh = nu * H, nx * H
    work = 7 * n + 10 * nxh + nx + 1      # the ws struct of mpc_solver.c
    if polish:      # V_tail (codegen/polish.py polish_arrays); gains, multipliers, classes, stage work
        data += H * nx * nx
        work += n * nx + nxh + 6 * nx * nx + (n + nxh + size - 1) // size
        if cache:   # the restart cache: stored cost-to-go, classes, multipliers; input multipliers
            work += nxh * nx + 2 * nxh + n + (n + nxh + size - 1) // size
        if not double:                      # float32's multipliers' CG (mpc_polish_check.c.j2 pc): p, X's parts
            work += nxh + 3 * nx + 6
        if cg:                              # u0, l0, dl, on; -S, g0, sv, ai, m, col
            smax = min(nxh, POLISH_SCHUR_PASSES)
            work += n + 2 * nxh + 1 + smax * smax + 3 * smax + 2
    if offset is not None:
        nd, nz = offset.nd, nx + offset.nd
        nh = len(offset.delays)             # one observer per delay of the band
        data += nx * nz + 2 * nd * nx + 2 * nd * nu + nu * nu + nd + nx * nx
        work += 3 * n + nxh + nd + 1 + nh * (2 * nz + 1) + max(max(offset.delays), 1) * nu + 2
    return {"flash_bytes": data * size + CODE_BYTES_ESTIMATE,
            "ram_bytes": work * size + 3 * max(n, nxh) * size + STACK_BYTES_ESTIMATE}


GENERATOR_MEMORY_LIMIT = 4 * 2**30    # bytes the generator may need (README "Limits")


def generator_memory_estimate(prob: MpcProblem, levels: int = 5) -> int:
    """Peak bytes of numpy and OSQP memory while generating (float64 whatever the target), from the
    problem sizes alone: n = nu H, nxh = nx H, m = n + nxh.  The condensed QP is held throughout
    (Gamma nxh n, Qbar nxh^2, P n^2, C m n) and, on top of it, the largest transient of a stage:
    condensing (Rbar n^2, Gamma'Qbar n nxh), the exact OSQP reference of the rho tuning (P^-1, triu P,
    OSQP's copies and KKT factor: 2.5 (n^2 + m n), measured at H = 250 and 400) or the ladder
    inverses (levels n^2, rho C m n, C' rho C and the inverse 2 n^2); 100 m for the tuning set's
    vectors; times 1.5 for what the sum misses (measured 14.7 n^2 doubles at H = 400, the estimate
    says 21.8).  Re-measure when condense/tune change what they allocate (tests/test_generator_errors.py
    compares it with tracemalloc)."""
    n, nxh = prob.nu * prob.horizon, prob.nx * prob.horizon
    m = n + nxh
    held = nxh * n + nxh * nxh + n * n + m * n
    transient = max(n * n + n * nxh, 2 * n * n + 2.5 * (n * n + m * n), levels * n * n + m * n + 2 * n * n)
    # the batched twin of the rho tuning: per sample and stage about 33 (nx + nu) doubles of iterates,
    # bounds and the polish's factorisation (measured: 11.8 MB at H = 20, 56 MB at H = 80); 40 here
    batch = tuning_batch_size() * 40 * (prob.nx + prob.nu) * prob.horizon
    return int(8 * (1.5 * (held + transient) + 100 * m + batch))


def _check_fit(prob: MpcProblem, target: Target, double: bool, levels: int, source: str = "") -> None:
    """Refuse, before anything large is allocated, a solver the target cannot hold, a horizon over
    the target's max_horizon, or one whose generation would need over GENERATOR_MEMORY_LIMIT."""
    need = memory_estimate(prob, double, levels)
    where = f"{source}: " if source else ""
    for key, have in (("flash_bytes", target.flash_bytes), ("ram_bytes", target.ram_bytes)):
        if need[key] > have:
            memory = "flash" if key == "flash_bytes" else "RAM"
            raise ConfigError(
                f"{where}mpc.horizon: horizon {prob.horizon} too large for target {target.name}: "
                f"the {'double' if double else 'float'} solver needs about {need[key]} bytes of {memory}, "
                f"the target has {have}")
    check_horizon(target, prob.horizon, source)
    peak = generator_memory_estimate(prob, levels)
    if peak > GENERATOR_MEMORY_LIMIT:
        raise ConfigError(f"{where}mpc.horizon: horizon {prob.horizon} too large to generate: the generator would "
                          f"need about {peak / 2**30:.1f} GiB of memory, the limit is "
                          f"{GENERATOR_MEMORY_LIMIT / 2**30:g} GiB; use a shorter horizon")


def nonzero_pattern(M: np.ndarray) -> list[list[tuple[int, bool]]]:
    """Per column j of M: the rows m with M[m, j] != 0, each with whether the entry is exactly 1
    (the polish's products are unrolled over these at render time, templates/mpc_polish.c.j2)."""
    M = np.asarray(M, dtype=float)
    return [[(int(m), bool(M[m, j] == 1.0)) for m in np.flatnonzero(M[:, j])] for j in range(M.shape[1])]


def model_pattern(prob: MpcProblem, data: AdmmData) -> dict:
    """The nonzero patterns of A, A', B, B' and 2N, by column (the data arrays of the same names)."""
    return dict(A_col=nonzero_pattern(prob.A), AT_col=nonzero_pattern(prob.A.T), B_col=nonzero_pattern(prob.B),
                BT_col=nonzero_pattern(prob.B.T), R_col=nonzero_pattern(data.input2))


def render_context(source_name: str, prob: MpcProblem, data: AdmmData, target: Target, double: bool,
                   prefix: str, rho_note: tuple[str, ...], cap_note: tuple[str, ...] = (), offset=None,
                   offset_note: tuple[str, ...] = ()) -> dict:
    P = prefix.upper()
    arrays = data_arrays(data, P) + polish_arrays(data, P) + ([] if offset is None else offset_arrays(offset, P))
    est = offset is not None     # <prefix>_step: the QP in v = u - u_target, per-stage input bounds
    for a in arrays:
        a["rows"] = _rows(a["values"], a["row"], double)
    return dict(
        p=prefix, P=P, version=__version__, robot_file=source_name, target=target,
        double=double, nx=prob.nx, nu=prob.nu, horizon=prob.horizon, n=prob.n,
        nu_packed=prob.nu * (prob.nu + 1) // 2, nx_packed=prob.nx * (prob.nx + 1) // 2, ts=prob.ts,
        settings=data.settings, rho_note=rho_note, cap_note=cap_note, arrays=arrays,
        fmt=lambda v: repr(float(v)), est=est, offset=offset, offset_note=offset_note,
        delay_window_s=DELAY_SCORE_WINDOW_S, bls_reg=BLS_REG, bls_tol=bls_tol(double), bls_tol_eps=BLS_TOL_EPS,
        u_lo=f"({prefix}_u_min[i] - ws.ut[k * NU + i])" if est else f"{prefix}_u_min[i]",
        u_hi=f"({prefix}_u_max[i] - ws.ut[k * NU + i])" if est else f"{prefix}_u_max[i]",
        u_shift=" + ws.ut[k * NU + i]" if est else "",
        pol=data.settings.polish is not None,
        # the polish's restart cache (a re-solve from the highest changed stage, same bits) costs
        # H nx (nx + 1) reals of RAM: the host keeps it, a board (clock_hz) does without it, and
        # its input multipliers then share ws.d, which no pass reads after its forward pass
        pcache=not target.clock_hz, pyu="ws.pyu" if not target.clock_hz else "ws.d",
        sp=model_pattern(prob, data), polish_base_passes=POLISH_PASSES,
    )


def _environment() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir())),
                              undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                              keep_trailing_newline=True, autoescape=False)


@dataclass(frozen=True)
class Generated:
    out_dir: Path
    prefix: str
    data: AdmmData
    target: Target
    double: bool
    files: tuple[str, ...]


def build(config: RobotConfig, options: GenerateOptions):
    """Everything up to rendering (pure: no files): (problem, ADMM data, target, double, rho note,
    iteration cap note)."""
    target = get_target(options.target)
    float_type = options.float_type or target.float
    if float_type not in ("float", "double"):
        raise ConfigError(f"--float {float_type}: expected 'float' or 'double'")
    if not _PREFIX_RE.match(options.prefix):
        raise ConfigError(f"--prefix {options.prefix}: must be a lower-case C identifier (letters, digits, _)")
    double = float_type == "double"
    prob = problem_from_config(config)          # small: the model and weights, O(H) nothing
    _check_fit(prob, target, double, config.solver.rho_levels, config.source)
    cap = (iteration_cap(target, float_type, prob.nx, prob.nu, prob.horizon, prob.ts, config.solver.max_iter,
                         options.budget_us, config.source, polish=options.polish is not False) if options.cap_in_time else
           IterationCap(config.solver.max_iter, ("from the robot file (solver.max_iter): generated to measure the "
                                                 "solver's cost (make target-costs), not from a budget.",)))
    with progress.stage("condense"):
        qp = condense(prob)
    with progress.stage("tune (rho, soft weight)"):
        # the host polishes; a board when its cost table prices the passes (codegen/budget.py)
        allowed = (not target.clock_hz or cap.polish) if options.polish is None else options.polish
        settings, note = solver_settings(config, qp, double, polish_allowed=allowed)
    pricing = options.polish_pricing or (cap.pass_cost, cap.reserve, cap.work_unit)
    if settings.polish is not None and pricing[0]:
        settings = replace(settings, polish=replace(settings.polish, pass_cost=pricing[0], reserve=pricing[1],
                                                    work_unit=pricing[2]))
    if settings.polish is not None and target.clock_hz:
        # a board's passes are priced, and the multipliers' CG (float32) spends them on probe solves
        # its time cap cannot afford (measured, M4F float32: with it, H = 20 left take-off at the cap
        # 3e-2 N off and H = 10 17 sawing steps, up to 80 N; without it none and 5): boards go without
        settings = replace(settings, polish=replace(settings.polish, cg=False))
    if settings.polish is not None and settings.polish.cg:
        # the host's float32 measures S on up to POLISH_SCHUR_PASSES active rows (codegen/polish.py):
        # its probes get passes of their own, after the tuning (which counts iterations, not passes)
        settings = replace(settings, polish=replace(settings.polish, passes=POLISH_PASSES + POLISH_SCHUR_PASSES))
    if settings.polish is not None and not options.polish_accepts:
        settings = replace(settings, polish=replace(settings.polish, tol_u=-1.0, tol_x=-1.0, tol_y=-1.0,
                                                          tol_xr=-1.0))
    with progress.stage("factorise"):
        data = build_admm_data(prob, replace(settings, max_iter=cap.max_iter))
    return prob, data, target, double, note, cap.note


def generate(config: RobotConfig, out_dir: str | Path, options: GenerateOptions = GenerateOptions()) -> Generated:
    """Generate the solver for a robot file into ``out_dir`` (nothing partial on failure)."""
    check_out_dir(out_dir)         # fail before the offline work, not after it
    prob, data, target, double, note, cap_note = build(config, options)
    with progress.stage("estimator gains"):
        offset = offset_for_config(config, prob)
    return write_solver(out_dir, data, target, double, options.prefix, note,
                        robot_name=config.robot.name, source_name=Path(config.source).name, config=config,
                        cap_note=cap_note, offset=offset)


def write_solver(out_dir: str | Path, data: AdmmData, target: Target, double: bool, prefix: str,
                 note: tuple[str, ...], robot_name: str, source_name: str,
                 config: RobotConfig | None = None, cap_note: tuple[str, ...] = (), offset=None) -> Generated:
    """Render the ADMM data of any problem (any nx, nu, horizon) and write the files, with the
    problem file that describes them (``config``: the robot file they came from, if any)."""
    out_dir = Path(out_dir)
    prob = data.prob
    if not _PREFIX_RE.match(prefix):
        raise ConfigError(f"--prefix {prefix}: must be a lower-case C identifier (letters, digits, _)")
    check_out_dir(out_dir)
    env = _environment()
    rendered = {}
    with progress.stage("render", total=len(MANIFEST)):
        est_note, est_doc = (), None
        if offset is not None:
            est_settings = settings_from_file(config.estimator)
            est_note, est_doc = offset_note(offset, est_settings), offset_document(offset, est_settings)
        ctx = render_context(source_name, prob, data, target, double, prefix, note, cap_note, offset, est_note)
        for template, output in MANIFEST:
            rendered[output.replace("mpc", prefix, 1)] = env.get_template(template).render(**ctx)
            progress.tick()
    data_name = f"{prefix}_data.c"
    context_json = {
        "generator": "mpcgen", "version": __version__, "robot": robot_name,
        "robot_file": source_name, "target": target.name,
        "float": "double" if double else "float", "prefix": prefix,
        "nx": prob.nx, "nu": prob.nu, "horizon": prob.horizon, "ts": prob.ts,
        "settings": asdict(data.settings), "rho_note": list(note), "max_iter_note": list(cap_note),
        "memory_estimate": memory_estimate(prob, double, data.settings.rho_levels, offset,
                                           polish=data.settings.polish is not None, cache=not target.clock_hz,
                                           cg=data.settings.polish is not None and data.settings.polish.cg),
        "data_sha256": hashlib.sha256(rendered[data_name].encode()).hexdigest(),
    }
    if offset is not None:       # <prefix>_step exists (absent key: the plain solver, as before)
        context_json["estimator"] = {"nd": offset.nd, "delay_steps": offset.delay, "feedforward": offset.feedforward,
                                     "delay_band_steps": [offset.delays[0], offset.delays[-1]],
                                     "Ed": offset.Ed.tolist()}
    rendered[f"{prefix}_context.json"] = json.dumps(context_json, indent=2, sort_keys=True) + "\n"
    rendered[problem_name(prefix)] = problem_document(
        prob=prob, settings=data.settings, rho_note=note, config=config, generator="mpcgen", version=__version__,
        prefix=prefix, target=target.name, float_type=context_json["float"], robot_file=source_name,
        files=rendered, data_file=data_name, offset_free=est_doc)
    write_files(out_dir, rendered)
    return Generated(out_dir=out_dir, prefix=prefix, data=data, target=target, double=double,
                     files=tuple(sorted(rendered)))
