/* Goldfarb-Idnani dual active-set method; see smpc_qp.h. Rows are A z <= b; internally
 * n_i = -a_i, n_i'z >= -b_i as in the original paper. Invariant: J'N = [R; 0] with N the
 * normals of the active rows, J = L^-T Q, so H^-1 = J J'. J is stored transposed (JT[k] is column k
 * of J), so that the rotations and the products with J run over contiguous memory. */
#include <math.h>
#include <string.h>
#include "smpc_qp.h"

/* inputs beyond this magnitude are treated as non-finite (SMPC_QP_NONFINITE) */
#define SMPC_QP_BIG 1e100

static double JT[SMPC_NV][SMPC_NV];
static int jt_ready; /* JT holds this solve's J (every use of J follows a normal_in_J) */
/* R of J'N = [R; 0], stored by columns: RT[j][i] = R(i, j) (upper triangular: i <= j), and 1 / R(j, j) */
static double RT[SMPC_NV][SMPC_NV];
static double rinv[SMPC_NV];
static double dvec[SMPC_NV];
static double zdir[SMPC_NV];
static double rdir[SMPC_NV];
static double uact[SMPC_NV + 1];
static int active[SMPC_NV];
static unsigned char is_active[SMPC_NC > 0 ? SMPC_NC : 1];
/* Per-solve scan data in scan order: right-hand sides and an offset that is 0 for a selected,
 * inactive row and +inf otherwise (so the scan needs no branches on the mask or the set). Index
 * j: the scan vector's row; SMPC_NDP + j (SMPC_NSING + j for the singletons): its negated
 * partner (+inf offset when there is none). */
static double bd[2 * SMPC_NDP];
static double offd[2 * SMPC_NDP];
static double bs[SMPC_NSING > 0 ? 2 * SMPC_NSING : 1];
static double offs[SMPC_NSING > 0 ? 2 * SMPC_NSING : 1];
static unsigned char blk_on[SMPC_NDP / 8]; /* the block holds a selected row */
static const unsigned char *cur_mask;

static void scan_setup(const double *b, const unsigned char *mask)
{
    cur_mask = mask;
    for (int bk = 0; bk < SMPC_NDP / 8; ++bk) blk_on[bk] = 0;
    for (int j = 0; j < 2 * SMPC_NDP; ++j) { bd[j] = 0.0; offd[j] = INFINITY; }
    for (int j = 0; j < SMPC_NDENSE; ++j) {
        const int i = SMPC_DENSE_ROW[j], i2 = SMPC_DENSE_ROWB[j];
        if (mask[i]) {
            bd[j] = b[i];
            offd[j] = 0.0;
            blk_on[j / 8] = 1;
        }
        if (i2 >= 0 && mask[i2]) {
            bd[SMPC_NDP + j] = b[i2];
            offd[SMPC_NDP + j] = 0.0;
            blk_on[j / 8] = 1;
        }
    }
    for (int j = 0; j < SMPC_NSING; ++j) {
        const int i = SMPC_SING_ROW[j], i2 = SMPC_SING_ROWB[j];
        bs[j] = mask[i] ? b[i] : 0.0;
        offs[j] = mask[i] ? 0.0 : INFINITY;
        bs[SMPC_NSING + j] = (i2 >= 0 && mask[i2]) ? b[i2] : 0.0;
        offs[SMPC_NSING + j] = (i2 >= 0 && mask[i2]) ? 0.0 : INFINITY;
    }
}

/* row i enters (on = 1) or leaves the active set */
static void set_active(int i, int on)
{
    is_active[i] = (unsigned char)on;
    const double off = (on || !cur_mask[i]) ? INFINITY : 0.0;
    const int pos = SMPC_ROW_POS[i];
    if (pos >= 0) offd[pos] = off; /* pos >= SMPC_NDP: the negated side */
    else offs[-pos - 1] = off;
}

/* a_i'z over the row's nonzero span, four independent partial sums (no reassociation needed) */
static double row_dot(int i, const double *z)
{
    const double *a = SMPC_A[i];
    int k = SMPC_ROW_LO[i];
    const int hi = SMPC_ROW_HI[i];
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    for (; k + 4 <= hi; k += 4) {
        s0 += a[k] * z[k];
        s1 += a[k + 1] * z[k + 1];
        s2 += a[k + 2] * z[k + 2];
        s3 += a[k + 3] * z[k + 3];
    }
    for (; k < hi; ++k) s0 += a[k] * z[k];
    return (s0 + s1) + (s2 + s3);
}

