"""How constrained a recorded sequence is, from the exact optimum of every step's hard QP (DAQP,
OSQP where DAQP fails; sequence.exact_solutions):

- input_active_fraction: share of the steps whose optimum has an input bound active;
- active_fraction: share with any bound active (input or hard state bound): the "constrained
  steps" of `mpcgen bench`;
- change_fraction: share of the constrained steps (after the first step) whose signed active set
  differs from the previous step's, as an active-set solver warm-started from the previous step
  sees it;
- feasible: every step's hard QP has a solution.

The sawing benchmark scenario is chosen by these numbers (issue 14: input bounds active in at
least half of the steps, the active set changing on at least 20 % of the constrained steps, the
hard QP feasible on every step); `mpcgen bench-activity` re-measures them after the controller
changes (tests/test_bench.py checks the scenario keeps a margin on all three)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .sequence import Exact

# issue 14's thresholds for the constrained benchmark scenario
MIN_INPUT_ACTIVE = 0.5
MIN_CHANGE = 0.2


@dataclass(frozen=True)
class Activity:
    steps: int
    constrained_steps: int
    input_active_fraction: float
    active_fraction: float
    change_fraction: float
    feasible: bool
    infeasible_steps: tuple[int, ...]

    def to_json(self) -> dict:
        out = asdict(self)
        out["infeasible_steps"] = list(self.infeasible_steps)
        return out

    def meets(self, margin: float = 1.0) -> bool:
        """The issue's three criteria, each with ``margin`` (1.1 = 10 % above the threshold)."""
        return (self.feasible and self.input_active_fraction >= margin * MIN_INPUT_ACTIVE
                and self.change_fraction >= margin * MIN_CHANGE)


def activity(exact: Exact, n_inputs: int) -> Activity:
    """The three numbers of a sequence whose exact optima are ``exact``; the first ``n_inputs``
    rows of the QP are the input bounds (condense: [U; ΓU])."""
    sets = np.asarray(exact.active_set)
    feasible = np.asarray(exact.feasible, dtype=bool)
    steps = sets.shape[0]
    any_active = sets.any(axis=1) & feasible
    input_active = sets[:, :n_inputs].any(axis=1) & feasible
    changed = np.zeros(steps, dtype=bool)
    changed[1:] = (sets[1:] != sets[:-1]).any(axis=1)
    later = np.arange(steps) > 0
    constrained_later = any_active & later
    n_con = int(constrained_later.sum())
    return Activity(steps=steps, constrained_steps=int(any_active.sum()),
                    input_active_fraction=float(input_active.mean()) if steps else 0.0,
                    active_fraction=float(any_active.mean()) if steps else 0.0,
                    change_fraction=float((changed & constrained_later).sum() / n_con) if n_con else 0.0,
                    feasible=bool(feasible.all()), infeasible_steps=tuple(int(k) for k in np.nonzero(~feasible)[0]))


def measure(config, horizon: int, scenario_name: str, steps: int | None = None) -> tuple[Activity, object]:
    """Fly ``scenario_name`` at ``horizon`` with the generated float64 solver and measure its
    activity; returns (Activity, Sequence).  ``steps`` defaults to the scenario's whole flight."""
    from firmware_sim.solver import obtain  # noqa: PLC0415

    from .sequence import check_scenario, exact_solutions, fly, plain_qp_config, settings_of  # noqa: PLC0415
    scen = check_scenario(scenario_name)
    cfg = plain_qp_config(config, horizon)
    steps = steps or int(round(scen.seconds / cfg.mpc.ts))
    with obtain(cfg, "double", tag="bench") as loaded:
        seq = fly(loaded.solver, loaded.problem, cfg.robot, scenario_name, steps, {"f64": loaded.folder},
                  settings_of(loaded.folder))
    seq.exact = exact_solutions(seq, strict=False)
    return activity(seq.exact, seq.prob.n), seq


def main(argv: list[str]) -> int:
    """``python -m firmware_sim.bench.activity [SCENARIO [H,H,...]]``: the three numbers per horizon
    (default robot; `make bench-activity`)."""
    import json  # noqa: PLC0415

    from codegen.robot import load_robot  # noqa: PLC0415
    name = argv[0] if argv else "sawing"
    horizons = [int(h) for h in (argv[1] if len(argv) > 1 else "10,20,30").split(",")]
    ok = True
    for h in horizons:
        a, _ = measure(load_robot(), h, name)
        ok &= a.meets()
        print(json.dumps({"scenario": name, "horizon": h, **a.to_json(), "meets_issue_14": a.meets(),
                          "meets_with_10_percent_margin": a.meets(1.1)}), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    import sys
    sys.exit(main(sys.argv[1:]))
