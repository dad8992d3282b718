/* Goldfarb-Idnani dual active-set method; see smpc_qp.h. Rows are A z <= b; internally
 * n_i = -a_i, n_i'z >= -b_i as in the original paper. Invariant: J'N = [R; 0] with N the
 * normals of the active rows, J = L^-T Q, so H^-1 = J J'. */
#include <math.h>
#include <string.h>
#include "smpc_qp.h"

static double J[SMPC_NV][SMPC_NV];
static double Rm[SMPC_NV][SMPC_NV];
static double dvec[SMPC_NV];
static double zdir[SMPC_NV];
static double rdir[SMPC_NV];
static double uact[SMPC_NV + 1];
static int active[SMPC_NV];
static unsigned char is_active[SMPC_NC > 0 ? SMPC_NC : 1];

static double row_dot(int i, const double *z)
{
    double s = 0.0;
    const double *a = SMPC_A[i];
    for (int k = 0; k < SMPC_NV; ++k) s += a[k] * z[k];
    return s;
}

/* slack of row i as n'z - (-b) = b - a'z (>= 0 when satisfied) */
static double slack(int i, const double *z, const double *b) { return b[i] - row_dot(i, z); }

static void givens(double a, double b, double *c, double *s)
{
    double h = hypot(a, b);
    if (h == 0.0) { *c = 1.0; *s = 0.0; return; }
    *c = a / h;
    *s = b / h;
}

static void rotate_J(int k0, int k1, double c, double s)
{
    for (int j = 0; j < SMPC_NV; ++j) {
        double a = J[j][k0], b = J[j][k1];
        J[j][k0] = c * a + s * b;
        J[j][k1] = -s * a + c * b;
    }
}

/* add the row whose d = J'n is in dvec as active number q */
static void add_constraint(int q, int p)
{
    for (int k = SMPC_NV - 1; k > q; --k) {
        double c, s;
        givens(dvec[k - 1], dvec[k], &c, &s);
        double a = dvec[k - 1], b = dvec[k];
        dvec[k - 1] = c * a + s * b;
        dvec[k] = 0.0;
        rotate_J(k - 1, k, c, s);
    }
    for (int i = 0; i <= q; ++i) Rm[i][q] = dvec[i];
    for (int i = q + 1; i < SMPC_NV; ++i) Rm[i][q] = 0.0;
    active[q] = p;
    is_active[p] = 1;
}

/* drop active number l of q; returns the new q */
static int drop_constraint(int l, int q)
{
    is_active[active[l]] = 0;
    for (int j = l; j < q - 1; ++j) {
        active[j] = active[j + 1];
        uact[j] = uact[j + 1];
        for (int i = 0; i < SMPC_NV; ++i) Rm[i][j] = Rm[i][j + 1];
    }
    uact[q - 1] = uact[q]; /* the multiplier of the constraint being added moves down */
    for (int j = l; j < q - 1; ++j) {
        double c, s;
        givens(Rm[j][j], Rm[j + 1][j], &c, &s);
        for (int k = j; k < q - 1; ++k) {
            double a = Rm[j][k], b = Rm[j + 1][k];
            Rm[j][k] = c * a + s * b;
            Rm[j + 1][k] = -s * a + c * b;
        }
        Rm[j + 1][j] = 0.0;
        rotate_J(j, j + 1, c, s);
    }
    for (int i = 0; i < SMPC_NV; ++i) Rm[i][q - 1] = 0.0;
    return q - 1;
}

/* d = J'n with n = -a_p, into dvec */
static void normal_in_J(int p)
{
    const double *a = SMPC_A[p];
    for (int k = 0; k < SMPC_NV; ++k) {
        double s = 0.0;
        for (int j = 0; j < SMPC_NV; ++j) s -= J[j][k] * a[j];
        dvec[k] = s;
    }
}

/* Equality-constrained minimiser on the q active rows and its multipliers (into z, uact):
 * v = R^-T e with e_i = a_i'z_unc - b_i, z = z_unc + J1 v, u = R^-1 v. */
static void active_minimiser(int q, const double *z_unc, const double *b, double *z)
{
    double v[SMPC_NV];
    for (int i = 0; i < q; ++i) {
        double s = row_dot(active[i], z_unc) - b[active[i]];
        for (int k = 0; k < i; ++k) s -= Rm[k][i] * v[k];
        v[i] = s / Rm[i][i];
    }
    for (int j = 0; j < SMPC_NV; ++j) {
        double s = z_unc[j];
        for (int k = 0; k < q; ++k) s += J[j][k] * v[k];
        z[j] = s;
    }
    for (int i = q - 1; i >= 0; --i) {
        double s = v[i];
        for (int k = i + 1; k < q; ++k) s -= Rm[i][k] * uact[k];
        uact[i] = s / Rm[i][i];
    }
}

int smpc_qp_solve(const double *z_unc, const double *b, const unsigned char *mask,
                  smpc_qp_result_t *res)
{
    return smpc_qp_solve_warm(z_unc, b, mask, NULL, res);
}

