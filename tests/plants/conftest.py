"""Helpers for the plant tests: the FMUs opened through fmpy's Model Exchange / Co-Simulation APIs.

The FMUs are extracted once per session; each helper instantiates once and calls ``reset()``
per configuration (the pattern of fmpy's efficient_loops example). Log messages are captured
so that tests can check that a rejected call says why.
"""

from __future__ import annotations

import ctypes
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model, FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Model, FMU3Slave


class Fmu:
    """One instance of an extracted FMU (FMI 2 or 3, ME or CS) addressed by variable names."""

    def __init__(self, unzipdir: Path, kind: str):
        self.md = read_model_description(unzipdir)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.states = [v.name for v in self.md.modelVariables if v.causality == "output"]
        self.inputs = [v.name for v in self.md.modelVariables if v.causality == "input"]
        self.parameters = [v.name for v in self.md.modelVariables if v.causality == "parameter"]
        self.fmi3 = self.md.fmiVersion.startswith("3")
        self.kind = kind
        self.messages: list[str] = []
        interface = self.md.coSimulation if kind == "CS" else self.md.modelExchange
        args = dict(guid=self.md.guid, unzipDirectory=str(unzipdir),
                    modelIdentifier=interface.modelIdentifier, instanceName="test")
        if self.fmi3:
            self._log3 = lambda env, status, category, message: self.messages.append(message.decode())
            self.fmu = (FMU3Slave if kind == "CS" else FMU3Model)(**args)
            self.fmu.instantiate(logMessage=self._log3)
        else:
            callbacks = fmi2CallbackFunctions()
            callbacks.logger = fmi2CallbackLoggerTYPE(
                lambda env, name, status, category, message: self.messages.append(message.decode()))
            callbacks.allocateMemory = defaultCallbacks.allocateMemory
            callbacks.freeMemory = defaultCallbacks.freeMemory
            self._callbacks = callbacks  # keep alive
            self.fmu = (FMU2Slave if kind == "CS" else FMU2Model)(**args)
            self.fmu.instantiate(callbacks=callbacks)

    # -- values by name
    def set(self, values: Mapping[str, float]) -> None:
        if not values:
            return
        refs = [self.vr[n] for n in values]
        vals = [float(v) for v in values.values()]
        (self.fmu.setFloat64 if self.fmi3 else self.fmu.setReal)(refs, vals)

    def get(self, names: Sequence[str]) -> np.ndarray:
        refs = [self.vr[n] for n in names]
        return np.array((self.fmu.getFloat64 if self.fmi3 else self.fmu.getReal)(refs))

    def configure(self, parameters: Mapping[str, float] = {}, x: Sequence[float] | None = None,
                  u: Sequence[float] | None = None, start_time: float = 0.0) -> None:
        """reset, set parameters, start states and inputs, initialize (ME: into continuous-time mode)."""
        self.fmu.reset()
        self.set(dict(parameters))
        if x is not None:
            self.set(dict(zip(self.states, x)))
        if u is not None:
            self.set(dict(zip(self.inputs, u)))
        if self.fmi3:
            self.fmu.enterInitializationMode(startTime=start_time)
        else:
            self.fmu.setupExperiment(startTime=start_time)
            self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        if self.kind == "ME":
            if self.fmi3:
                self.fmu.updateDiscreteStates()
            else:
                self.fmu.newDiscreteStates()
            self.fmu.enterContinuousTimeMode()

    # -- Model Exchange
    def set_states(self, x: Sequence[float]) -> None:
        arr = (ctypes.c_double * len(x))(*x)
        self.fmu.setContinuousStates(arr, len(x))

    def derivatives(self) -> np.ndarray:
        n = len(self.states)
        arr = (ctypes.c_double * n)()
        (self.fmu.getContinuousStateDerivatives if self.fmi3 else self.fmu.getDerivatives)(arr, n)
        return np.array(arr)

    def jacobians(self) -> tuple[np.ndarray, np.ndarray]:
        """(d der(x)/dx, d der(x)/du) column by column from directional derivatives."""
        unknowns = [self.vr[f"der({s})"] for s in self.states]
        knowns = [self.vr[n] for n in self.states + self.inputs]
        columns = []
        for j in range(len(knowns)):
            seed = [0.0] * len(knowns)
            seed[j] = 1.0
            columns.append(self.fmu.getDirectionalDerivative(unknowns, knowns, seed))
        jac = np.array(columns).T
        n = len(self.states)
        return jac[:, :n], jac[:, n:]

    def do_step(self, t: float, h: float) -> None:
        self.fmu.doStep(currentCommunicationPoint=t, communicationStepSize=h)


@pytest.fixture(scope="session")
def unzipped(tmp_path_factory, cartpole_fmu, cartpole_fmi3_fmu, rod_fmu):
    """Extract each FMU once: name -> folder ("fmi2", "fmi3", "rod")."""
    root = tmp_path_factory.mktemp("fmus")
    dirs = {}
    for key, path in (("fmi2", cartpole_fmu), ("fmi3", cartpole_fmi3_fmu), ("rod", rod_fmu)):
        dirs[key] = Path(extract(str(path), unzipdir=str(root / key)))
    yield dirs
    shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="session")
def me2(unzipped) -> Fmu:
    return Fmu(unzipped["fmi2"], "ME")


@pytest.fixture(scope="session")
def cs2(unzipped) -> Fmu:
    return Fmu(unzipped["fmi2"], "CS")


@pytest.fixture(scope="session")
def me3(unzipped) -> Fmu:
    return Fmu(unzipped["fmi3"], "ME")


@pytest.fixture(scope="session")
def cs3(unzipped) -> Fmu:
    return Fmu(unzipped["fmi3"], "CS")


@pytest.fixture(scope="session")
def rod_me(unzipped) -> Fmu:
    return Fmu(unzipped["rod"], "ME")


@pytest.fixture(scope="session")
def rod_cs(unzipped) -> Fmu:
    return Fmu(unzipped["rod"], "CS")


@pytest.fixture(scope="session")
def cartpole_cases() -> list[tuple[dict, np.ndarray, np.ndarray]]:
    """100 random (parameters, x[4], u[3]) of the cart-pole; J = 0 in every fourth case."""
    rng = np.random.default_rng(20261213)
    cases = []
    for k in range(100):
        params = {
            "M": rng.uniform(0.2, 5.0), "m": rng.uniform(0.01, 2.0), "l": rng.uniform(0.05, 2.0),
            "J": 0.0 if k % 4 == 0 else rng.uniform(0.0, 0.5), "b_cart": rng.uniform(0.0, 2.0),
            "b_pole": rng.uniform(0.0, 0.5), "g": rng.uniform(1.0, 20.0),
        }
        x = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-np.pi, np.pi) * 2, rng.uniform(-10, 10)])
        u = np.array([rng.uniform(-50, 50), rng.uniform(-10, 10), rng.uniform(-5, 5)])
        cases.append((params, x, u))
    return cases
