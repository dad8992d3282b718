/* Dense dual active-set QP solver (Goldfarb-Idnani 1983) for the offline-tightened SMPC.
 *
 *   minimise 0.5 z'Hz + f'z   subject to   A z <= b   (rows selected by a mask)
 *
 * H is fixed: its inverse Cholesky factor J0 = L^-T (H = L L') and the unconstrained map
 * z_unc = -H^-1 f are precomputed offline (problem_data.c). Every work array is static
 * (sizes from problem_data.h): no dynamic allocation. Every add/drop of a constraint counts as
 * one iteration; the loop stops at SMPC_QP_ITER_CAP (explicit cap, status SMPC_QP_MAX_ITER).
 * Optimality certificate: on SMPC_QP_OPTIMAL every selected row satisfies
 * a_i'z <= b_i + SMPC_QP_TOL_FEAS and the multipliers of the active rows are >= 0 (dual
 * feasibility is maintained by the algorithm, primal feasibility is checked on exit).
 * Infeasibility certificate: a violated row that is a nonnegative combination of active rows
 * whose multipliers cannot decrease (the dual step is unbounded), the classical GI test.
 */
#ifndef SMPC_QP_H
#define SMPC_QP_H

#include "problem_data.h"

enum smpc_qp_status {
    SMPC_QP_OPTIMAL = 0,
    SMPC_QP_INFEASIBLE = 1,
    SMPC_QP_MAX_ITER = 2,
    SMPC_QP_NONFINITE = 3
};

typedef struct {
    double z[SMPC_NV];       /* minimiser (last iterate when not optimal) */
    double y[SMPC_NC];       /* multipliers of the rows (>= 0, 0 for inactive rows) */
    int status;              /* enum smpc_qp_status */
    int iterations;          /* adds + drops */
    int n_active;
} smpc_qp_result_t;

/* Solve with z_unc = -H^-1 f (the unconstrained minimiser, computed by the caller from x as
 * SMPC_ZUNC x), right-hand sides b (SMPC_NC) and row mask (1 = use). Returns the status. */
int smpc_qp_solve(const double *z_unc, const double *b, const unsigned char *mask,
                  smpc_qp_result_t *res);

#endif
