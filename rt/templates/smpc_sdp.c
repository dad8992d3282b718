/* The structured P4 solver (smpc_sdp.h): smpc/sdp/structured.py and structured_kernels.py in C99.
 * Every function names its Python counterpart; the arithmetic follows it in the same order. */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include "smpc_sdp.h"

#define NX SDP_NX
#define NU SDP_NU
#define NH SDP_N
#define NZ SDP_NZ
#define NRM SDP_NRMAX
#define NK SMPC_SDP_NK
#define NBX_ (SDP_NBX > 0 ? SDP_NBX : 1)
#define NCU_ (SDP_NCU > 0 ? SDP_NCU : 1)

/* ------------------------------------------------------------------ small dense helpers */
static void mm(const double *A, const double *B, double *C, int r, int k, int c)
{ /* C (r x c) = A (r x k) B (k x c) */
    for (int i = 0; i < r; ++i)
        for (int j = 0; j < c; ++j) {
            double acc = 0.0;
            for (int t = 0; t < k; ++t) acc += A[i * k + t] * B[t * c + j];
            C[i * c + j] = acc;
        }
}

static void tmm(const double *A, const double *B, double *C, int k, int r, int c)
{ /* C (r x c) = A' B, A (k x r), B (k x c) */
    for (int i = 0; i < r; ++i)
        for (int j = 0; j < c; ++j) {
            double acc = 0.0;
            for (int t = 0; t < k; ++t) acc += A[t * r + i] * B[t * c + j];
            C[i * c + j] = acc;
        }
}

static void mmt(const double *A, const double *B, double *C, int r, int k, int c)
{ /* C (r x c) = A B', A (r x k), B (c x k) */
    for (int i = 0; i < r; ++i)
        for (int j = 0; j < c; ++j) {
            double acc = 0.0;
            for (int t = 0; t < k; ++t) acc += A[i * k + t] * B[j * k + t];
            C[i * c + j] = acc;
        }
}

/* inverse of a k x k matrix by Gauss-Jordan with partial pivoting (np.linalg.inv); 0 when singular */
static int inv_small(const double *M, double *out, int k)
{
    double a[NU > NX ? NU * NU * 2 : NX * NX * 2];
    const int w = 2 * k;
    for (int i = 0; i < k; ++i)
        for (int j = 0; j < w; ++j) a[i * w + j] = j < k ? M[i * k + j] : (j - k == i ? 1.0 : 0.0);
    for (int c = 0; c < k; ++c) {
        int piv = c;
        for (int i = c + 1; i < k; ++i) if (fabs(a[i * w + c]) > fabs(a[piv * w + c])) piv = i;
        if (a[piv * w + c] == 0.0) return 0;
        if (piv != c)
            for (int j = 0; j < w; ++j) { double t = a[c * w + j]; a[c * w + j] = a[piv * w + j]; a[piv * w + j] = t; }
        const double d = a[c * w + c];
        for (int j = 0; j < w; ++j) a[c * w + j] /= d;
        for (int i = 0; i < k; ++i) {
            if (i == c) continue;
            const double f = a[i * w + c];
            if (f == 0.0) continue;
            for (int j = 0; j < w; ++j) a[i * w + j] -= f * a[c * w + j];
        }
    }
    for (int i = 0; i < k; ++i)
        for (int j = 0; j < k; ++j) out[i * k + j] = a[i * w + k + j];
    return 1;
}

/* eigen-decomposition of a symmetric k x k matrix by cyclic Jacobi rotations: ew, V (columns) */
static void eig_sym(const double *M, double *ew, double *V, int k)
{
    double a[NX * NX > NU * NU ? NX * NX : NU * NU];
    for (int i = 0; i < k * k; ++i) a[i] = M[i];
    for (int i = 0; i < k; ++i)
        for (int j = 0; j < k; ++j) V[i * k + j] = i == j ? 1.0 : 0.0;
    for (int sweep = 0; sweep < 100; ++sweep) {
        double off = 0.0, tot = 0.0;
        for (int i = 0; i < k; ++i)
            for (int j = 0; j < k; ++j) { tot += a[i * k + j] * a[i * k + j]; if (i != j) off += a[i * k + j] * a[i * k + j]; }
        if (!(off > 1e-32 * tot)) break;
        for (int p = 0; p < k - 1; ++p)
            for (int q = p + 1; q < k; ++q) {
                const double apq = a[p * k + q];
                if (apq == 0.0) continue;
                const double theta = (a[q * k + q] - a[p * k + p]) / (2.0 * apq);
                const double t = (theta >= 0 ? 1.0 : -1.0) / (fabs(theta) + sqrt(theta * theta + 1.0));
                const double c = 1.0 / sqrt(t * t + 1.0), s = t * c;
                for (int r = 0; r < k; ++r) {
                    const double arp = a[r * k + p], arq = a[r * k + q];
                    a[r * k + p] = c * arp - s * arq;
                    a[r * k + q] = s * arp + c * arq;
                }
                for (int r = 0; r < k; ++r) {
                    const double apr = a[p * k + r], aqr = a[q * k + r];
                    a[p * k + r] = c * apr - s * aqr;
                    a[q * k + r] = s * apr + c * aqr;
                }
                for (int r = 0; r < k; ++r) {
                    const double vrp = V[r * k + p], vrq = V[r * k + q];
                    V[r * k + p] = c * vrp - s * vrq;
                    V[r * k + q] = s * vrp + c * vrq;
                }
            }
    }
    for (int i = 0; i < k; ++i) ew[i] = a[i * k + i];
}

/* (L L')^-1 g with the Cholesky factor of H (scipy.linalg.cho_solve) */
static void h_solve(smpc_sdp_solver_t *restrict s, const double *g, double *out)
{
    const smpc_sdp_data_t *d = s->d;
    double y[NZ];
    for (int i = 0; i < NZ; ++i) {
        double acc = g[i];
        for (int j = 0; j < i; ++j) acc -= d->HL[i][j] * y[j];
        y[i] = acc / d->HL[i][i];
    }
    for (int i = NZ - 1; i >= 0; --i) {
        double acc = y[i];
        for (int j = i + 1; j < NZ; ++j) acc -= d->HL[j][i] * out[j];
        out[i] = acc / d->HL[i][i];
    }
}

