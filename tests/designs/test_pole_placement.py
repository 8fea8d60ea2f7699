"""Pole placement against python-control and Ackermann's formula."""

import control
import numpy as np
import pytest

from designs import discretize, place
from designs.pole_placement import DEFAULT_POLES

from design_helpers import assert_same_poles


def ackermann(A, B, poles):
    n = A.shape[0]
    coeffs = np.real(np.poly(poles))
    phi = sum(c * np.linalg.matrix_power(A, n - i) for i, c in enumerate(coeffs))
    ctrb = np.hstack([np.linalg.matrix_power(A, i) @ B for i in range(n)])
    return np.eye(n)[-1:] @ np.linalg.solve(ctrb, phi)


def test_default_cartpole_poles(lin):
    d = place(lin.A, lin.B, DEFAULT_POLES)
    assert_same_poles(d.poles, DEFAULT_POLES, 1e-9)
    np.testing.assert_allclose(d.K, ackermann(lin.A, lin.B, np.array(DEFAULT_POLES)), rtol=1e-9)
    assert np.all(-d.K > 0)  # the cart-pole's stabilizing sign pattern


@pytest.mark.parametrize("seed", range(6))
def test_matches_python_control(seed):
    rng = np.random.default_rng(200 + seed)
    n, m = int(rng.integers(2, 6)), int(rng.integers(1, 3))
    A, B = rng.normal(size=(n, n)), rng.normal(size=(n, m))
    poles = -rng.uniform(0.5, 3.0, size=n).astype(complex)
    if n >= 2:
        poles[:2] = [-1.0 + 0.5j, -1.0 - 0.5j]
    d = place(A, B, poles)
    K = control.place(A, B, poles)
    np.testing.assert_allclose(d.K, K, rtol=1e-8, atol=1e-8 * np.abs(K).max())
    assert_same_poles(np.linalg.eigvals(A - B @ d.K), poles, 1e-7)
    if m == 1:
        np.testing.assert_allclose(d.K, ackermann(A, B, poles), rtol=1e-6, atol=1e-8 * np.abs(K).max())


def test_discrete_poles(lin):
    ld = discretize(lin, 0.02)
    z = np.exp(np.array(DEFAULT_POLES) * 0.02)
    d = place(ld.A, ld.B, z, dt=0.02)
    assert_same_poles(np.linalg.eigvals(ld.A - ld.B @ d.K), z, 1e-9)
    assert d.dt == 0.02


def test_bad_requests(lin):
    with pytest.raises(ValueError, match="poles must have 4 entries"):
        place(lin.A, lin.B, [-1, -2, -3])
    with pytest.raises(ValueError, match="conjugate pairs"):
        place(lin.A, lin.B, [-1 + 1j, -1 + 1j, -2, -3])
    with pytest.raises(ValueError, match="unstable"):
        place(lin.A, lin.B, [-1, -2, -3, 0.5])
    with pytest.raises(ValueError, match="repeated"):
        place(lin.A, lin.B, [-1, -1, -2, -3])
    with pytest.raises(ValueError, match="non-finite"):
        place(lin.A, lin.B, [-1, -2, -3, np.nan])
    with pytest.raises(ValueError, match=r"not controllable: uncontrollable mode\(s\) -3"):
        place(np.diag([-1.0, 2.0, -3.0]), np.array([[1.0], [1.0], [0.0]]), [-1, -2, -4])
