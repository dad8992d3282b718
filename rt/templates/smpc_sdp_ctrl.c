/* Algorithm 1 on the structured solver (smpc_sdp_ctrl.h): smpc/relaxation.py algorithm1 and
 * smpc/stochastic.py StochasticMPC.step, in the same order. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "smpc_sdp_ctrl.h"

#define NX SDP_NX
#define NU SDP_NU
#define NBX_ (SDP_NBX > 0 ? SDP_NBX : 1)
#define NCU_ (SDP_NCU > 0 ? SDP_NCU : 1)

enum { LV_P3 = 0, LV_P3P = 1, LV_P3PP = 2, LV_P3PPP = 3, LV_P3IV = 4, LV_P3V = 5 };

/* one sample in progress */
typedef struct {
    smpc_sdp_ctrl_t *ctl;
    const smpc_sdp_data_t *d;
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

/* one level solve (algorithm1's run): 1 when it gave a plan (then the trial result holds it) */
static int run(run_ctx_t *c, int level, const double *px, const double *pu)
{
    smpc_sdp_step_t *o = c->out;
    smpc_sdp_result_t *trial = &c->ctl->res[1 - c->ctl->best];
    const int st = smpc_sdp_solve(&c->ctl->solver, level, c->xs, px, pu, c->stab, trial);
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
static void keep(run_ctx_t *c)
{
    c->ctl->best = 1 - c->ctl->best;
}

static void relaxed(const double *p0, int np, double mu, int k, double *out)
{
    const double f = pow(mu, (double)k);
    for (int j = 0; j < np; ++j) { const double v = p0[j] * f; out[j] = v < 1.0 ? v : 1.0; }
}

static int k_max(const smpc_sdp_data_t *d, double mu)
{
    if (SDP_NBX + SDP_NCU == 0) return 0;
    const double pm = pmin_of(d->PX0, d->PU0);
    if (pm >= 1.0) return 0;
    int k = 1;
    for (;;) {
        const double f = pow(mu, (double)k);
        double m = 1.0;
        for (int j = 0; j < SDP_NBX; ++j) { double v = d->PX0[j] * f; v = v < 1.0 ? v : 1.0; if (v < m) m = v; }
        for (int j = 0; j < SDP_NCU; ++j) { double v = d->PU0[j] * f; v = v < 1.0 ? v : 1.0; if (v < m) m = v; }
        if (!(m < 1.0)) break;
        k += 1;
        if (k > 10000) break;
    }
    return k;
}

/* steps 3-4: 1 when some relaxation is feasible (the plan kept, its probabilities in px, pu) */
static int relax_probabilities(run_ctx_t *c, double *px, double *pu)
{
    const smpc_sdp_data_t *d = c->d;
    const double mu = d->mu;
    const int kmax = k_max(d, mu) - 1;
    if (kmax < 1) return 0;
    if (!d->search_bisection) {
        for (int k = 1; k <= kmax; ++k) {
            relaxed(d->PX0, SDP_NBX, mu, k, px);
            relaxed(d->PU0, SDP_NCU, mu, k, pu);
            if (run(c, LV_P3P, px, pu)) { keep(c); return 1; }
        }
        return 0;
    }
    relaxed(d->PX0, SDP_NBX, mu, kmax, px);
    relaxed(d->PU0, SDP_NCU, mu, kmax, pu);
    if (!run(c, LV_P3P, px, pu)) return 0;
    keep(c);
    int lo = 0, hi = kmax, step = 1;
    while (lo + step < hi) {
        relaxed(d->PX0, SDP_NBX, mu, lo + step, px);
        relaxed(d->PU0, SDP_NCU, mu, lo + step, pu);
        if (run(c, LV_P3P, px, pu)) { hi = lo + step; keep(c); break; }
        lo += step;
        step *= 2;
    }
    while (hi - lo > 1) {
        const int mid = (lo + hi) / 2;
        relaxed(d->PX0, SDP_NBX, mu, mid, px);
        relaxed(d->PU0, SDP_NCU, mu, mid, pu);
        if (run(c, LV_P3P, px, pu)) { hi = mid; keep(c); }
        else lo = mid;
    }
    relaxed(d->PX0, SDP_NBX, mu, hi, px);
    relaxed(d->PU0, SDP_NCU, mu, hi, pu);
    return 1;
}

/* Algorithm 1: the exit code; the kept plan is the answer when the code is < 7 */
static int algorithm1(run_ctx_t *c, int *level, double *pmin)
{
    const smpc_sdp_data_t *d = c->d;
    double px[NBX_], pu[NCU_], ones_x[NBX_], ones_u[NCU_];
    for (int j = 0; j < NBX_; ++j) ones_x[j] = 1.0;
    for (int j = 0; j < NCU_; ++j) ones_u[j] = 1.0;
    *pmin = pmin_of(d->PX0, d->PU0);
    if (!(d->p3_skip && d->has_terminal)) {
        if (run(c, LV_P3, d->PX0, d->PU0)) { keep(c); *level = LV_P3; return 0; }
    }
    if (d->has_terminal) {
        if (run(c, LV_P3P, d->PX0, d->PU0)) { keep(c); *level = LV_P3P; return 1; }
    }
    if (relax_probabilities(c, px, pu)) { *level = LV_P3P; *pmin = pmin_of(px, pu); return 2; }
    *pmin = 1.0;
    static const int lv[4] = {LV_P3PP, LV_P3PPP, LV_P3IV, LV_P3V};
    for (int s = 0; s < 4; ++s) {
        if (run(c, lv[s], ones_x, ones_u)) { keep(c); *level = lv[s]; return 3 + s; }
    }
    *level = -1;
    return SMPC_SDP_EXIT_FAILED;
}

/* the stability bound (6.33) and its memory (smpc.stability.stability_bound) */
static double stability_bound(const smpc_sdp_ctrl_t *ctl, const double *x)
{
    const smpc_sdp_data_t *d = ctl->solver.d;
    double xx = 0.0;
    for (int p = 0; p < NX; ++p) xx += x[p] * x[p];
    const double cap = d->lmax_p * xx;
    if (!ctl->mem_have) return cap;
    double fw2 = 0.0, nx2 = 0.0;
    for (int p = 0; p < NX; ++p) {
        double ax = 0.0, bu = 0.0;
        for (int q = 0; q < NX; ++q) ax += d->AU[p][q] * ctl->mem_x[q];
        for (int q = 0; q < NU; ++q) bu += d->BU[p][q] * ctl->mem_u[q];
        const double fw = x[p] - ax - bu;
        fw2 += fw * fw;
        nx2 += ctl->mem_x[p] * ctl->mem_x[p];
    }
    const double nfw = sqrt(fw2), nx = sqrt(nx2);
    const double dec = ctl->mem_v - d->lmin_q * (nx * nx) + nx * d->c1p * nfw + d->c2p * (nfw * nfw);
    return dec < cap ? dec : cap;
}

/* mean cost of the plan in model units (P4Problem.plan_solution) */
static double mean_cost(const smpc_sdp_data_t *d, const smpc_sdp_result_t *r)
{
    double tot = 0.0;
    for (int i = 0; i <= SDP_N; ++i) {
        double xb[NX];
        for (int p = 0; p < NX; ++p) xb[p] = r->xbar[i * NX + p] * d->TX[p];
        const double (*W)[NX] = i < SDP_N ? d->QU : d->SU;
        for (int p = 0; p < NX; ++p)
            for (int q = 0; q < NX; ++q) tot += xb[p] * W[p][q] * xb[q];
    }
    for (int i = 0; i < SDP_N; ++i) {
        double ub[NU];
        for (int p = 0; p < NU; ++p) ub[p] = r->u[i * NU + p] * d->TU[p];
        for (int p = 0; p < NU; ++p)
            for (int q = 0; q < NU; ++q) tot += ub[p] * d->RU[p][q] * ub[q];
    }
    return tot;
}

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int smpc_sdp_ctrl_step(smpc_sdp_ctrl_t *ctl, const double *x, smpc_sdp_step_t *out)
{
    const double t0 = now_ns();
    const smpc_sdp_data_t *d = ctl->solver.d;
    memset(out, 0, sizeof *out);
    out->level = -1;
    ctl->res[0].status = ctl->res[1].status = SMPC_SDP_UNKNOWN;
    int finite = 1;
    for (int p = 0; p < NX; ++p) if (!isfinite(x[p])) finite = 0;
    if (!finite) {
        ctl->mem_have = 0;
        out->exit_code = SMPC_SDP_EXIT_NONFINITE;
        out->bound = 0.0;
        out->solve_ns = now_ns() - t0;
        return out->exit_code;
    }
    double xs[NX], xq = 0.0;
    for (int p = 0; p < NX; ++p) xs[p] = x[p] / d->TX[p];
    for (int p = 0; p < NX; ++p) {
        double acc = 0.0;
        for (int q = 0; q < NX; ++q) acc += xs[q] * d->QS[q][p];
        xq += acc * xs[p];
    }
    const double bound = d->stability ? stability_bound(ctl, x) : INFINITY;
    run_ctx_t c = {ctl, d, xs, d->stability ? bound - xq : 0.0, out};
    int level;
    double pmin;
    const int code = algorithm1(&c, &level, &pmin);
    smpc_sdp_result_t *best = &ctl->res[ctl->best];
    out->exit_code = code;
    out->level = level;
    out->pmin = pmin;
    out->bound = bound;
    if (code == SMPC_SDP_EXIT_FAILED) {
        for (int p = 0; p < NU; ++p) {
            double acc = 0.0;
            for (int q = 0; q < NX; ++q) acc += d->KLQ[p][q] * x[q];
            out->u[p] = acc < d->ULO[p] ? d->ULO[p] : (acc > d->UHI[p] ? d->UHI[p] : acc);
        }
        ctl->mem_have = 0;
        best->status = SMPC_SDP_UNKNOWN;
    } else {
        for (int p = 0; p < NU; ++p) out->u[p] = best->u[p] * d->TU[p];
        out->mean_cost = mean_cost(d, best);
        for (int p = 0; p < NX; ++p) ctl->mem_x[p] = x[p];
        for (int p = 0; p < NU; ++p) ctl->mem_u[p] = out->u[p];
        ctl->mem_v = out->mean_cost;
        ctl->mem_have = 1;
    }
    out->solve_ns = now_ns() - t0;
    return code;
}

const smpc_sdp_result_t *smpc_sdp_ctrl_last_plan(const smpc_sdp_ctrl_t *ctl) { return &ctl->res[ctl->best]; }

smpc_sdp_solver_t *smpc_sdp_ctrl_solver(smpc_sdp_ctrl_t *ctl) { return &ctl->solver; }

void smpc_sdp_ctrl_reset(smpc_sdp_ctrl_t *ctl) { ctl->mem_have = 0; }

int smpc_sdp_ctrl_init(smpc_sdp_ctrl_t *ctl, const smpc_sdp_data_t *d)
{
    if (!ctl || !smpc_sdp_data_has_ladder(d)) return -1;
    if (smpc_sdp_init(&ctl->solver, d) != 0) return -1;
    memset(ctl->res, 0, sizeof ctl->res);
    ctl->res[0].status = ctl->res[1].status = SMPC_SDP_UNKNOWN;
    ctl->best = 1;
    ctl->mem_have = 0;
    return 0;
}

smpc_sdp_ctrl_t *smpc_sdp_ctrl_create(const smpc_sdp_data_t *d)
{
    smpc_sdp_ctrl_t *ctl = calloc(1, sizeof *ctl);
    if (ctl && smpc_sdp_ctrl_init(ctl, d) != 0) {
        free(ctl);
        ctl = NULL;
    }
    return ctl;
}

void smpc_sdp_ctrl_free(smpc_sdp_ctrl_t *ctl) { free(ctl); }

int smpc_sdp_sizeof_step(void) { return (int)sizeof(smpc_sdp_step_t); }

int smpc_sdp_sizeof_ctrl(void) { return (int)sizeof(smpc_sdp_ctrl_t); }
