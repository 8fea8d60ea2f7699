"""Linear quadratic regulators, continuous and discrete, and Bryson's rule.

The seed LQR guide's script (A, B of its linearized cart-pole, Bryson Q = diag(4, 0.25, 100, 1),
R = 1/400) gives K = [-40.00, -48.59, -288.10, -50.62] with poles −40.52, −10.02,
−1.05 ± 0.91j when run; the "Expected Output" it prints ([-2.0, -2.83, 39.21, 7.04]) does not
follow from its own code (with the article's A, B that printed gain leaves eigenvalues 21.5 and
0.87 in the right half-plane). This module reproduces the computation, not the printed text.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from designs.validation import check_weights


@dataclass(frozen=True)
class LQRDesign:
    """A state-feedback gain u = −K x with its Riccati solution.

    Attributes
    ----------
    K : gain, shape (n_u, n_x)
    S : stabilizing solution of the (continuous or discrete) algebraic Riccati equation, (n_x, n_x)
    poles : closed-loop eigenvalues of A − B K, shape (n_x,), sorted by real part
    Q, R, N : the weights, (n_x, n_x), (n_u, n_u), (n_x, n_u)
    dt : 0 for a continuous design, the sample time [s] of a discrete one, or None for a
        discrete design whose sample time was not given (``dlqr`` without ``dt``)
    """

    K: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: np.ndarray
    dt: float | None


def _sorted(poles: np.ndarray) -> np.ndarray:
    return poles[np.lexsort((poles.imag, poles.real))]


def _check_stabilizing(poles: np.ndarray, discrete: bool) -> None:
    """A mode on the stability boundary that Q does not weight stays there: say so, naming Q."""
    margin = 1 - np.abs(poles) if discrete else -poles.real
    bad = poles[margin <= 1e-9]
    if bad.size:
        modes = ", ".join(f"{z.real + 0.0:.4g}{z.imag + 0.0:+.4g}j" for z in bad)
        raise ValueError(
            f"Q leaves closed-loop pole(s) {modes} on the stability boundary: (A, Q) is not detectable; "
            "weight the states of those modes (e.g. the cart position)"
        )


def lqr(A, B, Q, R, N=None) -> LQRDesign:
    """Continuous LQR: u = −K x minimizing J = ∫ xᵀQx + uᵀRu + 2xᵀNu dt subject to ẋ = Ax + Bu.

    K = R⁻¹(BᵀS + Nᵀ), S from AᵀS + SA − (SB + N)R⁻¹(BᵀS + Nᵀ) + Q = 0.
    Raises ``ValueError`` naming the argument for bad shapes, asymmetry, indefinite weights,
    non-finite entries or an unstabilizable pair.
    """
    A, B, Q, R, N = check_weights(A, B, Q, R, N, discrete=False)
    S = scipy.linalg.solve_continuous_are(A, B, Q, R, s=N)
    K = np.linalg.solve(R, B.T @ S + N.T)
    poles = _sorted(np.linalg.eigvals(A - B @ K))
    _check_stabilizing(poles, discrete=False)
    return LQRDesign(K=K, S=S, poles=poles, Q=Q, R=R, N=N, dt=0.0)


def dlqr(Ad, Bd, Q, R, N=None, *, dt: float | None = None) -> LQRDesign:
    """Discrete LQR: u[k] = −K x[k] minimizing J = Σ x[k]ᵀQx[k] + u[k]ᵀRu[k] + 2x[k]ᵀNu[k]
    subject to x[k+1] = Ad x[k] + Bd u[k].

    K = (R + BᵀSB)⁻¹(BᵀSA + Nᵀ), S the stabilizing DARE solution. ``dt`` [s] (keyword only),
    the sample time of Ad, Bd, is recorded only, so that users of the design (e.g.
    ``LQGController``) can check it against their own; None = not known.
    """
    if dt is not None and (isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating))
                           or not np.isfinite(dt) or dt <= 0):
        raise ValueError(f"dt must be a positive sample time [s] or None (unknown), got {dt!r}")
    Ad, Bd, Q, R, N = check_weights(Ad, Bd, Q, R, N, discrete=True)
    S = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R, s=N)
    K = np.linalg.solve(R + Bd.T @ S @ Bd, Bd.T @ S @ Ad + N.T)
    poles = _sorted(np.linalg.eigvals(Ad - Bd @ K))
    _check_stabilizing(poles, discrete=True)
    return LQRDesign(K=K, S=S, poles=poles, Q=Q, R=R, N=N, dt=None if dt is None else float(dt))


def bryson(max_states, max_inputs) -> tuple[np.ndarray, np.ndarray]:
    """Bryson's rule: Q = diag(1/x_max²), R = diag(1/u_max²) from maximum acceptable values.

    ``max_states`` (n_x,) and ``max_inputs`` (n_u,) must be positive; ``inf`` gives weight 0.
    """
    xs = np.atleast_1d(np.asarray(max_states, dtype=float))
    us = np.atleast_1d(np.asarray(max_inputs, dtype=float))
    for name, vals in (("max_states", xs), ("max_inputs", us)):
        if vals.ndim != 1 or np.any(np.isnan(vals)) or np.any(vals <= 0):
            raise ValueError(f"bryson: {name} must be a 1-D list of positive numbers, got {vals.tolist()}")
    if np.any(np.isinf(us)):
        raise ValueError("bryson: max_inputs must be finite (R must be positive definite)")
    return np.diag(1.0 / xs**2), np.diag(1.0 / us**2)
