/*
 * What a plant's model.c implements: only its equations.
 *
 * The sizes, value references and the index constants X_<state>, U_<input>,
 * P_<parameter> come from model_variables.h, generated from the plant's
 * variable table (model.toml). The start values, bounds and names live in the
 * generated model_variables.c; the glue validates every value against them
 * before the model sees it, so the model may assume finite inputs and
 * parameters within their declared bounds.
 */
#ifndef FMU_MODEL_H
#define FMU_MODEL_H

#include "model_variables.h"

/* Right-hand side dx = f(x, u, p) of the explicit ODE. */
void model_derivatives(const double x[N_STATES], const double u[N_INPUTS_ALLOC],
                       const double p[N_PARAMETERS_ALLOC], double dx[N_STATES]);

#if MODEL_HAS_JACOBIAN
/* Partial derivatives of f: dfdx[i][j] = d f_i / d x_j, dfdu[i][k] = d f_i / d u_k. */
void model_jacobian(const double x[N_STATES], const double u[N_INPUTS_ALLOC],
                    const double p[N_PARAMETERS_ALLOC], double dfdx[N_STATES][N_STATES],
                    double dfdu[N_STATES][N_INPUTS_ALLOC]);
#endif

/* The generated variable table (model_variables.c), indexed by value reference. */
typedef enum {
    VAR_TIME,
    VAR_STATE,
    VAR_DERIVATIVE,
    VAR_INPUT,
    VAR_PARAMETER
} VariableKind;

typedef struct {
    const char *name;
    VariableKind kind;
    int index;          /* position in x, dx, u or p */
    double min;         /* lower bound, -HUGE_VAL when none */
    int min_exclusive;  /* 1: the value must be > min, 0: >= min */
    double max;         /* upper bound, HUGE_VAL when none */
} VariableInfo;

extern const VariableInfo MODEL_VARIABLES[N_VALUE_REFERENCES];
extern const double MODEL_START_STATES[N_STATES];
extern const double MODEL_START_INPUTS[N_INPUTS_ALLOC];
extern const double MODEL_START_PARAMETERS[N_PARAMETERS_ALLOC];
extern const double MODEL_NOMINAL_STATES[N_STATES];

#endif /* FMU_MODEL_H */
