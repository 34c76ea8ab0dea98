/* adapter_generated.c: an mpcgen solver (float or double) in bench_main.c.  The names are
 * spelled for the prefix "mpc"; bench_solver_names.h (written by firmware_sim/bench/harness.py)
 * includes the folder's <prefix>_solver.h and maps them onto its prefix.
 * Input per step: x0 (NX) then r_1..r_H (NXH), absolute; answer: mpc_input_sequence(),
 * absolute (N).  Conversion to mpc_float happens in bench_adapter_load, outside the timing.
 */
#include "bench_adapter.h"
#include "bench_solver_names.h"

static mpc_float x0_buf[MPC_NX];    /* measured state of the loaded step */
static mpc_float ref_buf[MPC_NXH];  /* reference r_1..r_H of the loaded step */
static mpc_float u_buf[MPC_NU];     /* first command (unused by the benchmark) */

int bench_adapter_input_length(void)
{
    return MPC_NX + MPC_NXH;
}

int bench_adapter_output_length(void)
{
    return MPC_N;
}

void bench_adapter_reset(void)
{
    mpc_reset();
}

void bench_adapter_load(const double *input)
{
    int i;
    for (i = 0; i < MPC_NX; ++i) {
        x0_buf[i] = (mpc_float)input[i];
    }
    for (i = 0; i < MPC_NXH; ++i) {
        ref_buf[i] = (mpc_float)input[MPC_NX + i];
    }
}

int bench_adapter_solve(int *iterations)
{
    mpc_info info;
    const int status = mpc_solve(x0_buf, ref_buf, u_buf, &info);
    *iterations = info.iterations;
    return status;
}

void bench_adapter_output(double *output)
{
    const mpc_float *U = mpc_input_sequence();
    int i;
    for (i = 0; i < MPC_N; ++i) {
        output[i] = (double)U[i];
    }
}

const char *bench_adapter_name(void)
{
    return MPC_FLOAT_IS_DOUBLE ? "generated_f64" : "generated_f32";
}
