/*
 * Linear MPC, the C twin of designs.mpc (the problem) and designs.mpc_active_set.ActiveSetMPC
 * (the controller), with its QP solved by the same dual active-set kernel as the Python
 * controller: designs/csrc/mpc_dual_as.c, included here as it is (the FMU carries that file
 * among its sources).
 *
 * In scaled deviation variables x~ = (x - x_op) / x_scale, u~ = (u - u_op) / u_scale, at every
 * sample:
 *
 *   minimize   sum_{k<N} (x~_k - r~)' Q~ (x~_k - r~) + R~ u~_k^2 + (x~_N - r~)' S~ (x~_N - r~)
 *              + sum_{k=1..N} sum_j rho1 sigma_kj + rho2 sigma_kj^2
 *   subject to x~_0 = x~(t), x~_{k+1} = A~ x~_k + B~ u~_k              (eliminated: condensed)
 *              u_min <= u_op + u_k <= u_max                             (hard)
 *              |u_k - u_{k-1}| <= du_max, u_{-1} = the last command     (hard, HAS_RATE)
 *              lo_j - w_j sigma_kj <= c_j x_k + d_j u_{k-1} <= hi_j + w_j sigma_kj, sigma >= 0
 *                                              (NBOUND bounded signals, k = 1..N; w_j = 0 if hard)
 *
 * with r the setpoint's deviation held over the horizon. When initialization ends, the
 * condensed QP (designs.mpc_active_set.condense: the same rows in the same order, the same
 * stage shift of the warm start) and its dual (dual_data: G = C H^-1 C', the maps of the
 * parameter p = (x~(t), r, u~_last, 1)) are computed here from the design's numbers, the FMU
 * parameters A, B, Q, R, S, bounds, slack weights and scaling. The parameters are therefore
 * the one source of truth of the FMU, as the MPCDesign is of the Python controller; both
 * sides derive the kernel's arrays from them by the same formulas.
 *
 * A sample is one kernel call, warm started as the Python controller is: from the last
 * sample's dual variables shifted by one stage after a solved sample, cold after a failed one
 * and at the first sample. The warm start lives in the scratch work (not in the FMU state) and
 * advances once per sample; the optimum is unique (H > 0), so it changes how fast a sample is
 * solved, not its result. If the kernel reports no solution (iteration limit, not finite) the
 * command falls back to the LQR law sat(u_op - K (x - x_ref)) (the Python controller first
 * retries with Clarabel). solver_status: 0 QP solved with active rows, 1 the unconstrained
 * optimum violated no row, 2 LQR fallback.
 */
#include <math.h>
#include <string.h>

#include "controller.h"
#include "mpc_dual_as.c"

#define N HORIZON
#define NS NBOUND                            /* bounded signals (states and outputs) */
#define NSS NBOUND_SOFT                      /* of which soft (a beta per row) */
#define NP (NX + 3)                          /* p = (x~(t), r, u~_last, 1) */
#define I_R NX
#define I_UL (NX + 1)
#define I_ONE (NX + 2)
#define N_RATE_ROWS (HAS_RATE ? 2 * N : 0)
#define N_SOFT_ROWS (2 * N * NS)
#define M (2 * N + N_RATE_ROWS + N_SOFT_ROWS)  /* rows of the condensed QP */
#define NV (M + 2 * N * NSS)                  /* dual variables: one per row, one beta per soft row */
#define QP_INFTY 1e30                          /* a side without limit: a row that never binds */
#define ROW_OFF 1e30                           /* added to a row's w: the row can never be violated */


