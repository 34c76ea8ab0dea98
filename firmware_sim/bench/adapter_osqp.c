/* adapter_osqp.c: OSQP's own generated C (embedded mode 1, "vectors", workspace prefix
 * "bench_") in bench_main.c.  Input per step: q (N), l (M), u (M) of the condensed QP;
 * answer: the primal solution x (N, input deviations from trim).  The timed call is
 * osqp_update_data_vec + osqp_solve: both are work the flight computer does every step.
 */
#include "osqp.h"
#include "bench_workspace.h"
#include "bench_adapter.h"

#ifndef BENCH_QP_N
#error "compile with -DBENCH_QP_N=<variables> -DBENCH_QP_M=<constraint rows>"
#endif

static OSQPFloat q_buf[BENCH_QP_N];   /* linear cost of the loaded step */
static OSQPFloat l_buf[BENCH_QP_M];   /* lower bounds of the loaded step */
static OSQPFloat u_buf[BENCH_QP_M];   /* upper bounds of the loaded step */

int bench_adapter_input_length(void)
{
    return BENCH_QP_N + 2 * BENCH_QP_M;
}

int bench_adapter_output_length(void)
{
    return BENCH_QP_N;
}

void bench_adapter_reset(void)
{
    osqp_cold_start(&bench_solver);
}

void bench_adapter_load(const double *input)
{
    int i;
    for (i = 0; i < BENCH_QP_N; ++i) {
        q_buf[i] = (OSQPFloat)input[i];
    }
    for (i = 0; i < BENCH_QP_M; ++i) {
        l_buf[i] = (OSQPFloat)input[BENCH_QP_N + i];
        u_buf[i] = (OSQPFloat)input[BENCH_QP_N + BENCH_QP_M + i];
    }
}

int bench_adapter_solve(int *iterations)
{
    osqp_update_data_vec(&bench_solver, q_buf, l_buf, u_buf);
    osqp_solve(&bench_solver);
    *iterations = (int)bench_solver.info->iter;
    return (int)bench_solver.info->status_val;
}

void bench_adapter_output(double *output)
{
    int i;
    for (i = 0; i < BENCH_QP_N; ++i) {
        output[i] = (double)bench_solver.solution->x[i];
    }
}

const char *bench_adapter_name(void)
{
    return "osqp_codegen";
}