/* slack of row i as n'z - (-b) = b - a'z (>= 0 when satisfied) */
static double slack(int i, const double *z, const double *b) { return b[i] - row_dot(i, z); }

/* The most violated selected, inactive row (slack < -SMPC_QP_TOL_FEAS) into *p (-1: none),
 * its slack into *sp. The dense rows' slacks are accumulated block by block (8 rows in
 * registers, independent chains, only the block's nonzero columns); the singleton rows
 * (input boxes) directly. */
/* two doubles: SSE2 on x86-64, NEON on aarch64, scalar code elsewhere (GCC/Clang vector extension) */
typedef double smpc_v2 __attribute__((vector_size(16)));

typedef long long smpc_m2 __attribute__((vector_size(16)));

static inline smpc_v2 load2(const double *p)
{
    smpc_v2 v;
    memcpy(&v, p, sizeof v); /* an unaligned load */
    return v;
}

/* lane-wise minimum without branches (minpd). The slacks it compares are never NaN: b and
 * z_unc are finite and within SMPC_QP_BIG (checked on entry), so every product with z is finite
 * and an offset of +inf gives +inf, not inf - inf. */
static inline smpc_v2 min2(smpc_v2 a, smpc_v2 b)
{
    const smpc_m2 lt = a < b;
    smpc_m2 ai, bi, r;
    smpc_v2 out;
    memcpy(&ai, &a, sizeof ai);
    memcpy(&bi, &b, sizeof bi);
    r = (ai & lt) | (bi & ~lt);
    memcpy(&out, &r, sizeof out);
    return out;
}

static void most_violated(const double *z, int *p, double *sp)
{
    int best = -1;
    double worst = -SMPC_QP_TOL_FEAS;
    for (int bk = 0; bk < SMPC_NDP / 8; ++bk) {
        if (!blk_on[bk]) continue;
        smpc_v2 s0 = {0.0, 0.0}, s1 = {0.0, 0.0}, s2 = {0.0, 0.0}, s3 = {0.0, 0.0};
        const double *c = SMPC_DB[bk];
        for (int k = SMPC_BLK_LO[bk]; k < SMPC_BLK_HI[bk]; ++k) {
            const smpc_v2 zv = {z[k], z[k]};
            const double *ck = c + 8 * k;
            s0 += load2(ck) * zv;
            s1 += load2(ck + 2) * zv;
            s2 += load2(ck + 4) * zv;
            s3 += load2(ck + 6) * zv;
        }
        const int j = 8 * bk, jb = SMPC_NDP + j;
        /* slacks b - a'z of the vectors' rows, and b + a'z of their negated partners */
        const smpc_v2 v[8] = {(load2(bd + j) - s0) + load2(offd + j), (load2(bd + j + 2) - s1) + load2(offd + j + 2),
                              (load2(bd + j + 4) - s2) + load2(offd + j + 4), (load2(bd + j + 6) - s3) + load2(offd + j + 6),
                              (load2(bd + jb) + s0) + load2(offd + jb), (load2(bd + jb + 2) + s1) + load2(offd + jb + 2),
                              (load2(bd + jb + 4) + s2) + load2(offd + jb + 4), (load2(bd + jb + 6) + s3) + load2(offd + jb + 6)};
        /* the block's least slack first (branch-free minima); the rows only when it is the worst yet */
        const smpc_v2 m4 = min2(min2(min2(v[0], v[1]), min2(v[2], v[3])), min2(min2(v[4], v[5]), min2(v[6], v[7])));
        if (!((m4[0] < m4[1] ? m4[0] : m4[1]) < worst)) continue;
        for (int r = 0; r < 8; ++r) {
            const int at = (r < 4 ? j : jb) + 2 * (r & 3);
            if (v[r][0] < worst) { worst = v[r][0]; best = at; }
            if (v[r][1] < worst) { worst = v[r][1]; best = at + 1; }
        }
    }
    if (best >= 0) best = best < SMPC_NDP ? SMPC_DENSE_ROW[best] : SMPC_DENSE_ROWB[best - SMPC_NDP];
    /* the singletons: both slacks of each, their minimum branch-free; the rows only when it is the worst */
    double vs[SMPC_NSING > 0 ? 2 * SMPC_NSING : 1];
    double ms = INFINITY;
    for (int j = 0; j < SMPC_NSING; ++j) {
        const double az = SMPC_SING_VAL[j] * z[SMPC_SING_COL[j]];
        const double v = (bs[j] - az) + offs[j];
        const double w = (bs[SMPC_NSING + j] + az) + offs[SMPC_NSING + j];
        vs[j] = v;
        vs[SMPC_NSING + j] = w;
        const double a = v < w ? v : w;
        ms = a < ms ? a : ms;
    }
    if (ms < worst) {
        for (int j = 0; j < SMPC_NSING; ++j) {
            if (vs[j] < worst) { worst = vs[j]; best = SMPC_SING_ROW[j]; }
            if (vs[SMPC_NSING + j] < worst) { worst = vs[SMPC_NSING + j]; best = SMPC_SING_ROWB[j]; }
        }
    }
    *p = best;
    *sp = worst;
}

