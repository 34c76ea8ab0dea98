"""Compile a generated solver folder with cffi (API mode) and wrap it for numpy.

The extension is built in a per-user cache folder outside the source tree, keyed by the
hash of the generated sources and the compiler flags, so a folder is compiled once and
reused by every process (each process gets its own static workspace).
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import os

import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SIL_CFLAGS = ("-std=c99", "-O2")  # the warning-free strict build is tested separately (tests/test_c_build.py)
STATUS_NAMES = {0: "solved", 1: "max_iter", 2: "invalid_input", 3: "numerical_error"}


class BuildError(RuntimeError):
    pass


def cache_root() -> Path:
    root = os.environ.get("MPCGEN_BUILD_DIR") or os.path.join(tempfile.gettempdir(), f"mpcgen-build-{os.getuid()}")
    return Path(root)


def _context(folder: Path) -> dict:
    files = sorted(folder.glob("*_context.json"))
    if len(files) != 1:
        raise BuildError(f"{folder}: expected one generated solver (one *_context.json), found {len(files)}")
    return json.loads(files[0].read_text())


def _cdef(prefix: str, double: bool, estimator: bool = False, latency_band: bool = False,
          passes: bool = True) -> str:
    """The C declarations cffi binds; ``latency_band``: the folder's <prefix>_step identifies its
    latency (<prefix>_delay_estimate; folders generated before it have no such symbol); ``passes``:
    its info struct counts the polish passes (folders generated before it do not)."""
    f = "double" if double else "float"
    p = prefix
    passes_field = "\n    int polish_passes;" if passes else ""
    step = f"""
int {p}_step(const {p}_float *y, const {p}_float *ref, {p}_float *u, {p}_info *info);
int {p}_step_trace(const {p}_float *y, const {p}_float *ref, {p}_float *u, {p}_info *info,
                   {p}_float *cost_trace, int cost_trace_len);
void {p}_estimator_reset(void);
void {p}_disturbance({p}_float *d);
void {p}_last_qp({p}_float *x0, {p}_float *u_target, {p}_float *d);
""" if estimator else ""
    if estimator and latency_band:
        step += f"int {p}_delay_estimate(void);\n"
    return f"""
typedef {f} {p}_float;
typedef struct {{
    int status; int iterations; {p}_float prim_res; {p}_float dual_res; {p}_float objective;{passes_field}
}} {p}_info;
int {p}_solve(const {p}_float *x0, const {p}_float *ref, {p}_float *u, {p}_info *info);
int {p}_solve_trace(const {p}_float *x0, const {p}_float *ref, {p}_float *u, {p}_info *info,
                    {p}_float *cost_trace, int cost_trace_len);
