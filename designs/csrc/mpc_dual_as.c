/*
 * Dual active-set solver for the condensed linear MPC QP (designs/mpc_active_set.py).
 *
 * The primal problem, in the scaled inputs z (n = N moves):
 *
 *     minimize   ½ zᵀHz + f(p)ᵀz + Σ_i ρ₁σ_i + ρ₂σ_i²
 *     subject to c_iᵀz ≤ h_i(p) + e_i σ_i,  σ_i ≥ 0     (e_i = 0: a hard row, no σ)
 *
 * with H positive definite and f, h affine in the parameter vector p (scaled state, reference,
 * last input, 1). Its dual, in the multipliers λ ≥ 0 of the rows, is
 *
 *     minimize   ½ λᵀGλ + wᵀλ + Σ_i ψ_i(λ_i),   ψ_i(λ) = (e_iλ − ρ₁)₊² / (4ρ₂),
 *
 * G = C H⁻¹ Cᵀ, w = h + C H⁻¹ f. ψ_i is zero up to the breakpoint brk_i = ρ₁/e_i (the soft
 * bound holds exactly, the row is "hard-active") and quadratic with curvature curv_i =
 * e_i²/(2ρ₂) beyond it (the bound is violated by σ_i = (e_i/2ρ₂)(λ_i − brk_i)). The primal
 * solution is z = −H⁻¹(f + Cᵀλ). Everything that does not depend on p (G, H⁻¹Cᵀ, the maps
 * of p) is computed once by the caller: at design time by designs/mpc_active_set.py, when
 * initialization ends by the exported MPC FMU (designs/c/mpc.c, which includes this file).
 *
 * The breakpoint becomes a bound: a soft row's multiplier is split, λ_i = α_i + β_i with
 * 0 ≤ α_i ≤ brk_i (no curvature of its own) and β_i ≥ 0 (curvature curv_i), which is the same
 * dual. The dual is then a QP in the variables v = (λ of the hard rows, α, β) with bounds
 * 0 ≤ v ≤ ub (ub = brk for α, +∞ otherwise), and the method is a primal active-set method
 * on it, as in Goldfarb–Idnani and DAQP: Newton point on the free set F from a Cholesky
 * factor of K_FF (K = the dual Hessian in v), ratio test against both bounds, and at a point
 * optimal on F the variable whose bound is most violated by the dual gradient joins F
 * (g_v < 0 at its lower bound: the row is violated, h_j − c_jᵀz < 0; g_v > 0 at the upper
 * bound of an α). A variable linearly dependent on F (a hard row dependent on the active
 * hard rows) is brought in along the zero-curvature direction until a variable of F or the
 * new one reaches a bound; a β never is (its pivot is ≥ curv > 0). The factor is kept row by
 * row: adding a variable appends one row, removing the one at position r recomputes rows
 * r.. only.
 *
 * Warm start: the previous variables shifted by one stage (the map `shift`); any point
 * within the bounds is dual feasible, so the method starts from it with its interior
 * variables as F and the α at brk at their upper bound.
 *
 * No allocation: every buffer belongs to the caller (struct mpc_das).
 */
#include <math.h>
#include <string.h>

typedef struct {
    int n, m, n_p, n_xp, max_iter;
    double tol;
    /* data, fixed at design time */
    const double *G;      /* m×m, row-major, symmetric: C H⁻¹ Cᵀ */
    const double *Wp;     /* m×n_p: w = Wp p + w_add */
    const double *Zp;     /* n×n_p: unconstrained z = Zp p */
    const double *Yt;     /* m×n: row i = (H⁻¹c_i)ᵀ, z = Zp p − Σ λ_i Yt_i */
    const double *Xp;     /* n_xp×(n_p+n): predicted states [absolute units] = Xp [p; z] */
    const double *brk;    /* m: breakpoint ρ₁/e_i (HUGE_VAL for a hard row) */
    const double *curv;   /* m: e_i²/(2ρ₂) (0 for a hard row) */
    const double *sgain;  /* m: e_i/(2ρ₂): σ_i = sgain_i β_i */
    const int *shift;     /* m: row whose previous variables warm start row i (-1: none) */
    int n_v;              /* variables: m rows (λ or α) + one β per soft row */
    const int *vrow;      /* n_v: row of each variable */
    const int *vbeta;     /* m: the β variable of a soft row, -1 for a hard row */
    /* state and work space (n_v or n_v×n_v, doubles / ints) */
    double *x, *x_prev, *w, *y, *dir, *L, *grad;
    int *free_idx, *where;   /* where[v]: 0 at lower bound, 1 free, 2 at upper bound */
} mpc_das;

