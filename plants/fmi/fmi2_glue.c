/* FMI 2.0 (Model Exchange and Co-Simulation) entry points on top of fmu_core. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "fmu_core.h"

typedef struct {
    Instance core;
    fmi2CallbackFunctions functions;
} Component;

#define CORE(c) (&((Component *)(c))->core)
#define STATUS(s) ((fmi2Status)(s))

static void fmi2_logger(void *glue, CoreStatus status, const char *category, const char *message)
{
    Component *comp = (Component *)glue;
    char escaped[2048];
    size_t i, j = 0;
    if (comp->functions.logger == NULL) {
        return;
    }
    /* The FMI 2 logger treats the message as a printf format: escape '%'. */
    for (i = 0; message[i] != '\0' && j + 2 < sizeof escaped; i++) {
        if (message[i] == '%') escaped[j++] = '%';
        escaped[j++] = message[i];
    }
    escaped[j] = '\0';
    comp->functions.logger(comp->functions.componentEnvironment, comp->core.instance_name,
                           (fmi2Status)status, category, escaped);
}

static fmi2Status not_supported(fmi2Component c, const char *function)
{
    if (c == NULL) return fmi2Error;
    return STATUS(core_fail(CORE(c), function, "not supported by this FMU"));
}

/* ---------------------------------------------------------------- common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    (void)nCategories;
    (void)categories;
    if (c == NULL) return fmi2Error;
    CORE(c)->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Component *comp;
    (void)fmuResourceLocation;
    (void)visible;
    if (functions == NULL) {
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_INSTANTIATION_TOKEN) != 0) {
        if (functions->logger) {
            functions->logger(functions->componentEnvironment, instanceName, fmi2Error, "logStatusError",
                              "fmi2Instantiate: wrong GUID %s, expected %s", fmuGUID ? fmuGUID : "(null)",
                              MODEL_INSTANTIATION_TOKEN);
        }
        return NULL;
    }
    if (fmuType != fmi2ModelExchange && fmuType != fmi2CoSimulation) {
        return NULL;
    }
    comp = functions->allocateMemory ? (Component *)functions->allocateMemory(1, sizeof(Component))
                                     : (Component *)calloc(1, sizeof(Component));
    if (comp == NULL) {
        return NULL;
    }
    comp->functions = *functions;
    core_init(&comp->core, fmuType == fmi2CoSimulation ? KIND_CO_SIMULATION : KIND_MODEL_EXCHANGE, instanceName,
              loggingOn ? 1 : 0, fmi2_logger, comp);
    return comp;
}

void fmi2FreeInstance(fmi2Component c)
{
    Component *comp = (Component *)c;
    if (comp == NULL) return;
    if (comp->functions.freeMemory) {
        comp->functions.freeMemory(comp);
    } else {
        free(comp);
    }
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (core_require_mode(CORE(c), "fmi2SetupExperiment", MODES(MODE_INSTANTIATED)) != CORE_OK) return fmi2Error;
    if (!isfinite(startTime)) {
        return STATUS(core_fail(CORE(c), "fmi2SetupExperiment", "startTime = %g is not finite", startTime));
    }
    CORE(c)->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    if (c == NULL) return fmi2Error;
    return STATUS(core_enter_initialization(CORE(c), CORE(c)->s.time));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    if (c == NULL) return fmi2Error;
    return STATUS(core_exit_initialization(CORE(c)));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    if (c == NULL) return fmi2Error;
    return STATUS(core_terminate(CORE(c)));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    if (c == NULL) return fmi2Error;
    core_reset(CORE(c));
    return fmi2OK;
}

/* ---------------------------------------------------------------- values */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    if (c == NULL) return fmi2Error;
    return STATUS(core_get_float64(CORE(c), vr, nvr, value));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    if (c == NULL) return fmi2Error;
    return STATUS(core_set_float64(CORE(c), vr, nvr, value));
}

