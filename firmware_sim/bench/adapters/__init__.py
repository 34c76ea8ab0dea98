"""One adapter per peer solver, one shape: ``Adapter(name, bench)`` where
``bench(sequence, passes, work) -> Result`` solves the whole recorded sequence warm-started,
``passes`` timed times, and returns per-step status, iterations, times and answers.

- generated.py     the mpcgen C (float64, float32), timed in C, and its time at the iteration cap
- osqp_python.py   OSQP from Python (update + solve per step), adaptive ρ as shipped
- osqp_codegen.py  OSQP's own generated C, timed in C: ρ from a sweep on the sequence, and the ρ
                   its adaptive rule picks on the first step (the old baseline)
- daqp.py          DAQP as an MPC uses it (one Model, update + solve per step)
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..harness import HarnessRun


@dataclass
class Result:
    """What one solver did on the sequence."""
    run: HarnessRun                     # status (0 = solved), iterations, times (passes × steps), answers
    U: np.ndarray                       # steps × n: the input sequence as a deviation from trim
    extra: dict = field(default_factory=dict)       # reported as they are (at_cap, memory_bytes, osqp, …)
    internal_ns: np.ndarray | None = None           # the solver's own solve time (passes × steps), if it has one
    replay: Callable[[int, object], None] | None = None   # one more timed round (pooled into run.times_ns)


@dataclass(frozen=True)
class Adapter:
    name: str                                        # the key in the JSON (spec.SOLVER_NAMES)
    bench: Callable[..., Result]                     # bench(sequence, passes, work) -> Result


def adapters() -> dict[str, Adapter]:
    from . import daqp, generated, osqp_codegen, osqp_python  # noqa: PLC0415
    found = {}
    for module in (generated, osqp_python, osqp_codegen, daqp):
        for a in module.adapters():
            found[a.name] = a
    return found
