"""Co-Simulation: fixed RK4 sub-steps (n = ceil(h / h_int)), no time drift, CS == ME, energy conserved."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plants.casadi_model import cartpole_model
from plants.params import CartPoleParams


def rk4(f, x, h, n):
    """n classical RK4 steps of size h / n of x' = f(x)."""
    x = np.array(x, dtype=float)
    dt = h / n
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def energy(x, p: CartPoleParams):
    """Kinetic + potential energy [J] of the frictionless cart-pole (pivot height = 0)."""
    _, v, theta, omega = x
    kinetic = 0.5 * (p.M + p.m) * v**2 + p.m * p.l * math.cos(theta) * v * omega + 0.5 * (p.m * p.l**2 + p.J) * omega**2
    return kinetic + p.m * p.g * p.l * math.cos(theta)


X0 = [0.1, -0.3, 2.5, 1.0]  # a large swing, far from any linearization
U = [2.0, -0.5, 0.1]


@pytest.mark.parametrize("h, h_int, n", [(0.12, 0.05, 3), (0.1, 0.05, 2), (0.01, 1e-3, 10), (0.0025, 1e-3, 3)])
def test_do_step_uses_ceil_h_over_h_int_equal_substeps(cs2, h, h_int, n):
    twin = cartpole_model()
    p = CartPoleParams().as_vector()
    cs2.configure({"h_int": h_int}, X0, U)
    cs2.do_step(0.0, h)
    x_fmu = cs2.get(cs2.states)
    expected = rk4(lambda x: twin.rhs(x, U, p), X0, h, n)
    np.testing.assert_allclose(x_fmu, expected, rtol=1e-12, atol=1e-13)
    if h_int > 0.01:  # sub-steps this large make n - 1 and n + 1 distinguishable
        for wrong in (n - 1, n + 1):
            if wrong >= 1:
                assert np.max(np.abs(x_fmu - rk4(lambda x: twin.rhs(x, U, p), X0, h, wrong))) > 1e-8


def test_time_follows_the_communication_points_without_drift(cs2):
    h, t0, steps = 0.01, 0.3, 2000
    cs2.configure({}, [0.0, 0.0, 0.05, 0.0], start_time=t0)
    for k in range(steps):
        cs2.do_step(t0 + k * h, h)
    assert cs2.get(["time"])[0] == pytest.approx(t0 + steps * h, abs=1e-12)


def test_cs_equals_me_integrated_with_the_same_rk4(cs2, me2):
    """CS trajectory == RK4 (same sub-steps) over the FMU's own ME derivatives, 200 steps."""
    params = {"b_cart": 0.2, "b_pole": 0.01, "J": 0.003, "h_int": 2e-3}
    inputs = lambda k: [3.0 * math.sin(0.05 * k), 0.2, -0.05 * math.cos(0.1 * k)]
    h, steps = 0.01, 200
    cs2.configure(params, X0)
    me2.configure(params, X0)

    def f_me(x, u):
        me2.set_states(list(x))
        me2.set(dict(zip(me2.inputs, u)))
        return me2.derivatives()

    x_me = np.array(X0)
    for k in range(steps):
        u = inputs(k)
        cs2.set(dict(zip(cs2.inputs, u)))
        cs2.do_step(k * h, h)
        x_me = rk4(lambda x: f_me(x, u), x_me, h, 5)
    np.testing.assert_allclose(cs2.get(cs2.states), x_me, rtol=1e-11, atol=1e-12)


@pytest.mark.parametrize("J", [0.0, 0.01])
def test_energy_is_conserved_without_input_and_friction(cs2, J):
    p = CartPoleParams(J=J)
    cs2.configure({"J": J, "h_int": 1e-3}, X0)
    e0 = energy(X0, p)
    h, drift = 0.01, 0.0
    for k in range(500):  # 5 s of large swings
        cs2.do_step(k * h, h)
        drift = max(drift, abs(energy(cs2.get(cs2.states), p) - e0))
    assert drift < 1e-10 * abs(e0) + 1e-12  # measured: ~3e-13 J
    # the test can fail: with friction the same run loses energy
    cs2.configure({"J": J, "b_pole": 0.01}, X0)
    for k in range(100):
        cs2.do_step(k * h, h)
    assert energy(cs2.get(cs2.states), p) < e0 - 1e-4


def test_fmi3_cs_equals_fmi2_cs(cs2, cs3):
    for fmu in (cs2, cs3):
        fmu.configure({"m": 0.3}, X0, U)
        for k in range(50):
            fmu.do_step(k * 0.02, 0.02)
    np.testing.assert_array_equal(cs2.get(cs2.states), cs3.get(cs3.states))


def test_fmu_state_snapshot_restores_the_run(cs2):
    cs2.configure({}, X0, U)
    cs2.do_step(0.0, 0.05)
    state = cs2.fmu.getFMUstate()
    cs2.do_step(0.05, 0.05)
    after = cs2.get(cs2.states)
    cs2.fmu.setFMUstate(state)
    cs2.do_step(0.05, 0.05)
    np.testing.assert_array_equal(cs2.get(cs2.states), after)
    serialized = cs2.fmu.serializeFMUstate(state)
    restored = cs2.fmu.deSerializeFMUstate(serialized)
    cs2.fmu.setFMUstate(restored)
    cs2.do_step(0.05, 0.05)
    np.testing.assert_array_equal(cs2.get(cs2.states), after)
    cs2.fmu.freeFMUstate(state)
    cs2.fmu.freeFMUstate(restored)
