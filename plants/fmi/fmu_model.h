/*
 * What a model's C file implements: only its equations.
 *
 * The sizes, value references and the index constants X_<state>, U_<input>,
 * Y_<output>, Z_<discrete state>, P_<parameter> come from model_variables.h,
 * generated from the model's variable table (model.toml). The start values,
 * bounds and names live in the generated model_variables.c; the glue validates
 * every value against them before the model sees it, so the model may assume
 * finite inputs and parameters within their declared bounds.
 *
 * Two kinds of model share the glue (MODEL_KIND in model_variables.h):
 *
 * - continuous (MODEL_KIND_CONTINUOUS): an explicit ODE dx = f(x, u, p); its
 *   states are its outputs; Co-Simulation integrates it with fixed-step RK4
 *   (fmu_continuous.c). A plant.
 * - sampled (MODEL_KIND_SAMPLED): a discrete-time system with its own sample
 *   period T (a parameter); at every sample instant t0 + n T it computes its
 *   outputs y = g(u, p, z) and then advances its discrete state z once; between
 *   samples its outputs hold (fmu_sampled.c). A controller.
 */
#ifndef FMU_MODEL_H
#define FMU_MODEL_H

#include "model_variables.h"

#define MODEL_KIND_CONTINUOUS 1
#define MODEL_KIND_SAMPLED 2

#if MODEL_KIND == MODEL_KIND_CONTINUOUS
/* Right-hand side dx = f(x, u, p) of the explicit ODE. */
void model_derivatives(const double x[N_STATES_ALLOC], const double u[N_INPUTS_ALLOC],
                       const double p[N_PARAMETERS_ALLOC], double dx[N_STATES_ALLOC]);

#if MODEL_HAS_JACOBIAN
/* Partial derivatives of f: dfdx[i][j] = d f_i / d x_j, dfdu[i][k] = d f_i / d u_k. */
void model_jacobian(const double x[N_STATES_ALLOC], const double u[N_INPUTS_ALLOC],
                    const double p[N_PARAMETERS_ALLOC], double dfdx[N_STATES_ALLOC][N_STATES_ALLOC],
                    double dfdu[N_STATES_ALLOC][N_INPUTS_ALLOC]);
#endif
#endif

#if MODEL_KIND == MODEL_KIND_SAMPLED
/* When initialization ends: the discrete states' values before the first sample (their
 * table start values are already in z; the model may derive others from p and u). Returns
 * 0, or a non-zero code when the parameters cannot be used (the glue then fails). */
int model_initialize(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                     double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC]);

/* At a sample instant: the outputs from the inputs held at that instant. */
int model_output(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                 const double z[N_DISCRETE_ALLOC], double y[N_OUTPUTS_ALLOC], double work[MODEL_WORK_ALLOC]);

/* Right after model_output at the same instant: z advances once, knowing the outputs. */
void model_update(const double u[N_INPUTS_ALLOC], const double p[N_PARAMETERS_ALLOC],
                  const double y[N_OUTPUTS_ALLOC], double z[N_DISCRETE_ALLOC], double work[MODEL_WORK_ALLOC]);
#endif

/* The generated variable table (model_variables.c), indexed by value reference. */
typedef enum {
    VAR_TIME,
    VAR_STATE,       /* continuous state (also an output) */
    VAR_DERIVATIVE,  /* its time derivative */
    VAR_INPUT,
    VAR_OUTPUT,      /* output of a sampled model, held between samples */
    VAR_DISCRETE,    /* discrete state of a sampled model (a local variable) */
    VAR_PARAMETER
} VariableKind;

typedef struct {
    const char *name;
    VariableKind kind;
    int index;          /* position in x, dx, u, y, z or p */
    double min;         /* lower bound, -HUGE_VAL when none */
    int min_exclusive;  /* 1: the value must be > min, 0: >= min */
    double max;         /* upper bound, HUGE_VAL when none */
} VariableInfo;

extern const VariableInfo MODEL_VARIABLES[N_VALUE_REFERENCES];
extern const double MODEL_START_STATES[N_STATES_ALLOC];
extern const double MODEL_START_INPUTS[N_INPUTS_ALLOC];
extern const double MODEL_START_OUTPUTS[N_OUTPUTS_ALLOC];
extern const double MODEL_START_DISCRETE[N_DISCRETE_ALLOC];
extern const double MODEL_START_PARAMETERS[N_PARAMETERS_ALLOC];
extern const double MODEL_NOMINAL_STATES[N_STATES_ALLOC];
/* Per state: index in p of the parameter holding its initial value, or -1. */
extern const int MODEL_STATE_INITIAL_PARAMETER[N_STATES_ALLOC];

#endif /* FMU_MODEL_H */
