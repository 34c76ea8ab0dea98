/* bench_adapter.h: what the benchmark main needs from one solver (firmware_sim/bench/harness.py).
 *
 * One adapter per solver family is linked with bench_main.c: adapter_generated.c (the mpcgen
 * solver, float or double) and adapter_osqp.c (OSQP's own generated C).  Only
 * bench_adapter_solve() is inside the timed region; loading the step's input and reading the
 * answer back are outside it.
 */
#ifndef BENCH_ADAPTER_H
#define BENCH_ADAPTER_H

/* Doubles per step in the input file (the QP's parameters as the solver takes them). */
int bench_adapter_input_length(void);

/* Doubles per step in the answer: the whole input sequence U (H x NU, row-major). */
int bench_adapter_output_length(void);

/* Start from cold (called before every pass over the sequence, outside the timed region). */
void bench_adapter_reset(void);

/* Copy (and, for a float32 solver, convert) one step's input into the solver's own buffers. */
void bench_adapter_load(const double *input);

/* Solve the loaded QP: the timed call.  Writes the iteration count; returns the solver's
 * own status code. */
int bench_adapter_solve(int *iterations);

/* The answer of the last solve, as doubles. */
void bench_adapter_output(double *output);

/* Name of the solver, for the log. */
const char *bench_adapter_name(void);

#endif /* BENCH_ADAPTER_H */
