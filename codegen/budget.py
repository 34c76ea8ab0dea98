"""The iteration cap in time: MPC_MAX_ITER for a board from a run-time budget (issue 14).

A board in codegen/targets.toml carries its clock and the generated solver's measured cost on it
(SolverCost: instructions ~ fixed(H) + per_iteration(H) x iterations + per_pass(H) x polish passes,
fitted from PIL runs of three robots by `make target-costs`; per_pass is a full pass's cost, what a
pass of a solve at the cap costs, not the flown solves' cheaper mean).  The cap is a budget in iterations: a polish pass is
priced as POLISH_PASS_COST = ceil(per_pass / per_iteration) iterations of it (the C and its twin
count both in ws.work and start a pass only while the budget can pay for it), and ADMM stops
early enough that the iterate at the cap still gets a whole attempt (POLISH_PASSES passes, or as
many as leave MIN_ADMM_ITERATIONS to ADMM); an attempt before the cap spends at most half of what
is left before that point (measured, M4F float32 H = 20 sawing flight: a failing warm attempt
had spent the whole ADMM budget on the take-off steps, 10 N off at the cap; the interim attempts'
half took the steps at the cap from 9 to 5, a reserve of 7 passes to none; see
MIN_ADMM_ITERATIONS).  The cap is the largest iteration count whose modelled solve, with the
fit's largest relative error added, fits in the budget's instructions at the board's clock
(one instruction per cycle: instructions are a lower bound on cycles; the estimated cycles at
the board's assumed cycles-per-instruction are stated beside it).  The host, and a board without
a measured cost for the problem's float type and sizes, keep the robot file's cap.

Pure: no measurement here, so generating twice gives the same bytes.
"""
from __future__ import annotations

import math
import textwrap
from dataclasses import dataclass

from .polish import POLISH_PASSES
from .robot import ConfigError
from .targets import Target

MIN_SANE_ITERATIONS = 10     # below this even a warm-started constrained solve rarely converges
# ADMM iterations kept before the attempt at the cap: the reserve takes the rest, up to a whole
# attempt.  The attempt's class corrections find a constrained step's active set, ADMM's iterations
# only give it a guess (measured, M4F float32 H = 20 sawing flight, a pass 3.6 iterations: a reserve
# of 3 / 4 / 5 / 6 passes left 74 / 65 / 31 / 5 steps at the cap, 7 passes with 8 iterations none)
MIN_ADMM_ITERATIONS = 5
# work units per iteration: a pass is priced to 1/16 of an iteration (whole iterations wasted up to
# one per pass: measured 2.06 iterations per pass at H = 20 priced as 3 left ADMM 12 of 33)
WORK_UNIT = 16


@dataclass(frozen=True)
class IterationCap:
    max_iter: int
    note: tuple[str, ...]          # the arithmetic, for mpc_config.h
    pass_cost: int = 0             # a polish pass in iterations of the cap (0: unpriced)
    reserve: int = 0               # iterations kept for the attempt at the cap
    polish: bool = False           # the board's solver polishes (its passes are priced)
    work_unit: int = 1             # units of the budget per iteration (pass_cost and reserve in them)


def _budget_name(budget_us: float | None, ts: float) -> str:
    if budget_us is None:
        return f"the default budget, one control period (mpc.ts = {ts * 1e3:g} ms)"
    return f"--budget-us {budget_us:g}"


