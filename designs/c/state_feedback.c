/*
 * State feedback u = sat(u_op - K (x - x_ref)), the C twin of
 * designs.controllers.StateFeedbackController (LQR, DLQR, pole placement).
 * x_ref is the operating point x_op with the cart position replaced by the setpoint ref.
 * No discrete state: each sample depends only on the inputs held at it.
 */
#include "controller.h"

int model_initialize(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                     double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    (void)u; (void)p; (void)z; (void)work;
    return 0;
}

int model_output(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                 const double z[N_DISCRETE_ALLOC], double y[N_OUTPUTS_ALLOC], double work[MODEL_WORK_ALLOC])
{
    double feedback = 0.0, u_unsat;
    int j;
    (void)z; (void)work;
    for (j = 0; j < NX; j++) {
        const double x_ref = j == REF_STATE ? u[U_ref] : p[P_x_op + j];
        feedback += p[P_K + j] * (u[j] - x_ref);
    }
    u_unsat = p[P_u_op] - feedback;
    y[Y_COMMAND] = clip(u_unsat, -p[P_u_max], p[P_u_max]);
    return 0;
}

void model_update(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                  const double y[N_OUTPUTS_ALLOC], double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    (void)u; (void)p; (void)y; (void)z; (void)work;
}