int smpc_qp_solve_warm(const double *z_unc, const double *b, const unsigned char *mask,
                       const smpc_qp_warm_t *warm, smpc_qp_result_t *res)
{
    double *z = res->z;
    int q = 0, it = 0;
    memcpy(J, SMPC_J0, sizeof(J));
    memset(Rm, 0, sizeof(Rm));
    memset(is_active, 0, sizeof(is_active));
    memset(res->y, 0, sizeof(res->y));
    for (int k = 0; k < SMPC_NV; ++k) z[k] = z_unc[k];
    res->status = SMPC_QP_MAX_ITER;
    for (int k = 0; k < SMPC_NV; ++k) if (!isfinite(z[k])) { res->status = SMPC_QP_NONFINITE; goto done; }
    for (int i = 0; i < SMPC_NC; ++i) if (mask[i] && !isfinite(b[i])) { res->status = SMPC_QP_NONFINITE; goto done; }

    if (warm != NULL && warm->n > 0) {
        int nw = warm->n < SMPC_NV ? warm->n : SMPC_NV;
        for (int w = 0; w < nw && q < SMPC_NV && it < SMPC_QP_ITER_CAP; ++w) {
            int p = warm->rows[w];
            if (p < 0 || p >= SMPC_NC || !mask[p] || is_active[p]) continue;
            normal_in_J(p);
            double tail = 0.0, head = 0.0;
            for (int k = q; k < SMPC_NV; ++k) tail += dvec[k] * dvec[k];
            for (int k = 0; k < SMPC_NV; ++k) head += dvec[k] * dvec[k];
            if (!(tail > SMPC_QP_TOL_DEP * SMPC_QP_TOL_DEP * (1.0 + head))) continue; /* dependent row */
            add_constraint(q, p);
            ++q;
            ++it;
        }
        for (;;) {
            active_minimiser(q, z_unc, b, z);
            int l = -1;
            double worst = 0.0;
            for (int j = 0; j < q; ++j) if (uact[j] < worst - SMPC_QP_TOL_DEP) { worst = uact[j]; l = j; }
            if (l < 0 || it >= SMPC_QP_ITER_CAP) break;
            q = drop_constraint(l, q);
            ++it;
        }
        for (int j = 0; j < q; ++j) if (uact[j] < 0.0) uact[j] = 0.0; /* round-off: dual feasible */
        for (int k = 0; k < SMPC_NV; ++k) if (!isfinite(z[k])) { res->status = SMPC_QP_NONFINITE; goto done; }
        if (it >= SMPC_QP_ITER_CAP) { res->status = SMPC_QP_MAX_ITER; goto done; }
    }

    while (it < SMPC_QP_ITER_CAP) {
        /* most violated selected row */
        int p = -1;
        double sp = -SMPC_QP_TOL_FEAS;
        for (int i = 0; i < SMPC_NC; ++i) {
            if (!mask[i] || is_active[i]) continue;
            double si = slack(i, z, b);
            if (si < sp) { sp = si; p = i; }
        }
        if (p < 0) { res->status = SMPC_QP_OPTIMAL; goto done; }
        uact[q] = 0.0;
        for (;;) {
            if (it >= SMPC_QP_ITER_CAP) { res->status = SMPC_QP_MAX_ITER; goto done; }
            /* d = J'n, n = -a_p */
            const double *a = SMPC_A[p];
            normal_in_J(p);
            /* primal direction z = J2 d2, dual direction r = R^-1 d1 */
            double zn = 0.0, znorm = 0.0;
            for (int j = 0; j < SMPC_NV; ++j) {
                double s = 0.0;
                for (int k = q; k < SMPC_NV; ++k) s += J[j][k] * dvec[k];
                zdir[j] = s;
                zn -= s * a[j];
                if (fabs(s) > znorm) znorm = fabs(s);
            }
            for (int i = q - 1; i >= 0; --i) {
                double s = dvec[i];
                for (int k = i + 1; k < q; ++k) s -= Rm[i][k] * rdir[k];
                rdir[i] = s / Rm[i][i];
            }
            double t1 = INFINITY;
            int l = -1;
            for (int j = 0; j < q; ++j) {
                if (rdir[j] > SMPC_QP_TOL_DEP) {
                    double t = uact[j] / rdir[j];
                    if (t < t1) { t1 = t; l = j; }
                }
            }
            double t2 = (zn > SMPC_QP_TOL_DEP && znorm > 0.0) ? -sp / zn : INFINITY;
            double t = t1 < t2 ? t1 : t2;
            if (!isfinite(t)) { res->status = SMPC_QP_INFEASIBLE; goto done; }
            if (!isfinite(t2)) {
                /* n_p depends on the active rows: dual step only, then drop l */
                for (int j = 0; j < q; ++j) uact[j] -= t * rdir[j];
                uact[q] += t;
                q = drop_constraint(l, q);
                ++it;
                continue;
            }
            for (int k = 0; k < SMPC_NV; ++k) z[k] += t * zdir[k];
            for (int j = 0; j < q; ++j) uact[j] -= t * rdir[j];
            uact[q] += t;
            sp = slack(p, z, b);
            if (t2 <= t1) {
                add_constraint(q, p);
                ++q;
                ++it;
                break;
            }
            q = drop_constraint(l, q);
            ++it;
        }
    }
done:
    res->iterations = it;
    res->n_active = q;
    for (int j = 0; j < q; ++j) res->active[j] = active[j];
    if (res->status == SMPC_QP_OPTIMAL || res->status == SMPC_QP_MAX_ITER)
        for (int j = 0; j < q; ++j) res->y[active[j]] = uact[j];
    for (int k = 0; k < SMPC_NV; ++k)
        if (!isfinite(z[k])) { res->status = SMPC_QP_NONFINITE; break; }
    return res->status;
}
