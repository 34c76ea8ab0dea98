/* fuzz_solver.c: libFuzzer harness for the C API of a generated solver (prefix "mpc").
 * Build: clang -fsanitize=fuzzer,address,undefined -I<generated folder> -I<this folder>
 *        fuzz_solver.c <folder>/mpc_solver.c <folder>/mpc_data.c   (see firmware_sim/fuzz/build.py)
 *
 * Input layout (any length; missing bytes read as zero):
 *   byte 0   mode: bit 0-1 how the values are read (0, 3: raw mpc_float bytes; 1: scaled 16-bit
 *            integers; 2: scaled state, raw reference), bit 2 cost trace on, bit 3 first a call
 *            with one NULL argument (x0, ref or u by byte 1 mod 3; solver_checks.h
 *            null_argument_check), bits 4-5 closed-loop steps after the first solve (0-3, warm
 *            starts on the solver's own linear model)
 *   byte 1   scales of the 16-bit values: bits 0-2 state, bits 3-5 reference, as multiples of the
 *            state bounds from SCALES
 *   then     the NX state values, then the NXH reference values (r_1 .. r_H)
 * Scaled value i: x_trim + (int16 / 32767) * scale * bound_i; raw: the bytes as mpc_float.
 * The workspace is reset first, so that each input replays on its own.  A broken guarantee
 * (solver_checks.h) aborts: libFuzzer keeps the input as a crash file.
 */
#include <stddef.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "solver_checks.h"

static const double SCALES[8] = {0.0, 0.01, 0.5, 1.0, 1.5, 10.0, 1e3, 1e9};

typedef struct {
    const uint8_t *data;      /* the fuzzer's bytes */
    size_t size;              /* their number */
    size_t pos;               /* next byte to read */
} byte_reader;

static uint8_t read_byte(byte_reader *r)
{
    return r->pos < r->size ? r->data[r->pos++] : 0;
}

static mpc_float read_raw(byte_reader *r)
{
    unsigned char b[sizeof(mpc_float)];
    mpc_float v;
    size_t i;
    for (i = 0; i < sizeof b; ++i) {
        b[i] = read_byte(r);
    }
    memcpy(&v, b, sizeof v);
    return v;
}

static double bound_of(int i)
{
    const double lo = mpc_x_min[i] < 0 ? -mpc_x_min[i] : mpc_x_min[i], hi = mpc_x_max[i];
    return lo > hi ? lo : hi;
}

/* x_trim + (int16 / 32767) * scale * bound, saturated at the input limit. */
static mpc_float read_scaled(byte_reader *r, int state, double scale)
{
    const int lo = read_byte(r);
    const int hi = read_byte(r);
    const int16_t q = (int16_t)(uint16_t)(lo | (hi << 8));
    double v = mpc_x_trim[state] + ((double)q / 32767.0) * scale * bound_of(state);
    if (v > MPC_INPUT_LIMIT) {
        v = MPC_INPUT_LIMIT;
    } else if (v < -MPC_INPUT_LIMIT) {
        v = -MPC_INPUT_LIMIT;
    }
    return (mpc_float)v;
}

static void fail(const char *broken, int step, int rc, const mpc_float *x0, const mpc_float *ref)
{
    int i;
    fprintf(stderr, "fuzz_solver: step %d: %s (status %d)\nx0:", step, broken, rc);
    for (i = 0; i < MPC_NX; ++i) {
        fprintf(stderr, " %.9g", (double)x0[i]);
    }
    fprintf(stderr, "\nref[0..NX):");
    for (i = 0; i < MPC_NX; ++i) {
        fprintf(stderr, " %.9g", (double)ref[i]);
    }
    fprintf(stderr, "\n");
    abort();
}

#ifdef FUZZ_REPLAY_MAIN
static long replay_status[4];      /* solves per status over the replayed files */
static long replay_iterations;     /* their iterations */
#endif

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static mpc_float x0[MPC_NX], ref[MPC_NXH], x0_copy[MPC_NX], ref_copy[MPC_NXH], u[MPC_NU];
    static mpc_float trace[MPC_COST_TRACE_LEN];
    byte_reader r = {data, size, 0};
    const int mode = read_byte(&r);
    const int scales = read_byte(&r);
    const int encoding = mode & 3;
    const int use_trace = (mode >> 2) & 1;
    const int steps = 1 + ((mode >> 4) & 3);
    check_tally tally;
    mpc_info info;
    int i, j, step;

    memset(&tally, 0, sizeof tally);
    for (i = 0; i < MPC_NX; ++i) {
        x0[i] = encoding == 1 || encoding == 2 ? read_scaled(&r, i, SCALES[scales & 7]) : read_raw(&r);
    }
    for (i = 0; i < MPC_NXH; ++i) {
        ref[i] = encoding == 1 ? read_scaled(&r, i % MPC_NX, SCALES[(scales >> 3) & 7]) : read_raw(&r);
    }
    mpc_reset();
    if ((mode >> 3) & 1) {
        const char *broken = null_argument_check(x0, ref, u, scales % 3, (scales >> 6) & 1);
        if (broken) {
            fail(broken, -1, MPC_INVALID_INPUT, x0, ref);
        }
    }
    for (step = 0; step < steps; ++step) {
        const char *broken;
        int rc;
        broken = checked_call(x0, ref, x0_copy, ref_copy, u, &info, use_trace ? trace : 0, MPC_COST_TRACE_LEN, &rc,
                              &tally);
        if (broken) {
            fail(broken, step, rc, x0_copy, ref_copy);
        }
#ifdef FUZZ_REPLAY_MAIN
        replay_status[rc] += 1;
        replay_iterations += info.iterations;
#endif
        if (rc == MPC_INVALID_INPUT) {
            break;
        }
        /* next measured state: the solver's model driven by its own command */
        {
            double next[MPC_NX];
            for (i = 0; i < MPC_NX; ++i) {
                double acc = mpc_x_trim[i];
                for (j = 0; j < MPC_NX; ++j) {
                    acc += mpc_A[i * MPC_NX + j] * ((double)x0[j] - mpc_x_trim[j]);
                }
                for (j = 0; j < MPC_NU; ++j) {
                    acc += mpc_B[i * MPC_NU + j] * ((double)u[j] - mpc_u_trim[j]);
                }
                next[i] = acc;
            }
            for (i = 0; i < MPC_NX; ++i) {
                x0[i] = (mpc_float)next[i];
            }
        }
    }
    return 0;
}

#ifdef FUZZ_REPLAY_MAIN
/* Without libFuzzer (e.g. gcc -fsanitize=address,undefined -DFUZZ_REPLAY_MAIN): run each file
 * given on the command line once, then print the statuses as one JSON line. */
int main(int argc, char **argv)
{
    static uint8_t buf[1 << 16];
    int a;
    for (a = 1; a < argc; ++a) {
        FILE *f = fopen(argv[a], "rb");
        size_t n;
        if (!f) {
            fprintf(stderr, "fuzz_solver: cannot open %s\n", argv[a]);
            return 2;
        }
        n = fread(buf, 1, sizeof buf, f);
        fclose(f);
        LLVMFuzzerTestOneInput(buf, n);
    }
    printf("{\"files\": %d, \"solved\": %ld, \"max_iter\": %ld, \"invalid_input\": %ld, "
           "\"numerical_error\": %ld, \"iterations\": %ld}\n", argc - 1, replay_status[0], replay_status[1],
           replay_status[2], replay_status[3], replay_iterations);
    return 0;
}
#endif
