"""The generated mpcgen solver in the C harness (adapter_generated.c), float64 or float32, and
its time at the iteration cap (the hardest step of the run, solved cold by the cap build)."""
from __future__ import annotations

import numpy as np

from ..harness import compile_generated_harness, run_harness, section_sizes
from ..sequence import Sequence, context_of
from ..spec import BenchError
from . import Adapter, Result

CAP_REPEATS = 5           # cold solves of the hardest step at the iteration cap, per pass


def generated_inputs(seq: Sequence) -> np.ndarray:
    """Per step: x0 then r_1 … r_H, absolute (what mpc_solve takes)."""
    return np.hstack([seq.x0, seq.ref.reshape(seq.steps, -1)])


def bench_generated(seq: Sequence, kind: str, passes: int, work) -> Result:
    """Time the generated solver (kind "f64" or "f32") over the sequence, and at its cap when
    the sequence has a cap build of it."""
    prob = seq.prob
    folder = seq.folders[kind]
    prefix = context_of(folder)["prefix"]
    exe = compile_generated_harness(folder, work / f"bench_h{seq.horizon}_{kind}", prefix)
    inputs = generated_inputs(seq)
    run = run_harness(exe, inputs, passes, work)
    U = run.answers - np.tile(prob.u_trim, prob.horizon)
    solver_obj, data_obj = (exe.parent / f"{exe.name}.{prefix}_{part}.o" for part in ("solver", "data"))
    s, d = section_sizes(solver_obj), section_sizes(data_obj)
    extra = {"memory_bytes": {"flash": s["text"] + s["rodata"] + d["rodata"] + d["data"],
                              "ram": s["data"] + s["bss"] + d["data"] + d["bss"], "note": "host object sizes"}}
    result = Result(run=run, U=U, extra=extra)
    cap = _CapTimer(seq, kind, run, passes, work) if f"cap_{kind}" in seq.folders else None
    if cap is not None:
        extra["at_cap"] = cap.at_cap

    def replay(more_passes: int, work_dir) -> None:
        """One more run of the whole sequence (each must reproduce the first run's answers exactly)."""
        again = run_harness(exe, inputs, more_passes, work_dir)
        if not (np.array_equal(again.iterations, run.iterations) and np.array_equal(again.answers, run.answers)):
            raise BenchError(f"H={seq.horizon} generated_{kind}: a later run of the benchmark gave different answers")
        run.times_ns = np.vstack([run.times_ns, again.times_ns])
        if cap is not None:
            cap.time_again(more_passes, work_dir)

    result.replay = replay
    return result


class _CapTimer:
    """Cold solves of the hardest step by the build whose tolerances are 0: the time of a solve
    that runs to MPC_MAX_ITER, pooled over every run."""

    def __init__(self, seq: Sequence, kind: str, run, passes: int, work):
        folder = seq.folders[f"cap_{kind}"]
        self.hardest = int(np.argmax(run.iterations))
        self.exe = compile_generated_harness(folder, work / f"bench_h{seq.horizon}_cap_{kind}",
                                             context_of(folder)["prefix"])
        self.inputs = np.repeat(generated_inputs(seq)[self.hardest:self.hardest + 1], CAP_REPEATS, axis=0)
        self.times: list[np.ndarray] = []
        first = self._time(passes, work)
        self.at_cap = {"max_iter": int(seq.settings["max_iter"]), "iterations_run": int(first.iterations.max()),
                       "step": self.hardest}
        self._update()

    def _time(self, passes: int, work):
        cap = run_harness(self.exe, self.inputs, max(1, min(passes, 3)), work, cold=True)
        self.times.append(cap.times_ns.ravel())
        return cap

    def _update(self) -> None:
        cap_us = float(np.median(np.concatenate(self.times))) / 1e3
        self.at_cap["time_us"] = cap_us
        self.at_cap["per_iteration_us"] = cap_us / max(self.at_cap["iterations_run"], 1)

    def time_again(self, passes: int, work) -> None:
        self._time(passes, work)
        self._update()


def adapters() -> list[Adapter]:
    return [Adapter("generated_f64", lambda seq, passes, work: bench_generated(seq, "f64", passes, work)),
            Adapter("generated_f32", lambda seq, passes, work: bench_generated(seq, "f32", passes, work))]
