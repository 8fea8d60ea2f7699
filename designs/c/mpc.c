/*
 * Linear MPC, the C twin of designs.mpc (the problem) and designs.mpc_osqp.OsqpMPC (the
 * controller), with its QP solved here by a dense primal-dual interior-point method on the
 * condensed problem (qp_ipm.c). In deviation variables from (x_op, u_op), at every sample:
 *
 *   minimize   sum_{k<N} (x_k - r)' Q (x_k - r) + R u_k^2 + (x_N - r)' S (x_N - r)
 *              + sum_{k=1..N} sum_j rho1 sigma_kj + rho2 sigma_kj^2
 *   subject to x_0 = x(t), x_{k+1} = A x_k + B u_k                  (eliminated: condensed)
 *              F_min <= u_op + u_k <= F_max                          (hard)
 *              |u_k - u_{k-1}| <= dF_max, u_{-1} = the last command  (hard, HAS_RATE)
 *              |x_kj| <= b_j (1 + sigma_kj), sigma >= 0  (soft, NSOFT states, about x_op)
 *
 * with r = (ref - x_op,position) e_position held over the horizon. The decision vector is
 * w = [u_0 .. u_{N-1} | sigma_1 .. sigma_N]. The condensed Hessian and the maps from x(t) and
 * ref to the linear cost and the bounds are built once, when initialization ends, from the
 * design's numbers (parameters A, B, Q, R, S, bounds, weights). Every sample first tries the
 * unconstrained optimum (the LQR rollout, sigma = 0): when it violates no bound it is the
 * exact solution; otherwise the active set of the last exact solution, shifted by one stage,
 * starts a few active-set rounds on the exact equality-constrained problem (the warm start),
 * and when they do not reach the optimum the interior-point method solves the QP. The optimum
 * is unique (H > 0), so the warm start, kept in the scratch work and not in the FMU state,
 * changes only how fast a sample is solved, never its result. If that does not
 * converge, the command falls back to the LQR law sat(u_op - K (x - x_ref)) and
 * solver_status says so (0 solved and polished, 1 unconstrained optimum, 2 fallback, 3 solved
 * by the interior-point method to its tolerance, not polished).
 */
#include <math.h>
#include <string.h>

#include "controller.h"
#include "qp_ipm.h"

#define N HORIZON
#define NS NSOFT
#define NW (N * (1 + NS))
#define N_RATE_ROWS (HAS_RATE ? 2 * N : 0)
#define NC (2 * N + N_RATE_ROWS + 3 * N * NS)
#define NNZ_MAX (2 * N + 2 * N_RATE_ROWS + 2 * NS * (N * (N + 1) / 2 + N) + N * NS + 1)

#if NS > 0
static const int SOFT_INDEX_OF[NS > 0 ? NS : 1] = {
    SOFT_INDEX_0
#if NS > 1
    , SOFT_INDEX_1
#endif
};
#endif

typedef struct {
    double H[NW * NW];        /* condensed Hessian of 1/2 w'Hw + g'w */
    double L_uu[N * N];       /* Cholesky factor of its input block (the unconstrained solve) */
    double L[NW * NW];        /* Cholesky factor of H (the polish of the interior-point solution) */
    double Fx[N * NX];        /* g_u = Fx x(t) + Fr r */
    double Fr[N];
    double h0[NC];            /* G w <= h0 + Hx x(t) (+ the last command in the first rate rows) */
    double Hx[NC * NX];
    QpWork qp;                /* G in compressed rows, the interior-point scratch */
    int row_rate0;            /* first of the two rate rows of u_0 (the last rows), -1 = none */
    double g[NW];
    double h[NC];
    double w[NW];
    int shift[NC];            /* row -> the same row one stage earlier (-1: none): the warm start */
    int warm[NC];             /* the last solution's active rows, shifted */
    int n_warm;
    double Pm[N][NX];         /* A^m B, m = 0..N-1 (initialization only) */
    double Ak[N + 1][NX][NX]; /* A^k, k = 0..N (initialization only) */
} MpcWork;

