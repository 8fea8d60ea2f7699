/*
 * What every exported controller shares (the C files of designs/c, sampled model kind of plants/fmi).
 *
 * Inputs: u[0 .. NY-1] the measured plant variables in the design's order, u[U_ref] the
 * position setpoint (absolute, in the position unit). Output: y[Y_COMMAND], the command (named
 * as the plant input), saturated to +-u_max inside.
 * The sizes (NX states of the design model, NY measured) are constants of the variable table.
 */
#ifndef CONTROLLER_H
#define CONTROLLER_H

#include "fmu_model.h"

/* REF_STATE, the index of the position (the state the setpoint ref moves) in the design's
 * state order, is a constant of the variable table. */
/* The one output, the command, named as the plant's control input (so its enumerator varies). */
#define Y_COMMAND 0

#ifndef REF_STATE
#error "the variable table must define REF_STATE"
#endif

static inline double clip(double value, double lo, double hi)
{
    return value < lo ? lo : (value > hi ? hi : value);
}

static inline double sign(double value)
{
    return value > 0.0 ? 1.0 : (value < 0.0 ? -1.0 : 0.0);
}

#endif /* CONTROLLER_H */
