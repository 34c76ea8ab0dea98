"""Processor-in-the-loop on QEMU (mps2-an386 Cortex-M4F, mps2-an500 Cortex-M7).

- the instruction counter counts instructions: known loops give (body + 2) x n exactly, also
  across wraps of SysTick's 24-bit counter;
- the cross-compiled solver, run on closed-loop states in flight order, gives the host
  float64 solver's commands within 1e-2 N and the same statuses, and the host's commands
  bit for bit in the same float type;
- the stack painted on the target agrees with the call-graph bound of the size report;
- problem data is const (flash), the workspace .bss, and nothing from libc but mem*;
- `mpcgen pil` end to end.

Generation uses the rho the host fixture chose (no re-tuning); the data is the same."""
import argparse
import json
import re

import numpy as np

from codegen.admm import MAX_ITER
import pytest

from codegen.render import GenerateOptions, data_arrays, generate
from firmware_sim.pil.costs import MARGIN_WORK
from firmware_sim.pil.cross import ALLOWED_UNDEFINED, Bounds, _run, _tool, build_firmware, size_report
from firmware_sim.pil.protocol import count_vectors
from firmware_sim.pil.qemu import run_firmware
from firmware_sim.sil.build import CompiledSolver
from firmware_sim.pil.runner import (add_pil_arguments, closed_loop_samples, compare, replay_on_host, run_on_target,
                                     run_pil)

SAMPLES = 12


@pytest.fixture(scope="module")
def tuned_config(config, generated):
    s = generated.data.settings
    return config.replace("solver", rho=[s.rho_input, s.rho_state])


@pytest.fixture(scope="module", params=["cortex-m4f", "cortex-m7"])
def cross(request, tuned_config, tmp_path_factory):
    out = tmp_path_factory.mktemp(request.param)
    g = generate(tuned_config, out / "solver", GenerateOptions(target=request.param))
    return g, build_firmware(g.out_dir, out / "build")


@pytest.fixture(scope="module")
def samples(tuned_config, prob, solver):
    return closed_loop_samples(tuned_config, prob, solver, SAMPLES)


@pytest.fixture(scope="module")
def on_target(cross, samples):
    return run_on_target(cross[1], samples)


# (n, body): loops of (body + 2) instructions per iteration.  The long ones run past 2^24 ticks
# (21 M instructions), so the count is only right if the counter's wraps are counted.
LOOPS = [(1000, 0), (3000, 0), (1000, 1), (3000, 1), (12_000_000, 0), (30_000_000, 0), (9_000_000, 1)]


def test_instruction_counter_counts_instructions(cross):
    build = cross[1]
    results, _ = run_firmware(build.elf, build.machine, count_vectors(build.layout, LOOPS), build.layout,
                              len(LOOPS), timeout_s=60)
    ins, wraps = results.instructions, results.records["wraps"]
    # exactly linear in n with the body's instruction count (one tick is 1.25 instructions)
    assert ins[1] - ins[0] == pytest.approx(2 * 2000, abs=1.25)
    assert ins[3] - ins[2] == pytest.approx(3 * 2000, abs=1.25)
    extra = ins - np.array([(body + 2) * n for n, body in LOOPS])
    short = extra[wraps == 0]
    assert short.size >= 4 and np.ptp(short) <= 1.25 and 0 < short.min() < 20    # call overhead only
    # the long loops wrapped the 24-bit counter (1-3 times) and still count to a few instructions:
    # each wrap adds the SysTick handler, a missed wrap would lose 2^24 x 1.25 = 21 M instructions
    assert np.all(wraps[4:] >= 1) and wraps[5] >= 2
    assert np.all(np.abs(extra[4:] - short.mean()) <= 1.25 + 12 * wraps[4:])


