"""DAQP as an MPC uses it: one daqp.Model set up with P and Γ (outside the timing), then per step
update(q, bounds) + solve, warm-started from the previous active set.  Wall time is both Python
calls; the internal time is DAQP's own solve_time."""
from __future__ import annotations

import time

import numpy as np

from ..harness import HarnessRun
from ..sequence import Sequence, daqp_problem
from ..spec import BenchError
from . import Adapter, Result


def bench_daqp(seq: Sequence, passes: int, work=None) -> Result:
    import daqp  # noqa: PLC0415
    qp = seq.qp
    Hm, A, sense = daqp_problem(qp)
    vecs = [tuple(np.ascontiguousarray(v) for v in qp.vectors(*seq.deviations(k))) for k in range(seq.steps)]
    wall = np.zeros((passes + 1, seq.steps))
    internal = np.zeros((passes + 1, seq.steps))
    U = np.zeros((seq.steps, seq.prob.n))
    iters = np.zeros(seq.steps, dtype=int)
    flags = np.zeros(seq.steps, dtype=int)
    for p in range(passes + 1):                  # pass 0: warm-up, not timed
        model = daqp.Model()
        q, l, u = vecs[0]
        flag, _ = model.setup(Hm, q, A, u, l, sense.copy())
        if flag < 0:
            raise BenchError(f"H={seq.horizon}: DAQP setup failed (exit {flag})")
        for k, (q, l, u) in enumerate(vecs):
            t0 = time.perf_counter()
            model.update(f=q, bupper=u, blower=l)
            x, _, flag, info = model.solve()
            wall[p, k] = (time.perf_counter() - t0) * 1e9
            internal[p, k] = info["solve_time"] * 1e9
            if p == 0:
                U[k], iters[k], flags[k] = x, info["iterations"], flag
    run = HarnessRun(np.where(flags == 1, 0, 1), iters, wall[1:], U)
    return Result(run=run, U=U, internal_ns=internal[1:])


def adapters() -> list[Adapter]:
    return [Adapter("daqp", bench_daqp)]
