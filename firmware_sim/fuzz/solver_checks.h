/* solver_checks.h: the run-time guarantees of a generated solver (prefix "mpc"), checked after
 * every call by the sanitizer stress driver (stress_driver.c) and the libFuzzer harness
 * (fuzz_solver.c).  Header-only; include it once, after nothing else of the solver.
 *
 * Guarantees (issue 6, README "Reliability"):
 *  - the return value is the status, one of MPC_SOLVED .. MPC_NUMERICAL_ERROR;
 *  - NaN, Inf or |value| > MPC_INPUT_LIMIT anywhere in x0 or ref <=> MPC_INVALID_INPUT, with no
 *    iteration and exactly the safe command (hover trim) in u and in the whole input sequence;
 *  - every command and every entry of the input sequence is finite and inside the actuator
 *    bounds, in every status; u is the first stage of the sequence;
 *  - the iteration count is within [0, MPC_MAX_ITER] (MPC_MAX_ITER_REACHED: exactly the cap);
 *  - prim_res, dual_res and objective are finite; the cost trace has one finite entry per
 *    iteration, up to its length argument, and nothing is written past min(iterations, length);
 *  - a NULL x0, ref or u <=> MPC_INVALID_INPUT, nothing written through it, the safe sequence
 *    (null_argument_check);
 *  - the inputs x0 and ref are not modified.
 */
#ifndef SOLVER_CHECKS_H
#define SOLVER_CHECKS_H

#include <float.h>
#include <string.h>

#include "mpc_solver.h"
#include "mpc_data.h"

#if MPC_FLOAT_IS_DOUBLE
#define CHECK_REAL_MAX DBL_MAX
#else
#define CHECK_REAL_MAX FLT_MAX
#endif

#define CHECK_TRACE_SENTINEL ((mpc_float)-12345.0)

/* 1 for a finite value (false for NaN and +-Inf). */
static int check_finite(mpc_float v)
{
    return v >= -CHECK_REAL_MAX && v <= CHECK_REAL_MAX;
}

/* 1 when the solver must accept x0 and ref (every entry finite and within the limit). */
static int check_input_is_valid(const mpc_float x0[MPC_NX], const mpc_float ref[MPC_NXH])
{
    const mpc_float limit = (mpc_float)MPC_INPUT_LIMIT;
    int i;
    for (i = 0; i < MPC_NX; ++i) {
        if (!(x0[i] >= -limit && x0[i] <= limit)) {
            return 0;
        }
    }
    for (i = 0; i < MPC_NXH; ++i) {
        if (!(ref[i] >= -limit && ref[i] <= limit)) {
            return 0;
        }
    }
    return 1;
}

/* Counts over a run (printed by the stress driver). */
typedef struct {
    long solves;            /* calls checked */
    long status[4];         /* calls per status MPC_SOLVED .. MPC_NUMERICAL_ERROR */
    long traced;            /* calls through mpc_solve_trace */
    long resets;            /* mpc_reset calls */
    long null_calls;        /* calls with a NULL argument (null_argument_check) */
    int max_iterations;     /* largest info.iterations seen */
} check_tally;

/* Check one call: x0_copy/ref_copy are the inputs as they were before the call, trace the cost
 * buffer of MPC_COST_TRACE_LEN entries pre-filled with CHECK_TRACE_SENTINEL (or NULL) of which the
 * solver was given trace_len.  Returns NULL when every guarantee holds, else the first one broken. */
