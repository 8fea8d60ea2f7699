"""Pole-placement state feedback u = −K x with eig(A − B K) at chosen locations.

A baseline from the seed's comparison table: the poles are chosen directly, with no cost
function and no guaranteed margins. ``scipy.signal.place_poles`` (Kautz–Nichols / Tits–Yang,
robust for multi-input systems; exact for single input) computes K.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal

from designs.validation import as_matrix, check_controllable

#: Default continuous closed-loop poles [1/s] for the cart-pole baseline: a dominant pair at
#: ω_n = 2 rad/s, ζ ≈ 0.7 for the cart, and two faster real poles for the pole angle. The
#: fastest pole (−8/s) is well below the 50 Hz Nyquist rate (157 rad/s), so the ZOH-sampled
#: loop keeps nearly the same poles.
DEFAULT_POLES: tuple[complex, ...] = (-1.4 + 1.4j, -1.4 - 1.4j, -5.0, -8.0)


@dataclass(frozen=True)
class PolePlacementDesign:
    """K (n_u, n_x) with closed-loop poles ``poles`` (sorted); dt = 0 continuous, else sample time [s]."""

    K: np.ndarray
    poles: np.ndarray
    requested: np.ndarray
    dt: float


def place(A, B, poles, dt: float = 0.0) -> PolePlacementDesign:
    """State feedback u = −K x placing eig(A − B K) at ``poles``.

    Parameters
    ----------
    A : (n, n), B : (n, m)
    poles : n desired eigenvalues (s-plane if ``dt`` = 0, z-plane if ``dt`` > 0); complex ones in
        conjugate pairs; for a single input each location at most once
    dt : 0 for continuous, else the sample time [s] (recorded; the z-plane poles must lie
        inside the unit circle, s-plane ones in the open left half-plane)
    """
    A = as_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    B = as_matrix("B", B)
    if B.shape[0] != n:
        raise ValueError(f"B has {B.shape[0]} rows, expected {n} (rows of A)")
    p = np.atleast_1d(np.asarray(poles, dtype=complex))
    if p.shape != (n,):
        raise ValueError(f"poles must have {n} entries (one per state), got {p.size}")
    if not np.all(np.isfinite(p)):
        raise ValueError("poles has non-finite entries (NaN or inf)")
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj())):
        raise ValueError("poles: complex poles must come in conjugate pairs")
    unstable = np.abs(p) >= 1 if dt > 0 else p.real >= 0
    if np.any(unstable):
        raise ValueError(f"poles: requested unstable location(s) {p[unstable].tolist()}")
    if B.shape[1] == 1 and len(np.unique(np.round(p, 12))) < n:
        raise ValueError("poles: a single-input system cannot have a repeated closed-loop pole here")
    check_controllable(A, B)
    res = scipy.signal.place_poles(A, B, p, method="YT")
    K = np.asarray(res.gain_matrix, dtype=float)
    achieved = np.linalg.eigvals(A - B @ K)
    return PolePlacementDesign(
        K=K, poles=achieved[np.lexsort((achieved.imag, achieved.real))],
        requested=p[np.lexsort((p.imag, p.real))], dt=float(dt),
    )
