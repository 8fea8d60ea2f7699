"""linearize_fmu on an FMI 3.0 FMU with array variables (tests/fixtures/fmi3_arrays).

Its ModelStructure lists one <ContinuousStateDerivative> (the array der(x)) for three
continuous states: the state count must come from the FMU (the array's size), not from the
number of ModelStructure entries.
"""

from __future__ import annotations


import numpy as np
import pytest
from fmpy import read_model_description

from designs.linearize import element_names, linearize_fmu, trim_fmu




def test_the_state_count_comes_from_the_array_size(array_fmu):
    md = read_model_description(str(array_fmu))
    assert len(md.derivatives) == 1 and md.numberOfContinuousStates == 3
    assert element_names(md.derivatives[0].variable.derivative) == ["x[1]", "x[2]", "x[3]"]


def test_linearize_returns_the_declared_A_B(array_fmu, declared):
    A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
    assert A.shape == (3, 3) and B.shape == (3, 2)
    lin = linearize_fmu(array_fmu, states=("x",), inputs=("u",), outputs=("y", "x[2]"))
    assert lin.state_names == ("x[1]", "x[2]", "x[3]") and lin.input_names == ("u[1]", "u[2]")
    np.testing.assert_allclose(lin.A, A, rtol=0, atol=1e-8)
    np.testing.assert_allclose(lin.B, B, rtol=0, atol=1e-8)
    np.testing.assert_allclose(lin.C, [[1.0, 0.0, 2.0], [0.0, 1.0, 0.0]], rtol=0, atol=1e-8)
    np.testing.assert_allclose(lin.D, np.zeros((2, 2)), rtol=0, atol=1e-8)
    # the outputs' values at the operating point (x = 0 here), read from the FMU
    np.testing.assert_array_equal(lin.y_op, [0.0, 0.0])
    at = linearize_fmu(array_fmu, states=("x",), inputs=("u",), outputs=("y", "x[2]"), x_op=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(at.y_op, [1.0 + 2 * 3.0, 2.0], rtol=1e-15)
    sel = at.with_outputs(("x[2]", "x[3]", "y"))
    np.testing.assert_allclose(sel.y_op, [2.0, 3.0, 7.0], rtol=1e-15)


def test_elements_in_any_order_and_array_parameters_by_element(array_fmu, declared):
    order = [2, 0, 1]
    lin = linearize_fmu(array_fmu, states=("x[3]", "x[1]", "x[2]"), inputs=("u[2]",),
                        parameters={"A[1,2]": 5.0, "B[3,2]": -4.0}, x_op=[1.0, 2.0, 3.0], u_op=[0.5])
    A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
    A[0, 1], B[2, 1] = 5.0, -4.0
    np.testing.assert_allclose(lin.A, A[np.ix_(order, order)], rtol=0, atol=1e-8)
    np.testing.assert_allclose(lin.B, B[order][:, [1]], rtol=0, atol=1e-8)
    with pytest.raises(ValueError, match="continuous states"):
        linearize_fmu(array_fmu, states=("x[1]", "x[2]"), inputs=("u",))


def test_trim_on_arrays(array_fmu, declared):
    """x_op = (1, 0, -1): u_op solves B u = −A x_op in least squares; the residual is what is left."""
    A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
    x_op = np.array([1.0, 0.0, -1.0])
    u, residual, _ = trim_fmu(array_fmu, ("x",), ("u",), x_op)
    u_ls = np.linalg.lstsq(B, -A @ x_op, rcond=None)[0]
    np.testing.assert_allclose(u, u_ls, rtol=1e-8, atol=1e-10)
    assert residual == pytest.approx(np.abs(A @ x_op + B @ u_ls).max(), rel=1e-6, abs=1e-12)
