"""Controllability, observability, stabilizability and detectability checks."""

import control
import numpy as np
import pytest

from designs.validation import (
    check_controllable, check_detectable, check_observable, check_stabilizable, uncontrollable_modes,
)


def test_cartpole_is_controllable_and_observable_from_x_and_theta(lin):
    check_controllable(lin.A, lin.B)
    assert np.linalg.matrix_rank(control.ctrb(lin.A, lin.B)) == 4
    C = lin.with_outputs(("x", "theta")).C
    check_observable(lin.A, C)
    assert np.linalg.matrix_rank(control.obsv(lin.A, C)) == 4


def test_angle_only_cannot_observe_the_cart(lin):
    C = lin.with_outputs(("theta",)).C
    assert np.linalg.matrix_rank(control.obsv(lin.A, C)) < 4
    with pytest.raises(ValueError, match=r"not observable: unobservable mode\(s\) 0\+0j"):
        check_observable(lin.A, C)
    with pytest.raises(ValueError, match="not detectable"):
        check_detectable(lin.A, C, discrete=False)


def test_modes_are_named():
    A = np.diag([-1.0, 2.0, -3.0])
    B = np.array([[1.0], [1.0], [0.0]])  # −3 unreachable but stable
    assert uncontrollable_modes(A, B) == [complex(-3.0)]
    with pytest.raises(ValueError, match=r"not controllable: uncontrollable mode\(s\) -3\+0j"):
        check_controllable(A, B)
    check_stabilizable(A, B, discrete=False)  # the unreachable mode is stable
    with pytest.raises(ValueError, match="not stabilizable"):
        check_stabilizable(np.diag([0.5, 1.5, 0.2]), np.array([[1.0], [0.0], [1.0]]), discrete=True)
    check_detectable(A, B.T, discrete=False)


def test_random_systems_agree_with_kalman_rank():
    rng = np.random.default_rng(7)
    for _ in range(20):
        n = int(rng.integers(2, 6))
        A = rng.normal(size=(n, n))
        B = rng.normal(size=(n, 1))
        if rng.random() < 0.5:  # make it uncontrollable: B in an A-invariant subspace
            V = np.linalg.qr(rng.normal(size=(n, n)))[0]
            D = np.diag(rng.normal(size=n))
            A = V @ D @ V.T
            B = V[:, :1] * 1.3
        rank_ok = np.linalg.matrix_rank(control.ctrb(A, B), tol=1e-8) == n
        assert (not uncontrollable_modes(A, B)) == rank_ok
