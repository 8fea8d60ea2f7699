"""plants/cartpole/CartPole.mo, compiled by rumoca to CasADi, equals the FMU's derivatives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rumoca

MODELICA = Path(__file__).resolve().parents[2] / "plants" / "cartpole" / "CartPole.mo"


@pytest.fixture(scope="module")
def modelica_ode():
    model = rumoca.Session().load(str(MODELICA), model="CartPole")
    return model.to_casadi()


def test_modelica_interface_matches_the_fmu(modelica_ode, me2):
    assert modelica_ode.state_names == me2.states
    assert modelica_ode.input_names == me2.inputs
    defaults = {v.name: float(v.start) for v in me2.md.modelVariables if v.causality == "parameter"}
    assert dict(zip(modelica_ode.parameter_names, modelica_ode.default_parameters)) == \
        {name: defaults[name] for name in modelica_ode.parameter_names}
    # the FMU's own RK4 step, and its initial-state parameters (Modelica sets start values instead)
    assert set(defaults) - set(modelica_ode.parameter_names) == {"h_int", "x0", "v0", "theta0", "omega0"}


def test_modelica_derivatives_equal_the_fmu(modelica_ode, me2, cartpole_cases):
    for params, x, u in cartpole_cases[:30]:
        me2.configure(params, x, u)
        p = [params[name] for name in modelica_ode.parameter_names]
        expected = np.array(modelica_ode.rhs(0.0, x, u, p)).ravel()
        np.testing.assert_allclose(me2.derivatives(), expected, rtol=1e-9, atol=0)
