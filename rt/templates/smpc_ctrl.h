/* Offline-tightened SMPC controller: steady-state Kalman filter, the QP ladder, the saturated
 * LQR fallback, torque clamp and safety logic. No dynamic allocation; all data static const
 * (problem_data.c). Python loads the same code as a shared library (rt/binding.py).
 *
 * Exit codes (smpc/tightened.py): 0 all tightened constraints, 1 terminal constraint removed,
 * 3 mean-only constraints, 4 input constraints only, 7 saturated LQR law (no QP level solved),
 * 8 safe state (zero torque; see the safety flags).
 *
 * Safety (documented in rt/safety.py, identical logic):
 *  - a measurement that is non-finite (SMPC_SAFE_NONFINITE) or not fresh (SMPC_SAFE_STALE: the
 *    rig did not answer in time) is not used: the estimate is propagated open loop and the
 *    controller acts on it; after SMPC_MAX_BAD consecutive bad samples the output latches to
 *    the safe state u = 0 (SMPC_SAFE_LATCHED) until smpc_ctrl_reset;
 *  - SMPC_MAX_FAIL consecutive fallbacks (exit code 7) latch the safe state as well
 *    (SMPC_SAFE_REPEATED_FAIL);
 *  - the output is always finite and clamped to [-SMPC_TAU_MAX, SMPC_TAU_MAX]
 *    (SMPC_SAFE_CLAMPED when the clamp acted).
 */
#ifndef SMPC_CTRL_H
#define SMPC_CTRL_H

#include "problem_data.h"
#include "smpc_qp.h"

#define SMPC_EXIT_FALLBACK 7
#define SMPC_EXIT_SAFE 8

#define SMPC_SAFE_NONFINITE 1
#define SMPC_SAFE_STALE 2
#define SMPC_SAFE_REPEATED_FAIL 4
#define SMPC_SAFE_LATCHED 8
#define SMPC_SAFE_CLAMPED 16

typedef struct {
    double u[SMPC_NU];      /* command [N m], clamped, finite */
    double z[SMPC_NV];      /* QP solution (mean inputs over the horizon) */
    double xhat[SMPC_NX];   /* state estimate used */
    int qp_status;          /* last QP status (smpc_qp.h) */
    int exit_code;          /* see above */
    int level;              /* ladder level used (-1: none) */
    int iterations;         /* QP iterations, all levels tried */
    int certified;          /* levels skipped because a stored Farkas certificate proved them infeasible */
    int safety;             /* SMPC_SAFE_* flags */
} smpc_step_t;

typedef struct {
    double xhat[SMPC_NX];
    double u_prev[SMPC_NU];
    int initialized;
    int bad_count;
    int fail_count;
    int latched;
    smpc_qp_warm_t warm;    /* the last sample's active set, shifted one step before each solve */
} smpc_ctrl_t;

/* Problem dimensions and constants, for the binding's checks. */
int smpc_dims(int *nx, int *nu, int *ny, int *nv, int *nc, int *nlevels);

/* QP ladder + fallback from a state x (SMPC_NX); no estimator, no latching; u clamped. */
int smpc_solve_state(const double *x, smpc_step_t *out);

/* The same with a warm start: every level tried starts from the working set ``warm`` (NULL:
 * cold); on return ``warm`` holds the active rows of the level that solved (n = 0 when none).
 * Same answers as smpc_solve_state to round-off (the QPs are strictly convex), fewer iterations
 * when consecutive states are close (a Monte Carlo run, the loop's next sample). */
int smpc_solve_state_warm(const double *x, smpc_qp_warm_t *warm, smpc_step_t *out);

/* Move a warm start one prediction step on (between two samples): every row becomes the same
 * constraint one step earlier (SMPC_SHIFT); rows without one are dropped. */
void smpc_warm_shift(smpc_qp_warm_t *warm);

/* The next sample's solve as the loop does it: smpc_warm_shift(warm), then
 * smpc_solve_state_warm(x, warm, out). */
int smpc_solve_state_next(const double *x, smpc_qp_warm_t *warm, smpc_step_t *out);

void smpc_ctrl_reset(smpc_ctrl_t *c);

/* One sample: measurement y (SMPC_NY), fresh = 1 when it is a new measurement. The QP ladder
 * starts from the previous sample's active set (c->warm, shifted): the same answer as a cold
 * start to round-off, fewer iterations. */
int smpc_ctrl_step(smpc_ctrl_t *c, const double *y, int fresh, smpc_step_t *out);

/* Farkas certificates of infeasible levels (SMPC_NCERT per level, round-robin): a level proved
 * infeasible at x by a stored certificate (c0 + g'x < -margin, margin = SMPC_QP_TOL_FEAS sum(y)
 * plus 1e-9 of the terms' magnitude, so the solver could not have found a point within its
 * tolerance either) is skipped without a solve. Same answers as without them (a certified level
 * would have failed), less time where levels fail (far from the origin, random states).
 * smpc_cert_enable(0) turns the test and the storing off, (1) on, (-1) changes nothing; each returns
 * the setting before the call;
 * smpc_cert_reset() forgets every certificate; smpc_cert_count(level) how many a level holds.
 * The offline certificates of problem_data.c (SMPC_CERT0_*, computed at build time by
 * rt/certificates.py) are tested first, never overwritten: smpc_cert_offline_enable(on) as
 * smpc_cert_enable for them (on by default), smpc_cert_offline_count(level) their number. */
int smpc_cert_enable(int on);
void smpc_cert_reset(void);
int smpc_cert_count(int level);
int smpc_cert_offline_enable(int on);
int smpc_cert_offline_count(int level);

/* sizeof checks for the binding */
int smpc_sizeof_step(void);
int smpc_sizeof_ctrl(void);

#endif