typedef struct {
    mpc_das das;
    /* the kernel's design data (designs.mpc_active_set.DualData) */
    double G[M * M], Wp[M * NP], Zp[N * NP], Yt[M * N], brk[M], curv[M], sgain[M];
    int shift[M], vrow[NV], vbeta[M];
    /* the kernel's state and work space */
    double x[NV], x_prev[NV], w[M], y[NV], dir[NV], L[NV * NV], grad[M];
    int free_idx[NV], where[NV];
    /* per sample */
    double p[NP], z[N], w_on[M], w_first[M], info[3];
    int warm, status;
    /* initialization only: the condensed QP (designs.mpc_active_set.CondensedQP) */
    double H[N * N], Fp[N * NP], C[M * N], Hp[M * NP], e[M];
    double Phi[(N + 1) * NX * NX], Gam[(N + 1) * NX * N], At[NX * NX], Bt[NX];
    double HiF[N * NP], Y[N * M];
} MpcWork;

typedef char mpc_work_fits_in_the_model_work[(sizeof(MpcWork) <= MODEL_WORK_ALLOC * sizeof(double)) ? 1 : -1];

#define PAR(base, i, j) p[(base) + (i) * NX + (j)]

/* The kernel's pointers into the work (set at every call: the work is where the instance is). */
static void bind(MpcWork *mw)
{
    mpc_das *s = &mw->das;
    s->G = mw->G; s->Wp = mw->Wp; s->Zp = mw->Zp; s->Yt = mw->Yt; s->Xp = NULL;
    s->brk = mw->brk; s->curv = mw->curv; s->sgain = mw->sgain; s->shift = mw->shift;
    s->vrow = mw->vrow; s->vbeta = mw->vbeta;
    s->x = mw->x; s->x_prev = mw->x_prev; s->w = mw->w; s->y = mw->y; s->dir = mw->dir; s->L = mw->L;
    s->grad = mw->grad; s->free_idx = mw->free_idx; s->where = mw->where;
}