/* ------------------------------------------------------------------ rows of a level (P4Problem.kappas) */
int smpc_sdp_rows(const smpc_sdp_solver_t *s, int level, const double *px, const double *pu, double *kappa,
                  double *rh)
{
    const smpc_sdp_data_t *d = s->d;
    if (level < 0 || level >= SDP_NLEV) return -1;
    const int o = d->LEV_OFF[level], nr = d->LEV_OFF[level + 1] - o;
    const double eps = d->eps;
    for (int j = 0; j < nr; ++j) {
        const int row = o + j, b = d->ROW_PIDX[row];
        double k = d->ROW_KAP[row], r = d->ROW_RHS[row];
        switch (d->ROW_PAR[row]) {
        case 1: case 2: {
            const double p = px[b], xm = d->XMAX[b];
            const double kx = (1 - p) / (2 * eps * xm * p);
            const double rx = p >= 1.0 ? xm : (1 - eps / 2) * xm;
            if (d->ROW_PAR[row] == 2) { k = kx; r = rx - kx * d->VE[b]; break; }  /* Cov = X(i) + P_e */
            k = 0.0;
            if (d->first_exact) {
                const double v = d->VAR1[b] > 0 ? d->VAR1[b] : 0.0;
                r = xm - sqrt(v) * sqrt((1 - p) / p);
            } else {
                r = rx - kx * d->VAR1[b];
            }
            break;
        }
        case 3: case 4: {
            const double p = pu[b], um = d->UMAX[b];
            const double ku = (1 - p) / (2 * eps * um * p);
            const double ru = p >= 1.0 ? um : (1 - eps / 2) * um;
            if (d->ROW_PAR[row] == 4) { k = ku; r = ru; }
            else { k = 0.0; r = d->first_exact ? um : ru; }
            break;
        }
        default:
            break;
        }
        kappa[j] = k;
        rh[j] = r;
    }
    return nr;
}

/* ------------------------------------------------------------------ cov_solve (structured_kernels) */
static void weights(smpc_sdp_solver_t *restrict s, int o, int nr, const double *w)
{
    const smpc_sdp_data_t *d = s->d;
    for (int i = 0; i < NH; ++i) {
        memcpy(&s->Qt[i * NX * NX], d->Q, sizeof(double) * NX * NX);
        memcpy(&s->Rt[i * NU * NU], d->R, sizeof(double) * NU * NU);
    }
    memcpy(&s->Qt[NH * NX * NX], d->S, sizeof(double) * NX * NX);
    for (int j = 0; j < nr; ++j) {
        if (w[j] == 0.0) continue;
        const int i = d->ROW_STAGE[o + j];
        const double *c = d->ROW_COEF[o + j];
        if (d->ROW_KIND[o + j] == 0) {
            for (int p = 0; p < NX; ++p)
                for (int q = 0; q < NX; ++q) s->Qt[(i * NX + p) * NX + q] += w[j] * (c[p] * c[q]);
        } else {
            for (int p = 0; p < NU; ++p)
                for (int q = 0; q < NU; ++q) s->Rt[(i * NU + p) * NU + q] += w[j] * (c[p] * c[q]);
        }
    }
}

static int cov_solve(smpc_sdp_solver_t *restrict s, int o, int nr, const double *w, smpc_sdp_eval_t *e)
{
    const smpc_sdp_data_t *d = s->d;
    weights(s, o, nr, w);
    double P[NX * NX], PB[NX * NU], M[NU * NU], Ms[NU * NU], G[NU * NX], T1[NX * NX], T2[NX * NX], KR[NX * NU];
    memset(e->K, 0, sizeof e->K);
    memset(e->Minv, 0, sizeof e->Minv);
    memcpy(P, &s->Qt[NH * NX * NX], sizeof P);
    const double *A = &d->A[0][0], *B = &d->B[0][0];
    for (int i = NH - 1; i >= 1; --i) {
        double *Ki = &e->K[i * NU * NX], *Ai = &e->Acl[i * NX * NX], *Mi = &e->Minv[i * NU * NU];
        mm(P, B, PB, NX, NX, NU);
        tmm(B, PB, M, NX, NU, NU);
        for (int p = 0; p < NU; ++p)
            for (int q = 0; q < NU; ++q)
                Ms[p * NU + q] = 0.5 * (M[p * NU + q] + M[q * NU + p]) + s->Rt[(i * NU + p) * NU + q];
        if (!inv_small(Ms, Mi, NU)) return 0;
        tmm(PB, A, G, NX, NU, NX);
        mm(Mi, G, Ki, NU, NU, NX);
        for (int p = 0; p < NU * NX; ++p) Ki[p] = -Ki[p];
        mm(B, Ki, T1, NX, NU, NX);
        for (int p = 0; p < NX * NX; ++p) Ai[p] = A[p] + T1[p];
        tmm(Ki, &s->Rt[i * NU * NU], KR, NU, NX, NU);
        mm(KR, Ki, T1, NX, NU, NX);
        mm(P, Ai, T2, NX, NX, NX);
        tmm(Ai, T2, P, NX, NX, NX);
        for (int p = 0; p < NX * NX; ++p) T2[p] = P[p] + T1[p] + s->Qt[i * NX * NX + p];
        for (int p = 0; p < NX; ++p)
            for (int q = 0; q < NX; ++q) P[p * NX + q] = 0.5 * (T2[p * NX + q] + T2[q * NX + p]);
    }
    memcpy(&e->Acl[0], A, sizeof(double) * NX * NX);
    memset(e->X, 0, sizeof e->X);
    memcpy(&e->X[NX * NX], d->X1, sizeof(double) * NX * NX);
    double cost = 0.0, U[NU * NU], KX[NU * NX];
    for (int i = 1; i < NH; ++i) {
        const double *Ki = &e->K[i * NU * NX], *Xi = &e->X[i * NX * NX], *Ai = &e->Acl[i * NX * NX];
        mm(Ki, Xi, KX, NU, NX, NX);
        mmt(KX, Ki, U, NU, NX, NU);
        for (int p = 0; p < NX; ++p)
            for (int q = 0; q < NX; ++q) cost += d->Q[p][q] * Xi[q * NX + p];
        for (int p = 0; p < NU; ++p)
            for (int q = 0; q < NU; ++q) cost += d->R[p][q] * U[q * NU + p];
        mm(Ai, Xi, T1, NX, NX, NX);
        mmt(T1, Ai, T2, NX, NX, NX);
        double *Xn = &e->X[(i + 1) * NX * NX];
        for (int p = 0; p < NX; ++p)
            for (int q = 0; q < NX; ++q) Xn[p * NX + q] = 0.5 * (T2[p * NX + q] + T2[q * NX + p]) + d->FWF[p][q];
    }
    for (int p = 0; p < NX; ++p)
        for (int q = 0; q < NX; ++q) cost += d->S[p][q] * e->X[(NH * NX + q) * NX + p];
    for (int j = 0; j < nr; ++j) {
        const int i = d->ROW_STAGE[o + j];
        const double *c = d->ROW_COEF[o + j], *Xi = &e->X[i * NX * NX];
        double acc = 0.0;
        if (d->ROW_KIND[o + j] == 0) {
            for (int p = 0; p < NX; ++p)
                for (int q = 0; q < NX; ++q) acc += c[p] * Xi[p * NX + q] * c[q];
        } else {
            double kc[NX];
            const double *Ki = &e->K[i * NU * NX];
            for (int q = 0; q < NX; ++q) {
                kc[q] = 0.0;
                for (int r = 0; r < NU; ++r) kc[q] += c[r] * Ki[r * NX + q];
            }
            for (int p = 0; p < NX; ++p)
                for (int q = 0; q < NX; ++q) acc += kc[p] * Xi[p * NX + q] * kc[q];
        }
        e->covval[j] = acc;
    }
    e->vcost = cost;
    return 1;
}

