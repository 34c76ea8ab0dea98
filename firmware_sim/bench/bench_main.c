/* bench_main.c: time one solver over a recorded sequence of QPs, in C (firmware_sim/bench/harness.py).
 *
 *   bench INPUT OUTPUT PASSES [cold]
 *
 * INPUT  (little-endian): int32 magic, int32 steps, int32 doubles per step; then the steps.
 * OUTPUT: int32 magic, steps, doubles per answer, passes; then int32 status[steps],
 *         int32 iterations[steps], int64 nanoseconds[passes][steps], double answer[steps][len].
 *
 * The sequence is replayed PASSES times after one untimed warm-up pass; every pass starts
 * from bench_adapter_reset() and warm-starts step to step as the flight computer would (with
 * "cold", the solver is reset before every step instead).  Only bench_adapter_solve() is
 * timed, with CLOCK_MONOTONIC.  Every pass must reproduce the first pass's iterations and
 * answers bit for bit (the solver is deterministic), or the run fails: that proves the reset
 * really restores the starting state and no pass measured different work.
 */
#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "bench_adapter.h"

#define BENCH_MAGIC 0x4250434dL /* "MPCB" */

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (int64_t)t.tv_sec * 1000000000LL + (int64_t)t.tv_nsec;
}

static int fail(const char *what, const char *path)
{
    fprintf(stderr, "bench: %s: %s\n", path, what);
    return 2;
}

static int write_all(FILE *f, const void *data, size_t size, size_t count)
{
    return fwrite(data, size, count, f) == count;
}

int main(int argc, char **argv)
{
    int32_t header[3], out_header[4];
    int steps, in_len, out_len, passes, cold, pass, k, status, iterations;
    double *inputs, *answers, *answer;
    int32_t *statuses, *iteration_counts;
    int64_t *times, start;
    FILE *f;

    if (argc < 4 || argc > 5 || (argc == 5 && strcmp(argv[4], "cold") != 0)) {
        fprintf(stderr, "usage: %s INPUT OUTPUT PASSES [cold]\n", argv[0]);
        return 2;
    }
    passes = atoi(argv[3]);
    cold = argc == 5;
    if (passes < 1) {
        return fail("PASSES must be at least 1", argv[3]);
    }
    f = fopen(argv[1], "rb");
    if (!f) {
        return fail("cannot open", argv[1]);
    }
    if (fread(header, sizeof header[0], 3, f) != 3 || header[0] != BENCH_MAGIC) {
        fclose(f);
        return fail("not a benchmark input file", argv[1]);
    }
    steps = header[1];
    in_len = header[2];
    if (steps < 1 || in_len != bench_adapter_input_length()) {
        fclose(f);
        return fail("step count or input length does not match this solver", argv[1]);
    }
    out_len = bench_adapter_output_length();
    inputs = malloc(sizeof *inputs * (size_t)steps * (size_t)in_len);
    answers = malloc(sizeof *answers * (size_t)steps * (size_t)out_len);
    answer = malloc(sizeof *answer * (size_t)out_len);
    statuses = malloc(sizeof *statuses * (size_t)steps);
    iteration_counts = malloc(sizeof *iteration_counts * (size_t)steps);
    times = malloc(sizeof *times * (size_t)steps * (size_t)passes);
    if (!inputs || !answers || !answer || !statuses || !iteration_counts || !times) {
        fclose(f);
        return fail("out of memory", argv[1]);
    }
    if (fread(inputs, sizeof *inputs, (size_t)steps * (size_t)in_len, f) != (size_t)steps * (size_t)in_len) {
        fclose(f);
        return fail("truncated", argv[1]);
    }
    fclose(f);

    /* pass -1 is the untimed warm-up (caches, branch predictors, clock ramp-up). */
    for (pass = -1; pass < passes; ++pass) {
        bench_adapter_reset();
        for (k = 0; k < steps; ++k) {
            if (cold) {
                bench_adapter_reset();
            }
            bench_adapter_load(inputs + (size_t)k * (size_t)in_len);
            start = now_ns();
            status = bench_adapter_solve(&iterations);
            if (pass >= 0) {
                times[(size_t)pass * (size_t)steps + (size_t)k] = now_ns() - start;
            }
            bench_adapter_output(answer);
            if (pass < 0) {
                statuses[k] = status;
                iteration_counts[k] = iterations;
                memcpy(answers + (size_t)k * (size_t)out_len, answer, sizeof *answer * (size_t)out_len);
            } else if (status != statuses[k] || iterations != iteration_counts[k]
                       || memcmp(answer, answers + (size_t)k * (size_t)out_len, sizeof *answer * (size_t)out_len) != 0) {
                fprintf(stderr, "bench: %s: pass %d step %d differs from the first pass\n",
                        bench_adapter_name(), pass, k);
                return 3;
            }
        }
    }

    f = fopen(argv[2], "wb");
    if (!f) {
        return fail("cannot write", argv[2]);
    }
    out_header[0] = (int32_t)BENCH_MAGIC;
    out_header[1] = steps;
    out_header[2] = out_len;
    out_header[3] = passes;
    if (!write_all(f, out_header, sizeof out_header[0], 4)
        || !write_all(f, statuses, sizeof *statuses, (size_t)steps)
        || !write_all(f, iteration_counts, sizeof *iteration_counts, (size_t)steps)
        || !write_all(f, times, sizeof *times, (size_t)steps * (size_t)passes)
        || !write_all(f, answers, sizeof *answers, (size_t)steps * (size_t)out_len)) {
        fclose(f);
        return fail("write failed", argv[2]);
    }
    if (fclose(f) != 0) {
        return fail("write failed", argv[2]);
    }
    free(inputs);
    free(answers);
    free(answer);
    free(statuses);
    free(iteration_counts);
    free(times);
    return 0;
}
