/* FMI 3.0 (Model Exchange and Co-Simulation) entry points on top of fmu_core. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "fmu_core.h"

typedef struct {
    Instance core;
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
} Component;

#define CORE(c) (&((Component *)(c))->core)
#define STATUS(s) ((fmi3Status)(s))

static void fmi3_logger(void *glue, CoreStatus status, const char *category, const char *message)
{
    Component *comp = (Component *)glue;
    if (comp->log_message != NULL) {
        comp->log_message(comp->environment, (fmi3Status)status, category, message);
    }
}

static fmi3Status not_supported(fmi3Instance instance, const char *function)
{
    if (instance == NULL) return fmi3Error;
    return STATUS(core_fail(CORE(instance), function, "not supported by this FMU"));
}

static fmi3Instance instantiate(InterfaceKind kind, fmi3String instanceName, fmi3String instantiationToken,
                                fmi3Boolean loggingOn, fmi3InstanceEnvironment environment,
                                fmi3LogMessageCallback logMessage)
{
    Component *comp;
    if (instantiationToken == NULL || strcmp(instantiationToken, MODEL_INSTANTIATION_TOKEN) != 0) {
        if (logMessage != NULL) {
            logMessage(environment, fmi3Error, "logStatusError",
                       "fmi3Instantiate: wrong instantiationToken, expected " MODEL_INSTANTIATION_TOKEN);
        }
        return NULL;
    }
    comp = (Component *)calloc(1, sizeof(Component));
    if (comp == NULL) {
        return NULL;
    }
    comp->environment = environment;
    comp->log_message = logMessage;
    core_init(&comp->core, kind, instanceName, loggingOn ? 1 : 0, fmi3_logger, comp);
    return comp;
}

/* ---------------------------------------------------------------- common */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    (void)nCategories;
    (void)categories;
    if (instance == NULL) return fmi3Error;
    CORE(instance)->logging_on = loggingOn ? 1 : 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)resourcePath;
    (void)visible;
    return instantiate(KIND_MODEL_EXCHANGE, instanceName, instantiationToken, loggingOn, instanceEnvironment,
                       logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)resourcePath;
    (void)visible;
    (void)eventModeUsed;
    (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    return instantiate(KIND_CO_SIMULATION, instanceName, instantiationToken, loggingOn, instanceEnvironment,
                       logMessage);
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage != NULL) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: Scheduled Execution is not supported");
    }
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) { free(instance); }

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (instance == NULL) return fmi3Error;
    return STATUS(core_enter_initialization(CORE(instance), startTime));
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    if (instance == NULL) return fmi3Error;
    return STATUS(core_exit_initialization(CORE(instance)));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    if (core_require_mode(CORE(instance), "fmi3EnterEventMode",
                          MODES(MODE_CONTINUOUS_TIME) | MODES(MODE_EVENT) | MODES(MODE_STEP)) != CORE_OK) {
        return fmi3Error;
    }
    if (CORE(instance)->kind != KIND_MODEL_EXCHANGE) {
        return STATUS(core_fail(CORE(instance), "fmi3EnterEventMode", "event mode is not used in Co-Simulation"));
    }
    CORE(instance)->s.mode = MODE_EVENT;
    return fmi3OK;
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    if (instance == NULL) return fmi3Error;
    return STATUS(core_terminate(CORE(instance)));
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    if (instance == NULL) return fmi3Error;
    core_reset(CORE(instance));
    return fmi3OK;
}

/* ---------------------------------------------------------------- values */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          fmi3Float64 values[], size_t nValues)
{
    if (instance == NULL) return fmi3Error;
    if (nValues != nValueReferences) {
        return STATUS(core_fail(CORE(instance), "fmi3GetFloat64", "nValues must equal nValueReferences (scalars only)"));
    }
    return STATUS(core_get_float64(CORE(instance), valueReferences, nValueReferences, values));
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                          const fmi3Float64 values[], size_t nValues)
{
    if (instance == NULL) return fmi3Error;
    if (nValues != nValueReferences) {
        return STATUS(core_fail(CORE(instance), "fmi3SetFloat64", "nValues must equal nValueReferences (scalars only)"));
    }
    return STATUS(core_set_float64(CORE(instance), valueReferences, nValueReferences, values));
}