static void givens(double a, double b, double *c, double *s)
{
    double m = fmax(fabs(a), fabs(b));
    if (m == 0.0) { *c = 1.0; *s = 0.0; return; }
    double h;
    if (m < 1e150 && m > 1e-150) {
        h = sqrt(a * a + b * b); /* in range: no overflow or underflow, cheaper than hypot */
    } else {
        double ar = a / m, br = b / m;
        h = m * sqrt(ar * ar + br * br);
    }
    const double ih = 1.0 / h;
    *c = a * ih;
    *s = b * ih;
}

/* rotate columns k0 != k1 of J */
static void rotate_J(int k0, int k1, double c, double s)
{
    double *restrict r0 = JT[k0];
    double *restrict r1 = JT[k1];
    for (int j = 0; j < SMPC_NV; ++j) {
        double a = r0[j], b = r1[j];
        r0[j] = c * a + s * b;
        r1[j] = -s * a + c * b;
    }
}

/* add the row whose d = J'n is in dvec as active number q (jd: J2 d2 when the caller has it,
 * else NULL): one Householder reflection
 * P = I - beta v v' of columns q..nv-1 of J maps d[q..] onto its first entry, so that
 * J'N stays upper triangular (the columns of J before q, and so J1'N, are unchanged). */
static void add_constraint(int q, int p, const double *jd)
{
    double tail = 0.0;
    for (int k = q + 1; k < SMPC_NV; ++k) tail += dvec[k] * dvec[k];
    if (tail > 0.0) {
        const double x0 = dvec[q];
        const double sigma = sqrt(x0 * x0 + tail);
        const double v0 = x0 >= 0.0 ? x0 + sigma : x0 - sigma; /* no cancellation */
        const double beta = 1.0 / (sigma * fabs(v0));          /* 2 / v'v with v'v = 2 sigma |v0| */
        double w[SMPC_NV]; /* w = J2 v = J2 d2 + (v0 - x0) J e_q */
        if (jd != NULL) {
            const double *r = JT[q];
            const double g = v0 - x0;
            for (int j = 0; j < SMPC_NV; ++j) w[j] = jd[j] + g * r[j];
        } else {
            const double *r = JT[q];
            for (int j = 0; j < SMPC_NV; ++j) w[j] = v0 * r[j];
            for (int k = q + 1; k < SMPC_NV; ++k) {
                const double vk = dvec[k];
                const double *rk = JT[k];
                for (int j = 0; j < SMPC_NV; ++j) w[j] += vk * rk[j];
            }
        }
        {
            const double c = beta * v0;
            double *r = JT[q];
            for (int j = 0; j < SMPC_NV; ++j) r[j] -= c * w[j];
        }
        for (int k = q + 1; k < SMPC_NV; ++k) {
            const double c = beta * dvec[k];
            double *r = JT[k];
            for (int j = 0; j < SMPC_NV; ++j) r[j] -= c * w[j];
            dvec[k] = 0.0;
        }
        dvec[q] = x0 >= 0.0 ? -sigma : sigma;
    }
    for (int i = 0; i <= q; ++i) RT[q][i] = dvec[i];
    for (int i = q + 1; i < SMPC_NV; ++i) RT[q][i] = 0.0;
    rinv[q] = 1.0 / dvec[q];
    active[q] = p;
    set_active(p, 1);
}

