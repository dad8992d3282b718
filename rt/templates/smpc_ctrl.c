#include <math.h>
#include <string.h>
#include "smpc_ctrl.h"
#include "smpc_qp.h"

static double zunc[SMPC_NV];
static double bvec[SMPC_NC > 0 ? SMPC_NC : 1];
static smpc_qp_result_t qpres;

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
        const double *b0 = SMPC_LEVEL_MEAN[lv] ? SMPC_B0_MEAN : SMPC_B0;
        for (int r = 0; r < SMPC_NC; ++r) {
            double s = b0[r];
            for (int i = 0; i < SMPC_NX; ++i) s += SMPC_E[r][i] * x[i];
            bvec[r] = s;
        }
        int st = smpc_qp_solve_warm(zunc, bvec, SMPC_LEVEL_MASK[lv], warm, &qpres);
        out->iterations += qpres.iterations;
        out->qp_status = st;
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