def test_target_commands_match_host(cross, samples, on_target, tuned_config, tmp_path):
    g, build = cross
    # the host solvers at the target's cap (derived from its budget): float64, and the folder itself
    cap = g.data.settings.max_iter
    assert cap < tuned_config.solver.max_iter, "the board's cap is one in time, not the robot file's"
    solver = CompiledSolver(generate(tuned_config.replace("solver", max_iter=cap), tmp_path / "host64").out_dir)
    host64 = replay_on_host(solver, samples)
    result = compare(on_target, host64, 1e-2)
    # off the cap float32 and float64 agree; at the board's cap a float32 solve stops on its
    # iterate (a board has no polish) while the host float64 one may have passed its check there
    off_cap = on_target.record.status != MAX_ITER
    assert off_cap.sum() >= len(off_cap) // 2, result
    assert np.abs(on_target.record.u - host64.u)[off_cap].max() <= 1e-2, result
    assert result["status_mismatches_off_cap"] == 0, result      # float64 may converge where float32 hits the cap
    its = on_target.record.iterations
    assert its.max() > 0 and (its == 0).any(), "the samples must exercise ADMM and the unconstrained optimum"
    lo, hi = g.data.prob.u_min + g.data.prob.u_trim, g.data.prob.u_max + g.data.prob.u_trim
    assert np.any(np.isclose(on_target.record.u, lo, atol=1e-4) | np.isclose(on_target.record.u, hi, atol=1e-4)), \
        "the samples must include saturated commands"
    # The same C in the same float type on the host: IEEE arithmetic without contraction or
    # reassociation (-std=c99, no fast-math) gives the same bits on both ISAs.
    same = replay_on_host(CompiledSolver(g.out_dir), samples)
    np.testing.assert_array_equal(on_target.record.u, same.u)
    np.testing.assert_array_equal(its, same.iterations)
    np.testing.assert_array_equal(on_target.record.status, same.status)


def test_instruction_counts_are_deterministic(on_target, samples):
    its, ins, passes = on_target.record.iterations, on_target.instructions, on_target.record.passes
    shortcut = (its == 0) & (passes == 0)
    same_work = ins[shortcut & ~samples.reset]        # warm-started, unconstrained optimum accepted
    assert same_work.size >= 3 and np.ptp(same_work) <= 1e-3 * same_work.min()
    assert ins[~shortcut].min() > same_work.max()     # every ADMM or polished solve costs more than the shortcut


def test_measured_cost_data_is_current(cross, on_target):
    """codegen/targets.toml's cost model (make target-costs) predicts these solves within the error it
    records: fails when a solver change makes the recorded costs, hence the derived cap, stale."""
    g, build = cross
    cost = g.target.solver_cost("float" if not build.layout.double else "double")
    assert cost is not None and (cost.nx, cost.nu) == (g.data.prob.nx, g.data.prob.nu)
    its, ins, passes = on_target.record.iterations, on_target.instructions, on_target.record.passes
    H = g.data.prob.horizon
    assert cost.per_pass is not None and g.data.settings.polish is not None     # the board polishes, priced
    model = cost.fixed_at(H) + cost.per_iteration_at(H) * its + cost.per_pass_at(H) * passes
    # the margin bounds every solve the size of one at a cap (firmware_sim/pil/costs.py MARGIN_WORK),
    # and a smaller one costs at most what the margin allows a solve of that size
    size = its + passes * cost.per_pass_at(H) / cost.per_iteration_at(H)
    floor = cost.fixed_at(H) + MARGIN_WORK * cost.per_iteration_at(H)
    over = ins / np.maximum(model, floor) - 1.0
    work = (its > 0) | (passes > 0)
    assert (size >= MARGIN_WORK).any() and over[work].max() <= cost.max_rel_error, (over[work], "run make target-costs")
    # a pass is priced at least at what it costs, in iterations of the cap
    pol = g.data.settings.polish
    assert pol.pass_cost * cost.per_iteration_at(H) >= pol.work_unit * cost.per_pass_at(H)
    np.testing.assert_array_less(its * pol.work_unit + pol.pass_cost * passes, g.data.settings.max_iter * pol.work_unit + 1)
    # and the cap it derives keeps a solve at the cap within one control period of instructions
    assert (1 + cost.max_rel_error) * (cost.fixed_at(H) + g.data.settings.max_iter * cost.per_iteration_at(H)) \
        <= g.data.prob.ts * g.target.clock_hz


def test_painted_stack_agrees_with_call_graph_bound(cross, on_target):
    report = size_report(cross[1])
    measured = on_target.measured_stack()
    assert measured is not None and measured <= report.stack_bytes    # the static bound holds...
    assert measured >= 0.9 * report.stack_bytes                       # ...and the worst chain runs
    assert report.stack_chain[0][0] == report.stack_entry == "mpc_solve"


def test_memory_placement_and_bounds(cross):
    g, build = cross
    report = size_report(build)
    bounds = Bounds()
    assert report.flash_bytes <= bounds.flash_bytes and report.ram_bytes <= bounds.ram_bytes
    assert report.stack_bytes <= bounds.stack_bytes
    assert report.forbidden == [] and set(report.undefined) <= set(ALLOWED_UNDEFINED)
    assert report.sections["data"] == 0
    # every problem array is read-only data of exactly its size; no initialised RAM at all
    symbols = {}
    for line in _run([_tool("nm"), "-S", "--defined-only", str(build.library)]).splitlines():
        parts = line.split()
        if len(parts) == 4:
            symbols[parts[3]] = (parts[2], int(parts[1], 16))
    size = 8 if build.layout.double else 4
    for a in data_arrays(g.data, "MPC"):
        assert symbols[f"mpc_{a['name']}"] == ("R", len(a["values"]) * size), a["name"]
    assert not [s for s, (kind, _) in symbols.items() if kind in "Dd"]
    assert sum(n for kind, n in symbols.values() if kind in "bB") == report.sections["bss"] == report.ram_bytes