typedef char mpc_work_fits_in_the_model_work[(sizeof(MpcWork) <= MODEL_WORK_ALLOC * sizeof(double)) ? 1 : -1];

#define MATRIX(base, i, j) p[(base) + (i) * NX + (j)]

/* A^m B for m = 0..N-1 (columns of the condensed prediction) and A^k for k = 0..N. */
static void powers(const double p[], double Pm[N][NX], double Ak[N + 1][NX][NX])
{
    int k, i, j, l;
    for (i = 0; i < NX; i++)
        for (j = 0; j < NX; j++) Ak[0][i][j] = i == j ? 1.0 : 0.0;
    for (k = 1; k <= N; k++)
        for (i = 0; i < NX; i++)
            for (j = 0; j < NX; j++) {
                double sum = 0.0;
                for (l = 0; l < NX; l++) sum += MATRIX(P_A, i, l) * Ak[k - 1][l][j];
                Ak[k][i][j] = sum;
            }
    for (i = 0; i < NX; i++) Pm[0][i] = p[P_B + i];
    for (k = 1; k < N; k++)
        for (i = 0; i < NX; i++) {
            double sum = 0.0;
            for (l = 0; l < NX; l++) sum += MATRIX(P_A, i, l) * Pm[k - 1][l];
            Pm[k][i] = sum;
        }
}

static double weight(const double p[], int k, int i, int j)
{
    return k == N ? MATRIX(P_S, i, j) : MATRIX(P_Q, i, j);
}

/* a' W_k b */
static double quad(const double p[], int k, const double a[NX], const double b[NX])
{
    double sum = 0.0;
    int i, j;
    for (i = 0; i < NX; i++)
        for (j = 0; j < NX; j++) sum += a[i] * weight(p, k, i, j) * b[j];
    return sum;
}

static void add_entry(QpWork *qp, int col, double val)
{
    qp->col[qp->nnz] = col;
    qp->val[qp->nnz] = val;
    qp->nnz++;
}