/* In-place Cholesky A = L L' of an n x n row-major matrix (lower triangle); 0 on success. */
static int cholesky(double *A, int n)
{
    int i, j, k;
    for (j = 0; j < n; j++) {
        double d = A[j * n + j];
        for (k = 0; k < j; k++) d -= A[j * n + k] * A[j * n + k];
        if (!(d > 0.0)) return 1;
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

/* X = (L L')^-1 B for the n x n factor L and the n x ncol matrix B (row-major, in place in X). */
static void cholesky_solve(const double *L, int n, double *X, int ncol)
{
    int i, k, c;
    for (c = 0; c < ncol; c++) {
        for (i = 0; i < n; i++) {
            double v = X[i * ncol + c];
            for (k = 0; k < i; k++) v -= L[i * n + k] * X[k * ncol + c];
            X[i * ncol + c] = v / L[i * n + i];
        }
        for (i = n - 1; i >= 0; i--) {
            double v = X[i * ncol + c];
            for (k = i + 1; k < n; k++) v -= L[k * n + i] * X[k * ncol + c];
            X[i * ncol + c] = v / L[i * n + i];
        }
    }
}

/* One block of rows (designs.mpc_active_set.condense): the shift of its k-th row. */
static void block_shift(int *shift, int start, int count, int per_stage)
{
    int i;
    for (i = 0; i < count; i++) shift[start + i] = i < count - per_stage ? start + i + per_stage : -1;
}

/* condense(design): H, Fp, C, Hp, e and the shift, in the scaled variables. */
static void condense(MpcWork *mw, const double p[])
{
    const double Du = p[P_u_scale];
    const double *Dx = p + P_x_scale;
    double *Phi = mw->Phi, *Gam = mw->Gam;
    int i, j, k, l, c, r;

    for (i = 0; i < NX; i++) {
        for (j = 0; j < NX; j++) mw->At[i * NX + j] = PAR(P_A, i, j) * Dx[j] / Dx[i];
        mw->Bt[i] = p[P_B + i] * Du / Dx[i];
    }
    /* x~_k = Phi_k x~0 + Gam_k u~, k = 0..N */
    memset(Phi, 0, sizeof mw->Phi);
    memset(Gam, 0, sizeof mw->Gam);
    for (i = 0; i < NX; i++) Phi[i * NX + i] = 1.0;
    for (k = 0; k < N; k++) {
        const double *P0 = Phi + k * NX * NX, *G0 = Gam + k * NX * N;
        double *P1 = Phi + (k + 1) * NX * NX, *G1 = Gam + (k + 1) * NX * N;
        for (i = 0; i < NX; i++) {
            for (j = 0; j < NX; j++) {
                double v = 0.0;
                for (l = 0; l < NX; l++) v += mw->At[i * NX + l] * P0[l * NX + j];
                P1[i * NX + j] = v;
            }
            for (c = 0; c < N; c++) {
                double v = 0.0;
                for (l = 0; l < NX; l++) v += mw->At[i * NX + l] * G0[l * N + c];
                G1[i * N + c] = v;
            }
            G1[i * N + k] = mw->Bt[i];
        }
    }
    /* cost: H = 2 R~ I + sum_k 2 Gam_k' W~_k Gam_k, Fp = sum_k 2 Gam_k' W~_k [Phi_k, -e_pos / Dx_pos] */
    memset(mw->H, 0, sizeof mw->H);
    memset(mw->Fp, 0, sizeof mw->Fp);
    for (i = 0; i < N; i++) mw->H[i * N + i] = 2.0 * p[P_R] * Du * Du;
    for (k = 1; k <= N; k++) {
        const double *Gk = Gam + k * NX * N, *Pk = Phi + k * NX * NX;
        const int W = k == N ? P_S : P_Q;
        double GW[N * NX];  /* Gam_k' W~_k, N x NX */
        for (c = 0; c < N; c++)
            for (j = 0; j < NX; j++) {
                double v = 0.0;
                for (l = 0; l < NX; l++) v += Gk[l * N + c] * PAR(W, l, j) * Dx[l] * Dx[j];
                GW[c * NX + j] = v;
            }
        for (c = 0; c < N; c++) {
            for (l = 0; l < N; l++) {
                double v = 0.0;
                for (j = 0; j < NX; j++) v += GW[c * NX + j] * Gk[j * N + l];
                mw->H[c * N + l] += 2.0 * v;
            }
            for (l = 0; l < NX; l++) {
                double v = 0.0;
                for (j = 0; j < NX; j++) v += GW[c * NX + j] * Pk[j * NX + l];
                mw->Fp[c * NP + l] += 2.0 * v;
            }
            mw->Fp[c * NP + I_R] -= 2.0 * GW[c * NX + REF_STATE] / Dx[REF_STATE];
        }
    }
    for (i = 0; i < N; i++)
        for (l = 0; l < i; l++) mw->H[i * N + l] = mw->H[l * N + i] = 0.5 * (mw->H[i * N + l] + mw->H[l * N + i]);

    /* rows: input_upper, input_lower, rate_upper, rate_lower, soft_upper, soft_lower */
    memset(mw->C, 0, sizeof mw->C);
    memset(mw->Hp, 0, sizeof mw->Hp);
    memset(mw->e, 0, sizeof mw->e);
    r = 0;
    for (i = 0; i < N; i++) {
        mw->C[(r + i) * N + i] = 1.0;
        mw->Hp[(r + i) * NP + I_ONE] = (p[P_u_max] - p[P_u_op]) / Du;
    }
    block_shift(mw->shift, r, N, 1);
    r += N;
    for (i = 0; i < N; i++) {
        mw->C[(r + i) * N + i] = -1.0;
        mw->Hp[(r + i) * NP + I_ONE] = -(p[P_u_min] - p[P_u_op]) / Du;
    }
    block_shift(mw->shift, r, N, 1);
    r += N;
#if HAS_RATE
    {
        int sign;
        for (sign = 1; sign >= -1; sign -= 2) {
            for (i = 0; i < N; i++) {
                mw->C[(r + i) * N + i] = sign;
                if (i > 0) mw->C[(r + i) * N + i - 1] = -sign;
                mw->Hp[(r + i) * NP + I_ONE] = p[P_du_max] / Du;
            }
            mw->Hp[r * NP + I_UL] = sign;
            block_shift(mw->shift, r, N, 1);
            r += N;
        }
    }
#endif
#if NS > 0
    {
        /* bounded signals in the QP's scaling (designs.mpc.constraint_rows): s~ = Cs x~ + Ds u~,
           Cs_j = c_j Dx / g_j, Ds_j = d_j Du / g_j, limits / g_j, slack width w_j / g_j (0: hard) */
        double Cs[NS * NX], Ds[NS], lo[NS], hi[NS], wt[NS];
        int sign;
        for (j = 0; j < NS; j++) {
            const double g = p[P_bound_scale + j];
            for (l = 0; l < NX; l++) Cs[j * NX + l] = PAR(P_bound_row, j, l) * Dx[l] / g;
            Ds[j] = p[P_bound_d + j] * Du / g;
            lo[j] = fmax(p[P_bound_lower + j] / g, -QP_INFTY);
            hi[j] = fmin(p[P_bound_upper + j] / g, QP_INFTY);
            wt[j] = p[P_bound_soft + j] > 0.5 ? p[P_bound_width + j] / g : 0.0;
        }
        for (sign = 1; sign >= -1; sign -= 2) {
            for (k = 1; k <= N; k++)
                for (j = 0; j < NS; j++) {
                    const int row = r + (k - 1) * NS + j;
                    for (c = 0; c < N; c++) {
                        double v = 0.0;
                        for (l = 0; l < NX; l++) v += Cs[j * NX + l] * Gam[k * NX * N + l * N + c];
                        mw->C[row * N + c] = sign * (v + (c == k - 1 ? Ds[j] : 0.0));
                    }
                    for (i = 0; i < NX; i++) {
                        double v = 0.0;
                        for (l = 0; l < NX; l++) v += Cs[j * NX + l] * Phi[k * NX * NX + l * NX + i];
                        mw->Hp[row * NP + i] = -sign * v;
                    }
                    mw->Hp[row * NP + I_ONE] = sign > 0 ? hi[j] : -lo[j];
                    mw->e[row] = wt[j];
                }
            block_shift(mw->shift, r, N * NS, NS);
            r += N * NS;
        }
    }
#endif
}

/* dual_data(cq): G, Wp, Zp, Yt, breakpoints; 0, or 2 when H is not positive definite. */
static int dual_data(MpcWork *mw, const double p[])
{
    const double rho1 = p[P_slack_l1], rho2 = p[P_slack_l2];
    int i, j, k;
    if (cholesky(mw->H, N) != 0) return 2;
    for (i = 0; i < N; i++)
        for (j = 0; j < M; j++) mw->Y[i * M + j] = mw->C[j * N + i];
    cholesky_solve(mw->H, N, mw->Y, M);             /* H^-1 C' */
    memcpy(mw->HiF, mw->Fp, sizeof mw->HiF);
    cholesky_solve(mw->H, N, mw->HiF, NP);          /* H^-1 Fp */
    for (i = 0; i < M; i++)
        for (j = 0; j < M; j++) {
            double v = 0.0;
            for (k = 0; k < N; k++) v += mw->C[i * N + k] * mw->Y[k * M + j];
            mw->G[i * M + j] = v;
        }
    for (i = 0; i < M; i++)
        for (j = 0; j < i; j++) mw->G[i * M + j] = mw->G[j * M + i] = 0.5 * (mw->G[i * M + j] + mw->G[j * M + i]);
    for (i = 0; i < M; i++) {
        for (j = 0; j < NP; j++) {
            double v = mw->Hp[i * NP + j];
            for (k = 0; k < N; k++) v += mw->C[i * N + k] * mw->HiF[k * NP + j];
            mw->Wp[i * NP + j] = v;
        }
        for (k = 0; k < N; k++) mw->Yt[i * N + k] = mw->Y[k * M + i];
        if (mw->e[i] > 0.0) {
            mw->brk[i] = rho1 / mw->e[i];
            mw->curv[i] = mw->e[i] * mw->e[i] / (2.0 * rho2);
            mw->sgain[i] = mw->e[i] / (2.0 * rho2);
        } else {
            mw->brk[i] = HUGE_VAL;
            mw->curv[i] = mw->sgain[i] = 0.0;
        }
    }
    for (i = 0; i < N; i++)
        for (j = 0; j < NP; j++) mw->Zp[i * NP + j] = -mw->HiF[i * NP + j];
    /* variables: the m rows, then one beta per soft row */
    k = M;
    for (i = 0; i < M; i++) {
        mw->vrow[i] = i;
        mw->vbeta[i] = mw->e[i] > 0.0 && k < NV ? k : -1;
        if (mw->e[i] > 0.0 && k < NV) mw->vrow[k++] = i;
    }
    return k == NV ? 0 : 3;
}

int model_initialize(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                     double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    MpcWork *mw = (MpcWork *)work;
    mpc_das *s = &mw->das;
    int i, code;
    (void)u;

    if (!(p[P_u_min] < p[P_u_max]) || !(p[P_u_min] <= p[P_u_op] && p[P_u_op] <= p[P_u_max])) {
        return 1;
    }
    condense(mw, p);
    code = dual_data(mw, p);
    if (code != 0) {
        return code;
    }
    bind(mw);
    s->n = N;
    s->m = M;
    s->n_p = NP;
    s->n_xp = 0;  /* no predicted states: the FMU has no output for them */
    s->n_v = NV;
    s->max_iter = (int)p[P_qp_max_iter];
    s->tol = p[P_qp_tol];
    memset(mw->x_prev, 0, sizeof mw->x_prev);
    for (i = 0; i < M; i++) mw->w_on[i] = mw->w_first[i] = 0.0;
#if HAS_RATE
    mw->w_first[2 * N] = ROW_OFF;       /* before the first move: the rate rows of u_0 off */
    mw->w_first[3 * N] = ROW_OFF;
#endif
    memset(mw->p, 0, sizeof mw->p);
    mw->p[I_ONE] = 1.0;
    mw->warm = 0;
    mw->status = 0;
    z[Z_u_prev] = p[P_u_op];
    z[Z_has_prev] = 0.0;
    z[Z_solver_status] = 0.0;
    z[Z_iterations] = 0.0;
    return 0;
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
    const double *w_add = mw->w_on;
    double command;
    int j, code;

    (void)z;  /* read only with a rate bound */
    bind(mw);
    for (j = 0; j < NX; j++) mw->p[j] = (u[j] - p[P_x_op + j]) / p[P_x_scale + j];
    mw->p[I_R] = u[U_ref] - p[P_x_op + REF_STATE];
#if HAS_RATE
    if (z[Z_has_prev] != 0.0) {
        mw->p[I_UL] = (z[Z_u_prev] - p[P_u_op]) / p[P_u_scale];
    } else {
        mw->p[I_UL] = 0.0;
        w_add = mw->w_first;
    }
#endif
    code = mpc_das_solve(&mw->das, mw->p, w_add, mw->warm, mw->z, NULL, mw->info);
    if (code == DAS_OK) {
        mw->warm = 1;
        mw->status = mw->info[0] == 0.0 ? 1 : 0;
        command = p[P_u_op] + mw->z[0] * p[P_u_scale];
    } else {
        mw->warm = 0;
        mw->status = 2;
        command = lqr_fallback(u, p);
    }
    y[Y_COMMAND] = clip(command, p[P_u_min], p[P_u_max]);
    return 0;
}

void model_update(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                  const double y[N_OUTPUTS_ALLOC], double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    MpcWork *mw = (MpcWork *)work;
    (void)u; (void)p;
    z[Z_u_prev] = y[Y_COMMAND];
    z[Z_has_prev] = 1.0;
    z[Z_solver_status] = mw->status;
    z[Z_iterations] = mw->info[0];
}