const {p}_float *{p}_input_sequence(void);
void {p}_reset(void);
""" + step


def compile_solver(folder: str | Path, extra_cflags: tuple[str, ...] = ()):
    """Build (or reuse) the cffi extension of a generated folder and import it."""
    import cffi  # noqa: PLC0415

    folder = Path(folder).resolve()
    ctx = _context(folder)
    prefix, double = ctx["prefix"], ctx["float"] == "double"
    sources = [folder / f"{prefix}_solver.c", folder / f"{prefix}_data.c"]
    digest = hashlib.sha256()
    for path in sources + [folder / f"{prefix}_solver.h", folder / f"{prefix}_data.h", folder / f"{prefix}_config.h"]:
        digest.update(path.read_bytes())
    flags = SIL_CFLAGS + tuple(extra_cflags)
    digest.update(" ".join(flags).encode())
    cdef = _cdef(prefix, double, "estimator" in ctx, "delay_band_steps" in ctx.get("estimator", {}),
                 "polish_passes" in (folder / f"{prefix}_solver.h").read_text())
    digest.update(cdef.encode())
    digest.update(sys.version.encode())
    key = digest.hexdigest()[:16]
    modname = f"_mpcsil_{prefix}_{key}"
    build_dir = cache_root() / key
    build_dir.mkdir(parents=True, exist_ok=True)
    found = sorted(build_dir.glob(f"{modname}*.so"))
    if not found:
        ffi = cffi.FFI()
        ffi.cdef(cdef)
        ffi.set_source(modname, f'#include "{prefix}_solver.h"\n',
                       sources=[str(s) for s in sources], include_dirs=[str(folder)],
                       extra_compile_args=list(flags))
        with tempfile.TemporaryDirectory(dir=build_dir) as tmp:
            try:
                so = ffi.compile(tmpdir=tmp, verbose=False)
            except Exception as err:  # cffi raises distutils/setuptools errors
                raise BuildError(f"{folder}: C compilation failed: {err}") from None
            final = build_dir / Path(so).name
            os.replace(so, final)
        found = [final]
    if modname in sys.modules:
        return sys.modules[modname], ctx
    spec = importlib.util.spec_from_file_location(modname, found[0])
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[modname] = module
    return module, ctx


@dataclass
class SolveInfo:
    status: int
    iterations: int
    prim_res: float
    dual_res: float
    objective: float
    polish_passes: int = 0      # checked exact solves run (the polish)

    @property
    def status_name(self) -> str:
        return STATUS_NAMES.get(self.status, f"status_{self.status}")


class CompiledSolver:
    """The generated C solver as a Python object taking and returning numpy arrays."""

    def __init__(self, folder: str | Path, extra_cflags: tuple[str, ...] = ()):
        self.module, self.context = compile_solver(folder, extra_cflags)
        self.ffi, self.lib = self.module.ffi, self.module.lib
        c = self.context
        self.prefix = c["prefix"]
        self.nx, self.nu, self.horizon = c["nx"], c["nu"], c["horizon"]
        self.double = c["float"] == "double"
        self.dtype = np.float64 if self.double else np.float32
        self.max_iter = c["settings"]["max_iter"]
        p = self.prefix
        self._solve = getattr(self.lib, f"{p}_solve")
        self._solve_trace = getattr(self.lib, f"{p}_solve_trace")
        self._sequence = getattr(self.lib, f"{p}_input_sequence")
        self._reset = getattr(self.lib, f"{p}_reset")
        self._ctype = f"{p}_float"
        self._info = self.ffi.new(f"{p}_info *")
        self._u = np.zeros(self.nu, dtype=self.dtype)
        self._trace = np.zeros(self.max_iter, dtype=self.dtype)    # <PREFIX>_COST_TRACE_LEN entries
        est = c.get("estimator")
        self.has_step = est is not None     # <prefix>_step: offset-free, delay-aware (issue 11)
        self.nd = est["nd"] if est else 0
        self.delay_steps = est["delay_steps"] if est else 0
        self.has_latency_band = bool(est) and "delay_band_steps" in est
        self.Ed = np.asarray(est["Ed"], dtype=float) if est else None   # disturbance torque -> state (ZOH)

    def _ptr(self, a: np.ndarray):
        return self.ffi.cast(f"{self._ctype} *", self.ffi.from_buffer(a))

    def reset(self) -> None:
        self._reset()

    def solve(self, x0, ref, trace: bool = False):
        """(u, info[, cost_trace]) for the absolute state x0 (nx) and reference (H×nx)."""
        x0 = np.ascontiguousarray(x0, dtype=self.dtype).reshape(self.nx)
        ref = np.ascontiguousarray(ref, dtype=self.dtype).reshape(self.horizon * self.nx)
        if trace:
            self._solve_trace(self._ptr(x0), self._ptr(ref), self._ptr(self._u), self._info, self._ptr(self._trace),
                              len(self._trace))
        else:
            self._solve(self._ptr(x0), self._ptr(ref), self._ptr(self._u), self._info)
        i = self._info
        info = SolveInfo(i.status, i.iterations, float(i.prim_res), float(i.dual_res), float(i.objective), getattr(i, "polish_passes", 0))
        if trace:
            return self._u.astype(float), info, self._trace[:info.iterations].astype(float)
        return self._u.astype(float), info

    def input_sequence(self) -> np.ndarray:
        buf = self.ffi.buffer(self._sequence(), self.horizon * self.nu * np.dtype(self.dtype).itemsize)
        return np.frombuffer(buf, dtype=self.dtype).reshape(self.horizon, self.nu).astype(float)

    # -- <prefix>_step (folders generated with [estimator] enabled) -----------------------------
    def _lib_step(self, name: str):
        if not self.has_step:
            raise BuildError(f"{self.prefix}: generated without [estimator]: no {self.prefix}_{name}")
        return getattr(self.lib, f"{self.prefix}_{name}")

    def step(self, y, ref, trace: bool = False):
        """(u, info[, cost_trace]) of ``<prefix>_step`` for the measurement y (nx, absolute) and the
        reference (H×nx), as :meth:`solve`."""
        y = np.ascontiguousarray(y, dtype=self.dtype).reshape(self.nx)
        ref = np.ascontiguousarray(ref, dtype=self.dtype).reshape(self.horizon * self.nx)
        if trace:
            self._lib_step("step_trace")(self._ptr(y), self._ptr(ref), self._ptr(self._u), self._info,
                                         self._ptr(self._trace), len(self._trace))
        else:
            self._lib_step("step")(self._ptr(y), self._ptr(ref), self._ptr(self._u), self._info)
        i = self._info
        info = SolveInfo(i.status, i.iterations, float(i.prim_res), float(i.dual_res), float(i.objective), getattr(i, "polish_passes", 0))
        if trace:
            return self._u.astype(float), info, self._trace[:info.iterations].astype(float)
        return self._u.astype(float), info

    def estimator_reset(self) -> None:
        self._lib_step("estimator_reset")()

    def disturbance(self) -> np.ndarray:
        d = np.zeros(self.nd, dtype=self.dtype)
        self._lib_step("disturbance")(self._ptr(d))
        return d.astype(float)

    def delay_estimate(self) -> int:
        """The measurement delay <prefix>_step flies now (identified within its band), steps; a
        folder generated before the band flies its nominal delay."""
        if self.has_step and not self.has_latency_band:
            return int(self.delay_steps)
        return int(self._lib_step("delay_estimate")())

    def last_qp(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x0, u_target (H×nu), d) of the QP the last solve solved, deviations from the trim."""
        x0 = np.zeros(self.nx, dtype=self.dtype)
        ut = np.zeros(self.horizon * self.nu, dtype=self.dtype)
        d = np.zeros(self.nd, dtype=self.dtype)
        self._lib_step("last_qp")(self._ptr(x0), self._ptr(ut), self._ptr(d))
        return x0.astype(float), ut.reshape(self.horizon, self.nu).astype(float), d.astype(float)