def iteration_cap(target: Target, float_type: str, nx: int, nu: int, horizon: int, ts: float,
                  robot_max_iter: int, budget_us: float | None = None, source: str = "",
                  polish: bool = True) -> IterationCap:
    """MPC_MAX_ITER for ``target`` and the note that explains it (ConfigError: a budget the target
    cannot price, or one that leaves fewer than MIN_SANE_ITERATIONS iterations).  ``polish``: the
    solver may polish, if the target's cost prices its passes (False: it never does)."""
    if budget_us is not None and not (math.isfinite(budget_us) and budget_us > 0):
        raise ConfigError(f"--budget-us {budget_us:g}: must be a positive number of microseconds")
    cost = target.solver_cost(float_type)
    if not target.clock_hz or cost is None or (cost.nx, cost.nu) != (nx, nu):
        if not target.clock_hz:
            why = f"target {target.name} has no clock (codegen/targets.toml clock_hz)"
        elif cost is None:
            why = f"codegen/targets.toml has no measured {float_type} solver cost for {target.name}"
        else:
            why = (f"the {float_type} solver cost codegen/targets.toml records for {target.name} was measured "
                   f"for nx = {cost.nx}, nu = {cost.nu}, not {nx}, {nu}")
        if budget_us is not None:
            raise ConfigError(f"--budget-us {budget_us:g}: cannot be priced: {why} (make target-costs measures it)")
        if not target.clock_hz:
            return IterationCap(robot_max_iter, (
                f"from the robot file (solver.max_iter): {target.name} has no clock, so the cap stays",
                "generous enough that accuracy never depends on it (--target BOARD derives one in time)."))
        return IterationCap(robot_max_iter, tuple(_wrap(f"from the robot file (solver.max_iter): {why}.")))
    budget_s = ts if budget_us is None else budget_us * 1e-6
    budget_instr = budget_s * target.clock_hz
    margin = 1.0 + cost.max_rel_error
    fixed, per_it = cost.fixed_at(horizon), cost.per_iteration_at(horizon)
    derived = math.floor((budget_instr / margin - fixed) / per_it)
    name = _budget_name(budget_us, ts)
    if derived < MIN_SANE_ITERATIONS:
        where = f"{source}: " if source else ""
        raise ConfigError(
            f"{where}{name} on {target.name} is {budget_instr:.0f} instructions at {target.clock_hz / 1e6:g} MHz; "
            f"a {float_type} solve at H={horizon} costs about {fixed:.0f} + {per_it:.0f} per iteration, which leaves "
            f"a cap of {max(derived, 0)} iterations, below the {MIN_SANE_ITERATIONS} a sane solve needs: "
            "give a larger --budget-us or a shorter horizon")
    cap = min(derived, robot_max_iter)
    per_pass = cost.per_pass_at(horizon) if polish else None
    unit = WORK_UNIT if per_pass is not None else 1
    kappa = 0 if per_pass is None else max(1, math.ceil(unit * per_pass / per_it))
    # ADMM stops at the first iteration that reaches the reserve, up to unit - 1 units into it: the
    # reserve has that slack on top of its passes, so the attempt at the cap gets all `kept`
    slack = unit - 1
    kept = min(POLISH_PASSES, (unit * (cap - MIN_ADMM_ITERATIONS) - slack) // kappa) if kappa else 0
    reserve = kappa * kept + slack if kept >= 1 else 0
    if kappa and kept < 1:
        where = f"{source}: " if source else ""
        raise ConfigError(
            f"{where}{name} on {target.name} leaves a cap of {cap} iterations: with a polish pass at {kappa} of "
            f"them kept for the attempt at the cap, below the {MIN_ADMM_ITERATIONS} ADMM iterations a sane solve "
            "needs: give a larger --budget-us or a shorter horizon")
    worst = margin * (fixed + cap * per_it)
    cycles = target.cpi * worst
    period_cycles = ts * target.clock_hz
    left = 1.0 - cycles / period_cycles
    fit = (f"fitted on {cost.solves} iterating solves at H = {', '.join(map(str, cost.horizons))} "
           f"(largest error {100 * cost.max_rel_error:.1f} %, added as a margin)")
    note = [
        f"derived from {name}",
        f"on {target.name} at {target.clock_hz / 1e6:g} MHz: {budget_instr:.0f} instructions at one per cycle.",
        f"Measured {float_type} cost (make target-costs, QEMU -icount, {fit}):",
        f"  fixed {cost.fixed[0]:.0f} + {cost.fixed[1]:.0f} H = {fixed:.0f} instructions at H = {horizon},",
        f"  per iteration {cost.per_iteration[0]:.0f} + {cost.per_iteration[1]:.0f} H = {per_it:.0f} instructions.",
        f"cap = floor((budget / {margin:.3f} - fixed) / per iteration) = {derived}"
        + (f", at most the robot file's solver.max_iter {robot_max_iter}: {cap}." if derived > robot_max_iter else "."),
        *([f"Polish passes: {per_pass:.0f} instructions each (a full re-solve and check, make target-costs), priced as "
           f"POLISH_PASS_COST = ceil({unit} x {per_pass:.0f} / {per_it:.0f}) = {kappa} of the cap's {unit} units "
           f"per iteration; ADMM stops at {unit} x {cap} - {reserve} units (POLISH_RESERVE: {kept} passes kept "
           f"for the attempt at the cap, + {unit - 1} for ADMM's last iteration; an attempt before it spends at most "
           f"half of what is left before it)."]
          if per_pass is not None else []),
        f"A solve at the cap: at most {worst:.0f} instructions (instructions are a lower bound on cycles).",
        f"Estimated cycles at {target.cpi:g} cycles per instruction: {cycles:.0f} = {1e6 * cycles / target.clock_hz:.0f} us,",
        f"  assumed because {target.cpi_note.rstrip('.')}.",
        f"Share of the control period ({ts * 1e3:g} ms) left for the rest of the flight software at that estimate: "
        f"{100 * left:.0f} %" + (" (at the assumed CPI a solve at the cap overruns the period: give --budget-us "
                                  "the share the solver may take)." if left < 0 else "."),
    ]
    return IterationCap(cap, tuple(wrapped for line in note for wrapped in _wrap(line)), pass_cost=kappa,
                        reserve=reserve, polish=per_pass is not None, work_unit=unit)


def _wrap(line: str, width: int = 96) -> list[str]:
    indent = line[:len(line) - len(line.lstrip())] + "  "
    return textwrap.wrap(line, width, subsequent_indent=indent, break_on_hyphens=False) or [line]
