/* Version-neutral core of our FMI glue, common to every model kind: see fmu_core.h. */
#include "fmu_core.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

static const char *mode_name(Mode mode)
{
    switch (mode) {
    case MODE_INSTANTIATED: return "Instantiated";
    case MODE_INITIALIZATION: return "Initialization Mode";
    case MODE_EVENT: return "Event Mode";
    case MODE_CONTINUOUS_TIME: return "Continuous-Time Mode";
    case MODE_STEP: return "Step Mode";
    case MODE_TERMINATED: return "Terminated";
    case MODE_ERROR: return "Error";
    }
    return "unknown";
}

static void vlog(Instance *inst, CoreStatus status, const char *category, const char *format, va_list args)
{
    char message[1024];
    if (inst->logger == NULL) {
        return;
    }
    if (status < CORE_ERROR && !inst->logging_on) {
        return;
    }
    vsnprintf(message, sizeof message, format, args);
    inst->logger(inst->glue, status, category, message);
}

void core_log(Instance *inst, CoreStatus status, const char *category, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    vlog(inst, status, category, format, args);
    va_end(args);
}

int core_all_finite(const double *v, size_t n)
{
    size_t i;
    for (i = 0; i < n; i++) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

CoreStatus core_fail(Instance *inst, const char *function, const char *format, ...)
{
    char detail[900];
    va_list args;
    va_start(args, format);
    vsnprintf(detail, sizeof detail, format, args);
    va_end(args);
    core_log(inst, CORE_ERROR, "logStatusError", "%s: %s", function, detail);
    inst->s.mode = MODE_ERROR;
    return CORE_ERROR;
}

CoreStatus core_require_mode(Instance *inst, const char *function, unsigned int allowed_modes)
{
    if (inst == NULL) {
        return CORE_ERROR;
    }
    if (allowed_modes & MODES(inst->s.mode)) {
        return CORE_OK;
    }
    return core_fail(inst, function, "not allowed in %s", mode_name(inst->s.mode));
}

void core_init(Instance *inst, InterfaceKind kind, const char *instance_name, int logging_on,
               CoreLogger logger, void *glue)
{
    memset(inst, 0, sizeof *inst);
    inst->kind = kind;
    inst->logging_on = logging_on;
    inst->logger = logger;
    inst->glue = glue;
    snprintf(inst->instance_name, sizeof inst->instance_name, "%s", instance_name ? instance_name : "");
    core_reset(inst);
}

void core_reset(Instance *inst)
{
    ModelState *s = &inst->s;
    memcpy(s->x, MODEL_START_STATES, sizeof s->x);
    memset(s->x_set, 0, sizeof s->x_set);
    memcpy(s->u, MODEL_START_INPUTS, sizeof s->u);
    memcpy(s->u_latched, MODEL_START_INPUTS, sizeof s->u_latched);
    memcpy(s->p, MODEL_START_PARAMETERS, sizeof s->p);
    memset(s->dx, 0, sizeof s->dx);
    s->dx_valid = 0;
    memcpy(s->y, MODEL_START_OUTPUTS, sizeof s->y);
    memcpy(s->z, MODEL_START_DISCRETE, sizeof s->z);
    s->start_time = 0.0;
    s->samples = 0;
    s->time = 0.0;
    s->mode = MODE_INSTANTIATED;
}

/* Checks one value against the table; on failure writes why into reason. */
static int value_allowed(const VariableInfo *var, double value, char *reason, size_t size)
{
    if (!isfinite(value)) {
        snprintf(reason, size, "%s = %g is not finite", var->name, value);
        return 0;
    }
    if (var->min_exclusive ? !(value > var->min) : !(value >= var->min)) {
        snprintf(reason, size, "%s = %g is not allowed: must be %s %g", var->name, value,
                 var->min_exclusive ? ">" : ">=", var->min);
        return 0;
    }
    if (!(value <= var->max)) {
        snprintf(reason, size, "%s = %g is not allowed: must be <= %g", var->name, value, var->max);
        return 0;
    }
    return 1;
}

/* Checks every state, input and parameter against the table (start values included). */
static CoreStatus validate_all(Instance *inst, const char *function)
{
    unsigned int vr;
    char reason[256];
    for (vr = 0; vr < N_VALUE_REFERENCES; vr++) {
        const VariableInfo *var = &MODEL_VARIABLES[vr];
        double value;
        switch (var->kind) {
        case VAR_STATE: value = inst->s.x[var->index]; break;
        case VAR_INPUT: value = inst->s.u[var->index]; break;
        case VAR_PARAMETER: value = inst->s.p[var->index]; break;
        default: continue;
        }
        if (!value_allowed(var, value, reason, sizeof reason)) {
            return core_fail(inst, function, "%s", reason);
        }
    }
    return CORE_OK;
}

CoreStatus core_enter_initialization(Instance *inst, double start_time)
{
    if (core_require_mode(inst, "EnterInitializationMode", MODES(MODE_INSTANTIATED)) != CORE_OK) {
        return CORE_ERROR;
    }
    if (!isfinite(start_time)) {
        return core_fail(inst, "EnterInitializationMode", "startTime = %g is not finite", start_time);
    }
    inst->s.time = start_time;
    inst->s.mode = MODE_INITIALIZATION;
    return CORE_OK;
}

CoreStatus core_exit_initialization(Instance *inst)
{
    if (core_require_mode(inst, "ExitInitializationMode", MODES(MODE_INITIALIZATION)) != CORE_OK) {
        return CORE_ERROR;
    }
    if (validate_all(inst, "ExitInitializationMode") != CORE_OK) {
        return CORE_ERROR;
    }
    if (kind_exit_initialization(inst) != CORE_OK) {
        return CORE_ERROR;
    }
    inst->s.mode = inst->kind == KIND_CO_SIMULATION ? MODE_STEP : MODE_EVENT;
    return CORE_OK;
}

CoreStatus core_terminate(Instance *inst)
{
    if (core_require_mode(inst, "Terminate",
                          MODES(MODE_EVENT) | MODES(MODE_CONTINUOUS_TIME) | MODES(MODE_STEP)) != CORE_OK) {
        return CORE_ERROR;
    }
    inst->s.mode = MODE_TERMINATED;
    return CORE_OK;
}

CoreStatus core_check_vr(Instance *inst, const char *function, unsigned int vr)
{
    if (vr >= N_VALUE_REFERENCES) {
        return core_fail(inst, function, "unknown value reference %u", vr);
    }
    return CORE_OK;
}

CoreStatus core_get_float64(Instance *inst, const unsigned int vr[], size_t n, double values[])
{
    size_t i;
    if (core_require_mode(inst, "GetFloat64", ANY_MODE) != CORE_OK) {
        return CORE_ERROR;
    }
    for (i = 0; i < n; i++) {
        const VariableInfo *var;
        if (core_check_vr(inst, "GetFloat64", vr[i]) != CORE_OK) {
            return CORE_ERROR;
        }
        var = &MODEL_VARIABLES[vr[i]];
        switch (var->kind) {
        case VAR_TIME: values[i] = inst->s.time; break;
        case VAR_STATE:
            /* before initialization ends, a state not set reads as its initial-state parameter,
             * the value it will start from (so a master sees it while initializing) */
            if (!inst->s.x_set[var->index] && MODEL_STATE_INITIAL_PARAMETER[var->index] >= 0 &&
                (MODES(inst->s.mode) & (MODES(MODE_INSTANTIATED) | MODES(MODE_INITIALIZATION)))) {
                values[i] = inst->s.p[MODEL_STATE_INITIAL_PARAMETER[var->index]];
            } else {
                values[i] = inst->s.x[var->index];
            }
            break;
        case VAR_INPUT: values[i] = inst->s.u[var->index]; break;
        case VAR_PARAMETER: values[i] = inst->s.p[var->index]; break;
        case VAR_OUTPUT: values[i] = inst->s.y[var->index]; break;
        case VAR_DISCRETE: values[i] = inst->s.z[var->index]; break;
        case VAR_DERIVATIVE:
            if (kind_derived_value(inst, var, &values[i]) != CORE_OK) {
                return CORE_ERROR;
            }
            break;
        }
    }
    return CORE_OK;
}

CoreStatus core_set_float64(Instance *inst, const unsigned int vr[], size_t n, const double values[])
{
    const unsigned int before_init = MODES(MODE_INSTANTIATED) | MODES(MODE_INITIALIZATION);
    size_t i;
    char reason[256];
    if (core_require_mode(inst, "SetFloat64", ANY_MODE & ~(MODES(MODE_ERROR) | MODES(MODE_TERMINATED))) != CORE_OK) {
        return CORE_ERROR;
    }
    /* Check everything first, so that a rejected call changes nothing. */
    for (i = 0; i < n; i++) {
        const VariableInfo *var;
        if (core_check_vr(inst, "SetFloat64", vr[i]) != CORE_OK) {
            return CORE_ERROR;
        }
        var = &MODEL_VARIABLES[vr[i]];
        switch (var->kind) {
        case VAR_TIME:
        case VAR_DERIVATIVE:
        case VAR_OUTPUT:
        case VAR_DISCRETE:
            return core_fail(inst, "SetFloat64", "%s cannot be set", var->name);
        case VAR_STATE:
            /* Model Exchange importers may also set states by value reference
             * (like SetContinuousStates); Co-Simulation states evolve only by DoStep. */
            if (inst->kind == KIND_MODEL_EXCHANGE &&
                (MODES(inst->s.mode) & (MODES(MODE_EVENT) | MODES(MODE_CONTINUOUS_TIME)))) {
                break;
            }
            /* fall through */
        case VAR_PARAMETER:
            if (!(MODES(inst->s.mode) & before_init)) {
                return core_fail(inst, "SetFloat64", "%s can only be set before ExitInitializationMode",
                                 var->name);
            }
            break;
        case VAR_INPUT:
            break;
        }
        if (!value_allowed(var, values[i], reason, sizeof reason)) {
            return core_fail(inst, "SetFloat64", "%s", reason);
        }
    }
    for (i = 0; i < n; i++) {
        const VariableInfo *var = &MODEL_VARIABLES[vr[i]];
        switch (var->kind) {
        case VAR_STATE:
            inst->s.x[var->index] = values[i];
            inst->s.x_set[var->index] = 1;
            break;
        case VAR_INPUT: inst->s.u[var->index] = values[i]; break;
        case VAR_PARAMETER: inst->s.p[var->index] = values[i]; break;
        default: break;
        }
    }
    inst->s.dx_valid = 0;
    return CORE_OK;
}

