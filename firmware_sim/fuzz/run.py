"""`make fuzz`: a longer libFuzzer run of the generated C API than the test suite's.

    python -m firmware_sim.fuzz.run [--seconds 600] [--out out/fuzz] [--seed 1]

Fuzzes three solvers of the shipped robot in turn (float32 and float64 at H = 3 with the
iteration cap at 50, and float32 at H = 20 with the shipped cap), each for its share of
--seconds.  The corpus of each grows across runs in OUT/<solver>/corpus; an input that breaks a
guarantee (solver_checks.h) is written to OUT/<solver>/artifacts and the run exits 1: replay it
with `OUT/<solver>/fuzz_solver FILE` and add it to firmware_sim/fuzz/regressions/.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

# (name, horizon, float type, iteration cap (None: the robot file's), share of the time)
SOLVERS = (
    ("h3-float-cap50", 3, "float", 50, 0.4),
    ("h3-double-cap50", 3, "double", 50, 0.3),
    ("h20-float", 20, "float", None, 0.3),
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firmware_sim.fuzz.run", description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=int, default=600, help="total fuzzing time (default 600)")
    parser.add_argument("--out", default="out/fuzz", help="working folder (default out/fuzz)")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    if args.seconds < len(SOLVERS):
        print(f"fuzz: error: --seconds {args.seconds}: must be at least {len(SOLVERS)}", file=sys.stderr)
        return 2

    from codegen.render import GenerateOptions, generate  # noqa: PLC0415
    from codegen.robot import ConfigError  # noqa: PLC0415
    from firmware_sim.fuzz.build import FuzzError, compile_fuzzer, fuzz_config, run_fuzzer  # noqa: PLC0415

    out = Path(args.out)
    found: list[Path] = []
    try:
        for name, horizon, float_type, cap, share in SOLVERS:
            work = out / name
            g = generate(fuzz_config(horizon=horizon, max_iter=cap), work / "solver", GenerateOptions(float_type=float_type))
            exe = compile_fuzzer(g.out_dir, work / "fuzz_solver")
            seconds = max(1, int(args.seconds * share))
            result = run_fuzzer(exe, work, runs=-1, seconds=seconds, seed=args.seed)
            print(f"fuzz {name}: {result.executions} executions in {result.seconds:.0f} s, "
                  f"{result.new_units} new inputs, {len(result.crashes)} findings", flush=True)
            if result.crashes or result.returncode != 0:
                print(result.log_tail, file=sys.stderr)
                found += result.crashes or [work / "fuzz_solver"]
    except (ConfigError, FuzzError) as err:
        print(f"fuzz: error: {err}", file=sys.stderr)
        return 2
    if found:
        print("fuzz: inputs that break a guarantee (replay: <solver>/fuzz_solver FILE; then add them to "
              "firmware_sim/fuzz/regressions/):", file=sys.stderr)
        for path in found:
            print(f"  {path}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
