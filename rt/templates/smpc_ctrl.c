#include <math.h>
#include <string.h>
#include "smpc_ctrl.h"
#include "smpc_qp.h"

static double zunc[SMPC_NV];
static double bvec[SMPC_NC > 0 ? SMPC_NC : 1];
static smpc_qp_result_t qpres;

/* ---- Farkas certificates of infeasible levels (see smpc_ctrl.h) */
#define SMPC_NCERT_ (SMPC_NCERT > 0 ? SMPC_NCERT : 1)
static double cert_c0[SMPC_NLEVELS][SMPC_NCERT_];
static double cert_g[SMPC_NLEVELS][SMPC_NCERT_][SMPC_NX];
static double cert_sum[SMPC_NLEVELS][SMPC_NCERT_];   /* sum(y): the solver's tolerance margin */
static double cert_mag0[SMPC_NLEVELS][SMPC_NCERT_];  /* sum(y |b0|) */
static double cert_magg[SMPC_NLEVELS][SMPC_NCERT_][SMPC_NX]; /* sum(y |E|) per state */
static int cert_n[SMPC_NLEVELS];
static int cert_next[SMPC_NLEVELS];
static int cert_on = 1;
static int cert0_on = 1;

int smpc_cert_enable(int on)
{
    int prev = cert_on;
    if (on >= 0) cert_on = on ? 1 : 0;
    return prev;
}

void smpc_cert_reset(void)
{
    for (int lv = 0; lv < SMPC_NLEVELS; ++lv) { cert_n[lv] = 0; cert_next[lv] = 0; }
}

int smpc_cert_count(int level)
{
    return (level >= 0 && level < SMPC_NLEVELS) ? cert_n[level] : -1;
}

int smpc_cert_offline_enable(int on)
{
    int prev = cert0_on;
    if (on >= 0) cert0_on = on ? 1 : 0;
    return prev;
}

int smpc_cert_offline_count(int level)
{
    return (level >= 0 && level < SMPC_NLEVELS) ? SMPC_CERT0_N[level] : -1;
}

/* c0 + g'x < -(SMPC_QP_TOL_FEAS sum + 1e-9 (mag0 + magg'|x|)); the margin only when v < 0 */
static int cert_test(double c0, const double *g, double sum, double mag0, const double *magg, const double *x)
{
    double v = c0;
    for (int i = 0; i < SMPC_NX; ++i) v += g[i] * x[i];
    if (!(v < 0.0)) return 0;
    double mag = mag0;
    for (int i = 0; i < SMPC_NX; ++i) mag += magg[i] * fabs(x[i]);
    return v < -(SMPC_QP_TOL_FEAS * sum + 1e-9 * mag);
}

/* the offline certificates first (SMPC_CERT0_*, when on), then the stored ones (when on) */
static int cert_proves(int lv, const double *x)
{
    if (cert0_on) {
        for (int k = 0; k < SMPC_CERT0_N[lv]; ++k) {
            const int r = lv * SMPC_NCERT0 + k;
            if (cert_test(SMPC_CERT0_C0[lv][k], SMPC_CERT0_G[r], SMPC_CERT0_SUM[lv][k], SMPC_CERT0_MAG0[lv][k],
                          SMPC_CERT0_MAGG[r], x))
                return 1;
        }
    }
    if (cert_on) {
        for (int k = 0; k < cert_n[lv]; ++k)
            if (cert_test(cert_c0[lv][k], cert_g[lv][k], cert_sum[lv][k], cert_mag0[lv][k], cert_magg[lv][k], x))
                return 1;
    }
    return 0;
}

/* store the ray y of an infeasible solve of level lv (b = b0 + E x) when A'y = 0 holds to 1e-9 */
static void cert_store(int lv, const double *y, const double *b0)
{
    if (SMPC_NCERT <= 0) return;
    double sum = 0.0, amag = 0.0, res[SMPC_NV];
    for (int k = 0; k < SMPC_NV; ++k) res[k] = 0.0;
    for (int r = 0; r < SMPC_NC; ++r) {
        const double yr = y[r];
        if (yr == 0.0) continue;
        if (!(yr > 0.0) || !isfinite(yr)) return;
        sum += yr;
        const double *a = SMPC_A[r];
        for (int k = SMPC_ROW_LO[r]; k < SMPC_ROW_HI[r]; ++k) {
            res[k] += yr * a[k];
            amag += yr * fabs(a[k]);
        }
    }
    if (!(sum > 0.0)) return;
    for (int k = 0; k < SMPC_NV; ++k) if (!(fabs(res[k]) <= 1e-9 * amag)) return; /* not a ray to round-off */
    const int slot = cert_next[lv];
    double c0 = 0.0, m0 = 0.0;
    double g[SMPC_NX], mg[SMPC_NX];
    for (int i = 0; i < SMPC_NX; ++i) { g[i] = 0.0; mg[i] = 0.0; }
    for (int r = 0; r < SMPC_NC; ++r) {
        const double yr = y[r];
        if (yr == 0.0) continue;
        c0 += yr * b0[r];
        m0 += yr * fabs(b0[r]);
        for (int i = 0; i < SMPC_NX; ++i) { g[i] += yr * SMPC_E[r][i]; mg[i] += yr * fabs(SMPC_E[r][i]); }
    }
    cert_c0[lv][slot] = c0;
    cert_mag0[lv][slot] = m0;
    cert_sum[lv][slot] = sum;
    for (int i = 0; i < SMPC_NX; ++i) { cert_g[lv][slot][i] = g[i]; cert_magg[lv][slot][i] = mg[i]; }
    cert_next[lv] = (slot + 1) % SMPC_NCERT_;
    if (cert_n[lv] < SMPC_NCERT) cert_n[lv] += 1;
}