/* The plants have Float64 variables only: other types accept only empty requests. */
#define NO_VARIABLES_OF_TYPE(name, value_type)                                                            \
    fmi3Status name(fmi3Instance instance, const fmi3ValueReference valueReferences[],                     \
                    size_t nValueReferences, value_type values[], size_t nValues)                          \
    {                                                                                                      \
        (void)valueReferences;                                                                             \
        (void)values;                                                                                      \
        (void)nValues;                                                                                     \
        if (instance == NULL) return fmi3Error;                                                            \
        if (nValueReferences == 0) return fmi3OK;                                                          \
        return STATUS(core_fail(CORE(instance), #name, "this FMU has no variables of this type"));         \
    }

NO_VARIABLES_OF_TYPE(fmi3GetFloat32, fmi3Float32)
NO_VARIABLES_OF_TYPE(fmi3GetInt8, fmi3Int8)
NO_VARIABLES_OF_TYPE(fmi3GetUInt8, fmi3UInt8)
NO_VARIABLES_OF_TYPE(fmi3GetInt16, fmi3Int16)
NO_VARIABLES_OF_TYPE(fmi3GetUInt16, fmi3UInt16)
NO_VARIABLES_OF_TYPE(fmi3GetInt32, fmi3Int32)
NO_VARIABLES_OF_TYPE(fmi3GetUInt32, fmi3UInt32)
NO_VARIABLES_OF_TYPE(fmi3GetInt64, fmi3Int64)
NO_VARIABLES_OF_TYPE(fmi3GetUInt64, fmi3UInt64)
NO_VARIABLES_OF_TYPE(fmi3GetBoolean, fmi3Boolean)
NO_VARIABLES_OF_TYPE(fmi3GetString, fmi3String)
NO_VARIABLES_OF_TYPE(fmi3SetFloat32, const fmi3Float32)
NO_VARIABLES_OF_TYPE(fmi3SetInt8, const fmi3Int8)
NO_VARIABLES_OF_TYPE(fmi3SetUInt8, const fmi3UInt8)
NO_VARIABLES_OF_TYPE(fmi3SetInt16, const fmi3Int16)
NO_VARIABLES_OF_TYPE(fmi3SetUInt16, const fmi3UInt16)
NO_VARIABLES_OF_TYPE(fmi3SetInt32, const fmi3Int32)
NO_VARIABLES_OF_TYPE(fmi3SetUInt32, const fmi3UInt32)
NO_VARIABLES_OF_TYPE(fmi3SetInt64, const fmi3Int64)
NO_VARIABLES_OF_TYPE(fmi3SetUInt64, const fmi3UInt64)
NO_VARIABLES_OF_TYPE(fmi3SetBoolean, const fmi3Boolean)
NO_VARIABLES_OF_TYPE(fmi3SetString, const fmi3String)

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues)
{
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (instance == NULL) return fmi3Error;
    if (nValueReferences == 0) return fmi3OK;
    return not_supported(instance, "fmi3GetBinary");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues)
{
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (instance == NULL) return fmi3Error;
    if (nValueReferences == 0) return fmi3OK;
    return not_supported(instance, "fmi3SetBinary");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        fmi3Clock values[])
{
    (void)valueReferences; (void)nValueReferences; (void)values;
    return not_supported(instance, "fmi3GetClock");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[], size_t nValueReferences,
                        const fmi3Clock values[])
{
    (void)valueReferences; (void)nValueReferences; (void)values;
    return not_supported(instance, "fmi3SetClock");
}

/* ---------------------------------------------------------------- dependencies, FMU state */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference; (void)nDependencies;
    return not_supported(instance, "fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    return not_supported(instance, "fmi3GetVariableDependencies");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    ModelState *copy;
    if (instance == NULL || FMUState == NULL) return fmi3Error;
    copy = (ModelState *)*FMUState;
    if (copy == NULL) {
        copy = (ModelState *)calloc(1, sizeof(ModelState));
        if (copy == NULL) return STATUS(core_fail(CORE(instance), "fmi3GetFMUState", "out of memory"));
    }
    *copy = CORE(instance)->s;
    *FMUState = copy;
    return fmi3OK;
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    if (instance == NULL) return fmi3Error;
    if (FMUState == NULL) return STATUS(core_fail(CORE(instance), "fmi3SetFMUState", "FMUState is NULL"));
    CORE(instance)->s = *(const ModelState *)FMUState;
    return fmi3OK;
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    if (instance == NULL || FMUState == NULL) return fmi3Error;
    free(*FMUState);
    *FMUState = NULL;
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    (void)FMUState;
    if (instance == NULL || size == NULL) return fmi3Error;
    *size = sizeof(ModelState);
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    if (instance == NULL || FMUState == NULL) return fmi3Error;
    if (size != sizeof(ModelState)) {
        return STATUS(core_fail(CORE(instance), "fmi3SerializeFMUState", "size must be %u",
                                (unsigned)sizeof(ModelState)));
    }
    memcpy(serializedState, FMUState, sizeof(ModelState));
    return fmi3OK;
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    ModelState *copy;
    if (instance == NULL || FMUState == NULL) return fmi3Error;
    if (size != sizeof(ModelState)) {
        return STATUS(core_fail(CORE(instance), "fmi3DeserializeFMUState", "size must be %u",
                                (unsigned)sizeof(ModelState)));
    }
    copy = (ModelState *)calloc(1, sizeof(ModelState));
    if (copy == NULL) return STATUS(core_fail(CORE(instance), "fmi3DeserializeFMUState", "out of memory"));
    memcpy(copy, serializedState, sizeof(ModelState));
    *FMUState = copy;
    return fmi3OK;
}

/* ---------------------------------------------------------------- partial derivatives */

static fmi3Status derivative_product(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                     const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                     size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity, int adjoint)
{
    const char *function = adjoint ? "fmi3GetAdjointDerivative" : "fmi3GetDirectionalDerivative";
    if (instance == NULL) return fmi3Error;
    if (nSeed != (adjoint ? nUnknowns : nKnowns) || nSensitivity != (adjoint ? nKnowns : nUnknowns)) {
        return STATUS(core_fail(CORE(instance), function, "nSeed/nSensitivity do not match the scalar unknowns/knowns"));
    }
    return STATUS(core_directional_derivative(CORE(instance), unknowns, nUnknowns, knowns, nKnowns, seed,
                                              sensitivity, adjoint));
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    return derivative_product(instance, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity,
                              nSensitivity, 0);
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    return derivative_product(instance, unknowns, nUnknowns, knowns, nKnowns, seed, nSeed, sensitivity,
                              nSensitivity, 1);
}

/* ---------------------------------------------------------------- configuration, clocks */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { return not_supported(instance, "fmi3EnterConfigurationMode"); }
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { return not_supported(instance, "fmi3ExitConfigurationMode"); }

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals; (void)qualifiers;
    return not_supported(instance, "fmi3GetIntervalDecimal");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions; (void)qualifiers;
    return not_supported(instance, "fmi3GetIntervalFraction");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return not_supported(instance, "fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return not_supported(instance, "fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    (void)valueReferences; (void)nValueReferences; (void)intervals;
    return not_supported(instance, "fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return not_supported(instance, "fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    (void)valueReferences; (void)nValueReferences; (void)shifts;
    return not_supported(instance, "fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)valueReferences; (void)nValueReferences; (void)counters; (void)resolutions;
    return not_supported(instance, "fmi3SetShiftFraction");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    if (instance == NULL) return fmi3Error;
    return fmi3OK; /* no discrete states */
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    if (core_require_mode(CORE(instance), "fmi3UpdateDiscreteStates", MODES(MODE_EVENT)) != CORE_OK) {
        return fmi3Error;
    }
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    return fmi3OK;
}

/* ---------------------------------------------------------------- Model Exchange */

static CoreStatus require_me(fmi3Instance instance, const char *function)
{
    if (instance == NULL) return CORE_ERROR;
    if (CORE(instance)->kind != KIND_MODEL_EXCHANGE) {
        return core_fail(CORE(instance), function, "only for Model Exchange");
    }
    return CORE_OK;
}

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    if (require_me(instance, "fmi3EnterContinuousTimeMode") != CORE_OK ||
        core_require_mode(CORE(instance), "fmi3EnterContinuousTimeMode", MODES(MODE_EVENT)) != CORE_OK) {
        return fmi3Error;
    }
    CORE(instance)->s.mode = MODE_CONTINUOUS_TIME;
    return fmi3OK;
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    if (require_me(instance, "fmi3CompletedIntegratorStep") != CORE_OK ||
        core_require_mode(CORE(instance), "fmi3CompletedIntegratorStep", MODES(MODE_CONTINUOUS_TIME)) != CORE_OK) {
        return fmi3Error;
    }
    *enterEventMode = fmi3False;
    *terminateSimulation = fmi3False;
    return fmi3OK;
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    if (require_me(instance, "fmi3SetTime") != CORE_OK) return fmi3Error;
    return STATUS(core_set_time(CORE(instance), time));
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    if (require_me(instance, "fmi3SetContinuousStates") != CORE_OK) return fmi3Error;
    return STATUS(core_set_states(CORE(instance), continuousStates, nContinuousStates));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    if (require_me(instance, "fmi3GetContinuousStateDerivatives") != CORE_OK) return fmi3Error;
    return STATUS(core_get_derivatives(CORE(instance), derivatives, nContinuousStates));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators;
    if (require_me(instance, "fmi3GetEventIndicators") != CORE_OK) return fmi3Error;
    if (nEventIndicators != 0) {
        return STATUS(core_fail(CORE(instance), "fmi3GetEventIndicators", "this FMU has no event indicators"));
    }
    return fmi3OK;
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    if (require_me(instance, "fmi3GetContinuousStates") != CORE_OK) return fmi3Error;
    return STATUS(core_get_states(CORE(instance), continuousStates, nContinuousStates));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    if (require_me(instance, "fmi3GetNominalsOfContinuousStates") != CORE_OK) return fmi3Error;
    return STATUS(core_get_nominals(CORE(instance), nominals, nContinuousStates));
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    if (instance == NULL) return fmi3Error;
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    if (instance == NULL) return fmi3Error;
    *nContinuousStates = N_STATES;
    return fmi3OK;
}

/* ---------------------------------------------------------------- Co-Simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    return not_supported(instance, "fmi3EnterStepMode"); /* event mode is not used in Co-Simulation */
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[], fmi3Float64 values[],
                                    size_t nValues)
{
    (void)valueReferences; (void)nValueReferences; (void)orders; (void)values; (void)nValues;
    return not_supported(instance, "fmi3GetOutputDerivatives");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint, fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *eventHandlingNeeded,
                      fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    fmi3Status status;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (instance == NULL) return fmi3Error;
    if (CORE(instance)->kind != KIND_CO_SIMULATION) {
        return STATUS(core_fail(CORE(instance), "fmi3DoStep", "only for Co-Simulation"));
    }
    status = STATUS(core_do_step(CORE(instance), currentCommunicationPoint, communicationStepSize));
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    *lastSuccessfulTime = CORE(instance)->s.time;
    return status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    return not_supported(instance, "fmi3ActivateModelPartition");
}
