/* Batch entry point of the compiled controller for Monte Carlo studies (many runs per call).
 * Same ladder as smpc_solve_state (smpc_ctrl.h), applied to nb states in one call so that
 * the ctypes overhead is paid once per time step of a batch of runs, not once per run.
 */
#ifndef SMPC_BATCH_H
#define SMPC_BATCH_H

/* X: nb x SMPC_NX (row-major), U: nb x SMPC_NU (out), exit_code, qp_status, iterations: nb (out).
 * Returns the number of states whose exit code is 7 (saturated LQR) or 8 (non-finite state). */
int smpc_solve_state_batch(int nb, const double *X, double *U, int *exit_code, int *qp_status, int *iterations);

/* The same with one warm start per state (smpc_solve_state_warm): warm is nb x (1 + SMPC_NV) ints,
 * row b = {n, rows[SMPC_NV]}, read and updated (a Monte Carlo run keeps its row between steps;
 * zero it at the start of a run). */
int smpc_solve_state_batch_warm(int nb, const double *X, int *warm, double *U, int *exit_code, int *qp_status,
                                int *iterations);
int smpc_warm_width(void); /* ints per warm-start row: 1 + SMPC_NV */

#endif