enum { DAS_OK = 0, DAS_MAX_ITER = 1, DAS_INFEASIBLE = 2, DAS_NOT_FINITE = 3 };
enum { AT_LOWER = 0, FREE = 1, AT_UPPER = 2 };

static int is_beta(const mpc_das *s, int v) { return v >= s->m; }

static double ub(const mpc_das *s, int v) {
    return is_beta(s, v) ? HUGE_VAL : s->brk[v];
}

static double kmat(const mpc_das *s, int u, int v) {
    double k = s->G[(long)s->vrow[u] * s->m + s->vrow[v]];
    if (u == v && is_beta(s, v)) k += s->curv[s->vrow[v]];
    return k;
}

/* Recompute rows r..nf-1 of the Cholesky factor of K_FF. Returns -1, or the position of the
 * first row whose pivot vanished (that variable is linearly dependent on the ones before). */
static int refactor_from(mpc_das *s, int nf, int r) {
    const int nv = s->n_v;
    double *L = s->L;
    for (int i = r; i < nf; ++i) {
        const int fi = s->free_idx[i];
        double *Li = L + (long)i * nv;
        for (int j = 0; j <= i; ++j) {
            const double *Lj = L + (long)j * nv;
            double v = kmat(s, fi, s->free_idx[j]);
            for (int k = 0; k < j; ++k) v -= Li[k] * Lj[k];
            if (j < i) {
                Li[j] = v / Lj[j];
            } else {
                if (!(v > 1e-10 * kmat(s, fi, fi))) return i;
                Li[i] = sqrt(v);
            }
        }
    }
    return -1;
}

/* x = K_FF⁻¹ b (b and x of length nf, may alias) */
static void chol_solve(const mpc_das *s, int nf, const double *b, double *x) {
    const int nv = s->n_v;
    const double *L = s->L;
    for (int i = 0; i < nf; ++i) {
        double v = b[i];
        const double *Li = L + (long)i * nv;
        for (int k = 0; k < i; ++k) v -= Li[k] * x[k];
        x[i] = v / Li[i];
    }
    for (int i = nf - 1; i >= 0; --i) {
        double v = x[i];
        for (int k = i + 1; k < nf; ++k) v -= L[(long)k * nv + i] * x[k];
        x[i] = v / L[(long)i * nv + i];
    }
}

/* Move the variable at position q of F to its bound (AT_LOWER or AT_UPPER). */
static int fix_at(mpc_das *s, int nf, int q, int bound) {
    const int v = s->free_idx[q];
    s->x[v] = bound == AT_UPPER ? ub(s, v) : 0.0;
    s->where[v] = bound;
    memmove(s->free_idx + q, s->free_idx + q + 1, sizeof(int) * (size_t)(nf - q - 1));
    return nf - 1;
}

/* Ratio test of x_F + α·d_F (d in s->dir) for α in [0, alpha_max]: the first variable of F to
 * reach a bound (*pos, *bound), or *pos = -1. */
static double ratio_test(const mpc_das *s, int nf, double alpha_max, int *pos, int *bound) {
    double alpha = alpha_max;
    *pos = -1;
    for (int q = 0; q < nf; ++q) {
        const int v = s->free_idx[q];
        const double d = s->dir[q], xv = s->x[v];
        if (d < 0.0) {
            const double a = xv / -d;
            if (a < alpha) { alpha = a > 0.0 ? a : 0.0; *pos = q; *bound = AT_LOWER; }
        } else if (d > 0.0) {
            const double u = ub(s, v);
            if (u < HUGE_VAL) {
                const double a = (u - xv) / d;
                if (a < alpha) { alpha = a > 0.0 ? a : 0.0; *pos = q; *bound = AT_UPPER; }
            }
        }
    }
    return alpha;
}

