"""OSQP from Python on the condensed QP: one solver set up per pass, then update(q, l, u) + solve
per step, warm-started from the previous solution, adaptive ρ as shipped."""
from __future__ import annotations

import time

import numpy as np

from ..harness import HarnessRun
from ..sequence import Sequence
from ..spec import OSQP_EPS
from . import Adapter, Result


def bench_osqp_python(seq: Sequence, passes: int, work=None) -> Result:
    import osqp  # noqa: PLC0415
    import scipy.sparse as sps  # noqa: PLC0415
    from firmware_sim.sil.loop import _quiet_stdout  # noqa: PLC0415
    qp = seq.qp
    vecs = [qp.vectors(*seq.deviations(k)) for k in range(seq.steps)]
    P, C = sps.csc_matrix(np.triu(qp.P)), sps.csc_matrix(qp.C)
    times = np.zeros((passes + 1, seq.steps))
    U = np.zeros((seq.steps, seq.prob.n))
    iters = np.zeros(seq.steps, dtype=int)
    status = []
    with _quiet_stdout():
        for p in range(passes + 1):              # pass 0: warm-up, not timed
            solver = osqp.OSQP()
            q, l, u = vecs[0]
            solver.setup(P, q, C, l, u, eps_abs=OSQP_EPS, eps_rel=OSQP_EPS, verbose=False)
            for k, (q, l, u) in enumerate(vecs):
                t0 = time.perf_counter()
                solver.update(q=q, l=l, u=u)
                res = solver.solve(raise_error=False)
                times[p, k] = (time.perf_counter() - t0) * 1e9
                if p == 0:
                    U[k] = res.x if res.x is not None else np.nan
                    iters[k] = res.info.iter
                    status.append(res.info.status)
    run = HarnessRun(np.array([0 if s == "solved" else 1 for s in status]), iters, times[1:], U)
    return Result(run=run, U=U)


def adapters() -> list[Adapter]:
    return [Adapter("osqp_python", bench_osqp_python)]
