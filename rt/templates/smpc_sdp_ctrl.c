/* Algorithm 1 on the structured solver (smpc_sdp_ctrl.h): smpc/relaxation.py algorithm1 and
 * smpc/stochastic.py StochasticMPC.step, in the same order. */
#include <math.h>
#include <string.h>
#include <time.h>
#include "smpc_sdp_ctrl.h"

#if SDP_HAS_LADDER

#define NX SDP_NX
#define NU SDP_NU
#define NBX_ (SDP_NBX > 0 ? SDP_NBX : 1)
#define NCU_ (SDP_NCU > 0 ? SDP_NCU : 1)

enum { LV_P3 = 0, LV_P3P = 1, LV_P3PP = 2, LV_P3PPP = 3, LV_P3IV = 4, LV_P3V = 5 };

static smpc_sdp_result_t res_a, res_b;
static smpc_sdp_result_t *trial = &res_a, *best = &res_b;
static int mem_have;
static double mem_x[NX], mem_u[NU], mem_v;

typedef struct {
    const double *xs;
    double stab;
    smpc_sdp_step_t *out;
} run_ctx_t;

static double pmin_of(const double *px, const double *pu)
{
    double p = 1.0;
    int any = 0;
    for (int j = 0; j < SDP_NBX; ++j) { p = any ? (px[j] < p ? px[j] : p) : px[j]; any = 1; }
    for (int j = 0; j < SDP_NCU; ++j) { p = any ? (pu[j] < p ? pu[j] : p) : pu[j]; any = 1; }
    return p;
}

/* one level solve (algorithm1's run): 1 when it gave a plan (then *trial holds it) */
static int run(run_ctx_t *c, int level, const double *px, const double *pu)
{
    smpc_sdp_step_t *o = c->out;
    const int st = smpc_sdp_solve(level, c->xs, px, pu, c->stab, trial);
    int ok = st == SMPC_SDP_SOLVED;
    if (ok)
        for (int k = 0; k < SDP_NZ; ++k) if (!isfinite(trial->u[k])) ok = 0;
    o->solves += 1;
    o->iterations += trial->iterations;
    o->evaluations += trial->evaluations;
    if (st != SMPC_SDP_SOLVED && st != SMPC_SDP_INFEASIBLE) o->unknown += 1;
    if (o->nlog < SMPC_SDP_LOG_MAX) {
        o->log_level[o->nlog] = level;
        o->log_status[o->nlog] = st;
        o->log_pmin[o->nlog] = pmin_of(px, pu);
        o->nlog += 1;
    }
    return ok;
}

/* keep the trial's plan as the answer */
static void keep(void)
{
    smpc_sdp_result_t *t = best;
    best = trial;
    trial = t;
}

static void relaxed(const double *p0, int np, double mu, int k, double *out)
{
    const double f = pow(mu, (double)k);
    for (int j = 0; j < np; ++j) { const double v = p0[j] * f; out[j] = v < 1.0 ? v : 1.0; }
}

static int k_max(double mu)
{
    if (SDP_NBX + SDP_NCU == 0) return 0;
    const double pm = pmin_of(SDP_PX0, SDP_PU0);
    if (pm >= 1.0) return 0;
    int k = 1;
    for (;;) {
        const double f = pow(mu, (double)k);
        double m = 1.0;
        for (int j = 0; j < SDP_NBX; ++j) { double v = SDP_PX0[j] * f; v = v < 1.0 ? v : 1.0; if (v < m) m = v; }
        for (int j = 0; j < SDP_NCU; ++j) { double v = SDP_PU0[j] * f; v = v < 1.0 ? v : 1.0; if (v < m) m = v; }
        if (!(m < 1.0)) break;
        k += 1;
        if (k > 10000) break;
    }
    return k;
}

