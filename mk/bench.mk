# `make bench`: the solver benchmark (firmware_sim/bench/, `mpcgen bench`) on the default robot,
# H = 10, 20, 30: the generated C (float64, float32) against OSQP (Python; its generated C with the
# fixed rho of a sweep on the sequence, and with the rho of its first step) and DAQP on the
# tracking and sawing closed loops (issue 14: statistics over the constrained steps beside the
# all-step ones), plus the float32 solver's instructions per solve on the emulated Cortex-M4F.
# Today's single-sequence layout:  make bench BENCH_ARGS="--scenario pulse --pil"
# Writes BENCHMARKS.md, bench_time_vs_horizon.png and bench.json into BENCH_OUT (default: the
# repository root, where they are committed).  A few minutes on a 2-core machine.
# One generated folder instead:  make bench BENCH_ARGS="--solver generated_c/pruning_robot"
# (its own horizon and float type; no float32 or iteration-cap variant; --pil is refused with it).
# One BLAS thread: the offline rho tuning is 3-4x faster on a shared 2-core machine.
BENCH_OUT ?= .
BENCH_ARGS ?= --scenarios tracking,sawing --pil

.PHONY: bench
bench: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/mpcgen bench --out $(BENCH_OUT) --json $(BENCH_OUT)/bench.json $(BENCH_ARGS)

# `make bench-activity`: how constrained the sawing benchmark scenario is at H = 10, 20, 30 (input
# bounds active, active-set changes, hard-QP feasibility; issue 14).  Re-run after controller changes.
.PHONY: bench-activity
bench-activity: $(STAMP)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m firmware_sim.bench.activity sawing 10,20,30

# `make pil-worst`: every step of the tracking and sawing flights on the emulated boards, in order
# with the flight's warm start, and the cost of one solve at the iteration cap (issue 14): float32
# on the Cortex-M4F and double on the Cortex-M7, H = 10, 20, 30; JSON per run in PIL_WORST_OUT.
# About 2 min per run on a 2-core machine (12 runs).
PIL_WORST_OUT ?= $(OUT)/pil-worst
.PHONY: pil-worst
pil-worst: $(STAMP)
	mkdir -p $(PIL_WORST_OUT)
	set -e; for h in 10 20 30; do for s in tracking sawing; do for t in cortex-m4f cortex-m7; do \
	  OPENBLAS_NUM_THREADS=1 $(BIN)/mpcgen pil --mode solve --target $$t --horizon $$h --scenario $$s \
	    --json $(PIL_WORST_OUT)/$$t-$$s-H$$h.json; done; done; done
