/*
 * Continuous model kind: an explicit ODE dx = f(x, u, p) (see fmu_model.h).
 * Co-Simulation integrates it with fixed-step RK4; Model Exchange hands the
 * derivatives to the importer's integrator; directional derivatives come from
 * model_jacobian. The plant's kind.
 */
#include "fmu_core.h"

#include <math.h>
#include <string.h>

#if MODEL_KIND != MODEL_KIND_CONTINUOUS
#error "fmu_continuous.c is the glue of continuous models (MODEL_KIND_CONTINUOUS)"
#endif

/* Upper bound on RK4 sub-steps in one doStep, so a huge step cannot hang the caller. */
#define MAX_SUBSTEPS 100000000L

/* Evaluates f at the current state and caches it; fails on a non-finite result. */
static CoreStatus update_derivatives(Instance *inst, const char *function)
{
    ModelState *s = &inst->s;
    if (s->dx_valid) {
        return CORE_OK;
    }
    model_derivatives(s->x, s->u, s->p, s->dx);
    if (!core_all_finite(s->dx, N_STATES)) {
        return core_fail(inst, function, "the state derivatives are not finite at t = %g", s->time);
    }
    s->dx_valid = 1;
    return CORE_OK;
}

CoreStatus kind_exit_initialization(Instance *inst)
{
    ModelState *s = &inst->s;
    int i;
    /* A state whose start value was not set takes its initial-state parameter (if it has one),
     * so that tools which bind only parameters can still choose the initial state. */
    for (i = 0; i < N_STATES; i++) {
        if (!s->x_set[i] && MODEL_STATE_INITIAL_PARAMETER[i] >= 0) {
            s->x[i] = s->p[MODEL_STATE_INITIAL_PARAMETER[i]];
        }
    }
    s->dx_valid = 0;
    return update_derivatives(inst, "ExitInitializationMode");
}

CoreStatus kind_derived_value(Instance *inst, const VariableInfo *var, double *value)
{
    if (inst->s.mode != MODE_ERROR && update_derivatives(inst, "GetFloat64") != CORE_OK) {
        return CORE_ERROR;
    }
    *value = inst->s.dx[var->index];
    return CORE_OK;
}

CoreStatus core_set_time(Instance *inst, double time)
{
    if (core_require_mode(inst, "SetTime", MODES(MODE_EVENT) | MODES(MODE_CONTINUOUS_TIME)) != CORE_OK) {
        return CORE_ERROR;
    }
    if (!isfinite(time)) {
        return core_fail(inst, "SetTime", "time = %g is not finite", time);
    }
    inst->s.time = time;
    return CORE_OK;
}

static CoreStatus check_count(Instance *inst, const char *function, size_t n, size_t expected)
{
    if (n != expected) {
        return core_fail(inst, function, "expected %u values, got %u", (unsigned)expected, (unsigned)n);
    }
    return CORE_OK;
}

CoreStatus core_set_states(Instance *inst, const double x[], size_t n)
{
    size_t i;
    if (core_require_mode(inst, "SetContinuousStates", MODES(MODE_EVENT) | MODES(MODE_CONTINUOUS_TIME)) != CORE_OK ||
        check_count(inst, "SetContinuousStates", n, N_STATES) != CORE_OK) {
        return CORE_ERROR;
    }
    for (i = 0; i < n; i++) {
        if (!isfinite(x[i])) {
            return core_fail(inst, "SetContinuousStates", "state %u = %g is not finite", (unsigned)i, x[i]);
        }
    }
    memcpy(inst->s.x, x, sizeof inst->s.x);
    inst->s.dx_valid = 0;
    return CORE_OK;
}

CoreStatus core_get_states(Instance *inst, double x[], size_t n)
{
    if (check_count(inst, "GetContinuousStates", n, N_STATES) != CORE_OK) {
        return CORE_ERROR;
    }
    memcpy(x, inst->s.x, sizeof inst->s.x);
    return CORE_OK;
}

CoreStatus core_get_derivatives(Instance *inst, double dx[], size_t n)
{
    if (core_require_mode(inst, "GetDerivatives",
                          MODES(MODE_INITIALIZATION) | MODES(MODE_EVENT) | MODES(MODE_CONTINUOUS_TIME)) != CORE_OK ||
        check_count(inst, "GetDerivatives", n, N_STATES) != CORE_OK ||
        update_derivatives(inst, "GetDerivatives") != CORE_OK) {
        return CORE_ERROR;
    }
    memcpy(dx, inst->s.dx, sizeof inst->s.dx);
    return CORE_OK;
}

CoreStatus core_get_nominals(Instance *inst, double nominals[], size_t n)
{
    if (check_count(inst, "GetNominalsOfContinuousStates", n, N_STATES) != CORE_OK) {
        return CORE_ERROR;
    }
    memcpy(nominals, MODEL_NOMINAL_STATES, sizeof MODEL_NOMINAL_STATES);
    return CORE_OK;
}

