/*
 * Version-neutral core of our FMI glue, shared by every plant.
 *
 * A plant is a folder with a variable table (model.toml, from which
 * model_variables.h/.c are generated) and a model.c that implements only the
 * equations declared in fmu_model.h. This core owns the instance data, the
 * mode checks, input validation, the fixed-step RK4 of Co-Simulation, the
 * directional derivatives and the logging. fmi2_glue.c and fmi3_glue.c map
 * the two FMI versions onto it.
 */
#ifndef FMU_CORE_H
#define FMU_CORE_H

#include <stddef.h>

#include "fmu_model.h"

/* Same numbering as fmi2Status and fmi3Status. */
typedef enum {
    CORE_OK = 0,
    CORE_WARNING = 1,
    CORE_DISCARD = 2,
    CORE_ERROR = 3,
    CORE_FATAL = 4
} CoreStatus;

typedef enum {
    MODE_INSTANTIATED,
    MODE_INITIALIZATION,
    MODE_EVENT,
    MODE_CONTINUOUS_TIME,
    MODE_STEP,
    MODE_TERMINATED,
    MODE_ERROR
} Mode;

typedef enum { KIND_MODEL_EXCHANGE, KIND_CO_SIMULATION } InterfaceKind;

/* Everything that an FMU state snapshot (get/set FMU state) must restore. */
typedef struct {
    double time;            /* [s] */
    double x[N_STATES];
    double u[N_INPUTS_ALLOC];
    double p[N_PARAMETERS_ALLOC];
    double dx[N_STATES];    /* cached derivatives, valid when dx_valid */
    int dx_valid;
    Mode mode;
} ModelState;

/* How the core hands a finished message to the FMI-version specific logger. */
typedef void (*CoreLogger)(void *glue, CoreStatus status, const char *category, const char *message);

typedef struct {
    ModelState s;
    InterfaceKind kind;
    int logging_on;
    char instance_name[128];
    CoreLogger logger;
    void *glue;             /* owned by the FMI-version glue (callbacks, environment) */
} Instance;

/* Lifecycle */
void core_init(Instance *inst, InterfaceKind kind, const char *instance_name, int logging_on,
               CoreLogger logger, void *glue);
void core_reset(Instance *inst);
CoreStatus core_enter_initialization(Instance *inst, double start_time);
CoreStatus core_exit_initialization(Instance *inst);
CoreStatus core_terminate(Instance *inst);

/* Logging: errors are always passed on, other messages only when logging is on. */
void core_log(Instance *inst, CoreStatus status, const char *category, const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 4, 5)))
#endif
    ;

/* Failure that leaves the instance unusable until reset (FMI: Error state). */
CoreStatus core_fail(Instance *inst, const char *function, const char *format, ...)
#if defined(__GNUC__)
    __attribute__((format(printf, 3, 4)))
#endif
    ;

/* Values by value reference */
CoreStatus core_get_float64(Instance *inst, const unsigned int vr[], size_t n, double values[]);
CoreStatus core_set_float64(Instance *inst, const unsigned int vr[], size_t n, const double values[]);

/* Model Exchange */
CoreStatus core_set_time(Instance *inst, double time);
CoreStatus core_set_states(Instance *inst, const double x[], size_t n);
CoreStatus core_get_states(Instance *inst, double x[], size_t n);
CoreStatus core_get_derivatives(Instance *inst, double dx[], size_t n);
CoreStatus core_get_nominals(Instance *inst, double nominals[], size_t n);

/* Co-Simulation: n = ceil(h / h_int) equal RK4 sub-steps, time t_comm + k h / n. */
CoreStatus core_do_step(Instance *inst, double current_communication_point, double step_size);

/* Jacobian products: sensitivity = J seed (directional) or J^T seed (adjoint), with J the
 * partial derivative of the unknowns (state derivatives or states/outputs) with respect to
 * the knowns (states or inputs). */
CoreStatus core_directional_derivative(Instance *inst, const unsigned int unknowns[], size_t n_unknowns,
                                       const unsigned int knowns[], size_t n_knowns,
                                       const double seed[], double sensitivity[], int adjoint);

/* Mode guard: returns CORE_OK when the instance is in one of the allowed modes. */
CoreStatus core_require_mode(Instance *inst, const char *function, unsigned int allowed_modes);
#define MODES(m) (1u << (m))
#define ANY_MODE 0xFFFFu

#endif /* FMU_CORE_H */
