"""Session fixtures shared by the whole suite: the plant FMUs, built when missing or stale.

- ``cartpole_fmu``: ``build/fmus/CartPole.fmu`` (FMI 2.0, Model Exchange + Co-Simulation)
- ``cartpole_fmi3_fmu``: ``build/fmus/CartPole-fmi3.fmu`` (FMI 3.0)
- ``rod_fmu``: ``build/test-fmus/RodCart.fmu``, a second small plant (uniform rod on a cart,
  other variable names, no directional derivatives) built from ``tests/fixtures/rod/`` by the
  same glue, to show that importers do not depend on the cart-pole's names.
"""

from __future__ import annotations

import fcntl
from contextlib import contextmanager
from pathlib import Path

import pytest

from plants.build import CARTPOLE_DIR, build_fmu, is_stale

REPO = Path(__file__).resolve().parents[1]
FMU_DIR = REPO / "build" / "fmus"
TEST_FMU_DIR = REPO / "build" / "test-fmus"
ROD_DIR = REPO / "tests" / "fixtures" / "rod"


@contextmanager
def _build_lock(folder: Path):
    """Serialize builds across processes (pytest-xdist workers, parallel sessions)."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _ensure(plant_dir: Path, out_dir: Path, fmi_version: int, name: str) -> Path:
    target = out_dir / f"{name}.fmu"
    with _build_lock(out_dir):
        if is_stale(target, plant_dir):
            build_fmu(plant_dir, out_dir, fmi_version, fmu_name=name)
    return target


@pytest.fixture(scope="session")
def cartpole_fmu() -> Path:
    """Path to the FMI 2.0 CartPole FMU (ME + CS)."""
    return _ensure(CARTPOLE_DIR, FMU_DIR, 2, "CartPole")


@pytest.fixture(scope="session")
def cartpole_fmi3_fmu() -> Path:
    """Path to the FMI 3.0 CartPole FMU (ME + CS)."""
    return _ensure(CARTPOLE_DIR, FMU_DIR, 3, "CartPole-fmi3")


@pytest.fixture(scope="session")
def rod_fmu() -> Path:
    """Path to the FMI 2.0 rod-on-cart test FMU (states s, s_dot, phi, phi_dot; inputs u, u_dist)."""
    return _ensure(ROD_DIR, TEST_FMU_DIR, 2, "RodCart")
