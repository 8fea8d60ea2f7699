/* Dense primal-dual interior-point QP solver: see qp_ipm.h. */
#include "qp_ipm.h"

#include <math.h>
#include <string.h>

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
    qp_cholesky_solve(qp->K, n, dw);
    multiply_G(qp, m, dw, qp->t);
    for (i = 0; i < m; i++) {
        ds[i] = -qp->rp[i] - qp->t[i];
        dl[i] = (qp->lam[i] * (qp->rp[i] + qp->t[i]) - rc[i]) / qp->s[i];
    }
}

int qp_solve(QpWork *qp, const double *H, const double *g, const double *h, int m, double *w)
{
    const int n = qp->n;
    const double scale_d = 1.0 + max_abs(g, n), scale_p = 1.0 + max_abs(h, m);
    int it, i, e, f;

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
        if (max_abs(qp->rd, n) <= QP_TOLERANCE * scale_d && max_abs(qp->rp, m) <= QP_TOLERANCE * scale_p &&
            mu <= QP_TOLERANCE * scale_d) {
            qp->iterations = it;
            return 0;
        }
        /* K = H + G' diag(lam / s) G, row by row of G */
        memcpy(qp->K, H, sizeof(double) * (size_t)n * (size_t)n);
        for (i = 0; i < m; i++) {
            const double d = qp->lam[i] / qp->s[i];
            for (e = qp->row_start[i]; e < qp->row_start[i + 1]; e++) {
                const double ve = d * qp->val[e];
                for (f = qp->row_start[i]; f < qp->row_start[i + 1]; f++) {
                    qp->K[qp->col[e] * n + qp->col[f]] += ve * qp->val[f];
                }
            }
        }
        if (qp_cholesky(qp->K, n) != 0) {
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
    return 1;
}