/* The plants have Real variables only: other types accept only empty requests. */
#define NO_VARIABLES_OF_TYPE(name, value_type)                                                    \
    fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, value_type value[]) \
    {                                                                                             \
        (void)vr;                                                                                 \
        (void)value;                                                                              \
        if (c == NULL) return fmi2Error;                                                          \
        if (nvr == 0) return fmi2OK;                                                              \
        return STATUS(core_fail(CORE(c), #name, "this FMU has no variables of this type"));       \
    }

NO_VARIABLES_OF_TYPE(fmi2GetInteger, fmi2Integer)
NO_VARIABLES_OF_TYPE(fmi2GetBoolean, fmi2Boolean)
NO_VARIABLES_OF_TYPE(fmi2GetString, fmi2String)
NO_VARIABLES_OF_TYPE(fmi2SetInteger, const fmi2Integer)
NO_VARIABLES_OF_TYPE(fmi2SetBoolean, const fmi2Boolean)
NO_VARIABLES_OF_TYPE(fmi2SetString, const fmi2String)

/* ---------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Component *comp = (Component *)c;
    ModelState *copy;
    if (comp == NULL || FMUstate == NULL) return fmi2Error;
    copy = (ModelState *)*FMUstate;
    if (copy == NULL) {
        copy = comp->functions.allocateMemory ? (ModelState *)comp->functions.allocateMemory(1, sizeof(ModelState))
                                              : (ModelState *)calloc(1, sizeof(ModelState));
        if (copy == NULL) {
            return STATUS(core_fail(&comp->core, "fmi2GetFMUstate", "out of memory"));
        }
    }
    *copy = comp->core.s;
    *FMUstate = copy;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    if (c == NULL) return fmi2Error;
    if (FMUstate == NULL) return STATUS(core_fail(CORE(c), "fmi2SetFMUstate", "FMUstate is NULL"));
    CORE(c)->s = *(const ModelState *)FMUstate;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    Component *comp = (Component *)c;
    if (comp == NULL || FMUstate == NULL) return fmi2Error;
    if (*FMUstate != NULL) {
        if (comp->functions.freeMemory) {
            comp->functions.freeMemory(*FMUstate);
        } else {
            free(*FMUstate);
        }
    }
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    (void)FMUstate;
    if (c == NULL || size == NULL) return fmi2Error;
    *size = sizeof(ModelState);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    if (c == NULL || FMUstate == NULL) return fmi2Error;
    if (size != sizeof(ModelState)) {
        return STATUS(core_fail(CORE(c), "fmi2SerializeFMUstate", "size must be %u", (unsigned)sizeof(ModelState)));
    }
    memcpy(serializedState, FMUstate, sizeof(ModelState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    fmi2Status status;
    if (c == NULL || FMUstate == NULL) return fmi2Error;
    if (size != sizeof(ModelState)) {
        return STATUS(core_fail(CORE(c), "fmi2DeSerializeFMUstate", "size must be %u", (unsigned)sizeof(ModelState)));
    }
    *FMUstate = NULL;
    status = fmi2GetFMUstate(c, FMUstate);
    if (status != fmi2OK) return status;
    memcpy(*FMUstate, serializedState, sizeof(ModelState));
    return fmi2OK;
}

/* ---------------------------------------------------------------- derivatives */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    if (c == NULL) return fmi2Error;
    return STATUS(core_directional_derivative(CORE(c), vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown,
                                              dvUnknown, 0));
}

/* ---------------------------------------------------------------- Model Exchange */

static CoreStatus require_me(fmi2Component c, const char *function)
{
    if (c == NULL) return CORE_ERROR;
    if (CORE(c)->kind != KIND_MODEL_EXCHANGE) {
        return core_fail(CORE(c), function, "only for Model Exchange");
    }
    return CORE_OK;
}

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    if (require_me(c, "fmi2EnterEventMode") != CORE_OK ||
        core_require_mode(CORE(c), "fmi2EnterEventMode", MODES(MODE_EVENT) | MODES(MODE_CONTINUOUS_TIME)) != CORE_OK) {
        return fmi2Error;
    }
    CORE(c)->s.mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo)
{
    if (require_me(c, "fmi2NewDiscreteStates") != CORE_OK ||
        core_require_mode(CORE(c), "fmi2NewDiscreteStates", MODES(MODE_EVENT)) != CORE_OK) {
        return fmi2Error;
    }
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    if (require_me(c, "fmi2EnterContinuousTimeMode") != CORE_OK ||
        core_require_mode(CORE(c), "fmi2EnterContinuousTimeMode", MODES(MODE_EVENT)) != CORE_OK) {
        return fmi2Error;
    }
    CORE(c)->s.mode = MODE_CONTINUOUS_TIME;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    if (require_me(c, "fmi2CompletedIntegratorStep") != CORE_OK ||
        core_require_mode(CORE(c), "fmi2CompletedIntegratorStep", MODES(MODE_CONTINUOUS_TIME)) != CORE_OK) {
        return fmi2Error;
    }
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    if (require_me(c, "fmi2SetTime") != CORE_OK) return fmi2Error;
    return STATUS(core_set_time(CORE(c), time));
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    if (require_me(c, "fmi2SetContinuousStates") != CORE_OK) return fmi2Error;
    return STATUS(core_set_states(CORE(c), x, nx));
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    if (require_me(c, "fmi2GetDerivatives") != CORE_OK) return fmi2Error;
    return STATUS(core_get_derivatives(CORE(c), derivatives, nx));
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators;
    if (require_me(c, "fmi2GetEventIndicators") != CORE_OK) return fmi2Error;
    if (ni != 0) return STATUS(core_fail(CORE(c), "fmi2GetEventIndicators", "this FMU has no event indicators"));
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    if (require_me(c, "fmi2GetContinuousStates") != CORE_OK) return fmi2Error;
    return STATUS(core_get_states(CORE(c), x, nx));
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    if (require_me(c, "fmi2GetNominalsOfContinuousStates") != CORE_OK) return fmi2Error;
    return STATUS(core_get_nominals(CORE(c), x_nominal, nx));
}

/* ---------------------------------------------------------------- Co-Simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_supported(c, "fmi2SetRealInputDerivatives");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    return not_supported(c, "fmi2GetRealOutputDerivatives");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) return fmi2Error;
    if (CORE(c)->kind != KIND_CO_SIMULATION) {
        return STATUS(core_fail(CORE(c), "fmi2DoStep", "only for Co-Simulation"));
    }
    return STATUS(core_do_step(CORE(c), currentCommunicationPoint, communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c) { return not_supported(c, "fmi2CancelStep"); }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    return not_supported(c, "fmi2GetStatus");
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    if (c == NULL) return fmi2Error;
    if (s == fmi2LastSuccessfulTime) {
        *value = CORE(c)->s.time;
        return fmi2OK;
    }
    return not_supported(c, "fmi2GetRealStatus");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    return not_supported(c, "fmi2GetIntegerStatus");
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    if (c == NULL) return fmi2Error;
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    return not_supported(c, "fmi2GetBooleanStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    return not_supported(c, "fmi2GetStringStatus");
}
