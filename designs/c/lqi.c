/*
 * Integral LQR with anti-windup, the C twin of designs.controllers.LQIController (one tracked
 * output, the cart position):
 *
 *   e[k] = C_t x[k] - r[k],   u[k] = sat(u_op - Kx (x[k] - x_ref[k]) - Ki q[k])
 *   q[k+1] = q[k] + dt e[k] + anti-windup term, with excess = u_unsat - u:
 *     clamping (0):         the increment is dropped when excess != 0 and -Ki dt e has its sign
 *     back-calculation (1): q[k+1] += -(dt / T_t) excess / (-Ki)
 *     none (2):             plain integration
 *
 * The FMU integrates with its own saturated command (the Python controller with the input it
 * is told was applied; both agree while the plant receives what the controller commands).
 */
#include <math.h>

#include "controller.h"

enum { W_E, W_U_UNSAT };

int model_initialize(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                     double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    (void)u; (void)work;
    z[Z_q] = 0.0;
    return p[P_Ki] == 0.0 ? 1 : 0;
}

int model_output(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                 const double z[N_DISCRETE_ALLOC], double y[N_OUTPUTS_ALLOC], double work[MODEL_WORK_ALLOC])
{
    double feedback = 0.0, tracked = 0.0, u_unsat;
    int j;
    for (j = 0; j < NX; j++) {
        const double x_ref = j == REF_STATE ? u[U_ref] : p[P_x_op + j];
        feedback += p[P_Kx + j] * (u[j] - x_ref);
        tracked += p[P_C_track + j] * u[j];
    }
    u_unsat = p[P_u_op] - feedback - p[P_Ki] * z[Z_q];
    work[W_E] = tracked - u[U_ref];
    work[W_U_UNSAT] = u_unsat;
    y[Y_COMMAND] = clip(u_unsat, -p[P_u_max], p[P_u_max]);
    return 0;
}

void model_update(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                  const double y[N_OUTPUTS_ALLOC], double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    const double dt = p[P_dt];
    const double excess = work[W_U_UNSAT] - y[Y_COMMAND];
    double dq = dt * work[W_E];
    (void)u;
    if (p[P_anti_windup] == 0.0) {
        const double du_int = -p[P_Ki] * dq;
        if (fabs(excess) > 1e-12 && sign(du_int) == sign(excess)) {
            dq = 0.0;
        }
    } else if (p[P_anti_windup] == 1.0) {
        dq = dq - (dt / p[P_tracking_time]) * ((1.0 / -p[P_Ki]) * excess);
    }
    z[Z_q] = z[Z_q] + dq;
}
