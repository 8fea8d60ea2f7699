"""LQR / DLQR: the seed article's case, python-control agreement, invariances, DARE = infinite horizon."""

import control
import numpy as np
import pytest

from designs import bryson, dlqr, lqr
from designs.linear_model import discretize

from design_helpers import assert_same_poles, random_system

#: Published in the seed article (quoted in issue 3) for its A, B with Bryson Q = diag(4, 0.25, 100, 1),
#: R = 1/400; given to two decimals, hence the 5e-3 tolerance below.
SEED_K = np.array([[-40.00, -48.59, -288.10, -50.62]])
#: The same source's closed-loop poles, also to two decimals.
SEED_POLES = np.array([-40.52, -10.02, -1.05 - 0.91j, -1.05 + 0.91j])


def test_seed_script_in_our_api(seed_AB):
    A, B = seed_AB
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    np.testing.assert_allclose(np.diag(Q), [4.0, 0.25, 100.0, 1.0])
    np.testing.assert_allclose(R, [[1 / 400]])
    d = lqr(A, B, Q, R)
    np.testing.assert_allclose(d.K, SEED_K, atol=5e-3)
    np.testing.assert_allclose(d.poles, SEED_POLES, atol=5e-3)
    # The seed's printed "Expected Output" does not follow from its code.
    printed = np.array([[-2.0, -2.83, 39.21, 7.04]])
    assert not np.allclose(d.K, printed, atol=1.0)
    assert np.linalg.eigvals(A - B @ printed).real.max() > 20  # the printed gain destabilizes
    # K = R⁻¹ Bᵀ S as in the seed's script, S solves the CARE.
    np.testing.assert_allclose(d.K, np.linalg.solve(R, B.T @ d.S), rtol=1e-12)
    residual = A.T @ d.S + d.S @ A - d.S @ B @ np.linalg.solve(R, B.T @ d.S) + Q
    assert np.abs(residual).max() < 1e-8 * np.abs(d.S).max()


def test_linearized_twin_gives_seed_gain(lin):
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    np.testing.assert_allclose(lqr(lin.A, lin.B, Q, R).K, SEED_K, atol=5e-3)


@pytest.mark.parametrize("seed", range(8))
def test_lqr_matches_python_control(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 7)), int(rng.integers(1, 3))
    A, B, Q, R, N = random_system(rng, n, m)
    for cross in (None, N):
        d = lqr(A, B, Q, R, cross)
        K, S, E = control.lqr(A, B, Q, R) if cross is None else control.lqr(A, B, Q, R, cross)
        np.testing.assert_allclose(d.K, K, rtol=1e-8, atol=1e-8 * np.abs(K).max())
        np.testing.assert_allclose(d.S, S, rtol=1e-8, atol=1e-8 * np.abs(S).max())
        assert_same_poles(d.poles, E)
        assert np.all(d.poles.real < 0)


@pytest.mark.parametrize("seed", range(8))
def test_dlqr_matches_python_control(seed):
    rng = np.random.default_rng(100 + seed)
    n, m = int(rng.integers(2, 7)), int(rng.integers(1, 3))
    A, B, Q, R, N = random_system(rng, n, m)
    Ad = A / (np.abs(np.linalg.eigvals(A)).max()) * 1.2  # some modes outside the unit circle
    for cross in (None, N):
        d = dlqr(Ad, B, Q, R, cross)
        K, S, E = control.dlqr(Ad, B, Q, R) if cross is None else control.dlqr(Ad, B, Q, R, cross)
        np.testing.assert_allclose(d.K, K, rtol=1e-8, atol=1e-8 * np.abs(K).max())
        np.testing.assert_allclose(d.S, S, rtol=1e-8, atol=1e-8 * np.abs(S).max())
        assert_same_poles(d.poles, E)
        assert np.all(np.abs(d.poles) < 1)


def test_scale_invariance(lin):
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    base = lqr(lin.A, lin.B, Q, R)
    ld = discretize(lin, 0.02)
    base_d = dlqr(ld.A, ld.B, Q, R)
    for c in (1e-3, 7.0, 1e4):
        np.testing.assert_allclose(lqr(lin.A, lin.B, c * Q, c * R).K, base.K, rtol=1e-8)
        np.testing.assert_allclose(lqr(lin.A, lin.B, c * Q, c * R).S, c * base.S, rtol=1e-8)
        np.testing.assert_allclose(dlqr(ld.A, ld.B, c * Q, c * R).K, base_d.K, rtol=1e-8)


def test_infinite_horizon_equals_dare(lin):
    """The finite-horizon Riccati recursion, run long enough, converges to the DARE solution."""
    ld = discretize(lin, 0.02)
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    d = dlqr(ld.A, ld.B, Q, R, dt=0.02)
    P = Q.copy()
    for _ in range(3000):
        K = np.linalg.solve(R + ld.B.T @ P @ ld.B, ld.B.T @ P @ ld.A)
        P = Q + ld.A.T @ P @ (ld.A - ld.B @ K)
    np.testing.assert_allclose(P, d.S, rtol=1e-8)
    np.testing.assert_allclose(K, d.K, rtol=1e-8)
    assert d.dt == 0.02


