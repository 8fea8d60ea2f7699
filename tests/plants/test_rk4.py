"""The one RK4 shared by the NMPC, the benchmark and the design tests."""

import casadi as ca
import numpy as np
import pytest

from plants.casadi_model import cartpole_model, rk4


def test_rk4_on_a_linear_ode_is_the_fourth_order_taylor_polynomial():
    """For ẋ = a x one RK4 step multiplies x by 1 + z + z²/2 + z³/6 + z⁴/24 with z = a h."""
    a, dt, n = -3.0, 0.2, 4
    z = a * dt / n
    step = 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    x1 = rk4(lambda x, u, p: p * x + u, 1.0, 0.0, a, dt, n)
    assert x1 == pytest.approx(step**n, rel=1e-14)
    assert abs(x1 - np.exp(a * dt)) < 1e-5          # and close to the exact solution


def test_rk4_works_on_casadi_symbols_and_matches_numbers():
    model = cartpole_model()
    x = ca.SX.sym("x", 4)
    u = ca.SX.sym("u", 3)
    f = ca.Function("step", [x, u], [rk4(model.f, x, u, model.params.as_vector(), 0.02, 2)])
    x0, u0 = np.array([0.1, -0.2, 0.3, 0.4]), np.array([1.0, 0.5, -0.1])
    num = rk4(lambda xx, uu, pp: model.rhs(xx, uu, pp), x0, u0, model.params.as_vector(), 0.02, 2)
    assert np.allclose(np.asarray(f(x0, u0)).ravel(), num, rtol=1e-13, atol=1e-15)


def test_rk4_rejects_zero_substeps():
    with pytest.raises(ValueError, match="substeps must be >= 1"):
        rk4(lambda x, u, p: x, 1.0, 0.0, None, 0.1, 0)
