/* pil_main.c: processor-in-the-loop test firmware for the generated solver (prefix mpc).
 *
 * Reads test vectors from the host file "vectors.bin" through semihosting, runs them in
 * order and writes one result per vector to "results.bin" (both in QEMU's working folder).
 * The layout is shared with firmware_sim/pil/protocol.py; all fields are little-endian.
 *
 *   vectors.bin: pil_header, then `count` records of
 *     mode PIL_MODE_SOLVE: pil_solve_vector (x0 and reference, as mpc_solve takes them);
 *     mode PIL_MODE_STEP: pil_solve_vector read as (y, reference), as mpc_step takes them
 *       (solvers generated with [estimator] only: the whole controller, estimator and all);
 *     mode PIL_MODE_COUNT: pil_count_vector (a known loop, to check the counter).
 *   results.bin: pil_header (magic PIL_RESULT_MAGIC, overhead_ticks set), then `count`
 *     pil_result records (mode PIL_MODE_STEP: pil_step_result, the result and the board's
 *     disturbance estimate after the step).
 *
 * Solves are warm-started from one to the next as in flight, unless a vector asks for a reset;
 * in step mode the estimator state (estimate, buffer of sent commands) lives on the board from
 * one step to the next, and a reset also clears it (mpc_estimator_reset).
 */
#include "mpc_solver.h"
#include "pil_target.h"

#define PIL_VECTOR_MAGIC 0x56484950u    /* "PIHV" */
#define PIL_RESULT_MAGIC 0x52484950u    /* "PIHR" */
#define PIL_VERSION 2u
#define PIL_MODE_SOLVE 1u
#define PIL_MODE_COUNT 2u
#define PIL_MODE_STEP 3u
#define PIL_FLAG_RESET 1u               /* mpc_reset() (step mode: and mpc_estimator_reset()) first */

typedef struct {
    uint32_t magic;           /* PIL_VECTOR_MAGIC or PIL_RESULT_MAGIC */
    uint32_t version;         /* PIL_VERSION */
    uint32_t mode;            /* PIL_MODE_SOLVE, PIL_MODE_STEP or PIL_MODE_COUNT */
    uint32_t count;           /* records that follow */
    uint32_t nx;              /* MPC_NX of the solver the vectors are for */
    uint32_t nu;              /* MPC_NU */
    uint32_t nxh;             /* MPC_NXH */
    uint32_t float_bytes;     /* sizeof(mpc_float) */
    uint32_t record_bytes;    /* size of one vector (or result) record */
    uint32_t overhead_ticks;  /* results: ticks of an empty measurement, to subtract */
} pil_header;

typedef struct {
    uint32_t flags;           /* PIL_FLAG_RESET */
    uint32_t reserved;        /* keeps the floats 8-byte aligned */
    mpc_float x0[MPC_NX];     /* measured absolute state (step mode: the measurement y) */
    mpc_float ref[MPC_NXH];   /* reference r_1..r_H, row-major */
} pil_solve_vector;

typedef struct {
    uint32_t n;               /* loop iterations, >= 1 */
    uint32_t body;            /* nops in the loop body (0 or 1) */
} pil_count_vector;

typedef struct {
    uint32_t ticks_lo;        /* SysTick ticks of the measured call, low word */
    uint32_t ticks_hi;        /* high word */
    uint32_t stack_bytes;     /* stack used below the caller by the measured call */
    int32_t status;           /* info.status (solve mode) */
    int32_t iterations;       /* info.iterations (solve mode) */
    uint32_t wraps;           /* SysTick wraps during the call: each stacked an interrupt
                                 frame on the measured call's stack */
    int32_t passes;           /* info.polish_passes (solve mode) */
    uint32_t pad;             /* keeps the floats 8-byte aligned */
    mpc_float u[MPC_NU];      /* first command, absolute */
    mpc_float objective;      /* info.objective */
} pil_result;

#ifdef MPC_ESTIMATOR
typedef struct {
    pil_result r;             /* as in solve mode, of mpc_step */
    mpc_float d[MPC_ND];      /* mpc_disturbance() after the step */
} pil_step_result;
#endif

static pil_solve_vector solve_vector;      /* in .bss: the stack holds only the solver's use */
static pil_result result;
#ifdef MPC_ESTIMATOR
static pil_step_result step_result;
#endif

static int fail(int code, const char *why)
{
    pil_print("pil: ");
    pil_print(why);
    pil_print("\n");
    return code;
}

static void clear_result(void)
{
    uint32_t i;
    unsigned char *b = (unsigned char *)&result;
    for (i = 0; i < sizeof result; ++i) {
        b[i] = 0;
    }
}

/* The measured call took t1 - t0 ticks; a wrap in between means the SysTick interrupt ran on
 * top of it. */
static void store_ticks(uint64_t t0, uint64_t t1)
{
    const uint64_t ticks = t1 - t0;
    result.ticks_lo = (uint32_t)ticks;
    result.ticks_hi = (uint32_t)(ticks >> 32);
    result.wraps = (uint32_t)((t1 >> 24) - (t0 >> 24));
}

/* What a measured call leaves in the result: its stack depth, ticks and the solver's info (the
 * stack and the clock are read right around the call, in the caller). */
