/*
 * Cascade PID, the C twin of designs.pid.PIDController (angle loop inside a position loop):
 *
 *   theta_ref = clip(kp_x (r - x) + ki_x i_pos - kd_x D[x], +-theta_ref_max)
 *   F         = sat(u_op + kp_theta (theta - theta_ref) + ki_theta i_ang + kd_theta D[theta], +-u_max)
 *   D[k] = a D[k-1] + (1 - a) (y[k] - y[k-1]) / dt,  a = tf / (tf + dt)   (0 at the first sample)
 *
 * with clamping anti-windup (anti_windup = 0; 1 = none). Inputs: u[0] the cart position,
 * u[1] the pole angle (named as the plant calls them), ref.
 */
#include "controller.h"

enum { W_D_X, W_D_THETA, W_INC_POS, W_INC_ANG };

int model_initialize(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                     double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    (void)u; (void)p; (void)work;
    z[Z_i_pos] = 0.0;
    z[Z_i_ang] = 0.0;
    z[Z_x_prev] = 0.0;
    z[Z_theta_prev] = 0.0;
    z[Z_d_x] = 0.0;
    z[Z_d_theta] = 0.0;
    z[Z_started] = 0.0;
    return 0;
}

static double filtered(double value, double y, double prev_y, int started, double tf, double dt)
{
    const double a = tf / (tf + dt);
    return started ? a * value + (1 - a) * (y - prev_y) / dt : value;
}

int model_output(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                 const double z[N_DISCRETE_ALLOC], double y[N_OUTPUTS_ALLOC], double work[MODEL_WORK_ALLOC])
{
    const double dt = p[P_dt];
    const double x = u[0], theta = u[1], r = u[U_ref];
    const int started = z[Z_started] != 0.0;
    const double e_x = r - x;
    const double d_x = filtered(z[Z_d_x], x, z[Z_x_prev], started, p[P_tf_x], dt);
    const double th_unsat = p[P_kp_x] * e_x + p[P_ki_x] * z[Z_i_pos] - p[P_kd_x] * d_x;
    const double th_ref = clip(th_unsat, -p[P_theta_ref_max], p[P_theta_ref_max]);
    const double e_th = theta - th_ref;
    const double d_th = filtered(z[Z_d_theta], theta, z[Z_theta_prev], started, p[P_tf_theta], dt);
    const double f_unsat = p[P_u_op] + p[P_kp_theta] * e_th + p[P_ki_theta] * z[Z_i_ang] + p[P_kd_theta] * d_th;
    const double force = clip(f_unsat, -p[P_u_max], p[P_u_max]);
    const double excess_f = f_unsat - force, excess_th = th_unsat - th_ref;
    double inc_pos = dt * e_x, inc_ang = dt * e_th;
    if (p[P_anti_windup] == 0.0) {
        const double dF_pos = -p[P_kp_theta] * p[P_ki_x] * inc_pos;
        if ((excess_f != 0 && sign(dF_pos) == sign(excess_f)) ||
            (excess_th != 0 && sign(p[P_ki_x] * inc_pos) == sign(excess_th))) {
            inc_pos = 0.0;
        }
        if (excess_f != 0 && sign(p[P_ki_theta] * inc_ang) == sign(excess_f)) {
            inc_ang = 0.0;
        }
    }
    work[W_D_X] = d_x;
    work[W_D_THETA] = d_th;
    work[W_INC_POS] = inc_pos;
    work[W_INC_ANG] = inc_ang;
    y[Y_COMMAND] = force;
    return 0;
}

void model_update(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                  const double y[N_OUTPUTS_ALLOC], double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC])
{
    (void)p; (void)y;
    z[Z_d_x] = work[W_D_X];
    z[Z_d_theta] = work[W_D_THETA];
    z[Z_x_prev] = u[0];
    z[Z_theta_prev] = u[1];
    z[Z_started] = 1.0;
    z[Z_i_pos] += work[W_INC_POS];
    z[Z_i_ang] += work[W_INC_ANG];
}