/* Gradient of the dual in the rows, grad_i = w_i + Σ_v G_{i,row(v)} x_v over the nonzero x. */
static void row_gradient(mpc_das *s) {
    const int m = s->m;
    for (int i = 0; i < m; ++i) s->grad[i] = s->w[i];
    for (int v = 0; v < s->n_v; ++v) {
        const double xv = s->x[v];
        if (xv == 0.0) continue;
        const double *Gr = s->G + (long)s->vrow[v] * m;   /* symmetric: column = row */
        for (int i = 0; i < m; ++i) s->grad[i] += Gr[i] * xv;
    }
}

/*
 * Solve for parameter p. warm = 1 starts from the previous variables shifted one stage, warm = 2
 * from x_prev as it is (a point given by the caller, e.g. another solver's multipliers), warm = 0
 * cold; w_add is added
 * to w (a huge value switches a row off). Writes z (n), x_pred (n_xp) and info[0] =
 * iterations, info[1] = largest σ, info[2] = size of the final free set + upper-bound set.
 * Returns a DAS_* status.
 */
int mpc_das_solve(mpc_das *s, const double *p, const double *w_add, int warm,
                  double *z, double *x_pred, double *info) {
    const int n = s->n, m = s->m, n_p = s->n_p, nv = s->n_v;
    double *x = s->x, *w = s->w;
    int nf = 0, it = 0, status = DAS_MAX_ITER, pending = -1, pending_dir = 1;

    for (int i = 0; i < m; ++i) {
        const double *row = s->Wp + (long)i * n_p;
        double v = w_add[i];
        for (int k = 0; k < n_p; ++k) v += row[k] * p[k];
        w[i] = v;
    }
    /* unconstrained optimum feasible (the LQR rollout): x = 0 */
    int any_violated = 0;
    for (int i = 0; i < m; ++i) if (w[i] < -s->tol) { any_violated = 1; break; }
    for (int v = 0; v < nv; ++v) { x[v] = 0.0; s->where[v] = AT_LOWER; }
    if (warm && any_violated) {
        for (int i = 0; i < m; ++i) {
            const int src = warm == 2 ? i : s->shift[i];
            if (src < 0 || w_add[i] >= 1e29) continue;
            x[i] = s->x_prev[src];
            if (s->vbeta[i] >= 0) x[s->vbeta[i]] = s->x_prev[s->vbeta[src]];
        }
        for (int v = 0; v < nv; ++v) {
            if (x[v] <= 0.0) { x[v] = 0.0; continue; }
            if (x[v] >= ub(s, v)) { x[v] = ub(s, v); s->where[v] = AT_UPPER; continue; }
            s->where[v] = FREE;
            s->free_idx[nf++] = v;
        }
        for (int from = 0, bad; (bad = refactor_from(s, nf, from)) >= 0; from = bad) {
            nf = fix_at(s, nf, bad, AT_LOWER);   /* dependent: starts at its lower bound */
        }
    }
    if (!any_violated) { status = DAS_OK; goto done; }

    while (it < s->max_iter) {
        ++it;
        if (pending >= 0) {
            const int j = pending;
            s->free_idx[nf] = j;
            if (refactor_from(s, nf + 1, nf) < 0) {
                s->where[j] = FREE;
                ++nf;
                pending = -1;
            } else {
                /* j depends on F: along d = (−K⁻¹K_Fj, 1)·pending_dir the dual is linear and
                 * decreasing (F is optimal, so the slope is pending_dir·g_j < 0), until a
                 * variable of F or j itself reaches a bound */
                for (int q = 0; q < nf; ++q) s->dir[q] = -pending_dir * kmat(s, s->free_idx[q], j);
                chol_solve(s, nf, s->dir, s->dir);
                int pos, bound;
                double alpha = ratio_test(s, nf, HUGE_VAL, &pos, &bound);
                const double a_j = pending_dir > 0 ? ub(s, j) - x[j] : x[j];
                int j_done = 0;
                if (a_j < alpha) { alpha = a_j > 0.0 ? a_j : 0.0; j_done = 1; }
                if (!(alpha < HUGE_VAL)) { status = DAS_INFEASIBLE; goto done; }
                for (int q = 0; q < nf; ++q) x[s->free_idx[q]] += alpha * s->dir[q];
                if (j_done) {
                    s->where[j] = pending_dir > 0 ? AT_UPPER : AT_LOWER;
                    x[j] = pending_dir > 0 ? ub(s, j) : 0.0;
                    pending = -1;
                } else {
                    x[j] += pending_dir * alpha;
                    s->where[j] = FREE;           /* interior, not yet in the factor */
                    nf = fix_at(s, nf, pos, bound);
                    if (refactor_from(s, nf, pos) >= 0) { status = DAS_NOT_FINITE; goto done; }
                }
                continue;
            }
        }
        /* Newton point on F: K_FF y = −w_F − Σ_{v at upper} K_{F,v} ub_v (the upper-bound
         * set listed after F in free_idx, which has room for all n_v variables) */
        int nu = 0;
        for (int u = 0; u < nv; ++u) if (s->where[u] == AT_UPPER) s->free_idx[nf + nu++] = u;
        for (int q = 0; q < nf; ++q) {
            const int v = s->free_idx[q];
            double r = -w[s->vrow[v]];
            const double *Gr = s->G + (long)s->vrow[v] * m;
            for (int c = 0; c < nu; ++c) {
                const int u = s->free_idx[nf + c];
                r -= Gr[s->vrow[u]] * x[u];
            }
            s->y[q] = r;
        }
        chol_solve(s, nf, s->y, s->y);
        for (int q = 0; q < nf; ++q) s->dir[q] = s->y[q] - x[s->free_idx[q]];
        int pos, bound;
        double alpha = ratio_test(s, nf, 1.0, &pos, &bound);
        if (pos >= 0) {
            for (int q = 0; q < nf; ++q) x[s->free_idx[q]] += alpha * s->dir[q];
            nf = fix_at(s, nf, pos, bound);
            if (refactor_from(s, nf, pos) >= 0) { status = DAS_NOT_FINITE; goto done; }
            continue;
        }
        for (int q = 0; q < nf; ++q) x[s->free_idx[q]] = s->y[q];
        /* optimal on F: the bound most violated by the gradient */
        row_gradient(s);
        double worst = s->tol;
        int j_worst = -1, j_dir = 1;
        for (int v = 0; v < nv; ++v) {
            const int wv = s->where[v];
            if (wv == FREE) continue;
            double g = s->grad[s->vrow[v]];
            if (is_beta(s, v)) g += s->curv[s->vrow[v]] * x[v];
            if (wv == AT_LOWER && -g > worst) { worst = -g; j_worst = v; j_dir = 1; }
            else if (wv == AT_UPPER && g > worst) { worst = g; j_worst = v; j_dir = -1; }
        }
        if (j_worst < 0) { status = DAS_OK; break; }
        pending = j_worst;
        pending_dir = j_dir;
    }

done:
    {
        double smax = 0.0;
        for (int k = 0; k < n; ++k) {
            const double *row = s->Zp + (long)k * n_p;
            double v = 0.0;
            for (int c = 0; c < n_p; ++c) v += row[c] * p[c];
            z[k] = v;
        }
        int n_active = 0;
        for (int v = 0; v < nv; ++v) {
            const double xv = x[v];
            if (xv == 0.0) continue;
            ++n_active;
            const int i = s->vrow[v];
            const double *Yi = s->Yt + (long)i * n;
            for (int k = 0; k < n; ++k) z[k] -= xv * Yi[k];
            if (is_beta(s, v)) {
                const double sig = s->sgain[i] * xv;
                if (sig > smax) smax = sig;
            }
        }
        for (int r = 0; r < s->n_xp; ++r) {
            const double *row = s->Xp + (long)r * (n_p + n);
            double v = 0.0;
            for (int c = 0; c < n_p; ++c) v += row[c] * p[c];
            for (int k = 0; k < n; ++k) v += row[n_p + k] * z[k];
            x_pred[r] = v;
        }
        int finite = 1;
        for (int k = 0; k < n; ++k) if (!isfinite(z[k])) finite = 0;
        if (!finite) status = DAS_NOT_FINITE;
        if (status == DAS_OK) {
            memcpy(s->x_prev, x, sizeof(double) * (size_t)nv);
        } else {
            memset(s->x_prev, 0, sizeof(double) * (size_t)nv);
        }
        info[0] = (double)it;
        info[1] = smax;
        info[2] = (double)n_active;
    }
    return status;
}
