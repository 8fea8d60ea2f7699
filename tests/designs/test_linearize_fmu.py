"""Linearization of FMUs through Model Exchange: our CartPole and a differently named rod-on-cart."""

import numpy as np
import pytest
from fmpy import read_model_description

from designs import bryson, linearize, linearize_fmu, lqr
from plants.casadi_model import cartpole_model
from plants.params import CartPoleParams

STATES = ("x", "v", "theta", "omega")
#: Published in the seed article (quoted in issue 3) for its A, B with Bryson Q = diag(4, 0.25, 100, 1),
#: R = 1/400; given to two decimals, hence the 5e-3 tolerance below.
SEED_K = np.array([[-40.00, -48.59, -288.10, -50.62]])


@pytest.mark.parametrize("method", ["directional", "finite-difference"])
def test_cartpole_fmu_gives_the_seed_gain(cartpole_fmu, lin, method):
    assert read_model_description(str(cartpole_fmu)).modelExchange.providesDirectionalDerivative
    lm = linearize_fmu(cartpole_fmu, states=STATES, inputs=("F",), method=method)
    tol = 1e-12 if method == "directional" else 1e-6
    np.testing.assert_allclose(lm.A, lin.A, atol=tol)
    np.testing.assert_allclose(lm.B, lin.B, atol=tol)
    np.testing.assert_allclose(lm.C, np.eye(4), atol=tol)
    np.testing.assert_allclose(lm.D, 0.0, atol=tol)
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    np.testing.assert_allclose(lqr(lm.A, lm.B, Q, R).K, SEED_K, atol=5e-3)


def test_cartpole_fmu_matches_twin_off_upright(cartpole_fmu):
    """Non-default parameters, a tilted moving operating point, three inputs, permuted states."""
    params = CartPoleParams(M=1.3, m=0.2, l=0.4, J=0.003, b_cart=0.2, b_pole=0.01)
    x_op = np.array([0.3, -0.4, 0.25, 0.7])
    u_op = np.array([1.5, -0.5, 0.05])
    inputs = ("F", "F_dist", "tau_dist")
    ref = linearize(cartpole_model(params), x_op=x_op, u_op=u_op, inputs=inputs)
    order = [2, 0, 3, 1]
    names = tuple(STATES[i] for i in order)
    for method, tol in (("directional", 1e-10), ("finite-difference", 1e-6)):
        lm = linearize_fmu(cartpole_fmu, states=names, inputs=inputs, parameters=params.as_dict(),
                           x_op=x_op[order], u_op=u_op, method=method)
        np.testing.assert_allclose(lm.A, ref.A[np.ix_(order, order)], atol=tol)
        np.testing.assert_allclose(lm.B, ref.B[order], atol=tol)
        assert lm.state_names == names and lm.input_names == inputs


def test_rod_fmu_with_its_own_names(rod_fmu):
    """The rod equals the cart-pole with l = L/2, J = m L²/12; it has no directional derivatives."""
    names = ("s", "s_dot", "phi", "phi_dot")
    lm = linearize_fmu(rod_fmu, states=names, inputs=("u",), outputs=("s", "phi"),
                       parameters={"cart_mass": 2.0, "rod_mass": 0.3, "rod_length": 0.8})
    twin = cartpole_model(CartPoleParams(M=2.0, m=0.3, l=0.4, J=0.3 * 0.8**2 / 12))
    ref = linearize(twin)
    np.testing.assert_allclose(lm.A, ref.A, atol=1e-6)
    np.testing.assert_allclose(lm.B, ref.B, atol=1e-6)
    np.testing.assert_allclose(lm.C, np.eye(4)[[0, 2]], atol=1e-6)
    assert lm.output_names == ("s", "phi")
    with pytest.raises(ValueError, match="does not provide directional derivatives"):
        linearize_fmu(rod_fmu, states=names, inputs=("u",), method="directional")


