"""Session fixtures shared by the whole suite: the plant FMUs, built when missing or stale.

- ``cartpole_fmu``: ``build/fmus/CartPole.fmu`` (FMI 2.0, Model Exchange + Co-Simulation)
- ``cartpole_fmi3_fmu``: ``build/fmus/CartPole-fmi3.fmu`` (FMI 3.0)
- ``rod_fmu``: ``build/test-fmus/RodCart.fmu``, a second small plant (uniform rod on a cart,
  other variable names, no directional derivatives) built from ``tests/fixtures/rod/`` by the
  same glue, to show that importers do not depend on the cart-pole's names.
- ``rotary_fmu``: ``build/test-fmus/RotaryPendulum-fmi3.fmu`` (FMI 3.0), a rotary pendulum whose
  position is an arm angle in rad and whose input is a voltage, with a qualified modelName,
  built from ``tests/fixtures/rotary_pendulum/`` by the same glue.
- ``motor_fmu``, ``vanderpol_fmu``: ``build/test-fmus/MotorCartPole.fmu`` and
  ``VanDerPolFixture.fmu``, plants shaped as Modelica tools export them (local states with
  structured names, outputs ``y[1]``, ``y[2]``, upright at phi = pi; no input), built from
  ``tests/fixtures/<plant>/`` by ``tests/fixtures/small_fmus.py``.
"""

from __future__ import annotations

import fcntl
import importlib.util
from contextlib import contextmanager
from pathlib import Path

import pytest

from plants.build import CARTPOLE_DIR, build_fmu, is_stale

REPO = Path(__file__).resolve().parents[1]
FMU_DIR = REPO / "build" / "fmus"
TEST_FMU_DIR = REPO / "build" / "test-fmus"
ROD_DIR = REPO / "tests" / "fixtures" / "rod"
ROTARY_DIR = REPO / "tests" / "fixtures" / "rotary_pendulum"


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


@pytest.fixture(scope="session")
def rotary_fmu() -> Path:
    """Path to the FMI 3.0 rotary pendulum test FMU (modelName ``Pendulums.Rotary.FurutaServo``):
    states arm.phi, arm.w [rad, rad/s], pendulum.alpha (from hanging, upright at pi), pendulum.w;
    input motor.u [V]; built from ``tests/fixtures/rotary_pendulum/`` by the plants' glue."""
    return _ensure(ROTARY_DIR, TEST_FMU_DIR, 3, "RotaryPendulum-fmi3")


def _small_fmus():
    spec = importlib.util.spec_from_file_location("small_fmus", REPO / "tests" / "fixtures" / "small_fmus.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _ensure_small(name: str) -> Path:
    with _build_lock(TEST_FMU_DIR):
        return _small_fmus().ensure_small_fmu(name, TEST_FMU_DIR)


@pytest.fixture(scope="session")
def motor_fmu() -> Path:
    """FMI 2.0 DC-motor cart-pole (ME + CS): states prismatic.s, prismatic.v, revolute.phi,
    revolute.w, motor.i (locals), input u [V], outputs y[1] = s, y[2] = phi."""
    return _ensure_small("motor_cartpole")


@pytest.fixture(scope="session")
def vanderpol_fmu() -> Path:
    """FMI 2.0 Van der Pol oscillator (ME + CS) without inputs: states x1, x2 (outputs), parameter mu."""
    return _ensure_small("vanderpol")


@pytest.fixture(scope="session")
def declared():
    """``declared(fmu, name)``: a variable's declared start values in its declared shape, read
    from the FMU's modelDescription.xml (tests/fixtures/small_fmus.py ``declared_start``)."""
    return _small_fmus().declared_start


@pytest.fixture(scope="session")
def array_fmu() -> Path:
    """FMI 3.0 Model Exchange FMU with an array state x[3] and an array input u[2]:
    der(x) = A x + B u (A, B array parameters), y = x[1] + 2 x[3]."""
    return _ensure_small("fmi3_arrays")
