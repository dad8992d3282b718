/* Algorithm 1 of the thesis (constraint relaxation, exit codes of Table 6.1; smpc/relaxation.py)
 * on the structured P4 solver (smpc_sdp.h), with the stability memory of (6.33)
 * (smpc/stability.py): the sample of smpc.stochastic.StochasticMPC.step in C99.
 *
 * Exit codes: 0 P3 feasible, 1 terminal constraint removed, 2 probabilities relaxed
 * (p <- min(1, mu^k p), the first feasible k by galloping search and bisection, or sequentially when
 * the data's search_bisection is 0), 3 mean-only constraints, 4 no state constraints, 5 only u(t) constrained,
 * 6 no input constraint, 7 FAILED (no level gave a plan: the saturated LQ law, the memory is
 * forgotten), 8 non-finite state (u = 0, the memory is forgotten).
 *
 * A level is relaxed when the solver does not return a plan: certified infeasible, or unknown
 * (cap, stalled, non-finite; counted in `unknown`). The Python controller hands an unknown level to
 * Clarabel instead; that is the only place where the two can differ.
 *
 * State: a smpc_sdp_ctrl_t the caller owns (the solver's capsule with its warm starts, the two plans and
 * the stability memory): smpc_sdp_ctrl_init into caller-provided storage (no allocation), or
 * smpc_sdp_ctrl_create / smpc_sdp_ctrl_free on the heap. Controllers share nothing but the read-only
 * data; one instance is not thread-safe.
 */
#ifndef SMPC_SDP_CTRL_H
#define SMPC_SDP_CTRL_H

#include "smpc_sdp.h"

#define SMPC_SDP_EXIT_FAILED 7
#define SMPC_SDP_EXIT_NONFINITE 8
#define SMPC_SDP_LOG_MAX 64

typedef struct {
    double u[SDP_NU];          /* command (model units), finite */
    double bound;              /* right side of (6.33) used (model cost units; inf: none) */
    double mean_cost;          /* V = mean cost of the plan (6.18) (model units; 0 when none) */
    double pmin;               /* smallest probability of the level that answered */
    double solve_ns;           /* wall time of the step inside C [ns] (CLOCK_MONOTONIC) */
    int exit_code;             /* see above */
    int level;                 /* level of the plan (-1: none) */
    int solves;                /* level solves */
    int unknown;               /* solves without a verdict (not solved, not certified infeasible) */
    int iterations;            /* Newton iterations, all solves */
    int evaluations;           /* dual evaluations, all solves */
    int nlog;                  /* entries of the log (at most SMPC_SDP_LOG_MAX) */
    int log_level[SMPC_SDP_LOG_MAX];
    int log_status[SMPC_SDP_LOG_MAX];
    double log_pmin[SMPC_SDP_LOG_MAX];
} smpc_sdp_step_t;

/* The controller's state (opaque to the caller). */
typedef struct {
    smpc_sdp_solver_t solver;  /* the level solves and their warm starts */
    smpc_sdp_result_t res[2];  /* the answering plan (res[best]) and the trial */
    int best;
    int mem_have;              /* the stability memory (6.33): last state, command and V */
    double mem_x[SDP_NX], mem_u[SDP_NU], mem_v;
} smpc_sdp_ctrl_t;

/* Set up ctl for the problem d (which must carry the ladder: smpc_sdp_data_has_ladder); 0, or -1
 * (ctl untouched) when d has no ladder or does not fit (smpc_sdp_init). */
int smpc_sdp_ctrl_init(smpc_sdp_ctrl_t *ctl, const smpc_sdp_data_t *d);

/* A controller on the heap; NULL when out of memory or d does not fit. */
smpc_sdp_ctrl_t *smpc_sdp_ctrl_create(const smpc_sdp_data_t *d);
void smpc_sdp_ctrl_free(smpc_sdp_ctrl_t *ctl);

/* One sample at the (measured) state x (SDP_NX, model units). Returns the exit code. */
int smpc_sdp_ctrl_step(smpc_sdp_ctrl_t *ctl, const double *x, smpc_sdp_step_t *out);

/* The plan of the last step's answering level (scaled, smpc_sdp.h); status != 0 when none. */
const smpc_sdp_result_t *smpc_sdp_ctrl_last_plan(const smpc_sdp_ctrl_t *ctl);

/* The controller's solver (smpc_sdp_reset, smpc_sdp_set_max_iter act on its warm starts and cap). */
smpc_sdp_solver_t *smpc_sdp_ctrl_solver(smpc_sdp_ctrl_t *ctl);

/* Forget the stability memory (StochasticMPC.reset); the solver's warm starts stay. */
void smpc_sdp_ctrl_reset(smpc_sdp_ctrl_t *ctl);

int smpc_sdp_sizeof_step(void);
int smpc_sdp_sizeof_ctrl(void);

#endif