/* drop active number l of q; returns the new q */
static int drop_constraint(int l, int q, int rotate_d)
{
    set_active(active[l], 0);
    for (int j = l; j < q - 1; ++j) {
        active[j] = active[j + 1];
        uact[j] = uact[j + 1];
        memcpy(RT[j], RT[j + 1], sizeof(RT[j]));
    }
    uact[q - 1] = uact[q]; /* the multiplier of the constraint being added moves down */
    for (int j = l; j < q - 1; ++j) {
        double c, s;
        if (RT[j][j + 1] == 0.0) { rinv[j] = 1.0 / RT[j][j]; continue; } /* already triangular in this column */
        givens(RT[j][j], RT[j][j + 1], &c, &s);
        for (int k = j; k < q - 1; ++k) {
            double a = RT[k][j], b = RT[k][j + 1];
            RT[k][j] = c * a + s * b;
            RT[k][j + 1] = -s * a + c * b;
        }
        RT[j][j + 1] = 0.0;
        rinv[j] = 1.0 / RT[j][j];
        rotate_J(j, j + 1, c, s);
        if (rotate_d) { /* d = J'n follows the rotation of J's columns */
            const double a = dvec[j], b = dvec[j + 1];
            dvec[j] = c * a + s * b;
            dvec[j + 1] = -s * a + c * b;
        }
    }
    for (int i = 0; i < SMPC_NV; ++i) RT[q - 1][i] = 0.0;
    return q - 1;
}

/* d = J'n with n = -a_p, into dvec */
static void normal_in_J(int p)
{
    if (!jt_ready) {
        memcpy(JT, SMPC_JT0, sizeof(JT));
        jt_ready = 1;
    }
    const double *a = SMPC_A[p];
    const int lo = SMPC_ROW_LO[p], hi = SMPC_ROW_HI[p];
    int k = 0;
    for (; k + 2 <= SMPC_NV; k += 2) {
        const double *r0 = JT[k], *r1 = JT[k + 1];
        smpc_v2 s0 = {0.0, 0.0}, s1 = {0.0, 0.0};
        int j = lo;
        for (; j + 2 <= hi; j += 2) {
            const smpc_v2 aj = load2(a + j);
            s0 += load2(r0 + j) * aj;
            s1 += load2(r1 + j) * aj;
        }
        double t0 = s0[0] + s0[1], t1 = s1[0] + s1[1];
        if (j < hi) { t0 += r0[j] * a[j]; t1 += r1[j] * a[j]; }
        dvec[k] = -t0;
        dvec[k + 1] = -t1;
    }
    for (; k < SMPC_NV; ++k) {
        const double *r = JT[k];
        double t = 0.0;
        for (int j = lo; j < hi; ++j) t += r[j] * a[j];
        dvec[k] = -t;
    }
}

/* zdir = J2 d2 = sum over k >= q of dvec[k] J e_k, accumulated in registers four entries at a time */
static void primal_direction(int q)
{
    int j = 0;
    for (; j + 4 <= SMPC_NV; j += 4) {
        smpc_v2 a0 = {0.0, 0.0}, a1 = {0.0, 0.0};
        for (int k = q; k < SMPC_NV; ++k) {
            const smpc_v2 dk = {dvec[k], dvec[k]};
            a0 += load2(&JT[k][j]) * dk;
            a1 += load2(&JT[k][j + 2]) * dk;
        }
        memcpy(&zdir[j], &a0, sizeof a0);
        memcpy(&zdir[j + 2], &a1, sizeof a1);
    }
    for (; j < SMPC_NV; ++j) {
        double s = 0.0;
        for (int k = q; k < SMPC_NV; ++k) s += JT[k][j] * dvec[k];
        zdir[j] = s;
    }
}

/* Equality-constrained minimiser on the q active rows and its multipliers (into z, uact):
 * v = R^-T e with e_i = a_i'z_unc - b_i, z = z_unc + J1 v, u = R^-1 v. */