int model_initialize(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                     double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    MpcWork *mw = (MpcWork *)work;
    QpWork *qp = &mw->qp;
    double (*Pm)[NX] = mw->Pm;
    double (*Ak)[NX][NX] = mw->Ak;
    int i, l, k, j, r;
    (void)u;

    if (!(p[P_F_min] < p[P_F_max]) || !(p[P_F_min] <= p[P_u_op] && p[P_u_op] <= p[P_F_max])) {
        return 1;
    }
    powers(p, Pm, Ak);
    memset(mw->H, 0, sizeof mw->H);
    /* ---- cost: inputs */
    for (i = 0; i < N; i++) {
        for (l = 0; l <= i; l++) {
            double sum = i == l ? 2.0 * p[P_R] : 0.0;
            for (k = i + 1; k <= N; k++) sum += 2.0 * quad(p, k, Pm[k - 1 - i], Pm[k - 1 - l]);
            mw->H[i * NW + l] = mw->H[l * NW + i] = sum;
        }
        for (j = 0; j < NX; j++) {
            double sum = 0.0;
            for (k = i + 1; k <= N; k++) {
                double column[NX];
                int m;
                for (m = 0; m < NX; m++) column[m] = Ak[k][m][j];
                sum += 2.0 * quad(p, k, Pm[k - 1 - i], column);
            }
            mw->Fx[i * NX + j] = sum;
        }
        {
            double e[NX] = {0};
            double sum = 0.0;
            e[REF_STATE] = 1.0;
            for (k = i + 1; k <= N; k++) sum -= 2.0 * quad(p, k, Pm[k - 1 - i], e);
            mw->Fr[i] = sum;
        }
    }
    /* ---- cost: slacks */
    for (i = N; i < NW; i++) mw->H[i * NW + i] = 2.0 * p[P_slack_l2];
    for (i = 0; i < N; i++)
        for (l = 0; l < N; l++) mw->L_uu[i * N + l] = mw->H[i * NW + l];
    if (qp_cholesky(mw->L_uu, N) != 0) {
        return 2;
    }
    memcpy(mw->L, mw->H, sizeof mw->L);
    if (qp_cholesky(mw->L, NW) != 0) {
        return 2;
    }

    /* ---- constraints, row by row */
    qp->n = NW;
    qp->n_dense = N;  /* the slacks are separable: diagonal in H, one per row of G */
    qp->nnz = 0;
    memset(mw->Hx, 0, sizeof mw->Hx);
    r = 0;
    for (i = 0; i < N; i++) {   /* u_op + u_i <= F_max, -(u_op + u_i) <= -F_min */
        qp->row_start[r] = qp->nnz; add_entry(qp, i, 1.0); mw->h0[r++] = p[P_F_max] - p[P_u_op];
        qp->row_start[r] = qp->nnz; add_entry(qp, i, -1.0); mw->h0[r++] = p[P_u_op] - p[P_F_min];
    }
#if HAS_RATE
    for (i = 1; i < N; i++) {   /* |u_i - u_{i-1}| <= dF_max */
        qp->row_start[r] = qp->nnz; add_entry(qp, i - 1, -1.0); add_entry(qp, i, 1.0); mw->h0[r++] = p[P_dF_max];
        qp->row_start[r] = qp->nnz; add_entry(qp, i - 1, 1.0); add_entry(qp, i, -1.0); mw->h0[r++] = p[P_dF_max];
    }
#endif
#if NS > 0
    for (k = 1; k <= N; k++) {
        for (j = 0; j < NS; j++) {
            const int state = SOFT_INDEX_OF[j];
            const double b = p[P_soft_bound + j];
            const int slack = N + (k - 1) * NS + j;
            int sign_row;
            for (sign_row = 1; sign_row >= -1; sign_row -= 2) {
                /* sign x_k - b sigma <= b, x_k = A^k x(t) + sum_i A^(k-1-i) B u_i (deviations) */
                qp->row_start[r] = qp->nnz;
                for (i = 0; i < k; i++) add_entry(qp, i, sign_row * Pm[k - 1 - i][state]);
                add_entry(qp, slack, -b);
                mw->h0[r] = b;
                for (l = 0; l < NX; l++) mw->Hx[r * NX + l] = -sign_row * Ak[k][state][l];
                r++;
            }
            qp->row_start[r] = qp->nnz; add_entry(qp, slack, -1.0); mw->h0[r++] = 0.0;  /* sigma >= 0 */
        }
    }
#endif
#if HAS_RATE
    mw->row_rate0 = r;          /* |u_0 - u_prev| <= dF_max, enabled once a command was given */
    qp->row_start[r] = qp->nnz; add_entry(qp, 0, 1.0); mw->h0[r++] = p[P_dF_max];
    qp->row_start[r] = qp->nnz; add_entry(qp, 0, -1.0); mw->h0[r++] = p[P_dF_max];
#else
    mw->row_rate0 = -1;
#endif
    qp->row_start[r] = qp->nnz;
    qp->m = r;
    /* warm start: a constraint of stage i now is the one of stage i - 1 at the next sample */
    for (i = 0; i < r; i++) mw->shift[i] = -1;
    for (i = 2; i < 2 * N; i++) mw->shift[i] = i - 2;                 /* force bounds */
#if HAS_RATE
    for (i = 2; i < 2 * (N - 1); i++) mw->shift[2 * N + i] = 2 * N + i - 2;  /* rate bounds */
    mw->shift[mw->row_rate0] = mw->row_rate0;
    mw->shift[mw->row_rate0 + 1] = mw->row_rate0 + 1;
#endif
#if NS > 0
    {
        const int soft_base = 2 * N + (HAS_RATE ? 2 * (N - 1) : 0);  /* the rate rows of u_0 come last */
        for (i = 3 * NS; i < 3 * N * NS; i++) mw->shift[soft_base + i] = soft_base + i - 3 * NS;
    }
#endif
    mw->n_warm = 0;
    z[Z_u_prev] = p[P_u_op];
    z[Z_has_prev] = 0.0;
    z[Z_solver_status] = 0.0;
    z[Z_iterations] = 0.0;
    return r == NC && qp->nnz <= NNZ_MAX ? 0 : 3;
}

