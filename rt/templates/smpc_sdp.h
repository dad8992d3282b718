/* The structured solver of one level of Problem P4 (thesis 6.5), in C99: the method of
 * smpc/sdp/structured.py, step for step (Lagrangian dual of the chance, terminal and stability
 * rows; Riccati inner solves of the covariance part; projected Newton with a bound-constrained QP
 * model step; Armijo line search; Farkas-checked infeasibility).
 *
 * Data: one smpc_sdp_data_t (sdp_data.c of rt/sdp_codegen.py defines the const instance smpc_sdp_data),
 * scaled coordinates of P4Problem, the objective divided by its cost_scale. The sizes of sdp_data.h
 * (SDP_NX, SDP_NU, SDP_N, SDP_NBX, SDP_NCU, SDP_NLEV; SDP_NRMAX the most rows of a level) are compiled
 * in and size the work arrays; every number of the problem is read through the data, so one library
 * serves any problem of its sizes. Caps (in the data): max_iter Newton iterations, ls_short halvings
 * along the restricted model's step then ls_iter along the full model's, boxqp_iter active-set
 * iterations of the model step.
 *
 * State: a smpc_sdp_solver_t the caller owns (a solver capsule, as acados' is): the work arrays, every
 * level's warm start and the run-time Newton cap. smpc_sdp_init sets up caller-provided storage (no
 * allocation: a static or embedded instance, as on the rig); smpc_sdp_create / smpc_sdp_free put one
 * on the heap. Instances share nothing but the read-only data: solvers of one problem or of several
 * coexist in one process. One instance is not thread-safe.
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
#define SMPC_SDP_NK (SDP_NRMAX + 1)   /* variables of the model step: the rows and sigma */

/* The problem of one bundle (rt/sdp_codegen.py). Arrays in scaled coordinates (P4Problem), the
 * objective divided by cost_scale; the row arrays hold every level's rows, level l at
 * LEV_OFF[l] .. LEV_OFF[l + 1]. Algorithm 1's part is NULL / 0 when has_ladder is 0. */
typedef struct {
    int n, m, N, nz, p, nrtot, nrmax, nbx, ncu, nlev; /* sizes (smpc_sdp_init checks them) */
    int stability, first_exact;                       /* (6.33) on; the first stage's rows exact */
    int max_iter, ls_iter, ls_short, boxqp_iter;      /* caps */
    double eps, cost_scale, cand_margin, cert_start, cert_growth, stab_margin;
    const double (*A)[SDP_NX], (*B)[SDP_NU], (*FWF)[SDP_NX], (*X1)[SDP_NX];
    const double (*Q)[SDP_NX], (*R)[SDP_NU], (*S)[SDP_NX];
    const double (*PHI)[SDP_NX], (*GAM)[SDP_NZ], (*H)[SDP_NZ], (*HL)[SDP_NZ], (*FX)[SDP_NX], (*CX)[SDP_NX];
    const int *LEV_OFF, *HCC_OFF, *ROW_KIND, *ROW_STAGE, *ROW_PAR, *ROW_PIDX, *SHIFT;
    const double (*ROW_COEF)[SDP_P], *ROW_KAP, *ROW_RHS;
    const double (*CM)[SDP_NZ], (*EM)[SDP_NX], (*LT)[SDP_NZ], *HCC;
    const double *XMAX, *UMAX, *VAR1, *VE, *TX, *TU, (*QS)[SDP_NX];  /* VE: b' P_e b per state row */
    /* Algorithm 1 (smpc_sdp_ctrl.h) */
    int has_ladder, has_terminal, p3_skip, search_bisection;
    double mu, c1p, c2p, lmin_q, lmax_p;
    const double (*AU)[SDP_NX], (*BU)[SDP_NU], (*QU)[SDP_NX], (*RU)[SDP_NU], (*SU)[SDP_NX], (*KLQ)[SDP_NX];
    const double *ULO, *UHI, *PX0, *PU0;
} smpc_sdp_data_t;

/* the bundle's problem (sdp_data.c) */
extern const smpc_sdp_data_t smpc_sdp_data;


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

/* one dual evaluation (StructuredP4._Eval) */
typedef struct {
    double g, primal, rs, jm, vcost;
    double r[SDP_NRMAX];
    double covval[SDP_NRMAX];
    double u[SDP_NZ];
    double K[SDP_N * SDP_NU * SDP_NX];
    double X[(SDP_N + 1) * SDP_NX * SDP_NX];
    double Minv[SDP_N * SDP_NU * SDP_NU];
    double Acl[SDP_N * SDP_NX * SDP_NX];
} smpc_sdp_eval_t;