/* One classical RK4 step of size h with the inputs held constant. */
static void rk4_step(ModelState *s, double h)
{
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], xt[N_STATES];
    int i;
    model_derivatives(s->x, s->u, s->p, k1);
    for (i = 0; i < N_STATES; i++) xt[i] = s->x[i] + 0.5 * h * k1[i];
    model_derivatives(xt, s->u, s->p, k2);
    for (i = 0; i < N_STATES; i++) xt[i] = s->x[i] + 0.5 * h * k2[i];
    model_derivatives(xt, s->u, s->p, k3);
    for (i = 0; i < N_STATES; i++) xt[i] = s->x[i] + h * k3[i];
    model_derivatives(xt, s->u, s->p, k4);
    for (i = 0; i < N_STATES; i++) {
        s->x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

CoreStatus core_do_step(Instance *inst, double t_comm, double step_size)
{
    ModelState *s = &inst->s;
    const double h_int = s->p[P_INTEGRATION_STEP];
    const double tolerance = 1e-9 * (fabs(s->time) > 1.0 ? fabs(s->time) : 1.0);
    double ratio, h_sub;
    long n_sub, k;

    if (core_require_mode(inst, "DoStep", MODES(MODE_STEP)) != CORE_OK) {
        return CORE_ERROR;
    }
    if (!isfinite(t_comm) || !isfinite(step_size) || step_size < 0.0) {
        return core_fail(inst, "DoStep", "communication point %g and step size %g must be finite, step size >= 0",
                         t_comm, step_size);
    }
    if (fabs(t_comm - s->time) > tolerance) {
        return core_fail(inst, "DoStep", "currentCommunicationPoint = %.17g differs from the FMU time %.17g",
                         t_comm, s->time);
    }
    if (step_size == 0.0) {
        return CORE_OK;
    }
    /* n = ceil(h / h_int), tolerant of rounding in the ratio (0.01 / 0.001 may be 10.000000000000002). */
    ratio = step_size / h_int;
    if (!(ratio < (double)MAX_SUBSTEPS)) {
        return core_fail(inst, "DoStep", "step size %g needs more than %ld sub-steps of h_int = %g",
                         step_size, MAX_SUBSTEPS, h_int);
    }
    n_sub = (long)ceil(ratio * (1.0 - 1e-12));
    if (n_sub < 1) {
        n_sub = 1;
    }
    h_sub = step_size / (double)n_sub;
    for (k = 0; k < n_sub; k++) {
        s->time = t_comm + (double)k * h_sub;
        rk4_step(s, h_sub);
        if (!core_all_finite(s->x, N_STATES)) {
            s->dx_valid = 0;
            return core_fail(inst, "DoStep", "the state became non-finite at t = %g", s->time + h_sub);
        }
    }
    s->time = t_comm + step_size;
    s->dx_valid = 0;
    return CORE_OK;
}

CoreStatus core_directional_derivative(Instance *inst, const unsigned int unknowns[], size_t n_unknowns,
                                       const unsigned int knowns[], size_t n_knowns,
                                       const double seed[], double sensitivity[], int adjoint)
{
#if MODEL_HAS_JACOBIAN
    const char *function = adjoint ? "GetAdjointDerivative" : "GetDirectionalDerivative";
    double dfdx[N_STATES][N_STATES];
    double dfdu[N_STATES][N_INPUTS_ALLOC];
    size_t i, j;

    if (core_require_mode(inst, function, ANY_MODE & ~(MODES(MODE_ERROR) | MODES(MODE_TERMINATED))) != CORE_OK) {
        return CORE_ERROR;
    }
    for (i = 0; i < n_unknowns; i++) {
        VariableKind kind;
        if (core_check_vr(inst, function, unknowns[i]) != CORE_OK) return CORE_ERROR;
        kind = MODEL_VARIABLES[unknowns[i]].kind;
        if (kind != VAR_DERIVATIVE && kind != VAR_STATE) {
            return core_fail(inst, function, "unknown %s must be a state derivative or a state/output",
                             MODEL_VARIABLES[unknowns[i]].name);
        }
    }
    for (j = 0; j < n_knowns; j++) {
        VariableKind kind;
        if (core_check_vr(inst, function, knowns[j]) != CORE_OK) return CORE_ERROR;
        kind = MODEL_VARIABLES[knowns[j]].kind;
        if (kind != VAR_STATE && kind != VAR_INPUT) {
            return core_fail(inst, function, "known %s must be a state or an input",
                             MODEL_VARIABLES[knowns[j]].name);
        }
    }
    model_jacobian(inst->s.x, inst->s.u, inst->s.p, dfdx, dfdu);

    if (adjoint) {
        for (j = 0; j < n_knowns; j++) sensitivity[j] = 0.0;
    } else {
        for (i = 0; i < n_unknowns; i++) sensitivity[i] = 0.0;
    }
    for (i = 0; i < n_unknowns; i++) {
        const VariableInfo *unknown = &MODEL_VARIABLES[unknowns[i]];
        for (j = 0; j < n_knowns; j++) {
            const VariableInfo *known = &MODEL_VARIABLES[knowns[j]];
            double partial;
            if (unknown->kind == VAR_DERIVATIVE) {
                partial = known->kind == VAR_STATE ? dfdx[unknown->index][known->index]
                                                   : dfdu[unknown->index][known->index];
            } else { /* a state seen as output: the identity on itself */
                partial = (known->kind == VAR_STATE && known->index == unknown->index) ? 1.0 : 0.0;
            }
            if (adjoint) {
                sensitivity[j] += partial * seed[i];
            } else {
                sensitivity[i] += partial * seed[j];
            }
        }
    }
    for (i = 0; i < (adjoint ? n_knowns : n_unknowns); i++) {
        if (!isfinite(sensitivity[i])) {
            return core_fail(inst, function, "the Jacobian is not finite at t = %g", inst->s.time);
        }
    }
    return CORE_OK;
#else
    (void)unknowns; (void)n_unknowns; (void)knowns; (void)n_knowns; (void)seed; (void)sensitivity;
    return core_fail(inst, adjoint ? "GetAdjointDerivative" : "GetDirectionalDerivative",
                     "this model provides no Jacobian");
#endif
}
