"""The C timing harness: bench_main.c linked with one adapter (adapter_generated.c or
adapter_osqp.c) and a solver, compiled with the host's flags, run over a sequence file.

bench_main.c replays the sequence PASSES times after one untimed warm-up pass and times only
the solve call with CLOCK_MONOTONIC; every pass must reproduce the first bit for bit."""
from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .spec import BenchError

BENCH_SOURCES = Path(__file__).resolve().parent
HOST_CFLAGS = ("-O2",)    # codegen/targets.toml, target host
STRICT_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")
MAGIC = 0x4250434D        # "MPCB"
# The names adapter_generated.c uses, spelled for the default prefix "mpc".
PREFIXED_NAMES = ("mpc_float", "mpc_info", "mpc_solve", "mpc_reset", "mpc_input_sequence",
                  "MPC_NX", "MPC_NXH", "MPC_NU", "MPC_N", "MPC_FLOAT_IS_DOUBLE")


def run_tool(cmd: list[str], what: str, cwd: Path | None = None) -> str:
    """Run a compiler or harness; a failure becomes one BenchError line."""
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


def _names_header(prefix: str, path: Path) -> Path:
    """bench_solver_names.h: includes ``<prefix>_solver.h`` and maps the adapter's mpc_ names onto
    the folder's prefix, so a folder generated with --prefix benchmarks unchanged."""
    lines = ["/* written by firmware_sim/bench/harness.py */", f'#include "{prefix}_solver.h"']
    if prefix != "mpc":
        for name in PREFIXED_NAMES:
            mapped = (prefix.upper() if name.isupper() else prefix) + name[3:]
            lines.append(f"#define {name} {mapped}")
    path.write_text("\n".join(lines) + "\n")
    return path


def compile_generated_harness(folder: Path, exe: Path, prefix: str = "mpc") -> Path:
    """bench_main.c + adapter_generated.c + the generated solver, strict C99 at -O2."""
    cc = host_compiler()
    folder = Path(folder)
    names = _names_header(prefix, _names_dir(exe) / "bench_solver_names.h")
    objs = []
    for src, inc in ((BENCH_SOURCES / "bench_main.c", BENCH_SOURCES),
                     (BENCH_SOURCES / "adapter_generated.c", folder),
                     (folder / f"{prefix}_solver.c", folder), (folder / f"{prefix}_data.c", folder)):
        obj = exe.parent / f"{exe.name}.{src.stem}.o"
        run_tool([cc, *STRICT_CFLAGS, *HOST_CFLAGS, "-I", str(BENCH_SOURCES), "-I", str(names.parent),
                  "-I", str(inc), "-c", str(src), "-o", str(obj)], f"compiling {src.name}")
        objs.append(obj)
    run_tool([cc, *HOST_CFLAGS, "-o", str(exe), *map(str, objs)], "linking the benchmark")
    return exe


def _names_dir(exe: Path) -> Path:
    d = exe.parent / f"{exe.name}.include"
    d.mkdir(parents=True, exist_ok=True)
    return d


def compile_osqp_harness(folder: Path, n: int, m: int, exe: Path) -> Path:
    """OSQP's generated sources (its own flags: -O2) + bench_main.c + adapter_osqp.c."""
    cc = host_compiler()
    inc = ["-I", str(folder / "inc" / "public"), "-I", str(folder / "inc" / "private"), "-I", str(folder),
           "-I", str(BENCH_SOURCES)]
    objs = []
    sources = sorted((folder / "src").glob("*.c")) + [folder / "bench_workspace.c"]
    for src in sources:
        obj = exe.parent / f"{exe.name}.{src.stem}.o"
        run_tool([cc, *HOST_CFLAGS, *inc, "-c", str(src), "-o", str(obj)], f"compiling OSQP's {src.name}")
        objs.append(obj)
    defines = [f"-DBENCH_QP_N={n}", f"-DBENCH_QP_M={m}"]
    for src in (BENCH_SOURCES / "bench_main.c", BENCH_SOURCES / "adapter_osqp.c"):
        obj = exe.parent / f"{exe.name}.{src.stem}.o"
        run_tool([cc, *STRICT_CFLAGS, *HOST_CFLAGS, *defines, *inc, "-c", str(src), "-o", str(obj)],
                 f"compiling {src.name}")
        objs.append(obj)
    run_tool([cc, *HOST_CFLAGS, "-o", str(exe), *map(str, objs), "-lm"], "linking the OSQP benchmark")
    return exe


def section_sizes(obj: Path) -> dict[str, int]:
    """Bytes per section group of an object: flash-like (text, rodata) and RAM (data, bss)."""
    out = run_tool(["size", "-A", str(obj)], f"size {obj.name}")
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
    header = np.array([MAGIC, rows.shape[0], rows.shape[1]], dtype="<i4")
    with open(path, "wb") as fh:
        fh.write(header.tobytes())
        fh.write(rows.tobytes())


def run_harness(exe: Path, inputs: np.ndarray, passes: int, work: Path, cold: bool = False) -> HarnessRun:
    inp, outp = work / f"{exe.name}.in", work / f"{exe.name}.out"
    write_inputs(inp, inputs)
    run_tool([str(exe), str(inp), str(outp), str(passes)] + (["cold"] if cold else []), f"benchmark {exe.name}")
    raw = outp.read_bytes()
    magic, steps, out_len, npass = np.frombuffer(raw[:16], dtype="<i4")
    if magic != MAGIC or steps != inputs.shape[0] or npass != passes:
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
