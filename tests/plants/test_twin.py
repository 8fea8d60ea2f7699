"""The C plant equals its CasADi twin: derivatives and Jacobians at 100 random cases, FMI 2 and 3."""

from __future__ import annotations

import numpy as np
import pytest

from plants.casadi_model import cartpole_model
from plants.params import CartPoleParams

RTOL = 1e-9


def close(actual, expected, rtol=RTOL):
    """Relative agreement, measured against the largest entry (entries may cancel to ~0)."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    scale = max(np.max(np.abs(expected)), 1e-300)
    return np.max(np.abs(actual - expected)) <= rtol * scale


def test_derivatives_and_jacobians_equal_casadi_fmi2(me2, cartpole_cases):
    twin = cartpole_model()
    for params, x, u in cartpole_cases:
        p = CartPoleParams(**params).as_vector()
        me2.configure(params, x, u)
        dx = me2.derivatives()
        expected = twin.rhs(x, u, p)
        assert np.allclose(dx, expected, rtol=RTOL, atol=0), (params, x, u, dx, expected)
        A, B = me2.jacobians()
        A_ref, B_ref = twin.jacobians(x, u, p)
        assert close(A, A_ref), (params, x, u, A, A_ref)
        assert close(B, B_ref), (params, x, u, B, B_ref)


def test_states_set_in_continuous_time_mode(me2, cartpole_cases):
    """SetContinuousStates + SetReal(inputs) without re-initialization gives the twin's derivatives."""
    twin = cartpole_model()
    params, _, _ = cartpole_cases[0]
    p = CartPoleParams(**params).as_vector()
    me2.configure(params)
    for _, x, u in cartpole_cases[:20]:
        me2.set_states(list(x))
        me2.set(dict(zip(me2.inputs, u)))
        assert np.allclose(me2.derivatives(), twin.rhs(x, u, p), rtol=RTOL, atol=0)


def test_fmi3_equals_casadi(me3, cartpole_cases):
    twin = cartpole_model()
    for params, x, u in cartpole_cases[:25]:
        p = CartPoleParams(**params).as_vector()
        me3.configure(params, x, u)
        assert np.allclose(me3.derivatives(), twin.rhs(x, u, p), rtol=RTOL, atol=0)
        A, B = me3.jacobians()
        A_ref, B_ref = twin.jacobians(x, u, p)
        assert close(A, A_ref) and close(B, B_ref)


def test_fmi3_adjoint_is_transpose_of_directional(me3, cartpole_cases):
    params, x, u = cartpole_cases[1]
    me3.configure(params, x, u)
    A, B = me3.jacobians()
    jac = np.hstack([A, B])
    unknowns = [me3.vr[f"der({s})"] for s in me3.states]
    knowns = [me3.vr[n] for n in me3.states + me3.inputs]
    seed = np.arange(1.0, len(unknowns) + 1.0)
    adjoint = me3.fmu.getAdjointDerivative(unknowns, knowns, list(seed), nSensitivity=len(knowns))
    np.testing.assert_allclose(adjoint, jac.T @ seed, rtol=1e-12)


def test_outputs_have_identity_jacobian(me2, cartpole_cases):
    """Outputs are the states: d y / d x = I, d y / d u = 0."""
    params, x, u = cartpole_cases[2]
    me2.configure(params, x, u)
    outputs = [me2.vr[s] for s in me2.states]
    knowns = [me2.vr[n] for n in me2.states + me2.inputs]
    jac = np.array([me2.fmu.getDirectionalDerivative(outputs, knowns, list(np.eye(len(knowns))[j]))
                    for j in range(len(knowns))]).T
    np.testing.assert_array_equal(jac, np.hstack([np.eye(4), np.zeros((4, 3))]))


def test_jacobian_sparsity_within_declared_dependencies(me2, cartpole_cases):
    """Entries outside modelDescription's <Derivatives> dependencies are exactly zero."""
    knowns = me2.states + me2.inputs
    declared = {d.variable.name: {v.name for v in d.dependencies} for d in me2.md.derivatives}
    for params, x, u in cartpole_cases[:10]:
        me2.configure(params, x, u)
        jac = np.hstack(me2.jacobians())
        for i, state in enumerate(me2.states):
            for j, known in enumerate(knowns):
                if known not in declared[f"der({state})"]:
                    assert jac[i, j] == 0.0, (state, known)


@pytest.mark.parametrize("J", [0.0, 0.02])
def test_linearization_at_upright_is_the_textbook_one(me2, J):
    """At upright rest with no friction: A[1,2] = -m^2 l^2 g / D, A[3,2] = (M+m) m g l / D."""
    M, m, l, g = 1.0, 0.1, 0.5, 9.81
    me2.configure({"J": J})
    A, B = me2.jacobians()
    D = (M + m) * (m * l**2 + J) - (m * l) ** 2
    np.testing.assert_allclose(A[1, 2], -(m * l) ** 2 * g / D, rtol=1e-12)
    np.testing.assert_allclose(A[3, 2], (M + m) * m * g * l / D, rtol=1e-12)
    np.testing.assert_allclose(B[1, 0], (m * l**2 + J) / D, rtol=1e-12)
    np.testing.assert_allclose(B[3, 0], -m * l / D, rtol=1e-12)


def test_jacobians_belong_to_the_model_that_is_asked():
    """Many short-lived models with other right-hand sides (a sweep builds such models): each
    gets the Jacobian of its own f, never a dead model's whose memory address it reuses."""
    import dataclasses
    import gc

    import casadi as ca

    base = cartpole_model()
    xs, us, ps = ca.SX.sym("x", 4), ca.SX.sym("u", 3), ca.SX.sym("p", 7)
    x, u = np.zeros(4), np.zeros(3)
    for k in range(1, 101):
        model = dataclasses.replace(base, f=ca.Function("scaled", [xs, us, ps], [float(k) * xs]))
        A, B = model.jacobians(x, u)
        np.testing.assert_array_equal(A, k * np.eye(4))
        np.testing.assert_array_equal(B, np.zeros((4, 3)))
        del model
        gc.collect()
