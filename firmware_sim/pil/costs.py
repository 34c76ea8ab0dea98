"""`make target-costs`: measure the generated solver's cost on a board and write it into
codegen/targets.toml (the data the generator derives MPC_MAX_ITER from, codegen/budget.py).

For each robot (the shipped one and, from the Makefile, the test robots: one fit, so its margin
covers all of them, not the default robot's numbers) and each horizon H: generate the solver for
the board with the robot file's cap (not one from a budget, so no solve is cut short) and its
polish, cross-compile it, and run on QEMU (-icount: instruction counts) the closed-loop states of
the PIL samples in flight order, warm-started, and as many states of `mpcgen check`'s distribution
(codegen.tune.sample_instances, seeded by H) each cold; then the cap builds (the same data with
tolerances 0 and a polish check that never passes, as `mpcgen pil` measures instructions_at_cap)
at caps of CAP_BUILD_ITERATIONS on a few cold states.  The model:

    instructions = (f0 + f1 H) + (p0 + p1 H) x iterations + (q0 + q1 H) x polish passes

f and p by one least-squares fit over every iterating solve, in relative error.  q, the price of a
pass, is what a pass costs in the cap builds, where every pass re-solves and checks in full: the
flown solves' mean pass is cheaper (the free tail takes the exact factor, fixed inputs shrink the
solve), and pricing at the mean let a solve at the cap overrun (measured, M4F float32: a full pass
is 1.2x the mean at H = 10, 1.7x at 20, 1.9x at 30; the cap build at H = 30 took 1.93 M instructions
against a 1.68 M budget).  The margin the generator adds is the largest factor by which a measured
solve of at least MARGIN_WORK iterations' worth exceeds the model (one-sided: overestimating a
cheap solve costs nothing); most of it is the stopping test's dual part (two adjoint passes), formed
only on the iterations whose primal part passes, which the counts do not tell.  The solves that
take the unconstrained shortcut (0 iterations, no pass) are not in the fit.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from codegen.budget import MIN_SANE_ITERATIONS

BEGIN = "# --- solver cost on the boards: written by `make target-costs` (firmware_sim/pil/costs.py), do not edit ---"
END = "# --- end of solver cost ---"
DEFAULT_HORIZONS = (10, 20, 30)
SAMPLES_PER_HORIZON = 60
# the cap builds' caps (below, at and above one ρ-adaptation interval: 1, 2 and 2 polish attempts)
CAP_BUILD_ITERATIONS = (13, 26, 50)
CAP_BUILD_SAMPLES = 4
# the margin is the largest excess over solves of at least this many iterations' worth of work
# (polish passes at their price): twice the fewest a cap may have (codegen/budget.py)
MARGIN_WORK = 2 * MIN_SANE_ITERATIONS


def measure(config, target_name: str, horizon: int, float_type: str, samples: int, work: Path,
            say=lambda msg: None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """(instructions, iterations, polish passes, cap build?) of every solve on the board at ``horizon``,
    and (nx, nu)."""
    from codegen.render import GenerateOptions, generate  # noqa: PLC0415
    from codegen.tune import sample_instances  # noqa: PLC0415

    from firmware_sim.bench.sequence import cap_config, context_of  # noqa: PLC0415
    from firmware_sim.pil.cross import PREFIX, build_firmware  # noqa: PLC0415
    from firmware_sim.pil.runner import Samples, closed_loop_samples, run_on_target  # noqa: PLC0415
    from firmware_sim.solver import load  # noqa: PLC0415

    cfg = config.replace("mpc", horizon=horizon)
    say(f"H={horizon}: generating for {target_name} ({float_type}, the robot file's cap)")
    g = generate(cfg, work / f"h{horizon}" / "solver",
                 GenerateOptions(target=target_name, float_type=float_type, prefix=PREFIX, cap_in_time=False,
                                 polish=True))
    build = build_firmware(g.out_dir, work / f"h{horizon}" / "build")
    with load(g.out_dir) as host:      # the same C on the host flies the loop the states come from
        warm = closed_loop_samples(cfg, host.problem, host.solver, samples)
        prob = host.problem
    drawn = sample_instances(prob, samples, seed=horizon)
    cold = Samples(x0=np.array([d.x0 + prob.x_trim for d in drawn]),
                   ref=np.array([d.ref + prob.x_trim for d in drawn]),
                   reset=np.ones(len(drawn), dtype=bool), origin=[])
    both = Samples(x0=np.concatenate([warm.x0, cold.x0]), ref=np.concatenate([warm.ref, cold.ref]),
                   reset=np.concatenate([warm.reset, cold.reset]), origin=warm.origin)
    say(f"H={horizon}: {len(both)} solves on QEMU {build.machine}")
    run = run_on_target(build, both)
    ins, its, pas = [run.instructions.astype(float)], [run.record.iterations.astype(int)], [run.record.passes.astype(int)]
    # Solves that run to the cap with every polish attempt failing (`mpcgen pil`'s cap build: the
    # same data, tolerances 0, the check never passing) at a few caps: their passes are the dear
    # kind (a full re-solve and a full check each, measured up to 2x the flown solves' mean at
    # H = 30), and a solve at the cap is what the budget must bound
    settings = context_of(g.out_dir)["settings"]
    for cap in CAP_BUILD_ITERATIONS:
        gc = generate(cap_config(cfg, settings).replace("solver", max_iter=cap), work / f"h{horizon}" / f"cap{cap}",
                      GenerateOptions(target=target_name, float_type=float_type, prefix=PREFIX, cap_in_time=False,
                                      polish=True, polish_accepts=False))
        bc = build_firmware(gc.out_dir, work / f"h{horizon}" / f"cap{cap}-build")
        n = min(CAP_BUILD_SAMPLES, len(cold))
        one = Samples(x0=cold.x0[:n], ref=cold.ref[:n], reset=cold.reset[:n], origin=[])
        say(f"H={horizon}: {n} solves to a cap of {cap} iterations on QEMU {bc.machine}")
        rc = run_on_target(bc, one)
        ins.append(rc.instructions.astype(float))
        its.append(rc.record.iterations.astype(int))
        pas.append(rc.record.passes.astype(int))
    full = np.concatenate([np.zeros(len(ins[0]), dtype=bool)] + [np.ones(len(i), dtype=bool) for i in ins[1:]])
    return np.concatenate(ins), np.concatenate(its), np.concatenate(pas), full, (g.data.prob.nx, g.data.prob.nu)


def fit_costs(horizons, instructions, iterations, passes, full=None) -> dict:
    """The cost model over the solves that iterate or polish of every horizon: a joint
    least-squares fit (in relative error) for the fixed part and the iteration; a polish pass
    priced at what a full one costs (``full``: per block, a mask of the solves whose every pass is
    a full re-solve and check, the cap builds; without it, the fit's mean pass); and the margin,
    the largest factor by which a measured solve exceeds the model (the budget must bound the dear
    solves: a model that overestimates the cheap ones costs only cap)."""
    H = np.concatenate([np.full(len(i), h, dtype=float) for h, i in zip(horizons, instructions)])
    ins = np.concatenate(instructions)
    its = np.concatenate(iterations).astype(float)
    pas = np.concatenate(passes).astype(float)
    cap = np.concatenate(full) if full is not None else np.zeros(len(ins), dtype=bool)
    keep = (its > 0) | (pas > 0)
    H, ins, its, pas, cap = H[keep], ins[keep], its[keep], pas[keep], cap[keep]
    if (len(set(H)) < 2 or len(ins) < 6 or any(len(set(its[H == h])) < 2 for h in set(H))
            or any(len(set(pas[H == h])) < 2 for h in set(H))):
        raise ValueError("too few solves with distinct iteration and polish-pass counts to fit the cost")
    full_pass = cap & (pas > 0)
    if full_pass.any() and len(set(H[full_pass])) < 2:
        raise ValueError("the cap builds' solves cover fewer than two horizons: cannot price a full pass")
    pf = np.where(full_pass, pas, 0.0)              # the cap builds' passes, each a full one
    pm = pas - pf                                   # the flown solves' passes
    cols = [np.ones_like(H), H, its, its * H, pm, pm * H] + ([pf, pf * H] if full_pass.any() else [])
    design = np.column_stack(cols)
    # in relative terms (rows divided by the measured count): a 2000-iteration solve must not
    # outweigh the 20- to 60-iteration solves the cap is about
    coef, *_ = np.linalg.lstsq(design / ins[:, None], np.ones_like(ins), rcond=None)
    mean_pass = coef[4:6].copy()
    if full_pass.any():
        # a pass is priced at a full one (never below the flown solves' mean pass), and the model
        # below prices every pass so
        hs = np.array(sorted(set(H)))
        if np.all(coef[6] + coef[7] * hs >= coef[4] + coef[5] * hs):
            coef[4:6] = coef[6:8]
        coef = coef[:6]
        design = np.column_stack([np.ones_like(H), H, its, its * H, pas, pas * H])
    model = design @ coef
    over = ins / model - 1.0
    # the margin over the solves the size of one at a cap (MARGIN_WORK iterations' worth or more):
    # the smaller ones' relative error is mostly how many dual residuals (two adjoint passes each)
    # their few iterations formed, which the counts do not tell, and they end far below any cap
    size = its + pas * (coef[4] + coef[5] * H) / (coef[2] + coef[3] * H)
    big = size >= MARGIN_WORK
    return {"fixed": [float(coef[0]), float(coef[1])], "per_iteration": [float(coef[2]), float(coef[3])],
            "per_pass": [float(coef[4]), float(coef[5])], "mean_pass": [float(mean_pass[0]), float(mean_pass[1])],
            "horizons": sorted(int(h) for h in set(H)), "solves": int(len(ins)),
            "max_rel_error": float(max(0.0, over[big].max() if big.any() else over.max())),
            "rms_rel_error": float(np.sqrt(np.mean(over ** 2))),
            "iterations_range": [int(its.min()), int(its.max())]}


def _cost_tables(text: str) -> tuple[str, dict]:
    """(the file without its cost block, {(target, float): table lines})."""
    import tomllib  # noqa: PLC0415
    if BEGIN in text:
        head, rest = text.split(BEGIN, 1)
        block = rest.split(END, 1)[0]
    else:
        head, block = text, ""
    tables = {}
    for name, fields in tomllib.loads(block).items():
        for ft, c in fields.get("cost", {}).items():
            tables[(name, ft)] = c
    return head.rstrip("\n") + "\n", tables


def _table(target: str, float_type: str, c: dict) -> str:
    def num(v):
        return f"{v:.1f}"
    lines = [f"[{target}.cost.{float_type}]",
             f"nx = {c['nx']}",
             f"nu = {c['nu']}",
             f"fixed = [{num(c['fixed'][0])}, {num(c['fixed'][1])}]                # instructions: a + b H",
             f"per_iteration = [{num(c['per_iteration'][0])}, {num(c['per_iteration'][1])}]       # instructions: a + b H",
             *([f"per_pass = [{num(c['per_pass'][0])}, {num(c['per_pass'][1])}]            # instructions: a + b H, one polish pass"
                + (f" at a full pass's cost (the flown mean: [{num(c['mean_pass'][0])}, {num(c['mean_pass'][1])}])"
                   if "mean_pass" in c else "")]
               if "per_pass" in c else []),
             f"horizons = [{', '.join(map(str, c['horizons']))}]",
             f"solves = {c['solves']}",
             f"max_rel_error = {c['max_rel_error']:.4f}"]
    if "rms_rel_error" in c:
        lines[-1] += f"      # rms {c['rms_rel_error']:.4f}; iterations {c['iterations_range'][0]}..{c['iterations_range'][1]}"
    return "\n".join(lines) + "\n"


def write_costs(path: Path, measured: dict) -> None:
    """Rewrite the cost block of the targets file ``path``: ``measured`` {(target, float): fit}
    replaces those tables, the others stay.  Atomic (a temporary file renamed over it)."""
    from codegen.targets import parse_targets  # noqa: PLC0415
    head, tables = _cost_tables(path.read_text(encoding="utf-8"))
    tables.update(measured)
    body = "\n".join(_table(t, ft, tables[(t, ft)]) for t, ft in sorted(tables))
    text = f"{head}\n{BEGIN}\n{body}{END}\n"
    parse_targets(text)                          # never write a file the generator cannot read
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".targets-", suffix=".toml")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> int:
    from codegen.cli import add_robot_arguments, config_from_args  # noqa: PLC0415
    from codegen.robot import ConfigError, load_robot  # noqa: PLC0415
    from codegen.targets import get_target, targets_file  # noqa: PLC0415

    from firmware_sim.pil import PilError  # noqa: PLC0415
    from firmware_sim.sil.build import BuildError  # noqa: PLC0415

    p = argparse.ArgumentParser(prog="python -m firmware_sim.pil.costs", description=__doc__.splitlines()[0])
    add_robot_arguments(p)
    p.add_argument("--target", action="append", help="board (repeatable; default: every board with a QEMU machine)")
    p.add_argument("--horizons", default=",".join(map(str, DEFAULT_HORIZONS)), help="default 10,20,30")
    p.add_argument("--samples", type=int, default=SAMPLES_PER_HORIZON, metavar="N",
                   help=f"closed-loop states (warm) and check states (cold) per horizon, each (default {SAMPLES_PER_HORIZON})")
    p.add_argument("--also-robot", action="append", default=[], metavar="FILE",
                   help="another robot file measured into the same fit (repeatable; same nx, nu): the margin "
                        "then covers every robot measured, not one")
    p.add_argument("--file", metavar="TOML", help="the targets file to rewrite (default codegen/targets.toml)")
    args = p.parse_args(argv)

    def say(msg: str) -> None:
        print(f"target-costs: {msg}", file=sys.stderr, flush=True)

    try:
        horizons = tuple(int(h) for h in args.horizons.split(","))
        if len(horizons) < 2 or len(set(horizons)) != len(horizons) or min(horizons) < 1:
            raise ValueError
    except ValueError:
        print(f"target-costs: error: --horizons {args.horizons}: expected two or more distinct positive integers",
              file=sys.stderr)
        return 2
    path = Path(args.file) if args.file else Path(str(targets_file()))
    try:
        configs = [config_from_args(args)]
        for extra in args.also_robot:
            configs.append(load_robot(extra))
        from codegen.targets import TARGETS  # noqa: PLC0415
        names = args.target or [t.name for t in TARGETS.values() if t.qemu_machine]
        measured = {}
        with tempfile.TemporaryDirectory(prefix="mpcgen-costs-") as work:
            for name in names:
                target = get_target(name)
                ins, its, pas, full, hs, sizes = [], [], [], [], [], set()
                for r, config in enumerate(configs):
                    say(f"robot {config.source}")
                    for h in horizons:
                        i, k, n, f, size = measure(config, name, h, target.float, args.samples,
                                                Path(work) / name / f"r{r}", say)
                        ins.append(i)
                        its.append(k)
                        pas.append(n)
                        full.append(f)
                        hs.append(h)
                        sizes.add(size)
                if len(sizes) != 1:
                    raise ValueError(f"the robots measured have different sizes (nx, nu) {sorted(sizes)}: one fit cannot cover them")
                sizes = sizes.pop()
                fit = fit_costs(hs, ins, its, pas, full)
                measured[(name, target.float)] = {"nx": sizes[0], "nu": sizes[1], **fit}
                print(f"target-costs: {name} {target.float}: instructions = {fit['fixed'][0]:.0f} + "
                      f"{fit['fixed'][1]:.0f} H + ({fit['per_iteration'][0]:.0f} + {fit['per_iteration'][1]:.0f} H) "
                      f"x iterations + ({fit['per_pass'][0]:.0f} + {fit['per_pass'][1]:.0f} H) x passes "
                      f"over {fit['solves']} iterating or polishing solves of {len(configs)} robot(s) at H = {args.horizons} "
                      f"(iterations {fit['iterations_range'][0]}..{fit['iterations_range'][1]}): largest error "
                      f"{100 * fit['max_rel_error']:.2f} %, rms {100 * fit['rms_rel_error']:.2f} %")
        write_costs(path, measured)
    except (ConfigError, PilError, BuildError, ValueError) as err:
        print(f"target-costs: error: {err}", file=sys.stderr)
        return 2
    print(f"target-costs: wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