int smpc_dims(int *nx, int *nu, int *ny, int *nv, int *nc, int *nlevels)
{
    *nx = SMPC_NX; *nu = SMPC_NU; *ny = SMPC_NY; *nv = SMPC_NV; *nc = SMPC_NC; *nlevels = SMPC_NLEVELS;
    return 0;
}

int smpc_sizeof_step(void) { return (int)sizeof(smpc_step_t); }
int smpc_sizeof_ctrl(void) { return (int)sizeof(smpc_ctrl_t); }

static int clamp_output(double *u)
{
    int clamped = 0;
    for (int j = 0; j < SMPC_NU; ++j) {
        double v = u[j];
        if (!isfinite(v)) { v = 0.0; clamped = 1; }
        if (v > SMPC_TAU_MAX) { v = SMPC_TAU_MAX; clamped = 1; }
        if (v < -SMPC_TAU_MAX) { v = -SMPC_TAU_MAX; clamped = 1; }
        u[j] = v;
    }
    return clamped ? SMPC_SAFE_CLAMPED : 0;
}

static int all_finite(const double *v, int n)
{
    for (int i = 0; i < n; ++i) if (!isfinite(v[i])) return 0;
    return 1;
}

int smpc_solve_state(const double *x, smpc_step_t *out)
{
    return smpc_solve_state_warm(x, NULL, out);
}

int smpc_solve_state_warm(const double *x, smpc_qp_warm_t *warm, smpc_step_t *out)
{
    memset(out, 0, sizeof(*out));
    out->level = -1;
    out->qp_status = SMPC_QP_INFEASIBLE;
    for (int i = 0; i < SMPC_NX; ++i) out->xhat[i] = x[i];
    if (warm != NULL && !(warm->n >= 0 && warm->n <= SMPC_NV)) warm->n = 0; /* a corrupt guess: cold start */
    if (!all_finite(x, SMPC_NX)) {
        if (warm != NULL) warm->n = 0;
        out->qp_status = SMPC_QP_NONFINITE;
        out->exit_code = SMPC_EXIT_SAFE;
        out->safety = SMPC_SAFE_NONFINITE;
        for (int j = 0; j < SMPC_NU; ++j) out->u[j] = 0.0;
        return out->exit_code;
    }
    for (int k = 0; k < SMPC_NV; ++k) {
        double s = 0.0;
        for (int i = 0; i < SMPC_NX; ++i) s += SMPC_ZUNC[k][i] * x[i];
        zunc[k] = s;
    }
    for (int lv = 0; lv < SMPC_NLEVELS; ++lv) {
        if (SMPC_LEVEL_SKIP[lv]) continue;
        if (cert_proves(lv, x)) { out->certified += 1; continue; }
        const double *b0 = SMPC_LEVEL_MEAN[lv] ? SMPC_B0_MEAN : SMPC_B0;
        const unsigned char *mask = SMPC_LEVEL_MASK[lv];
        for (int r = 0; r < SMPC_NC; ++r) {
            if (!mask[r]) { bvec[r] = 0.0; continue; } /* the solver reads selected rows only */
            double s = b0[r];
            for (int i = 0; i < SMPC_NX; ++i) s += SMPC_E[r][i] * x[i];
            bvec[r] = s;
        }
        int st = smpc_qp_solve_warm(zunc, bvec, SMPC_LEVEL_MASK[lv], warm, &qpres);
        out->iterations += qpres.iterations;
        out->qp_status = st;
        if (st == SMPC_QP_INFEASIBLE && cert_on) cert_store(lv, qpres.y, b0);
        if (st == SMPC_QP_OPTIMAL) {
            memcpy(out->z, qpres.z, sizeof(out->z));
            for (int j = 0; j < SMPC_NU; ++j) out->u[j] = qpres.z[j];
            out->exit_code = SMPC_LEVEL_CODE[lv];
            out->level = lv;
            if (warm != NULL) {
                warm->n = qpres.n_active;
                for (int j = 0; j < qpres.n_active; ++j) warm->rows[j] = qpres.active[j];
            }
            out->safety |= clamp_output(out->u);
            return out->exit_code;
        }
    }
    /* saturated LQR law on the untightened input box */
    for (int j = 0; j < SMPC_NU; ++j) {
        double s = 0.0;
        for (int i = 0; i < SMPC_NX; ++i) s += SMPC_KLQ[j][i] * x[i];
        if (s > SMPC_UHI[j]) s = SMPC_UHI[j];
        if (s < SMPC_ULO[j]) s = SMPC_ULO[j];
        out->u[j] = s;
    }
    if (warm != NULL) warm->n = 0;
    out->exit_code = SMPC_EXIT_FALLBACK;
    out->safety |= clamp_output(out->u);
    return out->exit_code;
}

