"""A controller FMU (FMI 2 or 3 Co-Simulation) as a :class:`cosim.protocol.Controller`.

For controllers exported by ``python -m experiments export`` (sampled models of the glue in
``plants/fmi``): inputs named as the plant variables they measure plus ``ref``, one output
(the force). Each ``step(t, y)`` sets the inputs, steps the FMU over one sample period
[t, t + T) and reads the command of the sample at t — the controller-first coupling of the
master loop. The first step after ``reset()`` initializes the FMU with the inputs of that
step, which the FMU latches as the inputs of its sample 0.

The FMU is extracted once and ``reset()`` per run (fmpy's efficient-loop pattern).
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

from cosim.protocol import STATUS_FALLBACK_LQR, STATUS_OK, ControlStep, StatelessObserveMixin

__all__ = ["FmuController"]

#: MPC FMUs' solver_status (0 solved, 1 unconstrained optimum, 2 LQR fallback, 3 solved unpolished)
#: as a step status.
_SOLVER_STATUS = {0.0: STATUS_OK, 1.0: STATUS_OK, 2.0: STATUS_FALLBACK_LQR, 3.0: STATUS_OK}


class FmuController(StatelessObserveMixin):
    """Parameters
    ----------
    fmu : path of the controller FMU
    inputs : FMU input names in the order of the measurements ``y`` given to ``step``
    output : name of the command output (default ``"F"``)
    reference : t [s] -> position setpoint for the input ``ref`` (None: the start value of ``ref``,
        the design's operating point)
    sample_period : [s]; default the FMU's parameter ``dt``
    parameters : FMU parameter values to set before initialization
    """

    def __init__(self, fmu: str | Path, inputs: Sequence[str], output: str = "F",
                 reference: Callable[[float], float] | None = None, sample_period: float | None = None,
                 parameters: Mapping[str, float] | None = None):
        self.path = Path(fmu)
        md = read_model_description(str(self.path))
        if md.coSimulation is None:
            raise ValueError(f"{self.path}: not a Co-Simulation FMU")
        self.md = md
        variables = {v.name: v for v in md.modelVariables}
        for name in (*inputs, "ref"):
            if name not in variables or variables[name].causality != "input":
                raise ValueError(f"{self.path}: {name!r} is not an input; inputs are "
                                 f"{[v.name for v in md.modelVariables if v.causality == 'input']}")
        if output not in variables or variables[output].causality != "output":
            raise ValueError(f"{self.path}: {output!r} is not an output")
        self.inputs = tuple(inputs)
        self.output = output
        self.reference = reference
        self.parameters = dict(parameters or {})
        self._in_vrs = [variables[n].valueReference for n in self.inputs] + [variables["ref"].valueReference]
        self._out_vrs = [variables[output].valueReference]
        self._ref_start = float(variables["ref"].start or 0.0)
        self._has_status = "solver_status" in variables
        if self._has_status:
            self._out_vrs.append(variables["solver_status"].valueReference)
        self._param_vrs = [variables[n].valueReference for n in self.parameters]
        dt = sample_period if sample_period is not None else float(variables["dt"].start)
        self.sample_period = float(dt)
        self.fmi3 = md.fmiVersion.startswith("3")
        self._dir = extract(str(self.path))
        cls = FMU3Slave if self.fmi3 else FMU2Slave
        self._fmu = cls(guid=md.guid, unzipDirectory=self._dir, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="controller")
        self._fmu.instantiate()
        self._set = self._fmu.setFloat64 if self.fmi3 else self._fmu.setReal
        self._get = self._fmu.getFloat64 if self.fmi3 else self._fmu.getReal
        self._initialized = False
        self._fresh = True

    def reset(self) -> None:
        if not self._fresh:
            self._fmu.reset()
        self._fresh = False
        self._initialized = False

    def step(self, t: float, y) -> ControlStep:
        t0 = time.perf_counter()
        r = self._ref_start if self.reference is None else float(self.reference(t))
        values = [float(v) for v in np.asarray(y, dtype=float).reshape(-1)] + [r]
        if not self._initialized:
            if self._param_vrs:
                self._set(self._param_vrs, list(self.parameters.values()))
            if self.fmi3:
                self._fmu.enterInitializationMode(startTime=t)
            else:
                self._fmu.setupExperiment(startTime=t)
                self._fmu.enterInitializationMode()
            self._set(self._in_vrs, values)
            self._fmu.exitInitializationMode()
            self._initialized = True
        else:
            self._set(self._in_vrs, values)
        self._fmu.doStep(t, self.sample_period)
        out = self._get(self._out_vrs)
        status = _SOLVER_STATUS.get(out[1], STATUS_OK) if self._has_status else STATUS_OK
        extras = {} if self.reference is None else {"reference": np.array([r])}
        if self._has_status:
            extras["solver_status"] = out[1]
        return ControlStep(u=np.array(out[:1]), status=status, solve_time=time.perf_counter() - t0, extras=extras)

    def close(self) -> None:
        """Free the instance and remove the extracted files."""
        if self._fmu is not None:
            try:
                if self._initialized:
                    self._fmu.terminate()
                self._fmu.freeInstance()
            finally:
                self._fmu = None
                shutil.rmtree(self._dir, ignore_errors=True)