/* ------------------------------------------------------------------ StructuredP4._evaluate */
static int evaluate(smpc_sdp_solver_t *restrict s, int o, int nr, const double *lm, double sig, double stab,
                    smpc_sdp_eval_t *e)
{
    const smpc_sdp_data_t *d = s->d;
    const double w = 1.0 + sig;
    double t[NZ];
    for (int k = 0; k < NZ; ++k) t[k] = 0.0;
    for (int j = 0; j < nr; ++j) {
        if (lm[j] == 0.0) continue;
        const double *l = d->LT[o + j];
        for (int k = 0; k < NZ; ++k) t[k] += l[k] * lm[j];
    }
    for (int k = 0; k < NZ; ++k) e->u[k] = -s->hinv_f[k] - t[k] / (2 * w);
    double uHu = 0.0, fu = 0.0;
    for (int a = 0; a < NZ; ++a) {
        double acc = 0.0;
        for (int b = 0; b < NZ; ++b) acc += e->u[b] * d->H[b][a];
        uHu += acc * e->u[a];
        fu += 2 * s->fvec[a] * e->u[a];
    }
    e->jm = uHu + fu + s->c0;
    for (int j = 0; j < nr; ++j) s->wts[j] = lm[j] * s->kap[j];
    if (!cov_solve(s, o, nr, s->wts, e)) return 0;
    double lr = 0.0;
    for (int j = 0; j < nr; ++j) {
        const double *c = d->CM[o + j];
        double cu = 0.0;
        for (int k = 0; k < NZ; ++k) cu += c[k] * e->u[k];
        e->r[j] = cu + s->exs[j] + s->kap[j] * e->covval[j] - s->rhs[j];
        lr += lm[j] * e->r[j];
    }
    e->rs = e->jm - stab;
    e->primal = e->jm + e->vcost;
    e->g = e->primal + lr + (d->stability ? sig * e->rs : 0.0);
    return 1;
}

/* ------------------------------------------------------------------ cov_hessian (structured_kernels) */
static void cov_hessian(smpc_sdp_solver_t *restrict s, int o, const smpc_sdp_eval_t *e, const int *idx, int k)
{
    const smpc_sdp_data_t *d = s->d;
    const double *B = &d->B[0][0];
    for (int a = 0; a < k; ++a) {
        const int j = o + idx[a], st = d->ROW_STAGE[j];
        const double *c = d->ROW_COEF[j];
        for (int i = 0; i <= NH; ++i) {
            for (int p = 0; p < NX; ++p) s->Uh[(i * NRM + a) * NX + p] = 0.0;
            for (int r = 0; r < NU; ++r) s->Bth[(i * NRM + a) * NU + r] = 0.0;
        }
        if (d->ROW_KIND[j] == 0) {
            for (int p = 0; p < NX; ++p) s->Uh[(st * NRM + a) * NX + p] = c[p];
        } else {
            const double *Ks = &e->K[st * NU * NX];
            for (int p = 0; p < NX; ++p) {
                double acc = 0.0;
                for (int r = 0; r < NU; ++r) acc += Ks[r * NX + p] * c[r];
                s->Uh[(st * NRM + a) * NX + p] = acc;
            }
            for (int r = 0; r < NU; ++r) s->Bth[(st * NRM + a) * NU + r] = c[r];
        }
        for (int i = st - 1; i >= 1; --i) {
            const double *un = &s->Uh[((i + 1) * NRM + a) * NX];
            const double *Ai = &e->Acl[i * NX * NX];
            for (int r = 0; r < NU; ++r) {
                double acc = 0.0;
                for (int p = 0; p < NX; ++p) acc += B[p * NU + r] * un[p];
                s->Bth[(i * NRM + a) * NU + r] = acc;
            }
            for (int p = 0; p < NX; ++p) {
                double acc = 0.0;
                for (int q = 0; q < NX; ++q) acc += Ai[q * NX + p] * un[q];
                s->Uh[(i * NRM + a) * NX + p] = acc;
            }
        }
    }
    for (int a = 0; a < k * k; ++a) s->Jh[a] = 0.0;
    for (int i = 1; i < NH; ++i) {
        /* the rows whose beta(i) can be nonzero (a state row at stage s: i < s; an input row: i <= s);
         * the others add exact zeros (t1 == 0), which the Python kernel skips as well */
        int na = 0;
        for (int a = 0; a < k; ++a) {
            const int j = o + idx[a], st = d->ROW_STAGE[j];
            if (i < st || (i == st && d->ROW_KIND[j] != 0)) s->act[na++] = a;
        }
        const double *Mi = &e->Minv[i * NU * NU], *Xi = &e->X[i * NX * NX];
        for (int bb = 0; bb < na; ++bb) {
            const int b = s->act[bb];
            const double *bt = &s->Bth[(i * NRM + b) * NU], *ub = &s->Uh[(i * NRM + b) * NX];
            for (int r = 0; r < NU; ++r) {
                double acc = 0.0;
                for (int t = 0; t < NU; ++t) acc += Mi[r * NU + t] * bt[t];
                s->MB[b * NU + r] = acc;
            }
            for (int p = 0; p < NX; ++p) {
                double acc = 0.0;
                for (int q = 0; q < NX; ++q) acc += Xi[p * NX + q] * ub[q];
                s->XU[b * NX + p] = acc;
            }
        }
        for (int aa = 0; aa < na; ++aa) {
            const int a = s->act[aa];
            const double *bta = &s->Bth[(i * NRM + a) * NU], *ua = &s->Uh[(i * NRM + a) * NX];
            for (int bb = aa; bb < na; ++bb) {
                const int b = s->act[bb];
                double t1 = 0.0;
                for (int r = 0; r < NU; ++r) t1 += bta[r] * s->MB[b * NU + r];
                if (t1 == 0.0) continue;
                double t2 = 0.0;
                for (int p = 0; p < NX; ++p) t2 += ua[p] * s->XU[b * NX + p];
                s->Jh[a * k + b] -= 2.0 * t1 * t2;
            }
        }
    }
    for (int a = 0; a < k; ++a)
        for (int b = 0; b < a; ++b) s->Jh[a * k + b] = s->Jh[b * k + a];
}

