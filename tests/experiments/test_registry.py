"""What the registry records about a design it built."""

from __future__ import annotations

import numpy as np
import pytest

from designs import discretize, linearize
from designs.nmpc_casadi import DEFAULT_SOLVER, SOLVERS
from experiments.registry import KINDS, DesignContext
from plants import cartpole_model
from plants.interface import cartpole_interface
from plants.problem import Problem, bounds_from_constraints


@pytest.fixture(scope="module")
def ctx() -> DesignContext:
    model = cartpole_model()
    lin = linearize(model, inputs=("F",))
    problem = Problem(plant=cartpole_interface(), Q=np.diag([4.0, 0.25, 100.0, 1.0]), R=[[1 / 400]],
                      bounds=bounds_from_constraints({"force": 20.0, "track": 1.0}, control_input="F",
                                                     position="x", angle="theta", op={}))
    return DesignContext(linear=lin, linear_d=discretize(lin, 0.02), nonlinear=model, control_period=0.02,
                         reference=None, problem=problem)


@pytest.mark.parametrize("solver", [None, "ipopt"])
def test_nmpc_design_records_the_solver_it_uses(ctx, solver):
    params = {"Q": None, "R": None, "horizon": 5, "solver": solver, "on_failure": "fallback_lqr"}
    built = KINDS["nmpc-casadi"].factory(ctx, params)
    expected = DEFAULT_SOLVER if solver is None else solver
    assert expected in SOLVERS
    assert built.design["solver"] == expected == built.controller.solver_name
    # the retry chain, without the primary solver
    chain = "sqp-osqp, ipopt" if solver is None else "sqp-osqp"
    assert built.design["retry_solver"] == chain == ", ".join(built.controller.retry_solvers)