static const char *check_solve(const mpc_float x0[MPC_NX], const mpc_float ref[MPC_NXH],
                               const mpc_float x0_copy[MPC_NX], const mpc_float ref_copy[MPC_NXH],
                               int rc, const mpc_float u[MPC_NU], const mpc_info *info,
                               const mpc_float *trace, int trace_len, check_tally *tally)
{
    const mpc_float *seq = mpc_input_sequence();
    const int valid = check_input_is_valid(x0_copy, ref_copy);
    int i;
    if (memcmp(x0, x0_copy, sizeof(mpc_float) * MPC_NX) != 0 || memcmp(ref, ref_copy, sizeof(mpc_float) * MPC_NXH) != 0) {
        return "the solver modified its inputs";
    }
    if (rc != info->status) {
        return "return value differs from info.status";
    }
    if (rc < MPC_SOLVED || rc > MPC_NUMERICAL_ERROR) {
        return "unknown status";
    }
    if (valid != (rc != MPC_INVALID_INPUT)) {
        return valid ? "valid input rejected" : "invalid input (NaN, Inf or above the limit) accepted";
    }
    if (info->iterations < 0 || info->iterations > MPC_MAX_ITER) {
        return "iteration count outside [0, MPC_MAX_ITER]";
    }
    if (rc == MPC_MAX_ITER_REACHED && info->iterations != MPC_MAX_ITER) {
        return "MAX_ITER_REACHED before the cap";
    }
    if (rc == MPC_INVALID_INPUT && info->iterations != 0) {
        return "iterations ran on invalid input";
    }
    if (!check_finite(info->prim_res) || !check_finite(info->dual_res) || !check_finite(info->objective)) {
        return "non-finite residual or objective in info";
    }
    for (i = 0; i < MPC_NU; ++i) {
        if (!check_finite(u[i]) || !(u[i] >= mpc_u_lo_abs[i] && u[i] <= mpc_u_hi_abs[i])) {
            return "command not finite or outside the actuator bounds";
        }
        if (u[i] != seq[i]) {
            return "command differs from the first stage of the input sequence";
        }
    }
    for (i = 0; i < MPC_N; ++i) {
        const mpc_float v = seq[i];
        if (!check_finite(v) || !(v >= mpc_u_lo_abs[i % MPC_NU] && v <= mpc_u_hi_abs[i % MPC_NU])) {
            return "input sequence not finite or outside the actuator bounds";
        }
        if ((rc == MPC_INVALID_INPUT || rc == MPC_NUMERICAL_ERROR) && v != mpc_safe_u[i % MPC_NU]) {
            return "invalid input or numerical error without the safe command";
        }
    }
    if (trace) {
        const int written = info->iterations < trace_len ? info->iterations : (trace_len > 0 ? trace_len : 0);
        for (i = 0; i < MPC_COST_TRACE_LEN; ++i) {
            if (i < written && rc != MPC_NUMERICAL_ERROR && !check_finite(trace[i])) {
                return "non-finite cost trace entry";
            }
            if (i >= written && trace[i] != CHECK_TRACE_SENTINEL) {
                return "cost trace written past min(info.iterations, cost_trace_len)";
            }
        }
        tally->traced += 1;
    }
    tally->solves += 1;
    tally->status[rc] += 1;
    if (info->iterations > tally->max_iterations) {
        tally->max_iterations = info->iterations;
    }
    return 0;
}

/* One checked call, as both drivers make it: keep copies of the inputs (x0_copy, ref_copy receive
 * them), pre-fill the trace buffer (MPC_COST_TRACE_LEN entries) with the sentinel when tracing,
 * call mpc_solve_trace with trace_len or mpc_solve, and check every guarantee.  *rc receives the
 * status; returns check_solve's verdict. */
static const char *checked_call(mpc_float x0[MPC_NX], mpc_float ref[MPC_NXH],
                                mpc_float x0_copy[MPC_NX], mpc_float ref_copy[MPC_NXH],
                                mpc_float u[MPC_NU], mpc_info *info, mpc_float *trace, int trace_len,
                                int *rc, check_tally *tally)
{
    int i;
    for (i = 0; i < MPC_NX; ++i) {
        x0_copy[i] = x0[i];
    }
    for (i = 0; i < MPC_NXH; ++i) {
        ref_copy[i] = ref[i];
    }
    if (trace) {
        for (i = 0; i < MPC_COST_TRACE_LEN; ++i) {
            trace[i] = CHECK_TRACE_SENTINEL;
        }
        *rc = mpc_solve_trace(x0, ref, u, info, trace, trace_len);
    } else {
        *rc = mpc_solve(x0, ref, u, info);
    }
    return check_solve(x0, ref, x0_copy, ref_copy, *rc, u, info, trace, trace_len, tally);
}

/* A call with one NULL argument (which: 0 x0, 1 ref, 2 u; info NULL too when drop_info): must be
 * MPC_INVALID_INPUT with no iteration and the safe sequence, and write nothing through the NULL
 * (a write would crash or show up under ASan).  u, when passed, must get the safe command.
 * Returns NULL when it holds, else what broke. */
static const char *null_argument_check(const mpc_float x0[MPC_NX], const mpc_float ref[MPC_NXH],
                                       mpc_float u[MPC_NU], int which, int drop_info)
{
    mpc_info info;
    const mpc_float *seq;
    int rc, i;
    memset(&info, 0x5a, sizeof info);
    rc = mpc_solve(which == 0 ? 0 : x0, which == 1 ? 0 : ref, which == 2 ? 0 : u, drop_info ? 0 : &info);
    if (rc != MPC_INVALID_INPUT) {
        return "NULL argument not rejected with MPC_INVALID_INPUT";
    }
    if (!drop_info && (info.status != rc || info.iterations != 0)) {
        return "NULL argument: info not filled (status, no iteration)";
    }
    seq = mpc_input_sequence();
    for (i = 0; i < MPC_N; ++i) {
        if (seq[i] != mpc_safe_u[i % MPC_NU]) {
            return "NULL argument without the safe sequence";
        }
    }
    for (i = 0; which != 2 && i < MPC_NU; ++i) {
        if (u[i] != mpc_safe_u[i]) {
            return "NULL argument without the safe command in u";
        }
    }
    return 0;
}

#endif /* SOLVER_CHECKS_H */