static void active_minimiser(int q, const double *z_unc, const double *b, double *z)
{
    double v[SMPC_NV];
    for (int i = 0; i < q; ++i) {
        double s = row_dot(active[i], z_unc) - b[active[i]];
        const double *r = RT[i];
        for (int k = 0; k < i; ++k) s -= r[k] * v[k];
        v[i] = s * rinv[i];
    }
    for (int j = 0; j < SMPC_NV; ++j) z[j] = z_unc[j];
    for (int k = 0; k < q; ++k) {
        const double vk = v[k];
        const double *r = JT[k];
        for (int j = 0; j < SMPC_NV; ++j) z[j] += r[j] * vk;
    }
    for (int i = q - 1; i >= 0; --i) {
        const double u = v[i] * rinv[i];
        const double *r = RT[i];
        uact[i] = u;
        for (int k = 0; k < i; ++k) v[k] -= r[k] * u;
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
    jt_ready = 0; /* J = L^-T is copied in at the first use (a solve without an active row never needs it) */
    /* RT needs no clearing: every column is written by add_constraint before it is read */
    memset(is_active, 0, sizeof(is_active));
    memset(res->y, 0, sizeof(res->y));
    for (int k = 0; k < SMPC_NV; ++k) z[k] = z_unc[k];
    res->status = SMPC_QP_MAX_ITER;
    scan_setup(b, mask);
    /* non-finite or absurdly large data (|.| > SMPC_QP_BIG): no solve (the scan's arithmetic stays finite) */
    for (int k = 0; k < SMPC_NV; ++k) if (!(fabs(z[k]) <= SMPC_QP_BIG)) { res->status = SMPC_QP_NONFINITE; goto done; }
    for (int i = 0; i < SMPC_NC; ++i) if (mask[i] && !(fabs(b[i]) <= SMPC_QP_BIG)) { res->status = SMPC_QP_NONFINITE; goto done; }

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
            add_constraint(q, p, NULL);
            ++q;
            ++it;
        }
        for (;;) {
            active_minimiser(q, z_unc, b, z);
            int l = -1;
            double worst = 0.0;
            for (int j = 0; j < q; ++j) if (uact[j] < worst - SMPC_QP_TOL_DEP) { worst = uact[j]; l = j; }
            if (l < 0 || it >= SMPC_QP_ITER_CAP) break;
            q = drop_constraint(l, q, 0);
            ++it;
        }
        for (int j = 0; j < q; ++j) if (uact[j] < 0.0) uact[j] = 0.0; /* round-off: dual feasible */
        for (int k = 0; k < SMPC_NV; ++k) if (!isfinite(z[k])) { res->status = SMPC_QP_NONFINITE; goto done; }
        if (it >= SMPC_QP_ITER_CAP) { res->status = SMPC_QP_MAX_ITER; goto done; }
    }

    while (it < SMPC_QP_ITER_CAP) {
        /* most violated selected row */
        int p;
        double sp;
        most_violated(z, &p, &sp);
        if (p < 0) { res->status = SMPC_QP_OPTIMAL; goto done; }
        uact[q] = 0.0;
        int have_d = 0; /* dvec = J'n for this J: after a drop, rotated with J's columns */
        for (;;) {
            if (it >= SMPC_QP_ITER_CAP) { res->status = SMPC_QP_MAX_ITER; goto done; }
            /* d = J'n, n = -a_p */
            const double *a = SMPC_A[p];
            if (!have_d) normal_in_J(p);
            have_d = 0;
            /* primal direction z = J2 d2, dual direction r = R^-1 d1 */
            double zn = 0.0, znorm = 0.0;
            primal_direction(q);
            for (int j = 0; j < SMPC_NV; ++j) {
                zn -= zdir[j] * a[j];
                if (fabs(zdir[j]) > znorm) znorm = fabs(zdir[j]);
            }
            /* r = R^-1 d1 by rows (two partial sums: a short dependency chain per entry) */
            for (int i = q - 1; i >= 0; --i) {
                double s0 = dvec[i], s1 = 0.0;
                int k = i + 1;
                for (; k + 2 <= q; k += 2) {
                    s0 -= RT[k][i] * rdir[k];
                    s1 -= RT[k + 1][i] * rdir[k + 1];
                }
                if (k < q) s0 -= RT[k][i] * rdir[k];
                rdir[i] = (s0 + s1) * rinv[i];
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
            if (!isfinite(t)) {
                /* n_p = N r with r <= 0: a_p - sum_j r_j a_j = 0, the ray y_p = 1, y_j = -r_j */
                res->y[p] = 1.0;
                for (int j = 0; j < q; ++j) res->y[active[j]] = rdir[j] < 0.0 ? -rdir[j] : 0.0;
                res->status = SMPC_QP_INFEASIBLE;
                goto done;
            }
            if (!isfinite(t2)) {
                /* n_p depends on the active rows: dual step only, then drop l */
                for (int j = 0; j < q; ++j) uact[j] -= t * rdir[j];
                uact[q] += t;
                q = drop_constraint(l, q, 1);
                have_d = 1;
                ++it;
                continue;
            }
            for (int k = 0; k < SMPC_NV; ++k) z[k] += t * zdir[k];
            for (int j = 0; j < q; ++j) uact[j] -= t * rdir[j];
            uact[q] += t;
            sp = slack(p, z, b);
            if (t2 <= t1) {
                add_constraint(q, p, zdir); /* zdir = J2 d2 of this J and d */
                ++q;
                ++it;
                break;
            }
            q = drop_constraint(l, q, 1);
            have_d = 1;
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
