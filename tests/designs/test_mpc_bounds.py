"""The linear MPCs on bounds keyed by variable (``plants.problem.Bound``): asymmetric, one-sided,
hard, and on an output through its rows of C and D, against the cvxpy statement of the same
problem (an independent assembly, solved by Clarabel), at random states where those bounds are
active at the optimum."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from designs import discretize, linearize
from designs.mpc import ClarabelReference, mpc_design
from designs.mpc_active_set import ActiveSetMPC
from designs.mpc_cvxpy import CvxpyMPC
from designs.mpc_osqp import OsqpMPC
from plants.casadi_model import cartpole_model
from plants.problem import Bound

DT = 0.02
Q = np.diag([4.0, 0.25, 100.0, 1.0])
R = 1.0 / 400.0
TOL_N = 1e-5          # the active-set kernel against Clarabel at 1e-8 (cvxpy's defaults here)
TOL_OSQP_N = 1e-4     # mpc-osqp: ADMM at eps 1e-7
#: a made-up output "tip" = x + 0.5 θ + 0.002 F (a position ahead of the cart, with feedthrough)
TIP_C, TIP_D = np.array([1.0, 0.0, 0.5, 0.0]), 0.002
BOUNDS = (Bound("x", -0.15, 0.6),                 # asymmetric about the operating point, soft
          Bound("theta", None, 0.35, soft=False),  # one-sided and hard
          Bound("tip", -0.25, 0.25))              # an output, soft


@pytest.fixture(scope="module")
def model_d():
    lin = discretize(linearize(cartpole_model()), DT)
    F = lin.input_names.index("F")
    D = np.zeros((1, lin.n_u))
    D[0, F] = TIP_D
    return dataclasses.replace(lin, C=np.vstack([lin.C, TIP_C]), D=np.vstack([lin.D, D]),
                               output_names=lin.output_names + ("tip",))


@pytest.fixture(scope="module")
def design(model_d):
    return mpc_design(model_d, 25, Q, R, 12.0, bounds=BOUNDS, control_input="F", reference_state="x")


def test_each_bound_becomes_its_signal(design):
    x, theta, tip = design.constraints
    assert (x.state_index, x.lower, x.upper, x.width, x.soft) == (0, -0.15, 0.6, 0.375, True)
    assert (theta.state_index, theta.lower, theta.upper, theta.soft) == (2, -np.inf, 0.35, False)
    assert tip.state_index is None and tip.soft
    np.testing.assert_array_equal(tip.c, TIP_C)
    assert tip.d[0] == TIP_D
    with pytest.raises(ValueError, match="symmetric soft bound"):
        design.soft_index          # the benchmarks' view exists only for symmetric soft state bounds


def test_first_moves_equal_the_cvxpy_statement_of_the_problem(design):
    """Random states, each bound active at the optimum at least twice: the moves of OSQP and of
    the active-set kernel equal cvxpy's (constraints written row by row from the bounds)."""
    rng = np.random.default_rng(7)
    oracle, ref = CvxpyMPC(design), ClarabelReference(design)
    osqp, active = OsqpMPC(design, on_failure="raise"), ActiveSetMPC(design, on_failure="raise")
    seen = {"x": 0, "theta": 0, "tip": 0}
    tried = 0
    while min(seen.values()) < 2:
        tried += 1
        assert tried < 300, seen
        x0 = np.array([0.5, 0.6, 0.2, 0.8]) * (2 * rng.random(4) - 1)
        _, status, z = ref.solve(x0)
        act = ref.active(z, x0)
        if not any(act[k] for k in seen):
            continue
        expected = oracle.solve(x0).u[0]
        osqp.reset(), active.reset()
        assert osqp.step(0.0, x0).u[0] == pytest.approx(expected, abs=TOL_OSQP_N)
        assert active.step(0.0, x0).u[0] == pytest.approx(expected, abs=TOL_N)
        for k in seen:
            seen[k] += int(act[k])


def test_the_hard_bound_holds_over_the_prediction(design):
    """At states where the one-sided hard bound θ ≤ 0.35 is active at the optimum, the kernel's
    predicted angles reach it and stay at or below it (a soft bound would be exceeded by its
    slack, as the soft bound on x is at some of them)."""
    rng = np.random.default_rng(11)
    ref = ClarabelReference(design)
    ctrl = ActiveSetMPC(design, on_failure="raise")
    hits = 0
    for _ in range(200):
        x0 = np.array([0.3, 0.6, 0.3, 1.2]) * (2 * rng.random(4) - 1)
        _, _, z = ref.solve(x0)
        if not ref.active(z, x0)["theta"]:
            continue
        ctrl.reset()
        peak = np.max(ctrl.step(0.0, x0).extras["x_pred"][1:, 2])
        assert 0.35 - 1e-6 <= peak <= 0.35 + 1e-7
        hits += 1
    assert hits >= 3
