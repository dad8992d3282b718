/* Batch entry point, see smpc_batch.h. */
#include "smpc_batch.h"

#include <string.h>

#include "smpc_ctrl.h"

int smpc_warm_width(void) { return (int)(sizeof(smpc_qp_warm_t) / sizeof(int)); }

/* warm = NULL: cold starts */
static int batch(int nb, const double *X, int *warm, double *U, int *exit_code, int *qp_status, int *iterations)
{
    int fallbacks = 0;
    smpc_step_t out;
    const int width = smpc_warm_width();
    for (int b = 0; b < nb; ++b) {
        if (warm != NULL) {
            smpc_qp_warm_t w;
            memcpy(&w, warm + (long)b * width, sizeof(w));
            smpc_solve_state_warm(X + (long)b * SMPC_NX, &w, &out);
            memcpy(warm + (long)b * width, &w, sizeof(w));
        } else {
            smpc_solve_state(X + (long)b * SMPC_NX, &out);
        }
        for (int j = 0; j < SMPC_NU; ++j) U[(long)b * SMPC_NU + j] = out.u[j];
        exit_code[b] = out.exit_code;
        qp_status[b] = out.qp_status;
        iterations[b] = out.iterations;
        if (out.exit_code == SMPC_EXIT_FALLBACK || out.exit_code == SMPC_EXIT_SAFE) ++fallbacks;
    }
    return fallbacks;
}

int smpc_solve_state_batch(int nb, const double *X, double *U, int *exit_code, int *qp_status, int *iterations)
{
    return batch(nb, X, NULL, U, exit_code, qp_status, iterations);
}

int smpc_solve_state_batch_warm(int nb, const double *X, int *warm, double *U, int *exit_code, int *qp_status,
                                int *iterations)
{
    return batch(nb, X, warm, U, exit_code, qp_status, iterations);
}
