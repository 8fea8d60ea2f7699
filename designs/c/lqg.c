/*
 * Steady-state Kalman filter + state feedback, the C twin of designs.controllers.LQGController
 * with designs.kalman.KalmanFilter (absolute coordinates, x_hat = x_op + deviation):
 *
 *   innovation = y - C x_op - C (x_prior - x_op),   x_post = x_prior + M innovation
 *   u = sat(u_op - K (x_hat - x_ref)),  x_hat = x_post (form 0, current) or x_prior (1, predictor)
 *   x_prior <- x_op + Ad (x_post - x_op) + Bd (u - u_op)          (time update, once per sample)
 *
 * The estimate starts at the operating point. The time update uses the FMU's own saturated
 * command (the Python controller the input it is told was applied).
 */
#include "controller.h"

/* work: the a-posteriori estimate of this sample, from model_output to model_update */

int model_initialize(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                     double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    int i;
    (void)u; (void)work;
    for (i = 0; i < NX; i++) {
        z[Z_x_hat + i] = p[P_x_op + i];
    }
    return 0;
}

int model_output(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                 const double z[N_DISCRETE_ALLOC], double y[N_OUTPUTS_ALLOC], double work[MODEL_WORK_ALLOC])
{
    double innovation[NY];
    double feedback = 0.0;
    int i, j;
    for (i = 0; i < NY; i++) {
        double y_op = 0.0, predicted = 0.0;
        for (j = 0; j < NX; j++) {
            y_op += p[P_C + i * NX + j] * p[P_x_op + j];
            predicted += p[P_C + i * NX + j] * (z[Z_x_hat + j] - p[P_x_op + j]);
        }
        innovation[i] = u[i] - y_op - predicted;
    }
    for (j = 0; j < NX; j++) {
        double correction = 0.0;
        for (i = 0; i < NY; i++) {
            correction += p[P_M + j * NY + i] * innovation[i];
        }
        work[j] = z[Z_x_hat + j] + correction;
    }
    for (j = 0; j < NX; j++) {
        const double x_hat = p[P_form] == 0.0 ? work[j] : z[Z_x_hat + j];
        const double x_ref = j == REF_STATE ? u[U_ref] : p[P_x_op + j];
        feedback += p[P_K + j] * (x_hat - x_ref);
    }
    y[Y_COMMAND] = clip(p[P_u_op] - feedback, -p[P_u_max], p[P_u_max]);
    return 0;
}

void model_update(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                  const double y[N_OUTPUTS_ALLOC], double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    const double du = y[Y_COMMAND] - p[P_u_op];
    int i, j;
    (void)u;
    for (i = 0; i < NX; i++) {
        double next = 0.0;
        for (j = 0; j < NX; j++) {
            next += p[P_Ad + i * NX + j] * (work[j] - p[P_x_op + j]);
        }
        z[Z_x_hat + i] = p[P_x_op + i] + next + p[P_Bd + i] * du;
    }
}