/* ------------------------------------------------------------------ neg_hessian (structured_kernels) */
static int neg_hessian(smpc_sdp_solver_t *restrict s, int level, int nfree, int ncov, const double *lm, int nr,
                       double w, int with_sigma)
{
    const smpc_sdp_data_t *d = s->d;
    const int k = nfree, size = with_sigma ? k + 1 : k;
    const double *Hcc = &d->HCC[d->HCC_OFF[level]];
    /* Hcc / (2 w) as a product with 1 / (2 w) (exact for w = 1, else within one rounding of the
     * Python kernel's division: a division per entry costs more than the rest of the fill) */
    const double iw = 1.0 / (2.0 * w);
    for (int a = 0; a < k; ++a) {
        const double *h = &Hcc[s->cand[a] * nr];
        double *out = &s->Hn[a * size];
        for (int b = 0; b < k; ++b) out[b] = h[s->cand[b]] * iw;
    }
    for (int a = 0; a < ncov; ++a) {
        const double ka = s->kap[s->cand[s->covi[a]]];
        for (int b = 0; b < ncov; ++b)
            s->Hn[s->covi[a] * size + s->covi[b]] -= ka * s->kap[s->cand[s->covi[b]]] * s->Jh[a * ncov + b];
    }
    if (with_sigma) { /* v = Hcc lam over the rows with lam != 0 (Hcc symmetric: its rows, contiguous) */
        double v[NRM];
        for (int a = 0; a < nr; ++a) v[a] = 0.0;
        for (int b = 0; b < nr; ++b) {
            if (lm[b] == 0.0) continue;
            const double *h = &Hcc[b * nr];
            for (int a = 0; a < nr; ++a) v[a] += h[a] * lm[b];
        }
        double corner = 0.0;
        for (int a = 0; a < nr; ++a) if (lm[a] != 0.0) corner += lm[a] * v[a];
        for (int a = 0; a < k; ++a) {
            s->Hn[a * size + k] = -v[s->cand[a]] / (2.0 * w * w);
            s->Hn[k * size + a] = s->Hn[a * size + k];
        }
        s->Hn[k * size + k] = corner / (2.0 * w * w * w);
    }
    return size;
}

/* ------------------------------------------------------------------ box_qp (structured_kernels) */
/* The free variables' Cholesky factor L (stride NK) of H[F, F] + ridge I, F in the order the variables
 * were freed, kept up to date: a freed variable appends a row (O(nf^2)), a variable that hits its bound
 * deletes one (a rank-one update of the trailing block, O(nf^2)); the same iterates as the Python
 * kernel, which refactorises H[F, F] (F sorted) at every iteration: the step solves the same
 * system, round-off apart. */
static int chol_append(smpc_sdp_solver_t *restrict s, int k, int idx, double ridge)
{
    const double *H = s->Hn;
    const int r = s->bq_nf;
    double d = H[idx * k + idx] + ridge;
    for (int j = 0; j < r; ++j) {
        double v = H[idx * k + s->bq_F[j]];
        for (int t = 0; t < j; ++t) v -= s->bq_L[r * NK + t] * s->bq_L[j * NK + t];
        v /= s->bq_L[j * NK + j];
        s->bq_L[r * NK + j] = v;
        d -= v * v;
    }
    if (!(d > 0.0)) return 0;
    s->bq_L[r * NK + r] = sqrt(d);
    s->bq_F[r] = idx;
    s->bq_nf = r + 1;
    return 1;
}

static void chol_delete(smpc_sdp_solver_t *restrict s, int pos)
{
    const int nf = s->bq_nf;
    for (int i = pos + 1; i < nf; ++i) s->bq_y[i] = s->bq_L[i * NK + pos];
    for (int c = pos + 1; c < nf; ++c) { /* L22 L22' + x x' (Givens-free rank-one update) */
        const double lkk = s->bq_L[c * NK + c], xk = s->bq_y[c];
        const double rr = sqrt(lkk * lkk + xk * xk), cs = rr / lkk, sn = xk / lkk;
        s->bq_L[c * NK + c] = rr;
        for (int i = c + 1; i < nf; ++i) {
            s->bq_L[i * NK + c] = (s->bq_L[i * NK + c] + sn * s->bq_y[i]) / cs;
            s->bq_y[i] = cs * s->bq_y[i] - sn * s->bq_L[i * NK + c];
        }
    }
    for (int i = pos; i < nf - 1; ++i) {
        for (int j = 0; j < pos; ++j) s->bq_L[i * NK + j] = s->bq_L[(i + 1) * NK + j];
        for (int j = pos; j <= i; ++j) s->bq_L[i * NK + j] = s->bq_L[(i + 1) * NK + j + 1];
        s->bq_F[i] = s->bq_F[i + 1];
    }
    s->bq_nf = nf - 1;
}

/* grad = H (z - z0) - b as H z - (H z0 + b): z is zero off the free set, so H z = H[:, F] z[F]
 * (H symmetric: its rows F, contiguous); bq_hz0 = H z0 + b once per call */
static void bq_gradient(smpc_sdp_solver_t *restrict s, int k)
{
    const double *H = s->Hn, *z = s->zv;
    int cols[NK], nc = 0;
    for (int a = 0; a < s->bq_nf; ++a) if (z[s->bq_F[a]] != 0.0) cols[nc++] = s->bq_F[a];
    for (int i = 0; i < k; ++i) s->bq_grad[i] = -s->bq_hz0[i];
    int a = 0;
    for (; a + 4 <= nc; a += 4) { /* four columns per pass over the gradient */
        const double *h0 = &H[cols[a] * k], *h1 = &H[cols[a + 1] * k], *h2 = &H[cols[a + 2] * k], *h3 = &H[cols[a + 3] * k];
        const double z0 = z[cols[a]], z1 = z[cols[a + 1]], z2 = z[cols[a + 2]], z3 = z[cols[a + 3]];
        for (int i = 0; i < k; ++i) s->bq_grad[i] += (h0[i] * z0 + h1[i] * z1) + (h2[i] * z2 + h3[i] * z3);
    }
    for (; a < nc; ++a) {
        const double *h = &H[cols[a] * k];
        const double zj = z[cols[a]];
        for (int i = 0; i < k; ++i) s->bq_grad[i] += h[i] * zj;
    }
}

