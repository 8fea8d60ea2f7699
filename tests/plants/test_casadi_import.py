"""CasADi's own FMU import (casadi.DaeBuilder on the unzipped FMU) reproduces derivatives and Jacobian."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from plants.casadi_model import cartpole_model
from plants.params import CartPoleParams


@pytest.mark.parametrize("version", ["fmi2", "fmi3"])
def test_daebuilder_import_matches_the_twin(unzipped, cartpole_cases, version):
    twin = cartpole_model()
    for k, (params, _, _) in enumerate(cartpole_cases[:6]):
        dae = ca.DaeBuilder("CartPole", str(unzipped[version]))
        assert dae.x() == ["x", "v", "theta", "omega"] and dae.u() == ["F", "F_dist", "tau_dist"]
        if k == 0:
            assert dae.provides_directional_derivatives()
        for name, value in params.items():
            dae.set(name, value)
        f = dae.create("f", ["x", "u"], ["ode"])
        jac = dae.create("J_ode", ["x", "u"], ["jac_ode_x", "jac_ode_u"])
        p = CartPoleParams(**params).as_vector()
        for _, x, u in cartpole_cases[10 * k: 10 * k + 4]:
            np.testing.assert_allclose(np.array(f(x, u)).ravel(), twin.rhs(x, u, p), rtol=1e-9, atol=0)
            A, B = (np.array(m) for m in jac(x, u))
            A_ref, B_ref = twin.jacobians(x, u, p)
            # 1e-9 relative to the largest entry: finite differences would miss this by orders of magnitude
            assert np.max(np.abs(A - A_ref)) <= 1e-9 * np.max(np.abs(A_ref))
            assert np.max(np.abs(B - B_ref)) <= 1e-9 * np.max(np.abs(B_ref))
