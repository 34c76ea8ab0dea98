"""OSQP's own generated C (embedded mode 1, "vectors", workspace prefix "bench_") in the C
harness (adapter_osqp.c).  Embedded mode 1 cannot refactor its KKT matrix, so ρ is frozen at
generation; two ways to freeze it are benchmarked:

- ``osqp_codegen``: the fair baseline.  A sweep over RHO_GRID runs OSQP (Python, the same C
  library, adaptive ρ off, the generated C's settings) over the whole recorded sequence with
  each fixed ρ, warm-started; among the ρ whose every step is solved and within the tolerance
  the other solvers are checked to (spec.TOLERANCE of the exact optimum), the one with the
  fewest iterations over the sequence is generated (ties: fewer iterations on the worst step,
  then the smaller worst error).  The Python run and the generated C do the same iterations
  (``c_iterations_match_sweep`` in the JSON).
- ``osqp_codegen_first_step_rho``: the old baseline, kept beside it: one adaptive solve of the
  first step picks ρ, which is then frozen.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..harness import compile_osqp_harness, run_harness, section_sizes
from ..sequence import Sequence
from ..spec import OSQP_EPS, TOLERANCE, BenchError
from . import Adapter, Result

OSQP_SOLVED = 1                                       # OSQP's status_val for "solved"
RHO_GRID = tuple(float(f"{10.0 ** (e / 2):.3g}") for e in range(-12, 5))   # 1e-6 … 1e2, two per decade
OSQP_DEFAULT_RHO = 0.1


def _osqp_setup(seq: Sequence, q, l, u, **settings):
    import osqp  # noqa: PLC0415
    import scipy.sparse as sps  # noqa: PLC0415
    solver = osqp.OSQP()
    solver.setup(sps.csc_matrix(np.triu(seq.qp.P)), q, sps.csc_matrix(seq.qp.C), l, u, eps_abs=OSQP_EPS,
                 eps_rel=OSQP_EPS, verbose=False, **settings)
    return solver


def _try_rho(seq: Sequence, rho: float, budget: float) -> dict:
    """The whole sequence with ρ fixed.  Stops (``complete`` false) at the first step that is not
    solved within the tolerance (that ρ is disqualified) or once the iterations exceed ``budget``
    (that ρ can no longer have the fewest)."""
    exact = seq.exact
    vecs = [seq.qp.vectors(*seq.deviations(k)) for k in range(seq.steps)]
    solver = _osqp_setup(seq, *vecs[0], rho=rho, adaptive_rho=False)
    its = np.zeros(seq.steps, dtype=int)
    err = np.zeros(seq.steps)
    for k, (q, l, u) in enumerate(vecs):
        solver.update(q=q, l=l, u=u)
        res = solver.solve(raise_error=False)
        its[k] = res.info.iter
        ok = res.info.status == "solved" and res.x is not None and np.all(np.isfinite(res.x))
        err[k] = float(np.abs(res.x - exact.U[k]).max()) if ok else math.inf
        stop = None
        if not ok:
            stop = f"not solved ({res.info.status})"
        elif err[k] > TOLERANCE:
            stop = f"error {err[k]:.1e} N"
        elif its[:k + 1].sum() > budget:
            stop = "more iterations than the best so far"
        if stop:
            return {"rho": rho, "complete": False, "stopped_at_step": k, "stopped_because": stop,
                    "iterations_so_far": int(its[:k + 1].sum())}
    return {"rho": rho, "complete": True, "total_iterations": int(its.sum()), "max_iterations": int(its.max()),
            "median_iterations": float(np.median(its)), "max_error": float(err.max()), "within_tol": True}


def sweep_rho(seq: Sequence, start_rho: float, grid: tuple[float, ...] = RHO_GRID) -> dict:
    """The fixed ρ of ``grid`` with the fewest iterations over the sequence at the tolerance.
    Tried from the grid value nearest ``start_rho`` (the ρ OSQP's own rule picks) outwards, so
    that the budget which stops hopeless values early is found first."""
    from firmware_sim.sil.loop import _quiet_stdout  # noqa: PLC0415
    start = time.perf_counter()
    order = sorted(grid, key=lambda r: abs(math.log10(r) - math.log10(start_rho)))
    tried, best = [], None
    with _quiet_stdout():
        for rho in order:
            t = _try_rho(seq, rho, math.inf if best is None else best["total_iterations"])
            tried.append(t)
            if t["complete"] and (best is None or _key(t) < _key(best)):
                best = t
    if best is None:
        raise BenchError(f"H={seq.horizon}: no ρ of the sweep {grid[0]:g} … {grid[-1]:g} solves every step within "
                         f"{TOLERANCE:g} N with OSQP's generated C settings")
    return {"rho": best["rho"], "grid": list(grid), "started_at": start_rho,
            "criterion": f"fewest iterations over the sequence, every step solved and within {TOLERANCE:g} N of the "
                         "exact optimum", "chosen": best,
            "tried": sorted(tried, key=lambda t: t["rho"]), "sweep_s": time.perf_counter() - start}


def _key(t: dict) -> tuple:
    return (t["total_iterations"], t["max_iterations"], t["max_error"])


def _generate(seq: Sequence, folder: Path | None, fixed_rho: float | None) -> dict:
    """osqp.codegen of the condensed QP into ``folder`` (None: only choose ρ) with ρ either fixed
    (adaptive ρ off) or picked by OSQP's adaptive rule in one solve of the first step."""
    from firmware_sim.sil.loop import _quiet_stdout  # noqa: PLC0415
    q, l, u = seq.qp.vectors(*seq.deviations(0))
    info = {}
    with _quiet_stdout():
        if fixed_rho is None:
            solver = _osqp_setup(seq, q, l, u)
            res = solver.solve(raise_error=False)
            info = {"rho_choice": "adaptive rule in one solve of the first step",
                    "rho_choice_iterations": int(res.info.iter), "rho_choice_status": res.info.status}
        else:
            solver = _osqp_setup(seq, q, l, u, rho=fixed_rho, adaptive_rho=False)
        if folder is not None:
            solver.codegen(str(folder), parameters="vectors", extension_name=None, force_rewrite=True,
                           prefix="bench_")
    info["rho"] = float(solver._solver.get_settings().rho)       # the ρ frozen into the generated workspace
    return info


def bench_osqp_codegen(seq: Sequence, passes: int, work: Path, sweep: bool = True) -> Result:
    tag = "osqp" if sweep else "osqp_first"
    folder = work / f"{tag}_h{seq.horizon}"
    if sweep:
        first = _generate(seq, None, None)                  # where OSQP's own rule would put ρ
        chosen = sweep_rho(seq, first["rho"])
        info = {**_generate(seq, folder, chosen["rho"]), "rho_choice": "sweep over a grid on the sequence (rho_sweep)",
                "rho_sweep": chosen}
    else:
        info = _generate(seq, folder, None)
    exe = compile_osqp_harness(folder, seq.prob.n, seq.prob.m, work / f"bench_h{seq.horizon}_{tag}")
    run = run_harness(exe, seq.qp_vectors(), passes, work)
    run.status = np.where(run.status == OSQP_SOLVED, 0, 1)
    if sweep:   # the generated C must do the work the sweep measured for its ρ
        info["c_iterations_match_sweep"] = int(run.iterations.sum()) == info["rho_sweep"]["chosen"]["total_iterations"]
    ws = section_sizes(exe.parent / f"{exe.name}.bench_workspace.o")
    return Result(run=run, U=run.answers, extra={
        "osqp": info,
        "memory_bytes": {"ram": ws["data"] + ws["bss"], "flash": ws["rodata"],
                         "note": "workspace object, host (8-byte pointers)"}})


def adapters() -> list[Adapter]:
    return [Adapter("osqp_codegen", lambda seq, passes, work: bench_osqp_codegen(seq, passes, work, sweep=True)),
            Adapter("osqp_codegen_first_step_rho",
                    lambda seq, passes, work: bench_osqp_codegen(seq, passes, work, sweep=False))]