/* The model step's QP on the solver's own arrays: H = Hn (k x k), b = gradv, z0 = z0v, the answer in zv.
 * Read as members of s, not as pointer arguments, the compiler knows them apart from the bq_* work
 * (measured about 2.5 % less time per Algorithm 1 step). */
static int box_qp(smpc_sdp_solver_t *restrict s, int k, int max_iter)
{
    const double *H = s->Hn, *b = s->gradv, *z0 = s->z0v;
    double *z = s->zv;
    double dmax = 1.0, bmax = 0.0, zmax = 0.0;
    for (int i = 0; i < k; ++i) {
        z[i] = z0[i] > 0.0 ? z0[i] : 0.0;
        s->bq_fixed[i] = z[i] <= 0.0;
        if (fabs(H[i * k + i]) > dmax) dmax = fabs(H[i * k + i]);
        if (fabs(b[i]) > bmax) bmax = fabs(b[i]);
        if (fabs(z0[i]) > zmax) zmax = fabs(z0[i]);
    }
    const double ridge = 1e-11 * dmax, big = 1e12 * (zmax > 1.0 ? zmax : 1.0), tol = 1e-14 * (bmax > 1.0 ? bmax : 1.0);
    for (int i = 0; i < k; ++i) s->bq_hz0[i] = b[i];
    for (int j = 0; j < k; ++j) { /* H z0 + b over the nonzero z0 (H symmetric: its rows) */
        if (z0[j] == 0.0) continue;
        const double *h = &H[j * k];
        const double zj = z0[j];
        for (int i = 0; i < k; ++i) s->bq_hz0[i] += h[i] * zj;
    }
    s->bq_nf = 0;
    for (int i = 0; i < k; ++i)
        if (!s->bq_fixed[i] && !chol_append(s, k, i, ridge)) return 3;
    int fresh = 0; /* bq_grad is H (z - z0) - b at the current z (a release leaves z as it is) */
    for (int it = 0; it < max_iter; ++it) {
        if (!fresh) bq_gradient(s, k);
        fresh = 0;
        const int nf = s->bq_nf;
        if (nf > 0) {
            for (int i = 0; i < nf; ++i) {
                double acc = s->bq_grad[s->bq_F[i]];
                for (int j = 0; j < i; ++j) acc -= s->bq_L[i * NK + j] * s->bq_y[j];
                s->bq_y[i] = acc / s->bq_L[i * NK + i];
            }
            for (int i = nf - 1; i >= 0; --i) { /* L' g = y by rows of L (contiguous) */
                const double gi = s->bq_y[i] / s->bq_L[i * NK + i];
                s->bq_g[i] = gi;
                const double *li = &s->bq_L[i * NK];
                for (int j = 0; j < i; ++j) s->bq_y[j] -= li[j] * gi;
            }
            double alpha = 1.0;
            int block = -1, bpos = -1;
            for (int a = 0; a < nf; ++a) {
                const double pa = -s->bq_g[a];
                if (!isfinite(pa)) return 3;
                if (pa < 0.0) {
                    const double ratio = -z[s->bq_F[a]] / pa;
                    if (ratio < alpha || (ratio == alpha && block >= 0 && s->bq_F[a] < block)) {
                        alpha = ratio; block = s->bq_F[a]; bpos = a;
                    }
                }
            }
            for (int a = 0; a < nf; ++a) z[s->bq_F[a]] += alpha * -s->bq_g[a];
            if (block >= 0) {
                z[block] = 0.0;
                s->bq_fixed[block] = 1;
                chol_delete(s, bpos);
                continue;
            }
            double zm = 0.0;
            for (int i = 0; i < k; ++i) if (fabs(z[i]) > zm) zm = fabs(z[i]);
            if (zm > big) return 1;
            bq_gradient(s, k);
        }
        fresh = 1;
        int best = -1;
        double gbest = -tol;
        for (int i = 0; i < k; ++i)
            if (s->bq_fixed[i] && s->bq_grad[i] < gbest) { gbest = s->bq_grad[i]; best = i; }
        if (best < 0) return 0;
        s->bq_fixed[best] = 0;
        if (!chol_append(s, k, best, ridge)) return 3;
    }
    return 2;
}

/* ------------------------------------------------------------------ StructuredP4._step */
static int model_step(smpc_sdp_solver_t *restrict s, int level, int o, int nr, const smpc_sdp_eval_t *e,
                      const double *lm, double sig, int full,
                      double *sig_d)
{
    const smpc_sdp_data_t *d = s->d;
    int k = 0;
    for (int j = 0; j < nr; ++j) {
        s->hot[j] = full || (lm[j] > 0) || (e->r[j] > 0);
        if ((lm[j] > 0) || (e->r[j] > -d->cand_margin * s->rscale[j])) s->cand[k++] = j;
    }
    int nc = 0;
    for (int a = 0; a < k; ++a)
        if (s->kap[s->cand[a]] > 0 && s->hot[s->cand[a]]) { s->covi[nc] = a; s->idx_cov[nc] = s->cand[a]; ++nc; }
    if (nc) cov_hessian(s, o, e, s->idx_cov, nc);
    const int size = neg_hessian(s, level, k, nc, lm, nr, 1.0 + sig, d->stability);
    for (int a = 0; a < k; ++a) { s->z0v[a] = lm[s->cand[a]]; s->gradv[a] = e->r[s->cand[a]]; }
    if (d->stability) { s->z0v[k] = sig; s->gradv[k] = e->rs; }
    if (box_qp(s, size, d->boxqp_iter) != 0) return 0;
    for (int j = 0; j < nr; ++j) s->lam_d[j] = 0.0;
    for (int a = 0; a < k; ++a) s->lam_d[s->cand[a]] = s->zv[a] - s->z0v[a];
    *sig_d = d->stability ? s->zv[size - 1] - s->z0v[size - 1] : 0.0;
    return 1;
}