/* The solver's state (opaque to the caller: smpc_sdp_init / smpc_sdp_create set it up). */
typedef struct {
    const smpc_sdp_data_t *d;                     /* the problem (not owned) */
    int max_iter_cap;                             /* Newton cap of this instance */
    /* The members in the order the linker laid out the same arrays as file-scope statics, before they
     * moved here: the memory-bound loops over the model's Hessian Hn, its factor bq_L and their vectors
     * are sensitive to the layout (the vectors-first order measured about 3 % slower per Algorithm 1
     * step, bench_sdp_c.py on a loaded 2-core machine). */
    double bq_hz0[SMPC_SDP_NK];
    int bq_nf;                                    /* the box QP's free variables bq_F[0 .. bq_nf) */
    int warm_have[SDP_NLEV];                      /* warm starts per level (_Level.warm) */
    double warm_sig[SDP_NLEV], warm_lam[SDP_NLEV][SDP_NRMAX], warm_x[SDP_NLEV][SDP_NX];
    unsigned char bq_fixed[SMPC_SDP_NK];
    int bq_F[SMPC_SDP_NK];
    double bq_grad[SMPC_SDP_NK], bq_y[SMPC_SDP_NK], bq_g[SMPC_SDP_NK];
    double bq_L[SMPC_SDP_NK * SMPC_SDP_NK];       /* the free variables' Cholesky factor (stride NK) */
    double XU[SDP_NRMAX * SDP_NX], MB[SDP_NRMAX * SDP_NU];
    double Bth[(SDP_N + 1) * SDP_NRMAX * SDP_NU], Uh[(SDP_N + 1) * SDP_NRMAX * SDP_NX];
    double Jh[SDP_NRMAX * SDP_NRMAX];
    double zv[SMPC_SDP_NK], gradv[SMPC_SDP_NK], z0v[SMPC_SDP_NK];
    double Hn[SMPC_SDP_NK * SMPC_SDP_NK];         /* the model step's Hessian */
    unsigned char hot[SDP_NRMAX];
    int act[SDP_NRMAX], idx_cov[SDP_NRMAX], covi[SDP_NRMAX], cand[SDP_NRMAX];
    double c0;
    double exs[SDP_NRMAX], hinv_f[SDP_NZ], fvec[SDP_NZ];
    double lam_d[SDP_NRMAX], lam_t[SDP_NRMAX], lam[SDP_NRMAX];
    double wts[SDP_NRMAX], rscale[SDP_NRMAX], rhs[SDP_NRMAX], kap[SDP_NRMAX];
    double Rt[SDP_N * SDP_NU * SDP_NU], Qt[(SDP_N + 1) * SDP_NX * SDP_NX];
    smpc_sdp_eval_t ev[2];
} smpc_sdp_solver_t;

/* Set up s for the problem d (no warm starts, d's Newton cap). Returns 0, or -1 (s untouched) when s or
 * d is NULL or d's sizes differ from the compiled ones (sdp_data.h; its nrmax may be smaller). */
int smpc_sdp_init(smpc_sdp_solver_t *s, const smpc_sdp_data_t *d);

/* A solver on the heap (smpc_sdp_init of zeroed memory); NULL when out of memory or d does not fit. */
smpc_sdp_solver_t *smpc_sdp_create(const smpc_sdp_data_t *d);
void smpc_sdp_free(smpc_sdp_solver_t *s);

/* Solve level (0 P3, 1 P3', 2 P3'', 3 P3''', 4 P3iv, 5 P3v) at the scaled state xs (SDP_NX) with
 * probabilities px (SDP_NBX), pu (SDP_NCU) and the stability right side stab (the bound minus
 * x'Qs x, before the division by the cost scale: StructuredP4.solve's argument). Warm-started
 * from the level's last solved multipliers in s (the same state: as they are; another: moved one
 * stage). Returns the status. */
int smpc_sdp_solve(smpc_sdp_solver_t *s, int level, const double *xs, const double *px, const double *pu,
                   double stab, smpc_sdp_result_t *res);

/* The rows' slopes and right sides of a level for px, pu (P4Problem.kappas): nr, or -1. */
int smpc_sdp_rows(const smpc_sdp_solver_t *s, int level, const double *px, const double *pu, double *kappa,
                  double *rhs);

/* Forget every level's warm start. */
void smpc_sdp_reset(smpc_sdp_solver_t *s);

/* Cap the Newton iterations at run time (<= 0: the data's max_iter); returns the cap before the call. */
int smpc_sdp_set_max_iter(smpc_sdp_solver_t *s, int cap);

int smpc_sdp_sizeof_result(void);
int smpc_sdp_sizeof_solver(void);
/* The compiled sizes; returns SDP_NLEV. */
int smpc_sdp_dims(int *n, int *m, int *N, int *nrmax, int *nbx, int *ncu);
/* 1 when d carries Algorithm 1's data (smpc_sdp_ctrl.h), else 0. */
int smpc_sdp_data_has_ladder(const smpc_sdp_data_t *d);

#endif
