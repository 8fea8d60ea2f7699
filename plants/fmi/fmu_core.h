/*
 * Version-neutral core of our FMI glue, shared by every model.
 *
 * A model is a folder with a variable table (model.toml, from which
 * model_variables.h/.c are generated) and C files that implement only the
 * equations declared in fmu_model.h. This core (fmu_core.c) owns the instance
 * data, the mode checks, value validation and the logging; the part that
 * depends on the model kind lives in one kind file linked next to it:
 * fmu_continuous.c (RK4 Co-Simulation, Model Exchange, directional
 * derivatives) or fmu_sampled.c (internal sample clock, held outputs).
 * fmi2_glue.c and fmi3_glue.c map the two FMI versions onto both.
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
    double x[N_STATES_ALLOC];
    int x_set[N_STATES_ALLOC]; /* state set by value reference since instantiation or reset */
    double u[N_INPUTS_ALLOC];
    double p[N_PARAMETERS_ALLOC];
    double dx[N_STATES_ALLOC]; /* cached derivatives, valid when dx_valid */
    int dx_valid;
    double y[N_OUTPUTS_ALLOC];  /* sampled model: outputs held since the last sample */
    double z[N_DISCRETE_ALLOC]; /* sampled model: discrete states */
    double u_latched[N_INPUTS_ALLOC]; /* sampled model: the inputs when initialization ended */
    double start_time;          /* sampled model: t0 of the sample clock t0 + n T [s] */
    long samples;               /* sampled model: samples taken so far (the next is n = samples) */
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
    double work[MODEL_WORK_ALLOC]; /* sampled model: scratch of model_output (not part of the FMU state) */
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

/* 1 when every v[0..n) is finite, else 0. */
int core_all_finite(const double *v, size_t n);

/* Values by value reference */
CoreStatus core_get_float64(Instance *inst, const unsigned int vr[], size_t n, double values[]);
CoreStatus core_set_float64(Instance *inst, const unsigned int vr[], size_t n, const double values[]);

/* ---- implemented by the kind file (fmu_continuous.c or fmu_sampled.c) ---- */

/* When initialization ends, after every value was validated. */
CoreStatus kind_exit_initialization(Instance *inst);
/* Value of a variable the kind computes (derivatives); called by core_get_float64. */
CoreStatus kind_derived_value(Instance *inst, const VariableInfo *var, double *value);

/* Model Exchange */
CoreStatus core_set_time(Instance *inst, double time);
CoreStatus core_set_states(Instance *inst, const double x[], size_t n);
CoreStatus core_get_states(Instance *inst, double x[], size_t n);
CoreStatus core_get_derivatives(Instance *inst, double dx[], size_t n);
CoreStatus core_get_nominals(Instance *inst, double nominals[], size_t n);

/* Co-Simulation. Continuous: n = ceil(h / h_int) equal RK4 sub-steps, time t_comm + k h / n.
 * Sampled: every sample instant t0 + n T in [t_comm, t_comm + h) is taken in order. */
CoreStatus core_do_step(Instance *inst, double current_communication_point, double step_size);

/* Jacobian products: sensitivity = J seed (directional) or J^T seed (adjoint), with J the
 * partial derivative of the unknowns (state derivatives or states/outputs) with respect to
 * the knowns (states or inputs). */
CoreStatus core_directional_derivative(Instance *inst, const unsigned int unknowns[], size_t n_unknowns,
                                       const unsigned int knowns[], size_t n_knowns,
                                       const double seed[], double sensitivity[], int adjoint);

/* Fails unless vr is a value reference of this model. */
CoreStatus core_check_vr(Instance *inst, const char *function, unsigned int vr);

/* Mode guard: returns CORE_OK when the instance is in one of the allowed modes. */
CoreStatus core_require_mode(Instance *inst, const char *function, unsigned int allowed_modes);
#define MODES(m) (1u << (m))
#define ANY_MODE 0xFFFFu

#endif /* FMU_CORE_H */