/* ------------------------------------------------------------------ farkas_value (structured.py) */
static double cov_lower_bound(smpc_sdp_solver_t *restrict s, int o, int nr, const double *y)
{
    const smpc_sdp_data_t *d = s->d;
    double Qw[(NH + 1) * NX * NX], Rw[NH * NU * NU];
    for (int i = 0; i < (NH + 1) * NX * NX; ++i) Qw[i] = 0.0;
    for (int i = 0; i < NH * NU * NU; ++i) Rw[i] = 0.0;
    for (int j = 0; j < nr; ++j) {
        const double wt = y[j] * s->kap[j];
        if (!(wt > 0)) continue;
        const int i = d->ROW_STAGE[o + j];
        const double *c = d->ROW_COEF[o + j];
        if (d->ROW_KIND[o + j] == 0) {
            for (int p = 0; p < NX; ++p)
                for (int q = 0; q < NX; ++q) Qw[(i * NX + p) * NX + q] += wt * (c[p] * c[q]);
        } else {
            for (int p = 0; p < NU; ++p)
                for (int q = 0; q < NU; ++q) Rw[(i * NU + p) * NU + q] += wt * (c[p] * c[q]);
        }
    }
    const double *A = &d->A[0][0], *B = &d->B[0][0];
    double P[NX * NX], PB[NX * NU], M[NU * NU], Mi[NU * NU], ewm[NU], Vm[NU * NU], PA[NX * NX], APA[NX * NX];
    double BPA[NU * NX], S1[NU * NX], T[NX * NX], ew[NX], V[NX * NX], value = 0.0;
    memcpy(P, &Qw[NH * NX * NX], sizeof P);
    for (int i = NH - 1; i >= 1; --i) {
        for (int p = 0; p < NX; ++p)
            for (int q = 0; q < NX; ++q) value += P[p * NX + q] * d->FWF[q][p];
        mm(P, B, PB, NX, NX, NU);
        tmm(B, PB, M, NX, NU, NU);
        for (int p = 0; p < NU * NU; ++p) M[p] += Rw[i * NU * NU + p];
        for (int p = 0; p < NU; ++p)
            for (int q = 0; q < p; ++q) { const double h = 0.5 * (M[p * NU + q] + M[q * NU + p]); M[p * NU + q] = h; M[q * NU + p] = h; }
        eig_sym(M, ewm, Vm, NU);
        double lo = ewm[0], hi = ewm[0];
        for (int p = 1; p < NU; ++p) { if (ewm[p] < lo) lo = ewm[p]; if (ewm[p] > hi) hi = ewm[p]; }
        if (lo > 1e-10 * (hi > 1e-300 ? hi : 1e-300) && inv_small(M, Mi, NU)) {
            mm(P, A, PA, NX, NX, NX);
            tmm(A, PA, APA, NX, NX, NX);
            tmm(B, PA, BPA, NX, NU, NX);
            mm(Mi, BPA, S1, NU, NU, NX);
            for (int p = 0; p < NX; ++p)
                for (int q = 0; q < NX; ++q) {
                    double acc = 0.0;
                    for (int r = 0; r < NU; ++r) acc += BPA[r * NX + p] * S1[r * NX + q];
                    T[p * NX + q] = APA[p * NX + q] - acc;
                }
            for (int p = 0; p < NX; ++p)
                for (int q = 0; q < p; ++q) { const double h = 0.5 * (T[p * NX + q] + T[q * NX + p]); T[p * NX + q] = h; T[q * NX + p] = h; }
            eig_sym(T, ew, V, NX);
            for (int p = 0; p < NX; ++p)
                for (int q = 0; q < NX; ++q) {
                    double acc = 0.0;
                    for (int r = 0; r < NX; ++r) acc += V[p * NX + r] * (ew[r] > 0.0 ? ew[r] : 0.0) * V[q * NX + r];
                    P[p * NX + q] = Qw[(i * NX + p) * NX + q] + acc;
                }
        } else {
            memcpy(P, &Qw[i * NX * NX], sizeof P);
        }
    }
    for (int p = 0; p < NX; ++p)
        for (int q = 0; q < NX; ++q) value += P[p * NX + q] * d->X1[q][p];
    return value;
}

static double box_min(smpc_sdp_solver_t *restrict s, int o, int nr, const double *z)
{
    const smpc_sdp_data_t *d = s->d;
    double lo[NZ], hi[NZ];
    for (int k = 0; k < NZ; ++k) { lo[k] = -INFINITY; hi[k] = INFINITY; }
    for (int j = 0; j < nr; ++j) {
        if (d->ROW_KIND[o + j] != 1) continue;
        const double *c = d->ROW_COEF[o + j];
        int nz = -1, cnt = 0;
        for (int t = 0; t < NU; ++t) if (c[t] != 0.0) { nz = t; ++cnt; }
        if (cnt != 1) continue;
        const int k = d->ROW_STAGE[o + j] * NU + nz;
        const double v = s->rhs[j] / c[nz];
        if (c[nz] > 0) { if (v < hi[k]) hi[k] = v; }
        else if (v > lo[k]) lo[k] = v;
    }
    double total = 0.0;
    for (int k = 0; k < NZ; ++k) {
        if (z[k] == 0.0) continue;
        const double b = z[k] > 0 ? lo[k] : hi[k];
        if (!isfinite(b)) return -INFINITY;
        total += z[k] * b;
    }
    return total;
}

/* 1: the direction lam / sum(lam) proves the level infeasible at this state (value in *value) */
static int farkas(smpc_sdp_solver_t *restrict s, int o, int nr, const double *lm, double stab, double *value)
{
    const smpc_sdp_data_t *d = s->d;
    double scale = 0.0, y[NRM], z[NZ], hz[NZ];
    for (int j = 0; j < nr; ++j) scale += lm[j];
    *value = -INFINITY;
    if (!(scale > 0)) return 0;
    for (int j = 0; j < nr; ++j) y[j] = lm[j] / scale;
    for (int k = 0; k < NZ; ++k) z[k] = 0.0;
    for (int j = 0; j < nr; ++j) {
        if (y[j] == 0.0) continue;
        for (int k = 0; k < NZ; ++k) z[k] += d->CM[o + j][k] * y[j];
    }
    h_solve(s, z, hz);
    double zhz = 0.0, fhf = 0.0, hfz = 0.0, yex = 0.0, yrhs = 0.0, yabs = 0.0;
    for (int k = 0; k < NZ; ++k) { zhz += z[k] * hz[k]; fhf += s->fvec[k] * s->hinv_f[k]; hfz += s->hinv_f[k] * z[k]; }
    for (int j = 0; j < nr; ++j) { yex += y[j] * s->exs[j]; yrhs += y[j] * s->rhs[j]; yabs += y[j] * fabs(s->rhs[j]); }
    const double alpha = 0.25 * zhz, beta = stab - (s->c0 - fhf);
    if (d->stability && beta < -d->stab_margin * (fabs(stab) > 1.0 ? fabs(stab) : 1.0)) { *value = -beta; return 1; }
    double mean = box_min(s, o, nr, z) + yex;
    if (d->stability) {
        const double st = -2.0 * sqrt((alpha > 0 ? alpha : 0.0) * (beta > 0 ? beta : 0.0)) - hfz + yex;
        if (st > mean) mean = st;
    }
    const double cov = cov_lower_bound(s, o, nr, y);
    const double v = mean + cov - yrhs;
    const double mag = yabs + fabs(mean) + fabs(cov) + 1e-300;
    *value = v;
    return v > 1e-9 * mag;
}