static void store_measurement(uintptr_t sp, uint64_t t0, uint64_t t1, const mpc_info *info)
{
    result.stack_bytes = pil_stack_used(sp);
    store_ticks(t0, t1);
    result.status = info->status;
    result.iterations = info->iterations;
    result.passes = info->polish_passes;
    result.objective = info->objective;
}

static void run_solve(void)
{
    mpc_info info;
    uint64_t t0, t1;
    uintptr_t sp;
    if (solve_vector.flags & PIL_FLAG_RESET) {
        mpc_reset();
    }
    sp = pil_stack_paint();
    t0 = pil_ticks();
    (void)mpc_solve(solve_vector.x0, solve_vector.ref, result.u, &info);
    t1 = pil_ticks();
    store_measurement(sp, t0, t1, &info);
}

#ifdef MPC_ESTIMATOR
/* One sample of the whole controller; the measured call is mpc_step alone. */
static void run_step(void)
{
    mpc_info info;
    uint64_t t0, t1;
    uintptr_t sp;
    if (solve_vector.flags & PIL_FLAG_RESET) {
        mpc_reset();
        mpc_estimator_reset();
    }
    sp = pil_stack_paint();
    t0 = pil_ticks();
    (void)mpc_step(solve_vector.x0, solve_vector.ref, result.u, &info);
    t1 = pil_ticks();
    store_measurement(sp, t0, t1, &info);
    step_result.r = result;
    mpc_disturbance(step_result.d);
}
#endif

static void run_count(const pil_count_vector *v)
{
    uint64_t t0, t1;
    t0 = pil_ticks();
    pil_count_loop(v->n, v->body);
    t1 = pil_ticks();
    store_ticks(t0, t1);
}

int main(void)
{
    pil_header header;
    pil_count_vector count_vector;
    uint64_t t0, t1;
    uint32_t k, record_bytes, result_bytes;
    const void *record;
    int in, out;

    pil_ticks_start();
    t0 = pil_ticks();
    t1 = pil_ticks();

    in = pil_open("vectors.bin", 0);
    if (in < 0) {
        return fail(PIL_EXIT_IO, "cannot open vectors.bin");
    }
    if (pil_read(in, &header, sizeof header) != 0) {
        return fail(PIL_EXIT_IO, "vectors.bin: short header");
    }
    record = &result;
    result_bytes = sizeof result;
    if (header.mode == PIL_MODE_SOLVE) {
        record_bytes = sizeof solve_vector;
    } else if (header.mode == PIL_MODE_STEP) {
#ifdef MPC_ESTIMATOR
        record_bytes = sizeof solve_vector;
        record = &step_result;
        result_bytes = sizeof step_result;
#else
        return fail(PIL_EXIT_PROTOCOL, "vectors.bin: step mode, but the solver has no mpc_step (no [estimator])");
#endif
    } else if (header.mode == PIL_MODE_COUNT) {
        record_bytes = sizeof count_vector;
    } else {
        return fail(PIL_EXIT_PROTOCOL, "vectors.bin: unknown mode");
    }
    if (header.magic != PIL_VECTOR_MAGIC || header.version != PIL_VERSION) {
        return fail(PIL_EXIT_PROTOCOL, "vectors.bin: not PIL test vectors of this version");
    }
    if (header.nx != MPC_NX || header.nu != MPC_NU || header.nxh != MPC_NXH
        || header.float_bytes != sizeof(mpc_float) || header.record_bytes != record_bytes) {
        return fail(PIL_EXIT_PROTOCOL, "vectors.bin: made for another solver (sizes or float type differ)");
    }
    out = pil_open("results.bin", 1);
    if (out < 0) {
        return fail(PIL_EXIT_IO, "cannot create results.bin");
    }
    header.magic = PIL_RESULT_MAGIC;
    header.record_bytes = result_bytes;
    header.overhead_ticks = (uint32_t)(t1 - t0);
    if (pil_write(out, &header, sizeof header) != 0) {
        return fail(PIL_EXIT_IO, "results.bin: write failed");
    }
    for (k = 0; k < header.count; ++k) {
        clear_result();
        if (header.mode == PIL_MODE_SOLVE || header.mode == PIL_MODE_STEP) {
            if (pil_read(in, &solve_vector, sizeof solve_vector) != 0) {
                return fail(PIL_EXIT_IO, "vectors.bin: short record");
            }
#ifdef MPC_ESTIMATOR
            if (header.mode == PIL_MODE_STEP) {
                run_step();
            } else
#endif
            {
                run_solve();
            }
        } else {
            if (pil_read(in, &count_vector, sizeof count_vector) != 0) {
                return fail(PIL_EXIT_IO, "vectors.bin: short record");
            }
            if (count_vector.n == 0u || count_vector.body > 1u) {
                return fail(PIL_EXIT_PROTOCOL, "vectors.bin: loop needs n >= 1 and body 0 or 1");
            }
            run_count(&count_vector);
        }
        if (pil_write(out, record, result_bytes) != 0) {
            return fail(PIL_EXIT_IO, "results.bin: write failed");
        }
    }
    (void)pil_close(out);
    (void)pil_close(in);
    pil_print_uint("pil: records done:", header.count);
    return PIL_EXIT_OK;
}
