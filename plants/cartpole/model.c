/*
 * Cart-pole equations (theta from upright, positive when the pole leans toward +x;
 * pole centre of mass at l from the pivot, inertia J about its centre of mass):
 *
 *   (M + m) xdd + m l cos(theta) thdd - m l sin(theta) omega^2 = F + F_dist - b_cart v
 *   m l cos(theta) xdd + (m l^2 + J) thdd - m g l sin(theta)   = tau_dist - b_pole omega
 *
 * solved as the 2x2 linear system A [xdd, thdd]' = r by Cramer's rule. Identical to
 * plants/casadi_model.py. Variables, bounds and start values: model.toml.
 */
#include <math.h>

#include "fmu_model.h"

/* Mass matrix A = [[a11, a12], [a12, a22]] and right-hand side r of the 2x2 system. */
typedef struct {
    double a11, a12, a22, det;
    double r1, r2;
} System;

static System assemble(const double x[N_STATES], const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC])
{
    const double M = p[P_M], m = p[P_m], l = p[P_l], J = p[P_J];
    const double b_cart = p[P_b_cart], b_pole = p[P_b_pole], g = p[P_g];
    const double v = x[X_v], theta = x[X_theta], omega = x[X_omega];
    const double s = sin(theta), c = cos(theta);
    System sys;
    sys.a11 = M + m;
    sys.a12 = m * l * c;
    sys.a22 = m * l * l + J;
    sys.det = sys.a11 * sys.a22 - sys.a12 * sys.a12;
    sys.r1 = u[U_F] + u[U_F_dist] - b_cart * v + m * l * s * omega * omega;
    sys.r2 = u[U_tau_dist] - b_pole * omega + m * g * l * s;
    return sys;
}

void model_derivatives(const double x[N_STATES], const double u[N_INPUTS_ALLOC],
                       const double p[N_PARAMETERS_ALLOC], double dx[N_STATES])
{
    const System sys = assemble(x, u, p);
    dx[X_x] = x[X_v];
    dx[X_v] = (sys.a22 * sys.r1 - sys.a12 * sys.r2) / sys.det;
    dx[X_theta] = x[X_omega];
    dx[X_omega] = (sys.a11 * sys.r2 - sys.a12 * sys.r1) / sys.det;
}

/*
 * Derivative of the solution (xdd, thdd) along one direction, given the derivatives of
 * a12, r1, r2 along it (a11 and a22 do not depend on states or inputs):
 *   d xdd  = (a22 d r1 - d a12 r2 - a12 d r2 - xdd d det) / det
 *   d thdd = (a11 d r2 - d a12 r1 - a12 d r1 - thdd d det) / det,   d det = -2 a12 d a12
 */
static void solution_sensitivity(const System *sys, double xdd, double thdd, double d_a12, double d_r1,
                                 double d_r2, double *d_xdd, double *d_thdd)
{
    const double d_det = -2.0 * sys->a12 * d_a12;
    *d_xdd = (sys->a22 * d_r1 - d_a12 * sys->r2 - sys->a12 * d_r2 - xdd * d_det) / sys->det;
    *d_thdd = (sys->a11 * d_r2 - d_a12 * sys->r1 - sys->a12 * d_r1 - thdd * d_det) / sys->det;
}

void model_jacobian(const double x[N_STATES], const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                    double dfdx[N_STATES][N_STATES], double dfdu[N_STATES][N_INPUTS_ALLOC])
{
    const double m = p[P_m], l = p[P_l], g = p[P_g];
    const double b_cart = p[P_b_cart], b_pole = p[P_b_pole];
    const double theta = x[X_theta], omega = x[X_omega];
    const double s = sin(theta), c = cos(theta);
    const System sys = assemble(x, u, p);
    const double xdd = (sys.a22 * sys.r1 - sys.a12 * sys.r2) / sys.det;
    const double thdd = (sys.a11 * sys.r2 - sys.a12 * sys.r1) / sys.det;
    int i, j;

    for (i = 0; i < N_STATES; i++) {
        for (j = 0; j < N_STATES; j++) dfdx[i][j] = 0.0;
        for (j = 0; j < N_INPUTS; j++) dfdu[i][j] = 0.0;
    }
    dfdx[X_x][X_v] = 1.0;
    dfdx[X_theta][X_omega] = 1.0;

    /* x does not appear; v through the cart friction in r1 */
    solution_sensitivity(&sys, xdd, thdd, 0.0, -b_cart, 0.0, &dfdx[X_v][X_v], &dfdx[X_omega][X_v]);
    /* theta through a12 = m l cos(theta), r1 (centripetal term) and r2 (gravity) */
    solution_sensitivity(&sys, xdd, thdd, -m * l * s, m * l * c * omega * omega, m * g * l * c,
                         &dfdx[X_v][X_theta], &dfdx[X_omega][X_theta]);
    /* omega through the centripetal term in r1 and the pivot friction in r2 */
    solution_sensitivity(&sys, xdd, thdd, 0.0, 2.0 * m * l * s * omega, -b_pole,
                         &dfdx[X_v][X_omega], &dfdx[X_omega][X_omega]);
    /* inputs enter r linearly */
    solution_sensitivity(&sys, xdd, thdd, 0.0, 1.0, 0.0, &dfdu[X_v][U_F], &dfdu[X_omega][U_F]);
    solution_sensitivity(&sys, xdd, thdd, 0.0, 1.0, 0.0, &dfdu[X_v][U_F_dist], &dfdu[X_omega][U_F_dist]);
    solution_sensitivity(&sys, xdd, thdd, 0.0, 0.0, 1.0, &dfdu[X_v][U_tau_dist], &dfdu[X_omega][U_tau_dist]);
}
