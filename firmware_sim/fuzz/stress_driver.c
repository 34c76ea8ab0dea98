/* stress_driver.c: many solves of a generated solver (prefix "mpc") on random and extreme
 * inputs, every call checked against the guarantees of solver_checks.h.  Built by
 * tests/test_sanitizers.py with gcc -fsanitize=address,undefined (and run under valgrind), so
 * that undefined behaviour, out-of-bounds accesses and uninitialised reads also fail.
 *
 *   stress_driver COUNT SEED      -> one JSON line of counts on stdout; exit 0, or 1 with the
 *                                    broken guarantee and the offending input on stderr.
 *
 * Kinds of input (chosen per call): closed-loop sequences on the linear model (warm starts),
 * states inside / outside the bounds, log-uniform magnitudes up to the input limit, special
 * values (+-0, limit, just above it, FLT/DBL_MAX, subnormals, Inf, quiet and signalling NaN),
 * one non-finite entry among valid ones, random bit patterns, extreme references; a NULL x0,
 * ref or u now and then (null_argument_check), and cost traces shorter than the iterations.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>

#include "solver_checks.h"

#if MPC_FLOAT_IS_DOUBLE
typedef uint64_t bits_t;
#define REAL_EPSILON DBL_EPSILON
#define REAL_MIN DBL_MIN
#define REAL_MAX DBL_MAX
static const bits_t BITS_INF = 0x7ff0000000000000ull, BITS_QNAN = 0x7ff8000000000000ull,
                    BITS_SNAN = 0x7ff0000000000001ull, BITS_DENORM = 0x0000000000000001ull,
                    BITS_SIGN = 0x8000000000000000ull;
#else
typedef uint32_t bits_t;
#define REAL_EPSILON FLT_EPSILON
#define REAL_MIN FLT_MIN
#define REAL_MAX FLT_MAX
static const bits_t BITS_INF = 0x7f800000u, BITS_QNAN = 0x7fc00000u, BITS_SNAN = 0x7f800001u,
                    BITS_DENORM = 0x00000001u, BITS_SIGN = 0x80000000u;
#endif

static uint64_t rng_state;

/* splitmix64: a small, well-mixed generator, reproducible from the seed */
static uint64_t next_u64(void)
{
    uint64_t z = (rng_state += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

static double uniform(double lo, double hi)
{
    return lo + (hi - lo) * ((double)(next_u64() >> 11) * (1.0 / 9007199254740992.0));
}

static int below(int n)
{
    return (int)(next_u64() % (uint64_t)n);
}

static mpc_float from_bits(bits_t b)
{
    mpc_float v;
    memcpy(&v, &b, sizeof v);
    return v;
}

static double bound_of(int i)
{
    const double lo = mpc_x_min[i], hi = mpc_x_max[i];
    return (lo < 0 ? -lo : lo) > hi ? (lo < 0 ? -lo : lo) : hi;
}

/* 10^e for e in [-6, 12] without libm */
static double pow10i(int e)
{
    double v = 1.0;
    while (e > 0) { v *= 10.0; --e; }
    while (e < 0) { v /= 10.0; ++e; }
    return v;
}

static mpc_float special_value(void)
{
    const mpc_float limit = (mpc_float)MPC_INPUT_LIMIT;
    const mpc_float sign = below(2) ? (mpc_float)1 : (mpc_float)-1;
    switch (below(12)) {
    case 0: return (mpc_float)0;
    case 1: return from_bits(BITS_SIGN);                                  /* -0 */
    case 2: return sign * limit;                                          /* exactly the limit: valid */
    case 3: return sign * (limit + limit * (mpc_float)(8 * REAL_EPSILON));  /* just above: invalid */
    case 4: return sign * (mpc_float)REAL_MAX;
    case 5: return sign * from_bits(BITS_DENORM);
    case 6: return sign * (mpc_float)REAL_MIN;
    case 7: return from_bits(BITS_INF);
    case 8: return from_bits(BITS_INF | BITS_SIGN);
    case 9: return from_bits(BITS_QNAN);
    case 10: return from_bits(BITS_SNAN);
    default: return sign * (mpc_float)uniform(0.0, 1.0) * limit;
    }
}

static mpc_float random_bits(void)
{
    return from_bits((bits_t)next_u64());
}

/* A state within `scale` times the state bounds around the trim. */
static void random_state(mpc_float x[MPC_NX], double scale)
{
    int i;
    for (i = 0; i < MPC_NX; ++i) {
        x[i] = (mpc_float)(mpc_x_trim[i] + uniform(-scale, scale) * bound_of(i));
    }
}

/* A constant set-point reference: the first half of the states (angles) within `scale` of
 * their bounds, the rest (rates) zero. */
static void set_point(mpc_float ref[MPC_NXH], double scale)
{
    mpc_float r[MPC_NX];
    int i, k;
    for (i = 0; i < MPC_NX; ++i) {
        r[i] = (mpc_float)(mpc_x_trim[i] + (i < MPC_NX / 2 ? uniform(-scale, scale) * bound_of(i) : 0.0));
    }
    for (k = 0; k < MPC_H; ++k) {
        for (i = 0; i < MPC_NX; ++i) {
            ref[k * MPC_NX + i] = r[i];
        }
    }
}

/* x <- A (x - x_trim) + B (u - u_trim) + x_trim + a small random disturbance: the solver's
 * own model in the loop, so that consecutive calls exercise the warm start. */
static void step_model(mpc_float x[MPC_NX], const mpc_float u[MPC_NU])
{
    double next[MPC_NX];
    int i, j;
    for (i = 0; i < MPC_NX; ++i) {
        double acc = 0.0;
        for (j = 0; j < MPC_NX; ++j) {
            acc += mpc_A[i * MPC_NX + j] * (x[j] - mpc_x_trim[j]);
        }
        for (j = 0; j < MPC_NU; ++j) {
            acc += mpc_B[i * MPC_NU + j] * (u[j] - mpc_u_trim[j]);
        }
        next[i] = acc + mpc_x_trim[i] + uniform(-0.01, 0.01) * bound_of(i);
    }
    for (i = 0; i < MPC_NX; ++i) {
        x[i] = (mpc_float)next[i];
    }
}

static void dump(const char *what, const mpc_float *v, int n)
{
    int i;
    fprintf(stderr, "%s:", what);
    for (i = 0; i < n; ++i) {
        fprintf(stderr, " %.9g", (double)v[i]);
    }
    fprintf(stderr, "\n");
}

int main(int argc, char **argv)
{
    static mpc_float x0[MPC_NX], ref[MPC_NXH], x0_copy[MPC_NX], ref_copy[MPC_NXH], u[MPC_NU];
    static mpc_float loop_x[MPC_NX], loop_ref[MPC_NXH];
    mpc_float *trace;
    check_tally tally;
    mpc_info info;
    long count, call;
    int loop_left = 0;
    int i, k;

    if (argc != 3) {
        fprintf(stderr, "usage: %s COUNT SEED\n", argv[0]);
        return 2;
    }
    count = strtol(argv[1], 0, 10);
    rng_state = (uint64_t)strtoull(argv[2], 0, 10);
    trace = (mpc_float *)malloc(sizeof(mpc_float) * MPC_COST_TRACE_LEN);   /* exact size: ASan sees overruns */
    if (!trace) {
        return 2;
    }
    memset(&tally, 0, sizeof tally);

    for (call = 0; call < count; ++call) {
        int kind = below(100);
        int use_trace = below(4) == 0;
        /* mostly the whole buffer; else a shorter length (nothing may be written past it) */
        int trace_len = below(3) ? MPC_COST_TRACE_LEN : below(MPC_COST_TRACE_LEN + 1) - below(2);
        int rc;
        const char *broken;
        if (loop_left > 0) {
            kind = -1;                                     /* continue the closed loop */
        }
        if (kind < 3) {                                    /* closed loop on the model, warm (~40 %) */
            if (loop_left == 0) {
                loop_left = 5 + below(40);
                random_state(loop_x, below(2) ? 0.8 : 3.0);
                set_point(loop_ref, 0.5);
            }
            --loop_left;
            memcpy(x0, loop_x, sizeof x0);
            memcpy(ref, loop_ref, sizeof ref);
        } else if (kind < 23) {                            /* inside the bounds */
            random_state(x0, 1.0);
            set_point(ref, 0.5);
        } else if (kind < 38) {                            /* outside the bounds, 1..10x */
            random_state(x0, uniform(1.0, 10.0));
            set_point(ref, uniform(0.5, 5.0));
        } else if (kind < 51) {                            /* log-uniform magnitudes up to the limit */
            for (i = 0; i < MPC_NX; ++i) {
                double m = pow10i(below(16) - 6) * uniform(0.1, 1.0);
                x0[i] = (mpc_float)((below(2) ? 1.0 : -1.0) * (m < MPC_INPUT_LIMIT ? m : MPC_INPUT_LIMIT));
            }
            set_point(ref, 0.5);
        } else if (kind < 69) {                            /* special values mixed with valid ones */
            random_state(x0, 1.0);
            set_point(ref, 0.5);
            for (k = 0; k < 1 + below(4); ++k) {
                if (below(2)) {
                    x0[below(MPC_NX)] = special_value();
                } else {
                    ref[below(MPC_NXH)] = special_value();
                }
            }
        } else if (kind < 81) {                            /* one non-finite entry anywhere */
            random_state(x0, 1.0);
            set_point(ref, 0.5);
            k = below(MPC_NX + MPC_NXH);
            (k < MPC_NX ? x0 : ref)[k < MPC_NX ? k : k - MPC_NX] =
                from_bits(below(3) == 0 ? BITS_QNAN : (below(2) ? BITS_INF : (BITS_INF | BITS_SIGN)));
        } else if (kind < 91) {                            /* arbitrary bit patterns */
            for (i = 0; i < MPC_NX; ++i) {
                x0[i] = random_bits();
            }
            for (i = 0; i < MPC_NXH; ++i) {
                ref[i] = below(2) ? random_bits() : (mpc_float)0;
            }
        } else {                                           /* extreme references, sane state */
            random_state(x0, 1.0);
            for (i = 0; i < MPC_NXH; ++i) {
                ref[i] = (mpc_float)((below(2) ? 1.0 : -1.0) * uniform(0.0, 1.0) * MPC_INPUT_LIMIT);
            }
        }
        if (below(50) == 0) {
            mpc_reset();
            tally.resets += 1;
        }
        if (below(40) == 0) {                              /* a NULL argument (warm start kept) */
            broken = null_argument_check(x0, ref, u, below(3), below(2));
            if (broken) {
                fprintf(stderr, "stress_driver: call %ld: %s\n", call, broken);
                free(trace);
                return 1;
            }
            tally.null_calls += 1;
        }
        broken = checked_call(x0, ref, x0_copy, ref_copy, u, &info, use_trace ? trace : 0, trace_len, &rc, &tally);
        if (broken) {
            fprintf(stderr, "stress_driver: call %ld: %s (status %d, iterations %d)\n", call, broken, rc,
                    info.iterations);
            dump("x0", x0_copy, MPC_NX);
            dump("ref", ref_copy, MPC_NXH);
            dump("u", u, MPC_NU);
            free(trace);
            return 1;
        }
        if (kind < 3) {
            step_model(loop_x, u);
            if (!check_input_is_valid(loop_x, loop_ref)) {
                loop_left = 0;
            }
        }
    }
    free(trace);
    printf("{\"solves\": %ld, \"solved\": %ld, \"max_iter\": %ld, \"invalid_input\": %ld, "
           "\"numerical_error\": %ld, \"traced\": %ld, \"resets\": %ld, \"null_calls\": %ld, \"max_iterations\": %d, "
           "\"horizon\": %d, \"double\": %d}\n",
           tally.solves, tally.status[0], tally.status[1], tally.status[2], tally.status[3], tally.traced,
           tally.resets, tally.null_calls, tally.max_iterations, MPC_H, MPC_FLOAT_IS_DOUBLE);
    return 0;
}
