"""The benchmark room: record each horizon's sequence, find its exact optima, run every selected
adapter over it, and assemble the report dict (no files written here: output.py does that).

Without ``--solver`` each horizon's solvers are generated into scratch folders through
firmware_sim.solver.obtain: float64 (flies the loop), float32 and a copy of each that runs to the
iteration cap.  With ``--solver DIR`` the folder is loaded (firmware_sim.solver.load) and only
its own horizon and float type are benchmarked; no variant is generated."""
from __future__ import annotations

import shutil
import sys
import time

import numpy as np

from codegen.cli import scratch_dir

from .activity import activity
from .adapters import adapters
from .machine import load_average, machine_info
from .pil_hook import pil_instructions
from .sequence import check_scenario, exact_solutions, record_from_folder, record_sequence, settings_of
from .spec import TOLERANCE, BenchSpec, scenario_view
from .stats import caveats, summarise

GENERATED_ROUNDS = 3      # runs of the generated solvers' harness, spread over a horizon's benchmark


def log(msg: str) -> None:
    print(f"bench: {msg}", file=sys.stderr, flush=True)


def bench(spec: BenchSpec, config=None) -> dict:
    """Run the benchmark; ``config`` is the robot file (ignored with ``spec.solver_folder``).

    Without ``spec.scenarios`` the report has today's layout (``horizons`` at the top, one
    scenario); with it, ``scenarios.NAME`` holds each scenario's horizons, PIL and caveats."""
    from firmware_sim.solver import load  # noqa: PLC0415
    names = spec.scenarios or (spec.scenario,)
    for name in names:
        check_scenario(name)
    opened: list = []
    scratch = scratch_dir("bench")
    try:
        loaded = None
        if spec.solver_folder is not None:
            loaded = load(spec.solver_folder)
            opened.append(loaded)
            config = loaded.config
        report = {"machine": machine_info(), "scenario": spec.scenario, "scenario_description": "",
                  "steps": spec.steps, "repeats": spec.repeats, "generated_rounds": GENERATED_ROUNDS,
                  "ts": config.mpc.ts, "tolerance_N": TOLERANCE, "stage_weight": list(config.mpc.stage_weight),
                  "command": spec.command, "solver_folder": str(spec.solver_folder) if spec.solver_folder else None}
        blocks = {name: _scenario(spec, name, config, loaded, opened, scratch) for name in names}
    finally:
        for item in opened:
            item.close()
        shutil.rmtree(scratch, ignore_errors=True)
    report["machine"]["load_average_at_end"] = load_average()
    if spec.scenarios is None:
        report.update(blocks[spec.scenario])
        report["caveats"] = caveats(report)
        return report
    del report["scenario"], report["scenario_description"]
    report["scenarios"] = blocks
    for name in names:
        blocks[name]["caveats"] = caveats(scenario_view(report, name))
    return report


def _scenario(spec: BenchSpec, name: str, config, loaded, opened: list, scratch) -> dict:
    """Every horizon of one scenario: fly, exact optima, every selected adapter, statistics."""
    horizons = (loaded.problem.horizon,) if loaded is not None else spec.horizons
    block = {"scenario": name, "scenario_description": "", "horizons": {}}
    table = adapters()
    seqs = []
    for h in horizons:
        t0 = time.perf_counter()
        log(f"H={h}: " + ("loading" if loaded is not None else "generating") + f" and flying {spec.steps} steps "
            f"of '{name}'")
        seq = (record_from_folder(loaded, name, spec.steps) if loaded is not None
               else record_sequence(config, h, name, spec.steps, "generated_f32" in spec.solvers, opened))
        block["scenario_description"] = seq.description
        seq.exact = exact_solutions(seq)
        seqs.append(seq)
        results = {}
        for solver in spec.solvers:
            log(f"H={h}: {solver}")
            results[solver] = table[solver].bench(seq, spec.repeats, scratch)
        # The generated solvers' whole sequence takes milliseconds, so all their passes would fall
        # in one instant of a shared machine: replay it after the other solvers ran, and pool.
        for _ in range(GENERATED_ROUNDS - 1):
            for r in results.values():
                if r.replay is not None:
                    r.replay(spec.repeats, scratch)
        exact = seq.exact
        block["horizons"][str(h)] = {
            "active_steps": [int(k) for k in np.nonzero(exact.active)[0]],
            "exact_reference": {"daqp_steps": exact.source.count("daqp"), "osqp_steps": exact.source.count("osqp"),
                                "daqp_vs_osqp_max_diff_on_active_steps": exact.osqp_cross_check},
            "activity": activity(exact, seq.prob.n).to_json(),
            "generated_settings": {kind: settings_of(folder) for kind, folder in seq.folders.items()
                                   if not kind.startswith("cap_")},
            "solvers": {solver: summarise(results[solver], exact) for solver in spec.solvers}}
        log(f"H={h}: done in {time.perf_counter() - t0:.0f} s: " + ", ".join(
            f"{n} {s['median_us']:.1f} us" for n, s in block["horizons"][str(h)]["solvers"].items()))
    block["pil"] = pil_instructions(seqs, config, scratch) if spec.pil else None
    return block
