/*
 * Condensing for the NMPC's SQP (designs/nmpc_sqp.py): from the rollout of the nonlinear
 * model to the data of the dual active-set kernel (designs/csrc/mpc_dual_as.c).
 *
 * Scaled variables: states x_k (n), moves u_k, k = 0..N−1; x_0 fixed. Stage Jacobians
 * AB[k][j][i] = ∂x_{k+1,i}/∂(x_k, u_k)_j, j < n the state, j = n the move.
 *
 * nmpc_sensitivities: Γ_k = ∂x_k/∂u (n×N, Γ_0 = 0, Γ_{k+1} = A_k Γ_k + B_k e_kᵀ), the cost
 * gradient g = Σ_k Γ_kᵀ ∇_x l_k + R2 (u − u_op), the soft rows' Jacobian (rows of Γ_k of the
 * soft states, k = 1..N) and the costates λ_N = ∇_x l_N + ν_N, λ_k = ∇_x l_k + ν_k + A_kᵀλ_{k+1}
 * (k = N−1..1) of the Lagrangian J + νᵀs, where ∇_x l_k = Q2 (x_k − x_ref) (S2 at k = N).
 *
 * nmpc_hessian: the exact Hessian H = Σ_k T_kᵀ M_k T_k + Γ_Nᵀ S2 Γ_N, T_k = [Γ_k; e_kᵀ], M_k the
 * stage Hessian of λ_{k+1}ᵀF plus the stage cost's curvature (given), convexified on the rows
 * the caller takes as active. nmpc_dual_data: its Cholesky factor and, for the rows
 * c_iᵀd ≤ h_i with c_i = sign_i · V[urow_i] (V the r distinct rows), the kernel's data.
 * Every buffer belongs to the caller; row-major throughout.
 */
#include <math.h>
#include <string.h>

void nmpc_sensitivities(int N, int n, int n_s, const int *soft, const double *X, const double *AB,
                        const double *u, const double *xref, const double *Q2, const double *S2,
                        double R2, double uop, const double *nu,
                        double *Gam, double *g, double *Js, double *costate) {
    const int nN = n * N;
    memset(Gam, 0, sizeof(double) * (size_t)(N + 1) * nN);
    for (int k = 0; k < N; ++k) {
        const double *ab = AB + (long)k * (n + 1) * n;       /* ab[j*n + i] */
        const double *Gk = Gam + (long)k * nN;
        double *Gn = Gam + (long)(k + 1) * nN;
        for (int i = 0; i < n; ++i) {
            double *row = Gn + (long)i * N;
            for (int j = 0; j < n; ++j) {
                const double a = ab[j * n + i];
                if (a == 0.0) continue;
                const double *src = Gk + (long)j * N;
                for (int c = 0; c < k; ++c) row[c] += a * src[c];   /* Γ_k has columns < k only */
            }
            row[k] = ab[n * n + i];
        }
    }
    /* ∇_x l_k into costate (k = 1..N), the gradient, then the soft multipliers */
    for (int k = 1; k <= N; ++k) {
        const double *W = k == N ? S2 : Q2;
        const double *xk = X + (long)k * n;
        double *lk = costate + (long)k * n;
        for (int i = 0; i < n; ++i) {
            double v = 0.0;
            for (int j = 0; j < n; ++j) v += W[i * n + j] * (xk[j] - xref[j]);
            lk[i] = v;
        }
    }
    for (int c = 0; c < N; ++c) g[c] = R2 * (u[c] - uop);
    for (int k = 1; k <= N; ++k) {
        const double *Gk = Gam + (long)k * nN;
        const double *lk = costate + (long)k * n;
        for (int i = 0; i < n; ++i) {
            const double l = lk[i];
            if (l == 0.0) continue;
            const double *row = Gk + (long)i * N;
            for (int c = 0; c < k; ++c) g[c] += l * row[c];
        }
    }
    for (int k = 1; k <= N; ++k) {
        const double *Gk = Gam + (long)k * nN;
        for (int r = 0; r < n_s; ++r) {
            memcpy(Js + ((long)(k - 1) * n_s + r) * N, Gk + (long)soft[r] * N, sizeof(double) * (size_t)N);
            costate[(long)k * n + soft[r]] += nu[(k - 1) * n_s + r];
        }
    }
    for (int k = N - 1; k >= 1; --k) {
        const double *ab = AB + (long)k * (n + 1) * n;
        const double *ln = costate + (long)(k + 1) * n;
        double *lk = costate + (long)k * n;
        for (int j = 0; j < n; ++j) {
            double v = 0.0;
            for (int i = 0; i < n; ++i) v += ab[j * n + i] * ln[i];
            lk[j] += v;
        }
    }
}

