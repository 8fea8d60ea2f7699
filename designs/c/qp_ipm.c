/* Dense primal-dual interior-point QP solver: see qp_ipm.h. */
#include "qp_ipm.h"

#include <math.h>
#include <string.h>

static void kkt_solve(const QpWork *qp, double *r);

int qp_cholesky(double *A, int n)
{
    int i, j, k;
    for (j = 0; j < n; j++) {
        double d = A[j * n + j];
        for (k = 0; k < j; k++) d -= A[j * n + k] * A[j * n + k];
        if (!(d > 0.0)) {
            return 1;
        }
        d = sqrt(d);
        A[j * n + j] = d;
        for (i = j + 1; i < n; i++) {
            double v = A[i * n + j];
            for (k = 0; k < j; k++) v -= A[i * n + k] * A[j * n + k];
            A[i * n + j] = v / d;
        }
    }
    return 0;
}

void qp_cholesky_solve(const double *L, int n, double *b)
{
    int i, k;
    for (i = 0; i < n; i++) {
        double v = b[i];
        for (k = 0; k < i; k++) v -= L[i * n + k] * b[k];
        b[i] = v / L[i * n + i];
    }
    for (i = n - 1; i >= 0; i--) {
        double v = b[i];
        for (k = i + 1; k < n; k++) v -= L[k * n + i] * b[k];
        b[i] = v / L[i * n + i];
    }
}

static void multiply_G(const QpWork *qp, int m, const double *w, double *out)
{
    int i, e;
    for (i = 0; i < m; i++) {
        double sum = 0.0;
        for (e = qp->row_start[i]; e < qp->row_start[i + 1]; e++) sum += qp->val[e] * w[qp->col[e]];
        out[i] = sum;
    }
}

/* out += G' v */
static void add_Gt(const QpWork *qp, int m, const double *v, double *out)
{
    int i, e;
    for (i = 0; i < m; i++) {
        for (e = qp->row_start[i]; e < qp->row_start[i + 1]; e++) out[qp->col[e]] += qp->val[e] * v[i];
    }
}

static double max_abs(const double *v, int n)
{
    double m = 0.0;
    int i;
    for (i = 0; i < n; i++) m = fabs(v[i]) > m ? fabs(v[i]) : m;
    return m;
}

/* Largest alpha (up to 1e30) with v + alpha dv >= 0. */
static double step_to_boundary(const double *v, const double *dv, int m)
{
    double alpha = 1e30;
    int i;
    for (i = 0; i < m; i++) {
        if (dv[i] < 0.0 && -v[i] / dv[i] < alpha) alpha = -v[i] / dv[i];
    }
    return alpha;
}

/* dw from (H + G' D G) dw = -rd + G' ((rc - lam rp) / s), then dl and ds; K holds the factor. */
static void newton_direction(QpWork *qp, int m, const double *rc, double *dw, double *ds, double *dl)
{
    const int n = qp->n;
    int i;
    for (i = 0; i < m; i++) qp->t[i] = (rc[i] - qp->lam[i] * qp->rp[i]) / qp->s[i];
    for (i = 0; i < n; i++) dw[i] = -qp->rd[i];
    add_Gt(qp, m, qp->t, dw);
    kkt_solve(qp, dw);
    multiply_G(qp, m, dw, qp->t);
    for (i = 0; i < m; i++) {
        ds[i] = -qp->rp[i] - qp->t[i];
        dl[i] = (qp->lam[i] * (qp->rp[i] + qp->t[i]) - rc[i]) / qp->s[i];
    }
}

/* L^-1 b in place; L (n x n) is block diagonal: dense on 0..nd-1, diagonal after */
static void forward(const double *L, int n, int nd, double *b)
{
    int i, k;
    for (i = 0; i < n; i++) {
        double v = b[i];
        if (i < nd) {
            for (k = 0; k < i; k++) v -= L[i * n + k] * b[k];
        }
        b[i] = v / L[i * n + i];
    }
}

/* L^-T b in place (same structure) */
static void backward(const double *L, int n, int nd, double *b)
{
    int i, k;
    for (i = n - 1; i >= 0; i--) {
        double v = b[i];
        if (i < nd) {
            for (k = i + 1; k < nd; k++) v -= L[k * n + i] * b[k];
        }
        b[i] = v / L[i * n + i];
    }
}

