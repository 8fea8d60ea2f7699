"""A foreign plant as a CasADi model: CasADi's own FMU import (``casadi.DaeBuilder`` on the
unzipped FMU), so that the nonlinear MPC can predict with the FMU itself, no hand-written twin.

``fmu_model(fmu, states, inputs, control_input)`` returns a
:class:`plants.casadi_model.NonlinearModel` whose ``f(x, u, p)`` calls the FMU's Model
Exchange derivatives (CasADi evaluates the FMU through an external call node; first
derivatives come from the FMU's directional derivatives, second derivatives by CasADi's
finite differences of them). ``p`` is empty: the parameters are set once, when importing.
"""

from __future__ import annotations

import multiprocessing.util
import re
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from plants.casadi_model import NonlinearModel

__all__ = ["fmu_model", "NoParameters"]


@dataclass(frozen=True)
class NoParameters:
    """The parameter vector of an imported FMU model: empty (set at import)."""

    def as_vector(self) -> np.ndarray:
        return np.zeros(0)


def fmu_model(fmu_path: str | Path, states: Sequence[str], inputs: Sequence[str] | None = None,
              control_input: str | None = None, parameters: Mapping[str, float] | None = None) -> NonlinearModel:
    """CasADi's import of an FMI 2 / 3 Model Exchange FMU as a NonlinearModel.

    Parameters
    ----------
    fmu_path : the ``.fmu`` (unzipped into a temporary folder kept until the process exits)
    states : the FMU's continuous states in the order wanted (any order of ``DaeBuilder.x()``)
    inputs : the model's inputs, a subset of the FMU's (default all of them)
    control_input : the input an MPC moves (default the first of ``inputs``)
    parameters : FMU parameter values, set before the import creates the function

    Raises
    ------
    ValueError naming the argument when a name is not the FMU's, or the FMU has no Model
    Exchange interface or no directional derivatives.
    """
    fmu_path = Path(fmu_path)
    folder = tempfile.mkdtemp(prefix="fmu_casadi_")
    multiprocessing.util.Finalize(None, shutil.rmtree, args=(folder, True), exitpriority=0)
    with zipfile.ZipFile(fmu_path) as z:
        z.extractall(folder)
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path), validate=False)
    if md.modelExchange is None:
        raise ValueError(f"fmu_path {fmu_path.name}: no Model Exchange interface for CasADi's FMU import")
    dae = ca.DaeBuilder(md.modelExchange.modelIdentifier, folder)
    if not dae.provides_directional_derivatives():
        raise ValueError(f"fmu_path {fmu_path.name}: the FMU provides no directional derivatives, which CasADi's "
                         "FMU import differentiates")
    fmu_states, fmu_inputs = list(dae.x()), list(dae.u())
    states = tuple(states)
    if sorted(states) != sorted(fmu_states):
        raise ValueError(f"states {list(states)} must be the FMU's continuous states {fmu_states} (any order)")
    inputs = tuple(fmu_inputs) if inputs is None else tuple(inputs)
    unknown = [n for n in inputs if n not in fmu_inputs]
    if unknown:
        raise ValueError(f"inputs: {unknown} are not inputs of the FMU; allowed: {fmu_inputs}")
    control_input = inputs[0] if control_input is None else control_input
    if control_input not in inputs:
        raise ValueError(f"control_input {control_input!r} is not one of inputs {list(inputs)}")
    for name, value in (parameters or {}).items():
        dae.set(name, float(value))
    ode = dae.create("fmu_ode", ["x", "u"], ["ode"])

    # design order <-> the FMU's order
    x = ca.SX.sym("x", len(states))
    u = ca.SX.sym("u", len(inputs))
    p = ca.SX.sym("p", 0)
    x_fmu = ca.vertcat(*[x[states.index(n)] for n in fmu_states])
    u_fmu = ca.vertcat(*[u[inputs.index(n)] if n in inputs else ca.SX(0.0) for n in fmu_inputs]) \
        if fmu_inputs else ca.SX(0, 1)
    xdot_fmu = ode(x_fmu, u_fmu)
    xdot = ca.vertcat(*[xdot_fmu[fmu_states.index(n)] for n in states])
    f = ca.Function(re.sub(r"[^A-Za-z0-9_]", "_", f"{md.modelName}_f").strip("_"), [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
    return NonlinearModel(f=f, state_names=states, input_names=inputs, param_names=(),
                          params=NoParameters(), control_input=control_input)