/* steps 3-4: 1 when some relaxation is feasible (the plan in *best, its probabilities in px, pu) */
static int relax_probabilities(run_ctx_t *c, double *px, double *pu)
{
    const double mu = SDP_MU;
    const int kmax = k_max(mu) - 1;
    if (kmax < 1) return 0;
    if (!SDP_SEARCH_BISECTION) {
        for (int k = 1; k <= kmax; ++k) {
            relaxed(SDP_PX0, SDP_NBX, mu, k, px);
            relaxed(SDP_PU0, SDP_NCU, mu, k, pu);
            if (run(c, LV_P3P, px, pu)) { keep(); return 1; }
        }
        return 0;
    }
    relaxed(SDP_PX0, SDP_NBX, mu, kmax, px);
    relaxed(SDP_PU0, SDP_NCU, mu, kmax, pu);
    if (!run(c, LV_P3P, px, pu)) return 0;
    keep();
    int lo = 0, hi = kmax, step = 1;
    while (lo + step < hi) {
        relaxed(SDP_PX0, SDP_NBX, mu, lo + step, px);
        relaxed(SDP_PU0, SDP_NCU, mu, lo + step, pu);
        if (run(c, LV_P3P, px, pu)) { hi = lo + step; keep(); break; }
        lo += step;
        step *= 2;
    }
    while (hi - lo > 1) {
        const int mid = (lo + hi) / 2;
        relaxed(SDP_PX0, SDP_NBX, mu, mid, px);
        relaxed(SDP_PU0, SDP_NCU, mu, mid, pu);
        if (run(c, LV_P3P, px, pu)) { hi = mid; keep(); }
        else lo = mid;
    }
    relaxed(SDP_PX0, SDP_NBX, mu, hi, px);
    relaxed(SDP_PU0, SDP_NCU, mu, hi, pu);
    return 1;
}

/* Algorithm 1: the exit code; *best holds the plan when the code is < 7 */
static int algorithm1(run_ctx_t *c, int *level, double *pmin)
{
    double px[NBX_], pu[NCU_], ones_x[NBX_], ones_u[NCU_];
    for (int j = 0; j < NBX_; ++j) ones_x[j] = 1.0;
    for (int j = 0; j < NCU_; ++j) ones_u[j] = 1.0;
    *pmin = pmin_of(SDP_PX0, SDP_PU0);
    if (!(SDP_P3_SKIP && SDP_HAS_TERMINAL)) {
        if (run(c, LV_P3, SDP_PX0, SDP_PU0)) { keep(); *level = LV_P3; return 0; }
    }
    if (SDP_HAS_TERMINAL) {
        if (run(c, LV_P3P, SDP_PX0, SDP_PU0)) { keep(); *level = LV_P3P; return 1; }
    }
    if (relax_probabilities(c, px, pu)) { *level = LV_P3P; *pmin = pmin_of(px, pu); return 2; }
    *pmin = 1.0;
    static const int lv[4] = {LV_P3PP, LV_P3PPP, LV_P3IV, LV_P3V};
    for (int s = 0; s < 4; ++s) {
        if (run(c, lv[s], ones_x, ones_u)) { keep(); *level = lv[s]; return 3 + s; }
    }
    *level = -1;
    return SMPC_SDP_EXIT_FAILED;
}

/* the stability bound (6.33) and its memory (smpc.stability.stability_bound) */
static double stability_bound(const double *x)
{
    double xx = 0.0;
    for (int p = 0; p < NX; ++p) xx += x[p] * x[p];
    const double cap = SDP_LMAX_P * xx;
    if (!mem_have) return cap;
    double fw2 = 0.0, nx2 = 0.0;
    for (int p = 0; p < NX; ++p) {
        double ax = 0.0, bu = 0.0;
        for (int q = 0; q < NX; ++q) ax += SDP_AU[p][q] * mem_x[q];
        for (int q = 0; q < NU; ++q) bu += SDP_BU[p][q] * mem_u[q];
        const double fw = x[p] - ax - bu;
        fw2 += fw * fw;
        nx2 += mem_x[p] * mem_x[p];
    }
    const double nfw = sqrt(fw2), nx = sqrt(nx2);
    const double dec = mem_v - SDP_LMIN_Q * (nx * nx) + nx * SDP_C1P * nfw + SDP_C2P * (nfw * nfw);
    return dec < cap ? dec : cap;
}

