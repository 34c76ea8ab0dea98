"""``--pil``: instructions per solve of the generated float32 solver on the emulated Cortex-M4F,
over the same recorded sequence (cold first step, then warm), through the processor-in-the-loop
harness (firmware_sim.pil: cross_build, run_on_target; QEMU -icount, instructions = SysTick
ticks x 1.25).  The solver is generated for cortex-m4f with the ρ the host float32 build chose."""
from __future__ import annotations

import sys

import numpy as np

from .sequence import Sequence, settings_of
from .spec import PIL_PERIOD_S


def pil_instructions(seqs: list[Sequence], config, scratch) -> dict:
    try:
        from firmware_sim.pil import PilError  # noqa: PLC0415
        from firmware_sim.pil.cross import check_toolchain, cross_build  # noqa: PLC0415
        from firmware_sim.pil.qemu import check_qemu  # noqa: PLC0415
        from firmware_sim.pil.runner import Samples, run_on_target  # noqa: PLC0415
    except ImportError as err:
        return {"note": f"--pil: the processor-in-the-loop harness is not available ({err}); not measured."}
    try:
        check_toolchain()
        check_qemu()
    except PilError as err:
        return {"note": f"--pil: not measured: {err}"}
    from codegen.targets import get_target  # noqa: PLC0415
    target = get_target("cortex-m4f")
    budget = PIL_PERIOD_S * target.clock_hz         # instructions in one control period at one per cycle
    out = {}
    for seq in seqs:
        s = settings_of(seq.folders.get("f32") or seq.folders["f64"])
        cfg = config.replace("mpc", horizon=seq.horizon).replace("solver", rho=[s["rho_input"], s["rho_state"]])
        print(f"bench: H={seq.horizon}: PIL, {seq.steps} solves on QEMU", file=sys.stderr, flush=True)
        build, size = cross_build(cfg, target.name, scratch / f"pil_h{seq.horizon}", "float")
        samples = Samples(x0=seq.x0, ref=seq.ref, reset=np.arange(seq.steps) == 0,
                          origin=[{"scenario": "bench", "first_step": 0, "steps": seq.steps}])
        run = run_on_target(build, samples)
        ins = np.asarray(run.instructions, dtype=float)
        its = np.asarray(run.record.iterations)
        err = np.abs(run.record.u - seq.prob.u_trim - seq.exact.U[:, :seq.prob.nu]).max(axis=1)
        over = np.nonzero(ins > budget)[0]
        out[str(seq.horizon)] = {
            "median": float(np.median(ins)), "p99": float(np.percentile(ins, 99)), "max": float(ins.max()),
            "max_step": int(np.argmax(ins)), "max_step_iterations": int(its[np.argmax(ins)]),
            "unconstrained_median": float(np.median(ins[its == 0])) if (its == 0).any() else None,
            "per_iteration": (float(np.median((ins[its > 0] - np.median(ins[its == 0])) / its[its > 0]))
                              if (its > 0).any() and (its == 0).any() else None),
            "steps_over_budget": [{"step": int(k), "iterations": int(its[k]), "instructions": float(ins[k])}
                                  for k in over],
            "max_error_first_command": float(err.max()),
            "flash_bytes": size.flash_bytes, "ram_bytes": size.ram_bytes, "stack_bytes": size.stack_bytes,
        }
    return {"target": target.name, "clock_hz": target.clock_hz, "budget_instructions": budget,
            "instruction_clock": "QEMU -icount shift=5, SysTick ticks x 1.25 (firmware_sim.pil)", "horizons": out}
