"""Rendering: ADMM data → C files.  The only module that writes generated files.

Stages (one call, :func:`generate`): validated config → MPC problem → condensed QP →
offline choices (ρ, soft weight) → ADMM data → jinja2 rendering into a temporary folder →
atomic move into place.  A failure at any stage leaves the output folder untouched.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from dataclasses import asdict, dataclass, replace
from importlib import resources
from pathlib import Path

import jinja2
import numpy as np

from . import __version__
from .admm import AdmmData, AdmmSettings, build_admm_data
from .condense import MpcProblem, condense, problem_from_config
from .robot import ConfigError, RobotConfig
from .targets import Target, get_target
from .tune import choose_rho, choose_soft_weight

# (template, output) pairs; "mpc" in the output name is replaced by the prefix.
MANIFEST = (
    ("mpc_config.h.j2", "mpc_config.h"),
    ("mpc_data.h.j2", "mpc_data.h"),
    ("mpc_data.c.j2", "mpc_data.c"),
    ("mpc_solver.h.j2", "mpc_solver.h"),
    ("mpc_solver.c.j2", "mpc_solver.c"),
    ("mpc.mk.j2", "mpc.mk"),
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


def solver_settings(config: RobotConfig, qp, double: bool) -> tuple[AdmmSettings, tuple[str, ...]]:
    """Settings from the robot file, with ρ and the soft weight chosen offline."""
    s = config.solver
    base = AdmmSettings(rho_input=1e-2, rho_state=100.0, sigma=s.sigma, alpha=s.alpha, eps_abs=s.eps_abs,
                        eps_rel=s.eps_rel, max_iter=s.max_iter, check_interval=s.check_interval,
                        rho_levels=s.rho_levels, adapt_interval=s.adapt_interval,
                        input_limit=1e6 if not double else 1e9)
    if s.rho == "auto":
        choice = choose_rho(qp, base)
        settings = replace(base, rho_input=choice.rho_input, rho_state=choice.rho_state)
        note = choice.note
    else:
        settings = replace(base, rho_input=s.rho[0], rho_state=s.rho[1])
        note = ("set in the robot file (solver.rho).",)
    settings = replace(settings, soft_weight=choose_soft_weight(qp, settings))
    note = note + (f"soft state-bound weight {settings.soft_weight:g}: 10x the largest state multiplier on "
                   "sampled QPs (exact penalty).",)
    return settings, note


def _pack_sym(M: np.ndarray) -> np.ndarray:
    return np.concatenate([M[i, :i + 1] for i in range(M.shape[0])])


def data_arrays(data: AdmmData, P: str) -> list[dict]:
    """The const arrays of <prefix>_data.c: (name, values, size expression, row length, doc)."""
    prob = data.prob
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    lo_abs = prob.u_min + prob.u_trim
    hi_abs = prob.u_max + prob.u_trim
    spec = [
        ("A", prob.A.ravel(), f"{P}_NX * {P}_NX", nx, "discrete dynamics A (ZOH), row-major"),
        ("B", prob.B.ravel(), f"{P}_NX * {P}_NU", nu, "discrete input matrix B (ZOH), row-major"),
        ("stage2", _pack_sym(data.stage2), f"{P}_NX_PACKED", None, "2M, stage weight (packed)"),
        ("terminal2", _pack_sym(data.terminal2), f"{P}_NX_PACKED", None, "2L, terminal weight (packed)"),
        ("input2", _pack_sym(data.input2), f"{P}_NU_PACKED", None, "2N, input weight (packed)"),
        ("K_admm", np.concatenate([f.K.ravel() for f in data.admm]), f"{P}_RHO_LEVELS * {P}_H * {P}_NU * {P}_NX", nx,
         "per rho level: Riccati gains K_k of K = P + sigma I + C' diag(rho) C, k = 0..H-1"),
        ("Ginv_admm", np.concatenate([_pack_sym(G) for f in data.admm for G in f.Ginv]),
         f"{P}_RHO_LEVELS * {P}_H * {P}_NU_PACKED", None,
         "per rho level: (R' + B'S_{k+1}B)^-1 of the ADMM factor (packed), k = 0..H-1"),
        ("K_exact", data.exact.K.ravel(), f"{P}_H * {P}_NU * {P}_NX", nx,
         "Riccati gains of P alone (the exact unconstrained optimum)"),
        ("Ginv_exact", np.concatenate([_pack_sym(G) for G in data.exact.Ginv]), f"{P}_H * {P}_NU_PACKED", None,
         "(2N + B'S_{k+1}B)^-1 of the exact factor (packed)"),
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


def memory_estimate(prob: MpcProblem, double: bool, levels: int = 5) -> dict[str, int]:
    """Flash and RAM the solver will need (data + code estimate; workspace + stack)."""
    size = 8 if double else 4
    nx, nu, H = prob.nx, prob.nu, prob.horizon
    nup, nxp = nu * (nu + 1) // 2, nx * (nx + 1) // 2
    L = levels
    data = nx * nx + nx * nu + 2 * nxp + nup + (L + 1) * H * (nu * nx + nup) + (2 + L) * nx + (5 + L) * nu
    n, nxh = nu * H, nx * H
    work = 8 * n + 11 * nxh + nx
    return {"flash_bytes": data * size + CODE_BYTES_ESTIMATE,
            "ram_bytes": work * size + 3 * max(n, nxh) * size + STACK_BYTES_ESTIMATE}


def _check_fit(prob: MpcProblem, target: Target, double: bool, levels: int) -> None:
    need = memory_estimate(prob, double, levels)
    for key, have in (("flash_bytes", target.flash_bytes), ("ram_bytes", target.ram_bytes)):
        if need[key] > have:
            raise ConfigError(
                f"mpc.horizon: horizon {prob.horizon} needs about {need[key]} bytes of "
                f"{key.split('_')[0]} on {target.name}, which has {have}")


def render_context(config: RobotConfig, prob: MpcProblem, data: AdmmData, target: Target, double: bool,
                   prefix: str, rho_note: tuple[str, ...]) -> dict:
    P = prefix.upper()
    arrays = data_arrays(data, P)
    for a in arrays:
        a["rows"] = _rows(a["values"], a["row"], double)
    return dict(
        p=prefix, P=P, version=__version__, robot_file=Path(config.source).name, target=target,
        double=double, nx=prob.nx, nu=prob.nu, horizon=prob.horizon, n=prob.n,
        nu_packed=prob.nu * (prob.nu + 1) // 2, nx_packed=prob.nx * (prob.nx + 1) // 2, ts=prob.ts,
        settings=data.settings, rho_note=rho_note, arrays=arrays,
        fmt=lambda v: repr(float(v)),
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


def build(config: RobotConfig, options: GenerateOptions) -> tuple[MpcProblem, AdmmData, Target, bool, tuple[str, ...]]:
    """Everything up to rendering (pure: no files)."""
    target = get_target(options.target)
    float_type = options.float_type or target.float
    if float_type not in ("float", "double"):
        raise ConfigError(f"--float {float_type}: expected 'float' or 'double'")
    if not _PREFIX_RE.match(options.prefix):
        raise ConfigError(f"--prefix {options.prefix}: must be a lower-case C identifier (letters, digits, _)")
    double = float_type == "double"
    prob = problem_from_config(config)
    _check_fit(prob, target, double, config.solver.rho_levels)
    qp = condense(prob)
    settings, note = solver_settings(config, qp, double)
    data = build_admm_data(prob, settings)
    return prob, data, target, double, note


def generate(config: RobotConfig, out_dir: str | Path, options: GenerateOptions = GenerateOptions()) -> Generated:
    """Generate the solver into ``out_dir`` (created or replaced whole; nothing partial)."""
    out_dir = Path(out_dir)
    prob, data, target, double, note = build(config, options)
    parent = out_dir.parent if str(out_dir.parent) else Path(".")
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out {out_dir}: exists and is not a folder")
    if not parent.exists():
        try:
            parent.mkdir(parents=True)
        except OSError as err:
            raise ConfigError(f"--out {out_dir}: cannot create its parent folder: {err.strerror}") from None
    if not os.access(parent, os.W_OK) or (out_dir.exists() and not os.access(out_dir, os.W_OK)):
        raise ConfigError(f"--out {out_dir}: output folder not writable")
    ctx = render_context(config, prob, data, target, double, options.prefix, note)
    env = _environment()
    rendered = {}
    for template, output in MANIFEST:
        rendered[output.replace("mpc", options.prefix, 1)] = env.get_template(template).render(**ctx)
    data_name = f"{options.prefix}_data.c"
    context_json = {
        "generator": "mpcgen", "version": __version__, "robot": config.robot.name,
        "robot_file": Path(config.source).name, "target": target.name,
        "float": "double" if double else "float", "prefix": options.prefix,
        "nx": prob.nx, "nu": prob.nu, "horizon": prob.horizon, "ts": prob.ts,
        "settings": asdict(data.settings), "rho_note": list(note),
        "memory_estimate": memory_estimate(prob, double, data.settings.rho_levels),
        "data_sha256": hashlib.sha256(rendered[data_name].encode()).hexdigest(),
    }
    rendered[f"{options.prefix}_context.json"] = json.dumps(context_json, indent=2, sort_keys=True) + "\n"
    try:
        out_dir.mkdir(exist_ok=True)
        for name, text in rendered.items():       # each file: temp + rename, never half-written
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", dir=out_dir)
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
            os.chmod(tmp, 0o644)
            os.replace(tmp, out_dir / name)
    except OSError as err:
        raise ConfigError(f"--out {out_dir}: could not write: {err.strerror}") from None
    return Generated(out_dir=out_dir, prefix=options.prefix, data=data, target=target, double=double,
                     files=tuple(sorted(rendered)))