/* Factors K (n x n, its lower triangle formed in qp->K) through the Schur complement of its
 * separable diagonal block: S = K_dd - K_ds Kd^-1 K_sd (nd x nd) is factored in place in the
 * leading block, K_sd stays in the rows nd..n-1. 0 on success. */
static int kkt_factor(QpWork *qp)
{
    const int n = qp->n, nd = qp->n_dense;
    int a, b, i;
    for (i = nd; i < n; i++) {
        qp->Kd[i] = qp->K[i * n + i];
        if (!(qp->Kd[i] > 0.0)) return 1;
    }
    for (i = nd; i < n; i++) {
        const double inv = 1.0 / qp->Kd[i];
        for (a = 0; a < nd; a++) {
            const double ka = qp->K[i * n + a];
            if (ka == 0.0) continue;
            for (b = 0; b <= a; b++) qp->K[a * n + b] -= ka * qp->K[i * n + b] * inv;
        }
    }
    /* Cholesky of the leading nd x nd block (row stride n) */
    for (b = 0; b < nd; b++) {
        double d = qp->K[b * n + b];
        int k;
        for (k = 0; k < b; k++) d -= qp->K[b * n + k] * qp->K[b * n + k];
        if (!(d > 0.0)) return 1;
        d = sqrt(d);
        qp->K[b * n + b] = d;
        for (a = b + 1; a < nd; a++) {
            double v = qp->K[a * n + b];
            for (k = 0; k < b; k++) v -= qp->K[a * n + k] * qp->K[b * n + k];
            qp->K[a * n + b] = v / d;
        }
    }
    return 0;
}

/* Solves K x = r in place with the factors of kkt_factor. */
static void kkt_solve(const QpWork *qp, double *r)
{
    const int n = qp->n, nd = qp->n_dense;
    int a, i, k;
    /* r_d -= K_ds Kd^-1 r_s */
    for (i = nd; i < n; i++) {
        const double f = r[i] / qp->Kd[i];
        if (f == 0.0) continue;
        for (a = 0; a < nd; a++) r[a] -= qp->K[i * n + a] * f;
    }
    for (a = 0; a < nd; a++) {
        double v = r[a];
        for (k = 0; k < a; k++) v -= qp->K[a * n + k] * r[k];
        r[a] = v / qp->K[a * n + a];
    }
    for (a = nd - 1; a >= 0; a--) {
        double v = r[a];
        for (k = a + 1; k < nd; k++) v -= qp->K[k * n + a] * r[k];
        r[a] = v / qp->K[a * n + a];
    }
    /* x_s = Kd^-1 (r_s - K_sd x_d) */
    for (i = nd; i < n; i++) {
        double v = r[i];
        for (a = 0; a < nd; a++) v -= qp->K[i * n + a] * r[a];
        r[i] = v / qp->Kd[i];
    }
}

/* Solves the QP with the rows active[0..na-1] as equalities: w = -H^-1 (g + G_A' mult),
 * (G_A H^-1 G_A') mult = -h_A - G_A H^-1 g. Result in w_polish and mult; 0 on success. */
