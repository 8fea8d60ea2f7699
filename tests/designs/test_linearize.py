"""Linearization of the CasADi twin (the FMU path is in test_linearize_fmu.py)."""

import numpy as np
import pytest

from designs import LinearModel, discretize, linearize
from plants.params import CartPoleParams
from plants.casadi_model import cartpole_model


def test_upright_equals_seed_matrices(lin, seed_AB):
    A, B = seed_AB
    np.testing.assert_allclose(lin.A, A, atol=1e-12)
    np.testing.assert_allclose(lin.B, B, atol=1e-12)
    assert lin.dt == 0.0 and lin.input_names == ("F",) and lin.output_names == lin.state_names
    np.testing.assert_array_equal(lin.C, np.eye(4))


def test_jacobians_match_central_differences(twin):
    rng = np.random.default_rng(3)
    twin2 = cartpole_model(CartPoleParams(J=0.004, b_cart=0.3, b_pole=0.01))
    for model in (twin, twin2):
        x0 = rng.normal(size=4) * [0.5, 1.0, 0.8, 2.0]
        u0 = rng.normal(size=3)
        lm = linearize(model, x_op=x0, u_op=u0, inputs=("F", "F_dist", "tau_dist"), outputs=("x", "theta"))
        h = 1e-6
        for j in range(4):
            dx = np.zeros(4)
            dx[j] = h
            fd = (model.rhs(x0 + dx, u0) - model.rhs(x0 - dx, u0)) / (2 * h)
            np.testing.assert_allclose(lm.A[:, j], fd, atol=1e-7)
        for j in range(3):
            du = np.zeros(3)
            du[j] = h
            fd = (model.rhs(x0, u0 + du) - model.rhs(x0, u0 - du)) / (2 * h)
            np.testing.assert_allclose(lm.B[:, j], fd, atol=1e-7)
        assert lm.output_names == ("x", "theta") and lm.C.shape == (2, 4)


def test_input_selection_and_op_values(twin):
    lm = linearize(twin, inputs=("F_dist",), u_op=[0.0])
    np.testing.assert_allclose(lm.B, linearize(twin).B)  # F_dist enters like F
    with pytest.raises(ValueError, match="inputs: unknown name"):
        linearize(twin, inputs=("force",))
    with pytest.raises(ValueError, match="x_op must have 4 entries"):
        linearize(twin, x_op=[0.0, 0.0])
    with pytest.raises(ValueError, match="u_op has non-finite"):
        linearize(twin, u_op=[np.nan])
    with pytest.raises(ValueError, match="outputs: unknown name"):
        linearize(twin, outputs=("phi",))


def test_discretize_matches_python_control(lin):
    import control

    d = discretize(lin, 0.02)
    sysd = control.c2d(control.ss(lin.A, lin.B, lin.C, lin.D), 0.02, method="zoh")
    np.testing.assert_allclose(d.A, sysd.A, atol=1e-12)
    np.testing.assert_allclose(d.B, sysd.B, atol=1e-12)
    assert d.dt == 0.02 and isinstance(d, LinearModel)
    with pytest.raises(ValueError, match="already discrete"):
        discretize(d, 0.02)
    with pytest.raises(ValueError, match="dt must be > 0"):
        discretize(lin, 0.0)


def test_linear_model_validation(lin):
    from dataclasses import replace

    with pytest.raises(ValueError, match="LinearModel.A has non-finite"):
        replace(lin, A=np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="LinearModel.B has shape"):
        replace(lin, B=np.ones((3, 1)))
    with pytest.raises(ValueError, match="x_op"):
        replace(lin, x_op=np.zeros(3))
    with pytest.raises(ValueError, match="names do not match"):
        replace(lin, state_names=("a", "b"))
    with pytest.raises(ValueError, match="dt must be >= 0"):
        replace(lin, dt=-1.0)
    m = replace(lin, x_op=[0.0, 0.0, 0.0, 0.0])  # lists are coerced to float arrays
    assert m.x_op.dtype == float
    with pytest.raises(ValueError, match="output 'q' is not a state"):
        lin.with_outputs(("q",))
