"""Pure design functions: a plant model in, a frozen design out; controllers built from designs."""

from designs.linear_model import LinearModel, discretize
from designs.lqr import LQRDesign, bryson, dlqr, lqr
from designs.linearize import linearize, linearize_fmu
from designs.lqi import IntegralLQRDesign, lqi
from designs.kalman import KalmanDesign, KalmanFilter, kalman
from designs.pole_placement import PolePlacementDesign, place
from designs.analysis import (Margins, closed_loop_poles, integral_margins, loop_margins, margins, pid_loop,
                              pid_margins, sampled_margins)
from designs.loops import (LinearLaw, SampledLoop, integral_law, lqg_law, pid_law, sampled_loop,
                           state_feedback_law)
from designs.pid import CascadePIDTuning, PIDGains, default_cascade_tuning
from designs.controllers import LQGController, LQIController, PIDController, StateFeedbackController

__all__ = ["LinearModel", "discretize", "LQRDesign", "bryson", "dlqr", "lqr"]
__all__ += [
    "linearize", "linearize_fmu", "IntegralLQRDesign", "lqi", "KalmanDesign", "KalmanFilter", "kalman",
    "PolePlacementDesign", "place", "Margins", "closed_loop_poles", "integral_margins", "loop_margins", "margins",
    "pid_loop", "pid_margins", "sampled_margins", "LinearLaw", "SampledLoop", "integral_law", "lqg_law",
    "pid_law", "sampled_loop", "state_feedback_law",
    "CascadePIDTuning", "PIDGains", "default_cascade_tuning",
    "LQGController", "LQIController", "PIDController", "StateFeedbackController",
]

from designs.mpc import MPCDesign, QPLayout, mpc_design
from designs.mpc_osqp import MPCSolverError, OsqpMPC
from designs.mpc_active_set import ActiveSetMPC
from designs.mpc_cvxpy import CvxpyMPC, cvxpy_first_move
from designs.nmpc_casadi import NonlinearMPC

__all__ += ["MPCDesign", "QPLayout", "mpc_design", "MPCSolverError", "OsqpMPC", "ActiveSetMPC", "CvxpyMPC", "cvxpy_first_move",
            "NonlinearMPC"]