def test_dlqr_is_the_optimal_unconstrained_first_move(lin):
    """Minimizing Σ_{k<H} xᵀQx + uᵀRu + x_Hᵀ S x_H by least squares gives u_0 = −K x_0 (S from the DARE)."""
    ld = discretize(lin, 0.02)
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    d = dlqr(ld.A, ld.B, Q, R)
    H, n = 20, 4
    x0 = np.array([0.1, -0.2, 0.05, 0.3])
    # x_k = A^k x0 + Σ_j A^{k-1-j} B u_j ; stack the weighted residuals and solve.
    Phi = np.zeros(((H + 1) * n, H))
    Apow = [np.linalg.matrix_power(ld.A, k) for k in range(H + 1)]
    for k in range(1, H + 1):
        for j in range(k):
            Phi[k * n:(k + 1) * n, j] = (Apow[k - 1 - j] @ ld.B)[:, 0]
    free = np.concatenate([Apow[k] @ x0 for k in range(H + 1)])
    W = np.kron(np.eye(H + 1), np.linalg.cholesky(Q + 1e-300 * np.eye(n)).T)
    W[H * n:, H * n:] = np.linalg.cholesky(d.S).T
    lhs = np.vstack([W @ Phi, np.sqrt(R[0, 0]) * np.eye(H)])
    rhs = np.concatenate([-W @ free, np.zeros(H)])
    u = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    assert u[0] == pytest.approx((-d.K @ x0)[0], rel=1e-7)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        (dict(Q=np.ones((4, 3)), R=[[1.0]]), ["Q", "shape"]),
        (dict(Q=np.eye(3), R=[[1.0]]), ["Q", "4 states"]),
        (dict(Q=np.eye(4), R=[[0.0]]), ["R", "positive definite"]),
        (dict(Q=np.eye(4), R=[[-1.0]]), ["R", "positive definite"]),
        (dict(Q=-np.eye(4), R=[[1.0]]), ["Q", "semidefinite"]),
        (dict(Q=np.triu(np.ones((4, 4))), R=[[1.0]]), ["Q", "symmetric"]),
        (dict(Q=np.diag([1.0, np.nan, 1.0, 1.0]), R=[[1.0]]), ["Q", "NaN"]),
        (dict(Q=np.eye(4), R=[[1.0]], N=np.ones((4, 1)) * 10), ["N", "semidefinite"]),
        (dict(Q=np.eye(4), R=np.eye(2)), ["R", "1 inputs"]),
    ],
)
def test_bad_weights_raise(lin, kwargs, words):
    with pytest.raises(ValueError) as exc:
        lqr(lin.A, lin.B, **kwargs)
    for w in words:
        assert w in str(exc.value)


def test_bad_matrices_raise(lin):
    with pytest.raises(ValueError, match="A has non-finite"):
        lqr(np.full((4, 4), np.nan), lin.B, np.eye(4), 1.0)
    with pytest.raises(ValueError, match="B has 3 rows"):
        lqr(lin.A, np.ones((3, 1)), np.eye(4), 1.0)
    with pytest.raises(ValueError, match="A must be square"):
        lqr(np.ones((4, 3)), lin.B, np.eye(4), 1.0)


def test_uncontrollable_pair_names_the_mode():
    A = np.diag([1.0, -2.0, 3.0])
    B = np.array([[1.0], [1.0], [0.0]])  # mode 3 unstable and unreachable
    with pytest.raises(ValueError, match=r"not stabilizable.*3\+0j"):
        lqr(A, B, np.eye(3), 1.0)
    with pytest.raises(ValueError, match="not stabilizable"):
        dlqr(np.diag([0.5, 1.5]), np.array([[1.0], [0.0]]), np.eye(2), 1.0)


def test_bryson_bad_input():
    with pytest.raises(ValueError, match="max_states"):
        bryson([0.5, -1.0], [1.0])
    with pytest.raises(ValueError, match="max_inputs"):
        bryson([0.5], [np.inf])
    Q, R = bryson([0.5, np.inf], [2.0])
    np.testing.assert_allclose(np.diag(Q), [4.0, 0.0])
    np.testing.assert_allclose(R, [[0.25]])


def test_unweighted_boundary_mode_is_refused(lin):
    """Q without cart-position weight leaves the cart's double integrator at s = 0."""
    with pytest.raises(ValueError, match="Q leaves closed-loop pole.*not detectable"):
        lqr(lin.A, lin.B, np.diag([0.0, 0.0, 1.0, 0.0]), 1.0)
    ld = discretize(lin, 0.02)
    with pytest.raises(ValueError, match="Q leaves closed-loop pole"):
        dlqr(ld.A, ld.B, np.diag([0.0, 0.0, 1.0, 0.0]), 1.0)


def test_dlqr_sample_time_is_keyword_only_and_unknown_by_default(lin):
    ld = discretize(lin, 0.02)
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    assert dlqr(ld.A, ld.B, Q, R).dt is None
    assert dlqr(ld.A, ld.B, Q, R, dt=0.02).dt == 0.02
    with pytest.raises(TypeError):
        dlqr(ld.A, ld.B, Q, R, None, 0.02)
    for bad in (0.0, -0.02, np.nan, np.inf, "0.02", True):
        with pytest.raises(ValueError, match="dt must be a positive sample time"):
            dlqr(ld.A, ld.B, Q, R, dt=bad)
