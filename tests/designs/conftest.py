"""Shared fixtures and small simulators for the design tests (no FMU needed here)."""

from __future__ import annotations

import numpy as np
import pytest

from designs.linearize import linearize
from plants.casadi_model import cartpole_model

SEED_M, SEED_m, SEED_L, SEED_g = 1.0, 0.1, 0.5, 9.81


@pytest.fixture(scope="session")
def seed_AB() -> tuple[np.ndarray, np.ndarray]:
    """A, B exactly as written in the seed article's script."""
    M, m, L, g = SEED_M, SEED_m, SEED_L, SEED_g
    A = np.array([[0, 1, 0, 0], [0, 0, -(m * g) / M, 0], [0, 0, 0, 1], [0, 0, (M + m) * g / (M * L), 0]])
    B = np.array([[0], [1 / M], [0], [-1 / (M * L)]])
    return A, B


@pytest.fixture(scope="session")
def twin():
    return cartpole_model()


@pytest.fixture(scope="session")
def lin(twin):
    """The default cart-pole linearized at upright, input F, all states measured."""
    return linearize(twin)
