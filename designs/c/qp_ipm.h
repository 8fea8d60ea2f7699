/*
 * A small dense primal-dual interior-point solver (Mehrotra predictor-corrector) for
 *
 *   minimize 1/2 w'Hw + g'w   subject to   G w <= h
 *
 * with H symmetric positive definite (n <= QP_MAX_N) and G given in compressed rows
 * (m <= QP_MAX_M rows). Made for the condensed MPC QP of mpc.c: a few hundred rows, most of
 * them with one or two entries. No allocation; the caller owns the QpWork.
 *
 * Separable unknowns (the MPC's slacks): when H is diagonal on w[n_dense..n-1] and does not
 * couple them with w[0..n_dense-1], and every row of G has at most one of them, the Newton
 * systems are solved by eliminating them (a diagonal block) and factoring only the Schur
 * complement of size n_dense; the Cholesky factor L of H is then block diagonal too.
 */
#ifndef QP_IPM_H
#define QP_IPM_H

#include "model_variables.h"

#define QP_MAX_N (HORIZON * (1 + NSOFT))
#define QP_MAX_M (2 * HORIZON + (HAS_RATE ? 2 * HORIZON : 0) + 3 * HORIZON * NSOFT)
#define QP_MAX_NNZ (2 * HORIZON + (HAS_RATE ? 4 * HORIZON : 0) + 2 * NSOFT * (HORIZON * (HORIZON + 1) / 2 + HORIZON) \
                    + HORIZON * NSOFT + 1)
#define QP_MAX_ITERATIONS 60
#define QP_TOLERANCE 1e-10
/* complementarity gap mean(s lam) [bound units x multiplier units] below which the iterate is
 * polished: small enough for the rows with lam > s to be the active set */
#define QP_GAP_TOLERANCE 1e-11

typedef struct {
    int n, m, nnz;                 /* unknowns, rows of G (all of them), entries of G */
    int n_dense;                   /* unknowns n_dense..n-1 are separable (below); n_dense = n: none */
    int row_start[QP_MAX_M + 1];
    int col[QP_MAX_NNZ];
    double val[QP_MAX_NNZ];
    int iterations;                /* of the last solve */
    int polished;                  /* 1 when the last solution is the polished one */
    int polished_count;            /* then: its active rows are active[0 .. polished_count-1] */
    /* scratch */
    double K[QP_MAX_N * QP_MAX_N]; /* K = H + G' D G, then the factor of its Schur complement */
    double Kd[QP_MAX_N];           /* its diagonal on the separable unknowns */
    double s[QP_MAX_M], lam[QP_MAX_M], rp[QP_MAX_M], rc[QP_MAX_M], ds[QP_MAX_M], dl[QP_MAX_M];
    double ds_aff[QP_MAX_M], dl_aff[QP_MAX_M], Gw[QP_MAX_M], t[QP_MAX_M];
    double rd[QP_MAX_N], dw[QP_MAX_N];
    int active[QP_MAX_M];
    double Y[QP_MAX_N * QP_MAX_N], M[QP_MAX_N * QP_MAX_N], c[QP_MAX_N], mult[QP_MAX_N], w_polish[QP_MAX_N];
    int sep_index[QP_MAX_N];
    double sep_value[QP_MAX_N];
} QpWork;

/* In-place Cholesky A = L L' of an n x n row-major matrix (lower triangle used); 0 on success. */
int qp_cholesky(double *A, int n);
/* Solves L L' x = b in place (b becomes x). */
void qp_cholesky_solve(const double *L, int n, double *b);

/* Solves with the first m rows of G (m <= qp->m); w receives the solution. L is the Cholesky
 * factor of H (for the polish). The interior-point iterate is polished: the rows it finds
 * active are solved as equalities, and that exact solution is kept when it is feasible and
 * its multipliers are >= 0 (polished = 1). Returns 0 when converged to QP_TOLERANCE (or
 * polished), 1 otherwise (iteration limit or a failed factorization). */
int qp_solve(QpWork *qp, const double *H, const double *L, const double *g, const double *h, int m, double *w);

/* The same, first trying the active-set rounds from the rows start[0..n_start-1] (e.g. the
 * previous sample's active set, shifted by one stage; indices < 0 or >= m are skipped): when
 * they reach the exact optimum the interior-point method is not needed (iterations = 0,
 * polished = 1). The result is the same exact optimum either way, only faster. */
int qp_solve_warm(QpWork *qp, const double *H, const double *L, const double *g, const double *h, int m, double *w,
                  const int *start, int n_start);

#endif /* QP_IPM_H */
