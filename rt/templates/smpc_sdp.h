/* The structured solver of one level of Problem P4 (thesis 6.5), in C99: the method of
 * smpc/sdp/structured.py, step for step (Lagrangian dual of the chance, terminal and stability
 * rows; Riccati inner solves of the covariance part; projected Newton with a bound-constrained QP
 * model step; Armijo line search; Farkas-checked infeasibility).
 *
 * Data: sdp_data.h / .c (rt/sdp_codegen.py), scaled coordinates of P4Problem, objective divided by
 * SDP_COST_SCALE. No dynamic allocation: every work array is static, sized by SDP_N, SDP_NX, SDP_NU
 * and SDP_NRMAX (the largest level). Fixed caps: SDP_MAX_ITER Newton iterations, SDP_LS_SHORT
 * halvings along the restricted model's step then SDP_LS_ITER along the full model's,
 * SDP_BOXQP_ITER active-set iterations of the model step. Not
 * thread-safe (one solver per loaded library).
 *
 * Answers (never a plan that is not certified):
 *  SMPC_SDP_SOLVED      every row within 1e-8 of max(1, |rhs|), the stability row within 1e-8 of
 *                       max(1, |bound|), duality gap within 1e-9 of max(1, |cost|);
 *  SMPC_SDP_INFEASIBLE  a Farkas-type certificate checked independently of the Newton iteration
 *                       (its value in cert_value > 0);
 *  SMPC_SDP_UNKNOWN     line search stalled, model unbounded, multipliers diverging without a
 *                       certificate (reason);
 *  SMPC_SDP_MAX_ITER    the Newton cap;
 *  SMPC_SDP_NONFINITE   a non-finite state, bound, probability or iterate (no plan).
 * Only SOLVED carries a plan; every other answer leaves u, xbar, K, X at zero (never NaN).
 */
#ifndef SMPC_SDP_H
#define SMPC_SDP_H

#include "sdp_data.h"

enum smpc_sdp_status {
    SMPC_SDP_SOLVED = 0,
    SMPC_SDP_INFEASIBLE = 1,
    SMPC_SDP_UNKNOWN = 2,
    SMPC_SDP_MAX_ITER = 3,
    SMPC_SDP_NONFINITE = 4
};

enum smpc_sdp_reason {
    SMPC_SDP_R_NONE = 0,
    SMPC_SDP_R_LINE_SEARCH = 1,   /* no Armijo step (restricted and full model) */
    SMPC_SDP_R_UNBOUNDED = 2,     /* the model step's QP is unbounded / singular / capped */
    SMPC_SDP_R_DIVERGE = 3,       /* multipliers beyond 1e14 |cost| without a certificate */
    SMPC_SDP_R_DATA = 4,          /* non-finite data */
    SMPC_SDP_R_ITERATE = 5,       /* non-finite iterate */
    SMPC_SDP_R_LEVEL = 6          /* no such level */
};

typedef struct {
    int status;                                   /* enum smpc_sdp_status */
    int reason;                                   /* enum smpc_sdp_reason */
    int iterations;                               /* Newton iterations */
    int evaluations;                              /* dual evaluations (Riccati solves) */
    int nr;                                       /* rows of the level */
    double u[SDP_NZ];                             /* mean inputs u(0..N-1), scaled */
    double xbar[(SDP_N + 1) * SDP_NX];            /* mean states x(0..N), scaled */
    double K[SDP_N * SDP_NU * SDP_NX];            /* gains K(0..N-1), K(0) = 0 */
    double X[(SDP_N + 1) * SDP_NX * SDP_NX];      /* covariances X(0..N), X(0) = 0 */
    double lam[SDP_NRMAX];                        /* row multipliers */
    double sigma;                                 /* stability multiplier */
    double primal;                                /* plan cost (scaled) */
    double dual;                                  /* dual value */
    double mean;                                  /* mean cost Jm (scaled, without x'Qx) */
    double max_residual;                          /* worst scaled row residual */
    double cert_value;                            /* Farkas value (> 0 when infeasible) */
} smpc_sdp_result_t;

/* Solve level (0 P3, 1 P3', 2 P3'', 3 P3''', 4 P3iv, 5 P3v) at the scaled state xs (SDP_NX) with
 * probabilities px (SDP_NBX), pu (SDP_NCU) and the stability right side stab (the bound minus
 * x'Qs x, before the division by SDP_COST_SCALE: StructuredP4.solve's argument). Warm-started
 * from the level's last solved multipliers (the same state: as they are; another: moved one
 * stage). Returns the status. */
int smpc_sdp_solve(int level, const double *xs, const double *px, const double *pu, double stab,
                   smpc_sdp_result_t *res);

/* The rows' slopes and right sides of a level for px, pu (P4Problem.kappas): nr, or -1. */
int smpc_sdp_rows(int level, const double *px, const double *pu, double *kappa, double *rhs);

/* Forget every level's warm start. */
void smpc_sdp_reset(void);

/* Cap the Newton iterations at run time (<= 0: SDP_MAX_ITER); returns the cap before the call. */
int smpc_sdp_set_max_iter(int cap);

int smpc_sdp_sizeof_result(void);
int smpc_sdp_dims(int *n, int *m, int *N, int *nrmax, int *nbx, int *ncu);

#endif