/* mean cost of the plan in model units (P4Problem.plan_solution) */
static double mean_cost(const smpc_sdp_result_t *r)
{
    double tot = 0.0;
    for (int i = 0; i <= SDP_N; ++i) {
        double xb[NX];
        for (int p = 0; p < NX; ++p) xb[p] = r->xbar[i * NX + p] * SDP_TX[p];
        const double (*W)[NX] = i < SDP_N ? SDP_QU : SDP_SU;
        for (int p = 0; p < NX; ++p)
            for (int q = 0; q < NX; ++q) tot += xb[p] * W[p][q] * xb[q];
    }
    for (int i = 0; i < SDP_N; ++i) {
        double ub[NU];
        for (int p = 0; p < NU; ++p) ub[p] = r->u[i * NU + p] * SDP_TU[p];
        for (int p = 0; p < NU; ++p)
            for (int q = 0; q < NU; ++q) tot += ub[p] * SDP_RU[p][q] * ub[q];
    }
    return tot;
}

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int smpc_sdp_step(const double *x, smpc_sdp_step_t *out)
{
    const double t0 = now_ns();
    memset(out, 0, sizeof *out);
    out->level = -1;
    trial->status = best->status = SMPC_SDP_UNKNOWN;
    int finite = 1;
    for (int p = 0; p < NX; ++p) if (!isfinite(x[p])) finite = 0;
    if (!finite) {
        mem_have = 0;
        out->exit_code = SMPC_SDP_EXIT_NONFINITE;
        out->bound = 0.0;
        out->solve_ns = now_ns() - t0;
        return out->exit_code;
    }
    double xs[NX], xq = 0.0;
    for (int p = 0; p < NX; ++p) xs[p] = x[p] / SDP_TX[p];
    for (int p = 0; p < NX; ++p) {
        double acc = 0.0;
        for (int q = 0; q < NX; ++q) acc += xs[q] * SDP_QS[q][p];
        xq += acc * xs[p];
    }
    const double bound = SDP_STABILITY ? stability_bound(x) : INFINITY;
    run_ctx_t c = {xs, SDP_STABILITY ? bound - xq : 0.0, out};
    int level;
    double pmin;
    const int code = algorithm1(&c, &level, &pmin);
    out->exit_code = code;
    out->level = level;
    out->pmin = pmin;
    out->bound = bound;
    if (code == SMPC_SDP_EXIT_FAILED) {
        for (int p = 0; p < NU; ++p) {
            double acc = 0.0;
            for (int q = 0; q < NX; ++q) acc += SDP_KLQ[p][q] * x[q];
            out->u[p] = acc < SDP_ULO[p] ? SDP_ULO[p] : (acc > SDP_UHI[p] ? SDP_UHI[p] : acc);
        }
        mem_have = 0;
        best->status = SMPC_SDP_UNKNOWN;
    } else {
        for (int p = 0; p < NU; ++p) out->u[p] = best->u[p] * SDP_TU[p];
        out->mean_cost = mean_cost(best);
        for (int p = 0; p < NX; ++p) mem_x[p] = x[p];
        for (int p = 0; p < NU; ++p) mem_u[p] = out->u[p];
        mem_v = out->mean_cost;
        mem_have = 1;
    }
    out->solve_ns = now_ns() - t0;
    return code;
}

const smpc_sdp_result_t *smpc_sdp_last_plan(void) { return best; }

void smpc_sdp_ctrl_reset(void) { mem_have = 0; }

int smpc_sdp_sizeof_step(void) { return (int)sizeof(smpc_sdp_step_t); }

#else

int smpc_sdp_sizeof_step(void) { return 0; }

#endif