/* Cholesky (lower) of the N×N matrix A + delta·I, reading A and writing L. */
static int cholesky(int N, const double *A, double delta, double *L) {
    for (int i = 0; i < N; ++i) {
        for (int j = 0; j <= i; ++j) {
            double v = A[i * N + j] + (i == j ? delta : 0.0);
            for (int k = 0; k < j; ++k) v -= L[i * N + k] * L[j * N + k];
            if (i == j) {
                if (!(v > 0.0) || !isfinite(v)) return -1;
                L[i * N + i] = sqrt(v);
            } else {
                L[i * N + j] = v / L[j * N + j];
            }
        }
    }
    return 0;
}

/* H⁻¹ from its factor: solve L Lᵀ X = I column by column (X symmetric). */
static void inverse(int N, const double *L, double *Hinv, double *tmp) {
    for (int c = 0; c < N; ++c) {
        for (int i = 0; i < N; ++i) {
            double v = i == c ? 1.0 : 0.0;
            for (int k = 0; k < i; ++k) v -= L[i * N + k] * tmp[k];
            tmp[i] = v / L[i * N + i];
        }
        for (int i = N - 1; i >= 0; --i) {
            double v = tmp[i];
            for (int k = i + 1; k < N; ++k) v -= L[k * N + i] * tmp[k];
            tmp[i] = v / L[i * N + i];
        }
        for (int i = 0; i < N; ++i) Hinv[i * N + c] = tmp[i];
    }
}

/*
 * nmpc_hessian: H = Σ_k T_kᵀ M_k T_k + Γ_Nᵀ S2 Γ_N + μ Σ_a act_w[a] V_aᵀV_a (row-major N×N,
 * full), μ = max(1, max_i |H_ii|) of the first two terms, which is returned.
 * act_w[a]: how many rows of V_a the caller takes as active. With the linear term
 * −μ Σ_a act_h[a] V_a (nmpc_dual_data), these are the terms of ½μ Σ_i (c_iᵀd − h_i)² over the
 * active rows: zero there, so the QP's solution is the same when its active set is, while H
 * becomes definite wherever it is on their null space. Work: P ((n+1)×N).
 */
double nmpc_hessian(int N, int n, const double *Gam, const double *M, const double *S2,
                    int r, const double *V, const double *act_w, double weight, double *H, double *P) {
    const int nN = n * N, n1 = n + 1;
    memset(H, 0, sizeof(double) * (size_t)N * N);
    for (int k = 0; k < N; ++k) {
        const double *Gk = Gam + (long)k * nN;    /* columns < k */
        const double *Mk = M + (long)k * n1 * n1;
        const int cols = k + 1;                  /* T_k has columns 0..k */
        for (int a = 0; a < n1; ++a) {
            double *Pa = P + (long)a * N;
            for (int c = 0; c < cols; ++c) {
                double v = c == k ? Mk[a * n1 + n] : 0.0;
                if (c < k) for (int b = 0; b < n; ++b) v += Mk[a * n1 + b] * Gk[(long)b * N + c];
                Pa[c] = v;
            }
        }
        for (int i = 0; i < cols; ++i) {
            for (int j = 0; j <= i; ++j) {
                double v = i == k ? P[(long)n * N + j] : 0.0;   /* row n of T_k is e_k */
                if (i < k) for (int a = 0; a < n; ++a) v += Gk[(long)a * N + i] * P[(long)a * N + j];
                H[i * N + j] += v;
            }
        }
    }
    {   /* terminal: Γ_Nᵀ S2 Γ_N */
        const double *GN = Gam + (long)N * nN;
        for (int a = 0; a < n; ++a) {
            double *Pa = P + (long)a * N;
            for (int c = 0; c < N; ++c) {
                double v = 0.0;
                for (int b = 0; b < n; ++b) v += S2[a * n + b] * GN[(long)b * N + c];
                Pa[c] = v;
            }
        }
        for (int i = 0; i < N; ++i)
            for (int j = 0; j <= i; ++j) {
                double v = 0.0;
                for (int a = 0; a < n; ++a) v += GN[(long)a * N + i] * P[(long)a * N + j];
                H[i * N + j] += v;
            }
    }
    double mu = 1.0;
    for (int i = 0; i < N; ++i) {
        for (int j = 0; j < i; ++j) H[j * N + i] = H[i * N + j];
        if (fabs(H[i * N + i]) > mu) mu = fabs(H[i * N + i]);
    }
    for (int a = 0; a < r; ++a) {
        const double wa = act_w[a] * mu * weight;
        if (wa == 0.0) continue;
        const double *va = V + (long)a * N;
        for (int i = 0; i < N; ++i) {
            if (va[i] == 0.0) continue;
            const double vi = wa * va[i];
            for (int j = 0; j < N; ++j) H[i * N + j] += vi * va[j];
        }
    }
    return mu;
}

