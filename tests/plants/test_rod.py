"""The rod-on-cart test FMU: same glue, other names, its own equations (pivot-inertia form)."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from plants.casadi_model import cartpole_model
from plants.params import CartPoleParams


def as_cartpole(cart_mass: float, rod_mass: float, rod_length: float) -> CartPoleParams:
    """A uniform rod is a cart-pole with l = L / 2 and J = m L^2 / 12."""
    return CartPoleParams(M=cart_mass, m=rod_mass, l=rod_length / 2, J=rod_mass * rod_length**2 / 12)


def test_rod_interface(rod_me):
    assert rod_me.states == ["s", "s_dot", "phi", "phi_dot"]
    assert rod_me.inputs == ["u", "u_dist"]
    assert rod_me.parameters == ["cart_mass", "rod_mass", "rod_length", "h_int"]
    start = {v.name: float(v.start) for v in rod_me.md.modelVariables if v.causality == "parameter"}
    assert start == {"cart_mass": 1.0, "rod_mass": 0.1, "rod_length": 1.0, "h_int": 1e-3}
    assert not rod_me.md.modelExchange.providesDirectionalDerivative


def test_rod_derivatives_equal_the_cartpole_twin(rod_me):
    rng = np.random.default_rng(7)
    twin = cartpole_model()
    for _ in range(50):
        geometry = dict(cart_mass=rng.uniform(0.3, 3), rod_mass=rng.uniform(0.02, 1), rod_length=rng.uniform(0.1, 2))
        x = rng.uniform(-3, 3, 4)
        u = rng.uniform(-10, 10, 2)
        rod_me.configure(geometry, x, u)
        expected = twin.rhs(x, [u[0], u[1], 0.0], as_cartpole(**geometry).as_vector())
        np.testing.assert_allclose(rod_me.derivatives(), expected, rtol=1e-9, atol=1e-12)


def test_rod_cs_follows_rk4_of_the_twin(rod_cs):
    twin = cartpole_model()
    p = as_cartpole(1.0, 0.1, 1.0).as_vector()
    x0, u = [0.0, 0.0, 0.2, 0.0], [0.5, -0.1]
    rod_cs.configure({}, x0, u)
    x = np.array(x0)
    h = 0.01
    for k in range(100):
        rod_cs.do_step(k * h, h)
        for _ in range(10):  # ceil(0.01 / 1e-3) sub-steps
            f = lambda z: twin.rhs(z, [u[0], u[1], 0.0], p)
            k1 = f(x); k2 = f(x + 5e-4 * k1); k3 = f(x + 5e-4 * k2); k4 = f(x + 1e-3 * k3)
            x = x + 1e-3 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(rod_cs.get(rod_cs.states), x, rtol=1e-10, atol=1e-12)


def test_rod_refuses_directional_derivatives_with_a_message(rod_me):
    rod_me.configure({})
    rod_me.messages.clear()
    with pytest.raises(FMICallException):
        rod_me.fmu.getDirectionalDerivative([rod_me.vr["der(s_dot)"]], [rod_me.vr["phi"]], [1.0])
    assert any("provides no Jacobian" in m for m in rod_me.messages)


def test_rod_rejects_bad_geometry(rod_cs):
    rod_cs.fmu.reset()
    rod_cs.messages.clear()
    with pytest.raises(FMICallException):
        rod_cs.set({"rod_length": -1.0})
    assert any("rod_length = -1 is not allowed: must be > 0" in m for m in rod_cs.messages)