/* ------------------------------------------------------------------ StructuredP4.solve / _newton */
static void clear_plan(smpc_sdp_result_t *res)
{
    memset(res->u, 0, sizeof res->u);
    memset(res->xbar, 0, sizeof res->xbar);
    memset(res->K, 0, sizeof res->K);
    memset(res->X, 0, sizeof res->X);
}

static int finish(smpc_sdp_result_t *res, int status, int reason, int it, int nev)
{
    res->status = status;
    res->reason = reason;
    res->iterations = it;
    res->evaluations = nev;
    if (status != SMPC_SDP_SOLVED) clear_plan(res);
    return status;
}

static void optimal(smpc_sdp_solver_t *restrict s, int level, const double *xs, const smpc_sdp_eval_t *e,
                    const double *lm, double sig, int nr,
                    double viol, smpc_sdp_result_t *res)
{
    const smpc_sdp_data_t *d = s->d;
    memcpy(res->u, e->u, sizeof res->u);
    memcpy(res->K, e->K, sizeof res->K);
    memcpy(res->X, e->X, sizeof res->X);
    for (int p = 0; p < NX; ++p) res->xbar[p] = xs[p];
    for (int r = 0; r < NH * NX; ++r) {
        double acc = 0.0;
        for (int q = 0; q < NX; ++q) acc += d->PHI[r][q] * xs[q];
        double acc2 = 0.0;
        for (int k = 0; k < NZ; ++k) acc2 += d->GAM[r][k] * e->u[k];
        res->xbar[NX + r] = acc + acc2;
    }
    for (int j = 0; j < nr; ++j) res->lam[j] = lm[j];
    res->sigma = sig;
    res->primal = e->primal;
    res->dual = e->g;
    res->mean = e->jm;
    res->max_residual = viol;
    for (int p = 0; p < NX; ++p) s->warm_x[level][p] = xs[p];
    for (int j = 0; j < nr; ++j) s->warm_lam[level][j] = lm[j];
    s->warm_sig[level] = sig;
    s->warm_have[level] = 1;
}

/* Armijo backtracking on g along (lam_d, sig_d) from (lam, sig); the trial point in lam_t, *sig_t and et */
static int line_search(smpc_sdp_solver_t *restrict s, int o, int nr, const smpc_sdp_eval_t *ev,
                       smpc_sdp_eval_t *et, double sig, double sig_d, double stab,
                       int tries, double *sig_t, int *nev)
{
    const smpc_sdp_data_t *d = s->d;
    double alpha = 1.0, slope = 0.0;
    for (int j = 0; j < nr; ++j) slope += ev->r[j] * s->lam_d[j];
    slope += d->stability ? ev->rs * sig_d : 0.0;
    const double gtol = 1e-14 * (fabs(ev->g) > 1.0 ? fabs(ev->g) : 1.0);
    for (int ls = 0; ls < tries; ++ls) {
        for (int j = 0; j < nr; ++j) { const double v = s->lam[j] + alpha * s->lam_d[j]; s->lam_t[j] = v > 0.0 ? v : 0.0; }
        *sig_t = 0.0;
        if (d->stability) { const double v = sig + alpha * sig_d; *sig_t = v > 0.0 ? v : 0.0; }
        const int ok = evaluate(s, o, nr, s->lam_t, *sig_t, stab, et);
        ++*nev;
        if (ok && isfinite(et->g) && et->g >= ev->g + 1e-4 * alpha * slope - gtol) return 1;
        alpha *= 0.5;
    }
    return 0;
}

static int newton(smpc_sdp_solver_t *restrict s, int level, int o, int nr, const double *xs, double stab,
                  double sig, smpc_sdp_result_t *res)
{
    const smpc_sdp_data_t *d = s->d;
    smpc_sdp_eval_t *ev = &s->ev[0], *et = &s->ev[1];
    if (!evaluate(s, o, nr, s->lam, sig, stab, ev)) return finish(res, SMPC_SDP_NONFINITE, SMPC_SDP_R_ITERATE, 0, 1);
    int nev = 1;
    const double stab_scale = fabs(stab) > 1.0 ? fabs(stab) : 1.0;
    const double lam_big = 1e6 * (fabs(ev->primal) > 1.0 ? fabs(ev->primal) : 1.0);
    double next_cert = d->cert_start * (fabs(ev->primal) > 1.0 ? fabs(ev->primal) : 1.0);
    for (int it = 0; it < s->max_iter_cap; ++it) {
        int finite = isfinite(ev->g);
        double viol = -INFINITY;
        for (int j = 0; j < nr; ++j) {
            if (!isfinite(ev->r[j])) finite = 0;
            const double v = ev->r[j] / s->rscale[j];
            if (v > viol) viol = v;
        }
        if (!finite) return finish(res, SMPC_SDP_NONFINITE, SMPC_SDP_R_ITERATE, it, nev);
        if (d->stability) {
            const double v = ev->rs / stab_scale;
            if (v > viol) viol = v;
        }
        const double gap = ev->primal - ev->g;
        if (viol <= 1e-8 && fabs(gap) <= 1e-9 * (fabs(ev->primal) > 1.0 ? fabs(ev->primal) : 1.0)) {
            optimal(s, level, xs, ev, s->lam, sig, nr, viol, res);
            return finish(res, SMPC_SDP_SOLVED, SMPC_SDP_R_NONE, it, nev);
        }
        double size = 0.0;
        for (int j = 0; j < nr; ++j) size += s->lam[j];
        size += sig;
        if (size > next_cert) {
            double value;
            if (farkas(s, o, nr, s->lam, stab, &value)) {
                res->cert_value = value;
                return finish(res, SMPC_SDP_INFEASIBLE, SMPC_SDP_R_NONE, it, nev);
            }
            next_cert = d->cert_growth * (size > next_cert ? size : next_cert);
            if (size > 1e8 * lam_big) return finish(res, SMPC_SDP_UNKNOWN, SMPC_SDP_R_DIVERGE, it, nev);
        }
        int accepted = 0;
        double sig_t = 0.0;
        for (int full = 0; full < 2 && !accepted; ++full) {
            /* the restricted model (covariance curvature of the rows with lambda > 0 or violated), then, when
               its step fails ls_short halvings, the full model (every candidate row's curvature) */
            double sig_d;
            if (!model_step(s, level, o, nr, ev, s->lam, sig, full, &sig_d))
                return finish(res, SMPC_SDP_UNKNOWN, SMPC_SDP_R_UNBOUNDED, it, nev);
            accepted = line_search(s, o, nr, ev, et, sig, sig_d, stab, full ? d->ls_iter : d->ls_short, &sig_t, &nev);
        }
        if (!accepted) return finish(res, SMPC_SDP_UNKNOWN, SMPC_SDP_R_LINE_SEARCH, it, nev);
        memcpy(s->lam, s->lam_t, sizeof(double) * nr);
        sig = sig_t;
        smpc_sdp_eval_t *t = ev; ev = et; et = t;
    }
    return finish(res, SMPC_SDP_MAX_ITER, SMPC_SDP_R_NONE, s->max_iter_cap, nev);
}

