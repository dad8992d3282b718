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
 * whose multipliers cannot decrease (the dual step is unbounded), the classical GI test. On
 * SMPC_QP_INFEASIBLE, y holds that combination as a Farkas ray: y >= 0 on selected rows only,
 * A'y = 0 (to round-off) and b'y < 0, so no z satisfies A z <= b (y'Az = 0 > y'b).
 *
 * Cost: the step's main cost is the search for the most violated row, a product with every
 * selected row. problem_data lays the rows out for it (rt/codegen.py): a row and its exact
 * negative (the two sides of a bound) share one product; the one-nonzero rows (input boxes)
 * apart, the others in blocks of 8 accumulated in registers over the columns that hold nonzeros
 * only (condensed rows are prefixes, two-double vectors), blocks without a selected row skipped,
 * each block's least slack found by a branch-free minimum first; J is kept transposed and R by columns so that the updates and the products with J
 * run over contiguous memory, with 1/R(j,j) kept (no division per solve). Adding a row is one
 * Householder reflection of J's trailing columns (its vector built from the primal direction
 * already at hand); dropping a row restores R by Givens rotations, and the candidate's d = J'n
 * follows them (no new product with J after a partial step).
 *
 * Warm start (smpc_qp_solve_warm): the rows of a guessed working set (e.g. the active set of the
 * previous sample) are factorised first (linearly dependent or unselected rows are skipped), the
 * equality-constrained minimiser on them and its multipliers are computed, and rows with negative
 * multipliers are dropped (most negative first) until the pair is dual feasible; the dual method
 * then continues from there. Every factorised row and every drop counts as an iteration. The
 * optimum is the same as from a cold start (the QP is strictly convex); only the path is shorter.
 */
#ifndef SMPC_QP_H
#define SMPC_QP_H

#include "problem_data.h"

enum smpc_qp_status {
    SMPC_QP_OPTIMAL = 0,
    SMPC_QP_INFEASIBLE = 1,
    SMPC_QP_MAX_ITER = 2,
    SMPC_QP_NONFINITE = 3    /* a non-finite or absurd (|value| > 1e100) z_unc or selected b: no solve */
};

typedef struct {
    double z[SMPC_NV];       /* minimiser (last iterate when not optimal) */
    double y[SMPC_NC];       /* multipliers of the rows (>= 0, 0 for inactive rows); a Farkas ray when infeasible */
    int status;              /* enum smpc_qp_status */
    int iterations;          /* adds + drops */
    int n_active;
    int active[SMPC_NV];     /* the active rows (first n_active entries): a warm start for the next sample */
} smpc_qp_result_t;

/* A working-set guess: rows[0..n-1] (n = 0: cold start). */
typedef struct {
    int n;
    int rows[SMPC_NV];
} smpc_qp_warm_t;

/* Solve with z_unc = -H^-1 f (the unconstrained minimiser, computed by the caller from x as
 * SMPC_ZUNC x), right-hand sides b (SMPC_NC) and row mask (1 = use). Returns the status. */
int smpc_qp_solve(const double *z_unc, const double *b, const unsigned char *mask,
                  smpc_qp_result_t *res);

/* The same from the working-set guess ``warm`` (NULL or n = 0: cold start). */
int smpc_qp_solve_warm(const double *z_unc, const double *b, const unsigned char *mask,
                       const smpc_qp_warm_t *warm, smpc_qp_result_t *res);

#endif