static int equality_qp(QpWork *qp, const double *L, const double *g, const double *h, int na)
{
    const int n = qp->n, nd = qp->n_dense;
    int i, j, k, e;
    /* Y = L^-1 G_A': dense on the first nd unknowns; on the separable ones (L diagonal there,
     * at most one per row of G) each column has at most one entry, kept as (sep_index, sep_value) */
    for (k = 0; k < na; k++) {
        double *y = qp->t;  /* scratch: QP_MAX_M >= QP_MAX_N */
        const int row = qp->active[k];
        qp->sep_index[k] = -1;
        qp->sep_value[k] = 0.0;
        for (i = 0; i < nd; i++) y[i] = 0.0;
        for (e = qp->row_start[row]; e < qp->row_start[row + 1]; e++) {
            const int col = qp->col[e];
            if (col < nd) {
                y[col] = qp->val[e];
            } else {
                qp->sep_index[k] = col;
                qp->sep_value[k] = qp->val[e] / L[col * n + col];
            }
        }
        for (i = 0; i < nd; i++) {  /* the dense block of L^-1 */
            double v = y[i];
            int q;
            for (q = 0; q < i; q++) v -= L[i * n + q] * y[q];
            y[i] = v / L[i * n + i];
        }
        for (i = 0; i < nd; i++) qp->Y[i * na + k] = y[i];
    }
    for (i = 0; i < n; i++) qp->c[i] = g[i];
    forward(L, n, nd, qp->c);
    for (j = 0; j < na; j++) {
        double r = -h[qp->active[j]];
        for (i = 0; i < nd; i++) r -= qp->Y[i * na + j] * qp->c[i];
        if (qp->sep_index[j] >= 0) r -= qp->sep_value[j] * qp->c[qp->sep_index[j]];
        qp->mult[j] = r;
        for (k = 0; k <= j; k++) {
            double sum = qp->sep_index[j] >= 0 && qp->sep_index[j] == qp->sep_index[k]
                             ? qp->sep_value[j] * qp->sep_value[k] : 0.0;
            for (i = 0; i < nd; i++) sum += qp->Y[i * na + j] * qp->Y[i * na + k];
            qp->M[j * na + k] = qp->M[k * na + j] = sum;
        }
    }
    if (na > 0) {
        if (qp_cholesky(qp->M, na) != 0) return 1;
        qp_cholesky_solve(qp->M, na, qp->mult);
    }
    for (i = 0; i < n; i++) qp->w_polish[i] = qp->c[i];
    for (j = 0; j < na; j++) {
        for (i = 0; i < nd; i++) qp->w_polish[i] += qp->Y[i * na + j] * qp->mult[j];
        if (qp->sep_index[j] >= 0) qp->w_polish[qp->sep_index[j]] += qp->sep_value[j] * qp->mult[j];
    }
    for (i = 0; i < n; i++) qp->w_polish[i] = -qp->w_polish[i];
    backward(L, n, nd, qp->w_polish);
    return 0;
}

/* Polish: starting from the rows the interior-point iterate finds active (lam > s), a few
 * rounds of a primal active-set method on the exact equality-constrained problem: drop the row
 * with the most negative multiplier, or add the most violated row, until the solution is
 * feasible with multipliers >= 0 (the exact optimum, kept in w; returns 1) or the rounds run out
 * (w unchanged; returns 0). */
#define POLISH_ROUNDS 20
#define WARM_ROUNDS 30
static int active_set_rounds(QpWork *qp, const double *L, const double *g, const double *h, int m, double *w,
                             double scale_p, int na, int rounds)
{
    const int n = qp->n;
    const double tol = 1e-9 * scale_p;
    int i, round;
    qp->polished = 0;
    for (round = 0; round < rounds; round++) {
        int worst = -1, violated = -1;
        double most_negative = -tol, most_violated = tol;
        if (equality_qp(qp, L, g, h, na) != 0) return 0;
        for (i = 0; i < na; i++) {
            if (qp->mult[i] < most_negative) {
                most_negative = qp->mult[i];
                worst = i;
            }
        }
        if (worst >= 0) {
            qp->active[worst] = qp->active[--na];
            continue;
        }
        multiply_G(qp, m, qp->w_polish, qp->Gw);
        for (i = 0; i < m; i++) {
            if (qp->Gw[i] - h[i] > most_violated) {
                most_violated = qp->Gw[i] - h[i];
                violated = i;
            }
        }
        if (violated < 0) {
            memcpy(w, qp->w_polish, sizeof(double) * (size_t)n);
            qp->polished = 1;
            qp->polished_count = na;
            return 1;
        }
        if (na == n) return 0;
        qp->active[na++] = violated;
    }
    return 0;
}

static int polish(QpWork *qp, const double *L, const double *g, const double *h, int m, double *w, double scale_p)
{
    int na = 0, i;
    for (i = 0; i < m; i++) {
        if (qp->lam[i] > qp->s[i]) {
            if (na == qp->n) return 0;
            qp->active[na++] = i;
        }
    }
    return active_set_rounds(qp, L, g, h, m, w, scale_p, na, POLISH_ROUNDS);
}

int qp_solve_warm(QpWork *qp, const double *H, const double *L, const double *g, const double *h, int m, double *w,
                  const int *start, int n_start)
{
    double scale_p = 1.0 + max_abs(h, m);
    int i, na = 0;
    for (i = 0; i < n_start && na < qp->n; i++) {
        if (start[i] >= 0 && start[i] < m) qp->active[na++] = start[i];
    }
    qp->iterations = 0;
    if (na > 0 && active_set_rounds(qp, L, g, h, m, w, scale_p, na, WARM_ROUNDS)) {
        return 0;
    }
    return qp_solve(qp, H, L, g, h, m, w);
}