int smpc_sdp_solve(smpc_sdp_solver_t *s, int level, const double *xs, const double *px, const double *pu,
                   double stab, smpc_sdp_result_t *res)
{
    const smpc_sdp_data_t *d = s->d;
    res->sigma = 0.0;
    res->primal = res->dual = res->mean = res->max_residual = res->cert_value = 0.0;
    memset(res->lam, 0, sizeof res->lam);
    if (level < 0 || level >= SDP_NLEV) { res->nr = 0; return finish(res, SMPC_SDP_UNKNOWN, SMPC_SDP_R_LEVEL, 0, 0); }
    const int o = d->LEV_OFF[level], nr = d->LEV_OFF[level + 1] - o;
    res->nr = nr;
    smpc_sdp_rows(s, level, px, pu, s->kap, s->rhs);
    int finite = 1;
    for (int p = 0; p < NX; ++p) if (!isfinite(xs[p])) finite = 0;
    if (!isfinite(stab)) finite = 0;
    for (int j = 0; j < nr; ++j) if (!isfinite(s->kap[j]) || !isfinite(s->rhs[j])) finite = 0;
    if (!finite) return finish(res, SMPC_SDP_NONFINITE, SMPC_SDP_R_DATA, 0, 0);
    stab = stab / d->cost_scale;
    for (int j = 0; j < nr; ++j) s->rscale[j] = fabs(s->rhs[j]) > 1.0 ? fabs(s->rhs[j]) : 1.0;
    for (int k = 0; k < NZ; ++k) {
        double acc = 0.0;
        for (int q = 0; q < NX; ++q) acc += d->FX[k][q] * xs[q];
        s->fvec[k] = acc;
    }
    double c0 = 0.0;
    for (int p = 0; p < NX; ++p) {
        double acc = 0.0;
        for (int q = 0; q < NX; ++q) acc += xs[q] * d->CX[q][p];
        c0 += acc * xs[p];
    }
    s->c0 = c0;
    h_solve(s, s->fvec, s->hinv_f);
    if (d->stability) { /* (6.33) alone: the least mean cost over all plans above the bound */
        double fhf = 0.0;
        for (int k = 0; k < NZ; ++k) fhf += s->fvec[k] * s->hinv_f[k];
        const double beta = stab - (c0 - fhf);
        if (beta < -d->stab_margin * (fabs(stab) > 1.0 ? fabs(stab) : 1.0)) {
            res->cert_value = -beta;
            return finish(res, SMPC_SDP_INFEASIBLE, SMPC_SDP_R_NONE, 0, 0);
        }
    }
    for (int j = 0; j < nr; ++j) {
        double acc = 0.0;
        for (int q = 0; q < NX; ++q) acc += d->EM[o + j][q] * xs[q];
        s->exs[j] = acc;
    }
    double sig = 0.0;
    if (s->warm_have[level]) {
        int same = 1;
        for (int p = 0; p < NX; ++p) if (s->warm_x[level][p] != xs[p]) same = 0;
        for (int j = 0; j < nr; ++j) s->lam[j] = same ? s->warm_lam[level][j] : s->warm_lam[level][d->SHIFT[o + j]];
        sig = s->warm_sig[level];
    } else {
        for (int j = 0; j < nr; ++j) s->lam[j] = 0.0;
    }
    if (!d->stability) sig = 0.0;
    return newton(s, level, o, nr, xs, stab, sig, res);
}

void smpc_sdp_reset(smpc_sdp_solver_t *s)
{
    for (int l = 0; l < SDP_NLEV; ++l) s->warm_have[l] = 0;
}

int smpc_sdp_set_max_iter(smpc_sdp_solver_t *s, int cap)
{
    const int prev = s->max_iter_cap;
    s->max_iter_cap = cap > 0 ? cap : s->d->max_iter;
    return prev;
}

int smpc_sdp_init(smpc_sdp_solver_t *s, const smpc_sdp_data_t *d)
{
    if (!s || !d) return -1;
    if (d->n != NX || d->m != NU || d->N != NH || d->nz != NZ || d->p != SDP_P || d->nbx != SDP_NBX
        || d->ncu != SDP_NCU || d->nlev != SDP_NLEV || d->nrmax < 1 || d->nrmax > NRM || d->max_iter < 1)
        return -1;
    for (int l = 0; l < SDP_NLEV; ++l)
        if (d->LEV_OFF[l + 1] - d->LEV_OFF[l] > d->nrmax) return -1;
    s->d = d;
    s->max_iter_cap = d->max_iter;
    smpc_sdp_reset(s);
    return 0;
}

smpc_sdp_solver_t *smpc_sdp_create(const smpc_sdp_data_t *d)
{
    smpc_sdp_solver_t *s = calloc(1, sizeof *s);
    if (s && smpc_sdp_init(s, d) != 0) {
        free(s);
        s = NULL;
    }
    return s;
}

void smpc_sdp_free(smpc_sdp_solver_t *s) { free(s); }

int smpc_sdp_sizeof_result(void) { return (int)sizeof(smpc_sdp_result_t); }

int smpc_sdp_sizeof_solver(void) { return (int)sizeof(smpc_sdp_solver_t); }

int smpc_sdp_dims(int *n, int *m, int *N, int *nrmax, int *nbx, int *ncu)
{
    *n = NX; *m = NU; *N = NH; *nrmax = NRM; *nbx = SDP_NBX; *ncu = SDP_NCU;
    return SDP_NLEV;
}

int smpc_sdp_data_has_ladder(const smpc_sdp_data_t *d) { return d && d->has_ladder ? 1 : 0; }
