"""Build and run the C stress driver and the libFuzzer harness against a generated solver.

The generated folder must use the prefix ``mpc`` (the default).  Used by
tests/test_sanitizers.py (bounded runs) and by ``make fuzz`` (:mod:`firmware_sim.fuzz.run`).
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

FUZZ_DIR = Path(__file__).resolve().parent
CORPUS_DIR = FUZZ_DIR / "corpus"            # seeds: one file per kind of input (README.md here)
REGRESSIONS_DIR = FUZZ_DIR / "regressions"  # inputs that found problems; replayed by the tests

WARNINGS = ("-std=c99", "-Wall", "-Wextra", "-Werror")
# gcc: every UBSan check that applies to C, plus the floating-point ones UBSan leaves out by
# default; the first report aborts.
GCC_SANITIZE = ("-fsanitize=address,undefined,float-divide-by-zero,float-cast-overflow",
                "-fno-sanitize-recover=all", "-fno-omit-frame-pointer")
# clang for libFuzzer: the same, less two UBSan checks that cost 10x in executions per second
# (measured: 20000 runs in 31 s with them, 3 s without) and cannot fire here: every access is to a
# naturally aligned array of the element type (alignment), and ASan already catches a pointer
# leaving its array (pointer-overflow).  The gcc stress run keeps both.
CLANG_FUZZ = ("-fsanitize=fuzzer,address,undefined,float-divide-by-zero", "-fno-sanitize=alignment,pointer-overflow",
              "-fno-sanitize-recover=all", "-fno-omit-frame-pointer")


class FuzzError(RuntimeError):
    """A tool is missing or a build failed (one line)."""


def _tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise FuzzError(f"{name} not found: install it (Debian: see .ci/run)")
    return path


def _compile(cc: str, folder: Path, source: str, exe: Path, flags: tuple[str, ...]) -> Path:
    folder = Path(folder).resolve()
    if not (folder / "mpc_solver.c").is_file():
        raise FuzzError(f"{folder}: no mpc_solver.c (generate with the default prefix mpc)")
    exe = Path(exe)
    exe.parent.mkdir(parents=True, exist_ok=True)
    cmd = [_tool(cc), *WARNINGS, *flags, f"-I{FUZZ_DIR}", f"-I{folder}", str(FUZZ_DIR / source),
           str(folder / "mpc_solver.c"), str(folder / "mpc_data.c"), "-o", str(exe)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise FuzzError(f"{cc} failed on {source}: {done.stderr.strip()}")
    return exe


def compile_stress(folder: str | Path, exe: str | Path, sanitize: bool = True) -> Path:
    """stress_driver.c + the generated solver; gcc -O2 -g, with ASan + UBSan when ``sanitize``
    (without, for valgrind)."""
    flags = ("-O2", "-g") + (GCC_SANITIZE if sanitize else ())
    return _compile("gcc", Path(folder), "stress_driver.c", Path(exe), flags)


def compile_replay(folder: str | Path, exe: str | Path) -> Path:
    """fuzz_solver.c with its own main (no libFuzzer): replays input files under gcc ASan + UBSan."""
    return _compile("gcc", Path(folder), "fuzz_solver.c", Path(exe), ("-O2", "-g", "-DFUZZ_REPLAY_MAIN") + GCC_SANITIZE)


def compile_fuzzer(folder: str | Path, exe: str | Path) -> Path:
    """The libFuzzer harness: clang -fsanitize=fuzzer,address,undefined."""
    return _compile("clang", Path(folder), "fuzz_solver.c", Path(exe), ("-O2", "-g") + CLANG_FUZZ)


def run_stress(exe: str | Path, count: int, seed: int, valgrind: bool = False, timeout: float = 600) -> dict:
    """Run the stress driver; its JSON counts, or FuzzError with the broken guarantee."""
    cmd = [str(exe), str(count), str(seed)]
    if valgrind:
        cmd = [_tool("valgrind"), "-q", "--error-exitcode=1", "--leak-check=full",
               "--errors-for-leak-kinds=definite", *cmd]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0 or done.stderr.strip():
        raise FuzzError(f"{' '.join(cmd)}: exit {done.returncode}: {done.stderr.strip()[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run_replay(exe: str | Path, files: list[Path], timeout: float = 600) -> dict:
    done = subprocess.run([str(exe), *map(str, files)], capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0 or done.stderr.strip():
        raise FuzzError(f"replay: exit {done.returncode}: {done.stderr.strip()[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


@dataclass
class FuzzResult:
    executions: int          # libFuzzer's stat::number_of_executed_units
    seconds: float           # wall time of the run
    new_units: int           # inputs added to the working corpus
    crashes: list[Path]      # artifacts (crash-*, leak-*, timeout-*, oom-*) written by the run
    returncode: int
    log_tail: str


def run_fuzzer(exe: str | Path, work_dir: str | Path, *, runs: int, seconds: int, seed: int = 1,
               seeds: tuple[Path, ...] = (CORPUS_DIR, REGRESSIONS_DIR)) -> FuzzResult:
    """A bounded libFuzzer run: stops after ``runs`` executions or ``seconds``, whichever first.
    New inputs go to work_dir/corpus, artifacts to work_dir/artifacts."""
    import time  # noqa: PLC0415

    work = Path(work_dir)
    corpus, artifacts = work / "corpus", work / "artifacts"
    corpus.mkdir(parents=True, exist_ok=True)
    artifacts.mkdir(parents=True, exist_ok=True)
    cmd = [str(exe), f"-runs={runs}", f"-max_total_time={seconds}", f"-seed={seed}", "-print_final_stats=1",
           "-timeout=20", "-rss_limit_mb=1024", "-max_len=4096", f"-artifact_prefix={artifacts}/",
           str(corpus), *(str(s) for s in seeds if Path(s).is_dir() and any(Path(s).iterdir()))]
    start = time.monotonic()
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 120)
    elapsed = time.monotonic() - start
    log = done.stderr
    found = re.search(r"stat::number_of_executed_units:\s*(\d+)", log)
    added = re.search(r"stat::new_units_added:\s*(\d+)", log)
    return FuzzResult(executions=int(found.group(1)) if found else 0, seconds=elapsed,
                      new_units=int(added.group(1)) if added else 0,
                      crashes=sorted(p for p in artifacts.iterdir() if p.is_file()),
                      returncode=done.returncode, log_tail="\n".join(log.strip().splitlines()[-30:]))


def fuzz_config(horizon: int = 3, max_iter: int | None = 50, robot: str | Path | None = None):
    """The robot file with a small horizon and (for fuzzing) a low iteration cap: the cap only
    bounds the loop, and a low one makes each execution ~40x cheaper, so the fuzzer explores more
    inputs; the shipped cap is exercised by the stress driver."""
    from codegen.robot import load_robot  # noqa: PLC0415
    config = load_robot(robot).replace("mpc", horizon=horizon)
    return config if max_iter is None else config.replace("solver", max_iter=max_iter)