def test_mpcgen_pil_end_to_end(tmp_path, capsys):
    # the shipped robot file as a user runs it: the board's own tuned rho (with the host double's
    # rho, two cold float32 steps end at the cap 5.6 N off; README, "An iteration cap in time")
    parser = argparse.ArgumentParser()
    add_pil_arguments(parser)
    out = tmp_path / "pil.json"
    args = parser.parse_args(["--mode", "solve", "--samples", "4", "--json", str(out)])
    assert run_pil(args) == 0
    report = json.loads(out.read_text())
    assert report["passed"] and report["target"] == "cortex-m4f" and report["samples"] == 4
    assert report["mode"] == "solve"
    assert report["max_abs_diff"] <= 1e-2 and report["status_mismatches_off_cap"] == 0
    assert report["same_precision"]["status_mismatches"] == 0
    assert report["same_precision"]["identical_commands"]
    assert 0 < report["instructions"]["median"] <= report["instructions"]["max"]
    assert report["flash_bytes"] <= 128 * 1024 and report["ram_bytes"] <= 32 * 1024
    assert report["stack_measured_bytes"] <= report["stack_bytes"] <= 1024
    assert [r["scenario"] for r in report["sample_runs"]] == ["tracking", "pulse"]
    assert "PASSED" in capsys.readouterr().out


def test_mpcgen_pil_scenario_and_cost_at_the_cap(tmp_path, capsys):
    """--scenario sawing: the flight's first steps in order (one cold start), the cost of one
    solve run to the cap on the hardest sample (it really spends the whole budget, iterations and
    priced polish passes, and costs more than every solve of the run), the same-float host build
    bit for bit, and the error against the exact optimum within the tolerance."""
    parser = argparse.ArgumentParser()
    add_pil_arguments(parser)
    out = tmp_path / "pil.json"
    args = parser.parse_args(["--mode", "solve", "--horizon", "10", "--scenario", "sawing", "--samples", "8",
                              "--json", str(out)])
    assert run_pil(args) == 0
    report = json.loads(out.read_text())
    assert report["passed"] and report["scenario"] == "sawing" and report["samples"] == 8
    assert report["sample_runs"] == [{"scenario": "sawing", "first_step": 0, "steps": 8, "t0_s": 0.0}]
    its = np.array(report["per_sample"]["target_iterations"])
    ins = np.array(report["per_sample"]["instructions"])
    cap = report["at_cap"]
    assert cap["status"] == "max_iter" and cap["polish_passes"] > 0 and cap["pass_cost"] >= 1
    assert 0 <= cap["max_iter"] * cap["work_unit"] - cap["budget_spent"] < cap["pass_cost"]   # all of it, to a pass
    assert its[cap["sample"]] == its.max() > 0
    # at least every flown solve (equal when a flown solve itself reached the board's derived cap)
    assert report["instructions_at_cap"] >= ins.max()
    lo, hi = its.argmin(), its.argmax()
    assert its[hi] > its[lo]
    assert report["same_precision"]["identical_commands"] and report["same_precision"]["status_mismatches"] == 0
    ex = report["exact_optimum"]
    assert not ex["infeasible_samples"] and ex["constrained_samples"] > 0
    assert ex["max_abs_diff"] <= 1e-2 and ex["commands_over_tolerance"] == 0
    assert report["stack_bytes"] <= 1024 and cap["stack_bytes"] <= 1024     # painted, with interrupt frames
    assert "at the cap" in capsys.readouterr().out


def test_firmware_refuses_vectors_of_another_solver(cross, samples):
    from dataclasses import replace

    from firmware_sim.pil import PilError
    from firmware_sim.pil.protocol import solve_vectors
    build = cross[1]
    other = replace(build.layout, double=not build.layout.double)
    vectors = solve_vectors(other, samples.x0[:2], samples.ref[:2], samples.reset[:2])
    with pytest.raises(PilError, match=r"exit status 11 .*made for another solver \(sizes or float type differ\)"):
        run_firmware(build.elf, build.machine, vectors, other, 2, timeout_s=30)
