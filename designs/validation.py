"""Checks shared by the designs: shapes, symmetry, definiteness and stabilizability."""

from __future__ import annotations

import numpy as np


def as_matrix(name: str, value, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``value`` as a 2-D float array, scalars and 1-D rows promoted; checks finiteness and shape."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    elif arr.ndim == 1:
        arr = arr.reshape(1, -1) if shape is None or shape[0] == 1 else arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D matrix, got an array of {arr.ndim} dimensions")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries (NaN or inf)")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected {shape}")
    return arr


def as_weight(name: str, value) -> np.ndarray:
    """A weight or covariance given as a matrix, or as its diagonal (a number or a 1-D list)."""
    arr = np.asarray(value, dtype=float)
    return as_matrix(name, np.diag(np.atleast_1d(arr)) if arr.ndim <= 1 else arr)


def check_symmetric_psd(name: str, M: np.ndarray, strict: bool) -> None:
    if M.shape[0] != M.shape[1]:
        raise ValueError(f"{name} must be square, got shape {M.shape}")
    if not np.allclose(M, M.T, atol=1e-12 * max(1.0, np.abs(M).max())):
        raise ValueError(f"{name} must be symmetric")
    eig = np.linalg.eigvalsh(M)
    tol = 1e-12 * max(1.0, np.abs(M).max())
    if strict and eig.min() <= tol:
        raise ValueError(f"{name} must be positive definite (smallest eigenvalue {eig.min():.3g})")
    if not strict and eig.min() < -tol:
        raise ValueError(f"{name} must be positive semidefinite (smallest eigenvalue {eig.min():.3g})")


def unstabilizable_modes(A: np.ndarray, B: np.ndarray, discrete: bool) -> list[complex]:
    """Eigenvalues of A that are unstable (Re ≥ 0, or |λ| ≥ 1 if discrete) and uncontrollable (PBH test)."""
    n = A.shape[0]
    bad = []
    for lam in np.linalg.eigvals(A):
        unstable = abs(lam) >= 1 - 1e-9 if discrete else lam.real >= -1e-9
        if not unstable:
            continue
        pbh = np.hstack([lam * np.eye(n) - A, B])
        if np.linalg.matrix_rank(pbh, tol=1e-9 * max(1.0, np.abs(pbh).max())) < n:
            bad.append(complex(lam))
    return bad


def check_weights(A, B, Q, R, N, discrete: bool):
    """Validate (A, B, Q, R, N) for an LQR and return them as float arrays (N = 0 when None)."""
    A = as_matrix("A", A)
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A must be square, got shape {A.shape}")
    B = as_matrix("B", B, None)
    if B.shape[0] != n:
        if B.shape == (1, n):
            raise ValueError(f"B has shape {B.shape}, expected ({n}, m): pass B as a column")
        raise ValueError(f"B has {B.shape[0]} rows, expected {n} (rows of A)")
    m = B.shape[1]
    if m == 0:
        raise ValueError(f"B has shape {B.shape}: the plant has no input, so there is no gain to design "
                         "(run it open loop)")
    Q = as_matrix("Q", Q)
    if Q.shape != (n, n):
        raise ValueError(f"Q has shape {Q.shape}, expected ({n}, {n}) for {n} states")
    check_symmetric_psd("Q", Q, strict=False)
    R = as_matrix("R", R)
    if R.shape != (m, m):
        raise ValueError(f"R has shape {R.shape}, expected ({m}, {m}) for {m} inputs")
    check_symmetric_psd("R", R, strict=True)
    N = np.zeros((n, m)) if N is None else as_matrix("N", N, (n, m))
    if np.any(N != 0):
        joint = np.block([[Q, N], [N.T, R]])
        tol = 1e-10 * max(1.0, np.abs(joint).max())
        if np.linalg.eigvalsh(0.5 * (joint + joint.T)).min() < -tol:
            raise ValueError("N: the joint weight [[Q, N], [Nᵀ, R]] must be positive semidefinite")
    bad = unstabilizable_modes(A, B, discrete)
    if bad:
        modes = _format_modes(bad)
        raise ValueError(f"(A, B) is not stabilizable: uncontrollable unstable mode(s) {modes}")
    return A, B, Q, R, N


