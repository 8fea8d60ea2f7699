/*
 * What every exported controller shares (the C files of designs/c, sampled model kind of plants/fmi).
 *
 * Inputs: u[0 .. NY-1] the measured plant variables in the design's state order, u[U_ref]
 * the cart-position setpoint [m]. Output: y[Y_F] the force [N], saturated to +-u_max inside.
 * The sizes (NX states of the design model, NY measured) are constants of the variable table.
 */
#ifndef CONTROLLER_H
#define CONTROLLER_H

#include "fmu_model.h"

/* Position of the cart position (the state the setpoint moves) in the design's state order. */
#define REF_STATE 0

static inline double clip(double value, double lo, double hi)
{
    return value < lo ? lo : (value > hi ? hi : value);
}

static inline double sign(double value)
{
    return value > 0.0 ? 1.0 : (value < 0.0 ? -1.0 : 0.0);
}

#endif /* CONTROLLER_H */