void smpc_warm_shift(smpc_qp_warm_t *warm)
{
    if (warm == NULL) return;
    if (!(warm->n >= 0 && warm->n <= SMPC_NV)) { warm->n = 0; return; }
    int m = 0;
    for (int j = 0; j < warm->n; ++j) {
        const int r = warm->rows[j];
        if (r < 0 || r >= SMPC_NC) continue;
        const int t = SMPC_SHIFT[r];
        if (t >= 0) warm->rows[m++] = t;
    }
    warm->n = m;
}

int smpc_solve_state_next(const double *x, smpc_qp_warm_t *warm, smpc_step_t *out)
{
    smpc_warm_shift(warm);
    return smpc_solve_state_warm(x, warm, out);
}

void smpc_ctrl_reset(smpc_ctrl_t *c)
{
    memset(c, 0, sizeof(*c));
}

int smpc_ctrl_step(smpc_ctrl_t *c, const double *y, int fresh, smpc_step_t *out)
{
    int flags = 0;
    int good = fresh && all_finite(y, SMPC_NY);
    if (!fresh) flags |= SMPC_SAFE_STALE;
    else if (!good) flags |= SMPC_SAFE_NONFINITE;
    double xp[SMPC_NX];
    if (!c->initialized) {
        if (good) {
            for (int i = 0; i < SMPC_NX; ++i) {
                double s = 0.0;
                for (int j = 0; j < SMPC_NY; ++j) s += SMPC_CPINV[i][j] * y[j];
                xp[i] = s;
            }
            c->initialized = 1;
        } else {
            for (int i = 0; i < SMPC_NX; ++i) xp[i] = 0.0;
        }
    } else {
        for (int i = 0; i < SMPC_NX; ++i) {
            double s = 0.0;
            for (int k = 0; k < SMPC_NX; ++k) s += SMPC_AD[i][k] * c->xhat[k];
            for (int j = 0; j < SMPC_NU; ++j) s += SMPC_BD[i][j] * c->u_prev[j];
            xp[i] = s;
        }
    }
    if (good) {
        double innov[SMPC_NY];
        for (int j = 0; j < SMPC_NY; ++j) {
            double s = y[j];
            for (int k = 0; k < SMPC_NX; ++k) s -= SMPC_CD[j][k] * xp[k];
            innov[j] = s;
        }
        for (int i = 0; i < SMPC_NX; ++i) {
            double s = xp[i];
            for (int j = 0; j < SMPC_NY; ++j) s += SMPC_LK[i][j] * innov[j];
            c->xhat[i] = s;
        }
        c->bad_count = 0;
    } else {
        for (int i = 0; i < SMPC_NX; ++i) c->xhat[i] = xp[i];
        c->bad_count += 1;
    }
    if (c->bad_count >= SMPC_MAX_BAD || !all_finite(c->xhat, SMPC_NX)) c->latched = 1;
    if (c->latched || !c->initialized) {
        memset(out, 0, sizeof(*out));
        out->level = -1;
        for (int i = 0; i < SMPC_NX; ++i) out->xhat[i] = c->xhat[i];
        out->exit_code = SMPC_EXIT_SAFE;
        out->qp_status = SMPC_QP_NONFINITE;
        out->safety = flags | (c->latched ? SMPC_SAFE_LATCHED : 0)
                      | (c->fail_count >= SMPC_MAX_FAIL ? SMPC_SAFE_REPEATED_FAIL : 0);
        for (int j = 0; j < SMPC_NU; ++j) { out->u[j] = 0.0; c->u_prev[j] = 0.0; }
        c->warm.n = 0;
        return out->exit_code;
    }
    smpc_solve_state_next(c->xhat, &c->warm, out);
    out->safety |= flags;
    if (out->exit_code == SMPC_EXIT_FALLBACK) {
        c->fail_count += 1;
        if (c->fail_count >= SMPC_MAX_FAIL) {
            c->latched = 1;
            out->exit_code = SMPC_EXIT_SAFE;
            out->safety |= SMPC_SAFE_REPEATED_FAIL | SMPC_SAFE_LATCHED;
            for (int j = 0; j < SMPC_NU; ++j) out->u[j] = 0.0;
        }
    } else {
        c->fail_count = 0;
    }
    for (int j = 0; j < SMPC_NU; ++j) c->u_prev[j] = out->u[j];
    return out->exit_code;
}