/*
 * nmpc_dual_data: from H (N×N, as nmpc_hessian left it), its Cholesky factor — returns −1 if
 * H is not positive definite (the caller modifies it) — then, for the rows c_iᵀd ≤ h_i with
 * c_i = sign_i · V[urow_i] and the QP's linear term gq = g − mu Σ_a act_h[a] V_a, the kernel's
 * G = C H⁻¹ Cᵀ, w = h + C H⁻¹ gq, z_free = −H⁻¹ gq and Yt = (H⁻¹ Cᵀ)ᵀ.
 * Work: L, Hinv (N×N), Z (r×N), Gu (r×r), tmp (2N + r).
 */
int nmpc_dual_data(int N, const double *H, double mu, int r, const double *V, const double *act_h,
                   int m, const int *urow, const double *sign, const double *h, const double *g,
                   double *G, double *Wp, double *Zp, double *Yt,
                   double *L, double *Hinv, double *Z, double *Gu, double *tmp) {
    if (cholesky(N, H, 0.0, L) != 0) return -1;
    inverse(N, L, Hinv, tmp);
    /* Z = V H⁻¹ (r×N), Gu = Z Vᵀ (r×r, symmetric) */
    for (int a = 0; a < r; ++a) {
        const double *va = V + (long)a * N;
        double *za = Z + (long)a * N;
        for (int c = 0; c < N; ++c) za[c] = 0.0;
        for (int k = 0; k < N; ++k) {
            const double v = va[k];
            if (v == 0.0) continue;
            const double *hk = Hinv + (long)k * N;
            for (int c = 0; c < N; ++c) za[c] += v * hk[c];
        }
    }
    for (int a = 0; a < r; ++a) {
        const double *za = Z + (long)a * N;
        for (int b = 0; b <= a; ++b) {
            const double *vb = V + (long)b * N;
            double v = 0.0;
            for (int c = 0; c < N; ++c) v += za[c] * vb[c];
            Gu[a * r + b] = v;
            Gu[b * r + a] = v;
        }
    }
    double *hg = tmp, *Vhg = tmp + N, *gq = tmp + N + r;
    for (int c = 0; c < N; ++c) gq[c] = g[c];
    for (int a = 0; a < r; ++a) {
        if (act_h[a] == 0.0) continue;
        const double wa = act_h[a] * mu;
        const double *va = V + (long)a * N;
        for (int c = 0; c < N; ++c) gq[c] -= wa * va[c];
    }
    for (int i = 0; i < N; ++i) {
        double v = 0.0;
        for (int c = 0; c < N; ++c) v += Hinv[i * N + c] * gq[c];
        hg[i] = v;
        Zp[i] = -v;
    }
    for (int a = 0; a < r; ++a) {
        double v = 0.0;
        for (int c = 0; c < N; ++c) v += V[(long)a * N + c] * hg[c];
        Vhg[a] = v;
    }
    for (int i = 0; i < m; ++i) {
        const int ui = urow[i];
        const double si = sign[i];
        const double *Gr = Gu + (long)ui * r;
        double *Gi = G + (long)i * m;
        for (int j = 0; j < m; ++j) Gi[j] = si * sign[j] * Gr[urow[j]];
        Wp[i] = h[i] + si * Vhg[ui];
        const double *za = Z + (long)ui * N;
        double *yi = Yt + (long)i * N;
        for (int c = 0; c < N; ++c) yi[c] = si * za[c];
    }
    return 0;
}