static double lqr_fallback(const double u[], const double p[])
{
    double feedback = 0.0;
    int j;
    for (j = 0; j < NX; j++) {
        const double x_ref = j == REF_STATE ? u[U_ref] : p[P_x_op + j];
        feedback += p[P_K + j] * (u[j] - x_ref);
    }
    return p[P_u_op] - feedback;
}

int model_output(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                 const double z[N_DISCRETE_ALLOC], double y[N_OUTPUTS_ALLOC], double work[MODEL_WORK_ALLOC])
{
    MpcWork *mw = (MpcWork *)work;
    QpWork *qp = &mw->qp;
    const double r_dev = u[U_ref] - p[P_x_op + REF_STATE];
    double x0[NX], command;
    int i, j, m = qp->m, status, feasible = 1;

    for (j = 0; j < NX; j++) x0[j] = u[j] - p[P_x_op + j];
    for (i = 0; i < N; i++) {
        double sum = mw->Fr[i] * r_dev;
        for (j = 0; j < NX; j++) sum += mw->Fx[i * NX + j] * x0[j];
        mw->g[i] = sum;
    }
    for (i = N; i < NW; i++) mw->g[i] = p[P_slack_l1];
    for (i = 0; i < qp->m; i++) {
        double sum = mw->h0[i];
        for (j = 0; j < NX; j++) sum += mw->Hx[i * NX + j] * x0[j];
        mw->h[i] = sum;
    }
    if (mw->row_rate0 >= 0) {
        if (z[Z_has_prev] != 0.0) {
            const double last = z[Z_u_prev] - p[P_u_op];
            mw->h[mw->row_rate0] += last;
            mw->h[mw->row_rate0 + 1] -= last;
        } else {
            m = mw->row_rate0;  /* no command yet: the rows of u_0's rate are left out */
        }
    }
    /* the unconstrained optimum (sigma = 0): the exact solution when it violates no bound */
    for (i = 0; i < N; i++) mw->w[i] = -mw->g[i];
    qp_cholesky_solve(mw->L_uu, N, mw->w);
    for (i = N; i < NW; i++) mw->w[i] = 0.0;
    for (i = 0; i < m && feasible; i++) {
        double row = 0.0;
        int e;
        for (e = qp->row_start[i]; e < qp->row_start[i + 1]; e++) row += qp->val[e] * mw->w[qp->col[e]];
        feasible = row <= mw->h[i];
    }
    if (feasible) {
        status = 1;
        qp->iterations = 0;
        mw->n_warm = 0;
    } else {
        status = qp_solve_warm(qp, mw->H, mw->L, mw->g, mw->h, m, mw->w, mw->warm, mw->n_warm) == 0
                     ? (qp->polished ? 0 : 3) : 2;
    }
    if (status == 0) {  /* the exact optimum's active set, one stage on, starts the next solve */
        int a, k2 = 0;
        for (a = 0; a < qp->polished_count; a++) {
            const int s2 = mw->shift[qp->active[a]];
            if (s2 >= 0) mw->warm[k2++] = s2;
        }
        mw->n_warm = k2;
    }
    command = status == 2 ? lqr_fallback(u, p) : p[P_u_op] + mw->w[0];
    y[Y_COMMAND] = clip(command, p[P_F_min], p[P_F_max]);
    mw->w[0] = status;  /* w is scratch now: hands the status to model_update */
    return 0;
}

void model_update(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                  const double y[N_OUTPUTS_ALLOC], double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    MpcWork *mw = (MpcWork *)work;
    (void)u; (void)p;
    z[Z_u_prev] = y[Y_COMMAND];
    z[Z_has_prev] = 1.0;
    z[Z_solver_status] = mw->w[0];
    z[Z_iterations] = mw->qp.iterations;
}