def test_fmu_bad_arguments(cartpole_fmu, tmp_path):
    with pytest.raises(ValueError, match="must be the FMU's continuous states"):
        linearize_fmu(cartpole_fmu, states=("x", "v", "theta"), inputs=("F",))
    with pytest.raises(ValueError, match="inputs: 'M' is not a real input"):
        linearize_fmu(cartpole_fmu, states=STATES, inputs=("M",))
    with pytest.raises(ValueError, match="outputs: 'y' is not a real variable"):
        linearize_fmu(cartpole_fmu, states=STATES, inputs=("F",), outputs=("y",))
    with pytest.raises(ValueError, match="method must be one of"):
        linearize_fmu(cartpole_fmu, states=STATES, inputs=("F",), method="exact")
    with pytest.raises(ValueError, match="fmu_path"):
        linearize_fmu(tmp_path / "missing.fmu", states=STATES, inputs=("F",))
    with pytest.raises(ValueError, match="parameters: the FMU has no variable 'mass'"):
        linearize_fmu(cartpole_fmu, states=STATES, inputs=("F",), parameters={"mass": 1.0})
    with pytest.raises(ValueError, match="x_op has non-finite"):
        linearize_fmu(cartpole_fmu, states=STATES, inputs=("F",), x_op=[0, 0, np.nan, 0])


def test_fmi3_fmu_equals_fmi2_and_the_twin(cartpole_fmu, cartpole_fmi3_fmu):
    """FMI 3.0 Model Exchange, both methods; 'auto' uses the FMU's directional derivatives, read
    from modelDescription.xml (fmpy 0.3 reports providesDirectionalDerivatives as False)."""
    assert read_model_description(str(cartpole_fmi3_fmu)).fmiVersion == "3.0"
    assert not read_model_description(str(cartpole_fmi3_fmu)).modelExchange.providesDirectionalDerivative
    params = CartPoleParams(M=1.3, m=0.2, l=0.4, J=0.003, b_cart=0.2, b_pole=0.01)
    x_op = np.array([0.3, -0.4, 0.25, 0.7])
    u_op = np.array([1.5, -0.5])
    inputs = ("F", "tau_dist")
    outputs = ("theta", "der(v)", "x")  # a non-state output: C and D from the FMU too
    ref = linearize(cartpole_model(params), x_op=x_op, u_op=u_op, inputs=inputs)
    order = [2, 0, 3, 1]
    names = tuple(STATES[i] for i in order)
    kw = dict(states=names, inputs=inputs, outputs=outputs, parameters=params.as_dict(), x_op=x_op[order], u_op=u_op)
    fmi2 = linearize_fmu(cartpole_fmu, method="directional", **kw)
    auto = linearize_fmu(cartpole_fmi3_fmu, method="auto", **kw)
    for method, tol in (("directional", 1e-10), ("finite-difference", 1e-6)):
        lm = linearize_fmu(cartpole_fmi3_fmu, method=method, **kw)
        for m in "ABCD":
            np.testing.assert_allclose(getattr(lm, m), getattr(fmi2, m), atol=tol, err_msg=f"{method} {m}")
        np.testing.assert_allclose(lm.A, ref.A[np.ix_(order, order)], atol=tol)
        np.testing.assert_allclose(lm.B, ref.B[order], atol=tol)
        # the der(v) row of C, D is the v row of A, B
        np.testing.assert_allclose(lm.C[1], ref.A[1, order], atol=tol)
        np.testing.assert_allclose(lm.D[1], ref.B[1], atol=tol)
        if method == "directional":
            assert all(np.array_equal(getattr(auto, m), getattr(lm, m)) for m in "ABCD")
    with pytest.raises(ValueError, match="parameters: the FMU has no variable 'mass'"):
        linearize_fmu(cartpole_fmi3_fmu, states=STATES, inputs=("F",), parameters={"mass": 1.0})
    with pytest.raises(ValueError, match="inputs: 'M' is not a real input"):
        linearize_fmu(cartpole_fmi3_fmu, states=STATES, inputs=("M",))
