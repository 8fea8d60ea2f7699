/*
 * Sampled model kind: a discrete-time system with its own clock (see fmu_model.h).
 *
 * The sample instants are t_n = t0 + n T, with t0 the start time and T the sample-period
 * parameter (P_SAMPLE_PERIOD). At each instant the model computes its outputs from the
 * inputs held then (model_output) and advances its discrete states once (model_update).
 *
 * - Initialization: when ExitInitializationMode ends, the inputs as they are then are
 *   latched: they are the inputs of sample n = 0. The outputs keep their start values until
 *   that sample is taken.
 * - doStep(t, h) takes every instant t_n in [t, t + h) not yet taken, in order: sample 0 on
 *   the latched inputs, every later one on the inputs set before the call. A doStep that
 *   reaches no new instant holds the outputs.
 *
 * A master therefore sees the command of sample n after the doStep that covers t_n. Masters
 * disagree on what inputs an FMU has in its first step (fmpy's SSP runner sets 0, libcosim
 * the connected outputs); latching makes sample 0 the same in all of them.
 *
 * So whatever the communication step, the model samples at its own period, and a master
 * that connects outputs to inputs decides alone the coupling delay (controller first or
 * Jacobi; cosim/README.md).
 */
#include "fmu_core.h"

#include <math.h>
#include <string.h>

#if MODEL_KIND != MODEL_KIND_SAMPLED
#error "fmu_sampled.c is the glue of sampled models (MODEL_KIND_SAMPLED)"
#endif

/* An instant closer than this fraction of T to the end of a step belongs to the next step. */
#define INSTANT_TOLERANCE 1e-9
/* Upper bound on samples in one doStep, so a huge step cannot hang the caller. */
#define MAX_SAMPLES_PER_STEP 100000000L

/* Takes sample number inst->s.samples at its instant. */
static CoreStatus take_sample(Instance *inst, const char *function)
{
    ModelState *s = &inst->s;
    const double t_n = s->start_time + (double)s->samples * s->p[P_SAMPLE_PERIOD];
    const double *u = s->samples == 0 ? s->u_latched : s->u;
    int code = model_output(u, s->p, s->z, s->y, inst->work);
    if (code != 0 || !core_all_finite(s->y, N_OUTPUTS_ALLOC)) {
        return core_fail(inst, function, "the outputs at the sample t = %.17g are not usable (code %d)", t_n, code);
    }
    model_update(u, s->p, s->y, s->z, inst->work);
    if (!core_all_finite(s->z, N_DISCRETE_ALLOC)) {
        return core_fail(inst, function, "the discrete states became non-finite at the sample t = %.17g", t_n);
    }
    s->samples++;
    return CORE_OK;
}

CoreStatus kind_exit_initialization(Instance *inst)
{
    ModelState *s = &inst->s;
    int code;
    s->start_time = s->time;
    s->samples = 0;
    memcpy(s->u_latched, s->u, sizeof s->u_latched);
    code = model_initialize(s->u, s->p, s->z, inst->work);
    if (code != 0) {
        return core_fail(inst, "ExitInitializationMode", "the parameters cannot be used (model_initialize code %d)",
                         code);
    }
    return CORE_OK;
}

CoreStatus kind_derived_value(Instance *inst, const VariableInfo *var, double *value)
{
    (void)value;
    return core_fail(inst, "GetFloat64", "%s: a sampled model has no derivatives", var->name);
}

CoreStatus core_do_step(Instance *inst, double t_comm, double step_size)
{
    ModelState *s = &inst->s;
    const double T = s->p[P_SAMPLE_PERIOD];
    const double tolerance = 1e-9 * (fabs(s->time) > 1.0 ? fabs(s->time) : 1.0);
    const double t_end = t_comm + step_size;
    long taken = 0;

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
    /* instants t0 + n T with t0 + n T < t_end - tol T, computed from n (never accumulated) */
    while (s->start_time + (double)s->samples * T < t_end - INSTANT_TOLERANCE * T) {
        if (++taken > MAX_SAMPLES_PER_STEP) {
            return core_fail(inst, "DoStep", "step size %g holds more than %ld samples of T = %g", step_size,
                             MAX_SAMPLES_PER_STEP, T);
        }
        if (take_sample(inst, "DoStep") != CORE_OK) {
            return CORE_ERROR;
        }
    }
    s->time = t_end;
    return CORE_OK;
}

/* ---- what only continuous models have ---- */

static CoreStatus no_continuous_states(Instance *inst, const char *function)
{
    return core_fail(inst, function, "a sampled model has no continuous states");
}

CoreStatus core_set_time(Instance *inst, double time)
{
    (void)time;
    return no_continuous_states(inst, "SetTime");
}

CoreStatus core_set_states(Instance *inst, const double x[], size_t n)
{
    (void)x;
    (void)n;
    return no_continuous_states(inst, "SetContinuousStates");
}

CoreStatus core_get_states(Instance *inst, double x[], size_t n)
{
    (void)x;
    return n == 0 ? CORE_OK : no_continuous_states(inst, "GetContinuousStates");
}

CoreStatus core_get_derivatives(Instance *inst, double dx[], size_t n)
{
    (void)dx;
    return n == 0 ? CORE_OK : no_continuous_states(inst, "GetDerivatives");
}

CoreStatus core_get_nominals(Instance *inst, double nominals[], size_t n)
{
    (void)nominals;
    return n == 0 ? CORE_OK : no_continuous_states(inst, "GetNominalsOfContinuousStates");
}

CoreStatus core_directional_derivative(Instance *inst, const unsigned int unknowns[], size_t n_unknowns,
                                       const unsigned int knowns[], size_t n_knowns,
                                       const double seed[], double sensitivity[], int adjoint)
{
    (void)unknowns; (void)n_unknowns; (void)knowns; (void)n_knowns; (void)seed; (void)sensitivity;
    return core_fail(inst, adjoint ? "GetAdjointDerivative" : "GetDirectionalDerivative",
                     "this model provides no Jacobian");
}