int qp_solve(QpWork *qp, const double *H, const double *L, const double *g, const double *h, int m, double *w)
{
    const int n = qp->n;
    const double scale_d = 1.0 + max_abs(g, n), scale_p = 1.0 + max_abs(h, m);
    int it, i, e, f;

    qp->polished = 0;
    memset(w, 0, sizeof(double) * (size_t)n);
    for (i = 0; i < m; i++) {
        qp->s[i] = h[i] > 1.0 ? h[i] : 1.0;
        qp->lam[i] = 1.0;
    }
    for (it = 0; it < QP_MAX_ITERATIONS; it++) {
        double mu = 0.0, mu_aff = 0.0, alpha_aff, alpha, sigma;
        /* residuals rd = H w + g + G' lam, rp = G w + s - h */
        for (i = 0; i < n; i++) {
            double sum = g[i];
            int j;
            for (j = 0; j < n; j++) sum += H[i * n + j] * w[j];
            qp->rd[i] = sum;
        }
        add_Gt(qp, m, qp->lam, qp->rd);
        multiply_G(qp, m, w, qp->Gw);
        for (i = 0; i < m; i++) {
            qp->rp[i] = qp->Gw[i] + qp->s[i] - h[i];
            mu += qp->s[i] * qp->lam[i];
        }
        mu = m > 0 ? mu / m : 0.0;
        /* converged: residuals small relative to the data, and the complementarity gap small in
         * the units of the bounds (an active bound is then met to about mu / multiplier) */
        if (max_abs(qp->rd, n) <= QP_TOLERANCE * scale_d && max_abs(qp->rp, m) <= QP_TOLERANCE * scale_p &&
            mu <= QP_GAP_TOLERANCE) {
            qp->iterations = it;
            polish(qp, L, g, h, m, w, scale_p);
            return 0;
        }
        /* K = H + G' diag(lam / s) G (lower triangle), row by row of G */
        memcpy(qp->K, H, sizeof(double) * (size_t)n * (size_t)n);
        for (i = 0; i < m; i++) {
            const double d = qp->lam[i] / qp->s[i];
            for (e = qp->row_start[i]; e < qp->row_start[i + 1]; e++) {
                const double ve = d * qp->val[e];
                for (f = qp->row_start[i]; f < qp->row_start[i + 1]; f++) {
                    if (qp->col[f] <= qp->col[e]) {  /* the lower triangle is enough */
                        qp->K[qp->col[e] * n + qp->col[f]] += ve * qp->val[f];
                    }
                }
            }
        }
        if (kkt_factor(qp) != 0) {
            break;
        }
        /* predictor (affine scaling) */
        for (i = 0; i < m; i++) qp->rc[i] = qp->s[i] * qp->lam[i];
        newton_direction(qp, m, qp->rc, qp->dw, qp->ds_aff, qp->dl_aff);
        alpha_aff = step_to_boundary(qp->s, qp->ds_aff, m);
        {
            const double a2 = step_to_boundary(qp->lam, qp->dl_aff, m);
            alpha_aff = a2 < alpha_aff ? a2 : alpha_aff;
            alpha_aff = alpha_aff < 1.0 ? alpha_aff : 1.0;
        }
        for (i = 0; i < m; i++) mu_aff += (qp->s[i] + alpha_aff * qp->ds_aff[i]) * (qp->lam[i] + alpha_aff * qp->dl_aff[i]);
        mu_aff = m > 0 ? mu_aff / m : 0.0;
        sigma = mu > 0.0 ? pow(mu_aff / mu, 3.0) : 0.0;
        /* corrector */
        for (i = 0; i < m; i++) qp->rc[i] = qp->s[i] * qp->lam[i] + qp->ds_aff[i] * qp->dl_aff[i] - sigma * mu;
        newton_direction(qp, m, qp->rc, qp->dw, qp->ds, qp->dl);
        alpha = step_to_boundary(qp->s, qp->ds, m);
        {
            const double a2 = step_to_boundary(qp->lam, qp->dl, m);
            alpha = a2 < alpha ? a2 : alpha;
        }
        alpha = 0.99 * alpha < 1.0 ? 0.99 * alpha : 1.0;
        for (i = 0; i < n; i++) w[i] += alpha * qp->dw[i];
        for (i = 0; i < m; i++) {
            qp->s[i] += alpha * qp->ds[i];
            qp->lam[i] += alpha * qp->dl[i];
        }
    }
    qp->iterations = it;
    return polish(qp, L, g, h, m, w, scale_p) ? 0 : 1;
}