# ---------------------------------------------------------------------------------------------
# Controllability, observability, stabilizability, detectability (PBH eigenvector tests)
# ---------------------------------------------------------------------------------------------

def _format_modes(modes: list[complex]) -> str:
    unique: list[complex] = []
    for z in modes:
        if all(abs(z - u) > 1e-6 * max(1.0, abs(z)) for u in unique):
            unique.append(z)
    return ", ".join(f"{z.real + 0.0:.4g}{z.imag + 0.0:+.4g}j" for z in unique)


def uncontrollable_modes(A, B) -> list[complex]:
    """Eigenvalues λ of A with rank [λI − A, B] < n (Popov–Belevitch–Hautus test).

    ``A`` (n, n), ``B`` (n, m). The rank is decided on the smallest singular value relative to
    the norm of [A, B], so near-uncontrollable modes count as uncontrollable.
    """
    A = as_matrix("A", A)
    B = as_matrix("B", B)
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n:
        raise ValueError(f"A {A.shape} must be square and B {B.shape} must have {n} rows")
    scale = max(1.0, np.linalg.norm(np.hstack([A, B]), 2))
    bad = []
    for lam in np.linalg.eigvals(A):
        pbh = np.hstack([lam * np.eye(n) - A, B])
        if np.linalg.svd(pbh, compute_uv=False)[-1] < 1e-9 * scale:
            bad.append(complex(lam))
    return bad


def _is_unstable(lam: complex, discrete: bool) -> bool:
    return abs(lam) >= 1 - 1e-9 if discrete else lam.real >= -1e-9


def check_controllable(A, B, what: str = "(A, B)") -> None:
    """Raise ``ValueError`` naming the uncontrollable modes if (A, B) is not controllable."""
    bad = uncontrollable_modes(A, B)
    if bad:
        raise ValueError(f"{what} is not controllable: uncontrollable mode(s) {_format_modes(bad)}")


def check_stabilizable(A, B, discrete: bool, what: str = "(A, B)") -> None:
    """Raise ``ValueError`` if an unstable mode (Re λ ≥ 0, or |λ| ≥ 1 if ``discrete``) is uncontrollable."""
    bad = [z for z in uncontrollable_modes(A, B) if _is_unstable(z, discrete)]
    if bad:
        raise ValueError(f"{what} is not stabilizable: uncontrollable unstable mode(s) {_format_modes(bad)}")


def check_observable(A, C, what: str = "(A, C)") -> None:
    """Raise ``ValueError`` naming the unobservable modes if (A, C) is not observable (dual PBH test)."""
    bad = uncontrollable_modes(as_matrix("A", A).T, as_matrix("C", C).T)
    if bad:
        raise ValueError(f"{what} is not observable: unobservable mode(s) {_format_modes(bad)}")


def check_detectable(A, C, discrete: bool, what: str = "(A, C)") -> None:
    """Raise ``ValueError`` if an unstable mode of A is unobservable through C."""
    bad = [z for z in uncontrollable_modes(as_matrix("A", A).T, as_matrix("C", C).T) if _is_unstable(z, discrete)]
    if bad:
        raise ValueError(f"{what} is not detectable: unobservable unstable mode(s) {_format_modes(bad)}")


def check_cost_weights(Q, R, state_names, input_name: str) -> tuple[np.ndarray, np.ndarray]:
    """Q (n_x×n_x, symmetric PSD, n_x = len(state_names)) and R (1×1, > 0) of a single-input
    cost, as float arrays; ``ValueError`` naming the matrix otherwise."""
    n_x = len(state_names)
    Q = as_matrix("Q", Q)
    if Q.shape != (n_x, n_x):
        raise ValueError(f"Q has shape {Q.shape}, expected ({n_x}, {n_x}) for states {list(state_names)}")
    check_symmetric_psd("Q", Q, strict=False)
    R = as_matrix("R", R)
    if R.shape != (1, 1):
        raise ValueError(f"R has shape {R.shape}, expected (1, 1) for the input {input_name!r}")
    check_symmetric_psd("R", R, strict=True)
    return Q, R

