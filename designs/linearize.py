"""Linearization of a nonlinear plant around an operating point.

Two sources give the same :class:`~designs.linear_model.LinearModel`:

* :func:`linearize` — the CasADi twin, exact Jacobians by algorithmic differentiation;
* :func:`linearize_fmu` — any FMI 2.0 FMU with Model Exchange, through ``fmi2GetDirectionalDerivative``
  when the FMU declares ``providesDirectionalDerivative``, else central finite differences of
  ``fmi2GetDerivatives`` (and of ``fmi2GetReal`` on the outputs). The caller names the FMU's
  states, inputs and outputs, so the function knows nothing about the cart-pole.

Both return a continuous model (``dt = 0``) in deviation variables around ``(x_op, u_op)``.
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from designs.linear_model import LinearModel

METHODS = ("auto", "directional", "finite-difference")


def _vector(name: str, value, n: int) -> np.ndarray:
    if value is None:
        return np.zeros(n)
    arr = np.atleast_1d(np.asarray(value, dtype=float)).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} entries, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite entries (NaN or inf)")
    return arr


def _names(name: str, value, allowed: Sequence[str]) -> tuple[str, ...]:
    if isinstance(value, str):
        value = (value,)
    names = tuple(value)
    if not names:
        raise ValueError(f"{name} must name at least one variable")
    unknown = [n for n in names if n not in allowed]
    if unknown:
        raise ValueError(f"{name}: unknown name(s) {unknown}; allowed: {list(allowed)}")
    if len(set(names)) != len(names):
        raise ValueError(f"{name} has duplicate names: {list(names)}")
    return names


def linearize(model, x_op=None, u_op=None, inputs=("F",), outputs=None) -> LinearModel:
    """Exact linearization ẋ ≈ A (x − x_op) + B (u − u_op) of a CasADi ``NonlinearModel``.

    Parameters
    ----------
    model : plants.casadi_model.NonlinearModel
        ``ẋ = f(x, u, p)`` with named states and inputs; its default parameters are used.
    x_op : array (n_x,), optional
        Operating state in ``model.state_names`` order; default zeros (cart-pole: upright at rest).
    u_op : array (len(inputs),), optional
        Operating values of the selected ``inputs``; default zeros. Inputs not selected are
        held at zero.
    inputs : sequence of str
        Model inputs that become the columns of B (default the control force ``("F",)``).
    outputs : sequence of str, optional
        States that become the measured outputs (rows of C = selection, D = 0); default all states.

    Returns
    -------
    LinearModel
        Continuous (``dt = 0``), with A = ∂f/∂x and B = ∂f/∂u[inputs] at the operating point.
    """
    inputs = _names("inputs", inputs, model.input_names)
    x0 = _vector("x_op", x_op, model.n_x)
    u_sel = _vector("u_op", u_op, len(inputs))
    idx = [model.input_names.index(n) for n in inputs]
    u_full = np.zeros(model.n_u)
    u_full[idx] = u_sel
    A, B_full = model.jacobians(x0, u_full)
    lin = LinearModel(
        A=A, B=B_full[:, idx], C=np.eye(model.n_x), D=np.zeros((model.n_x, len(inputs))), dt=0.0,
        x_op=x0, u_op=u_sel, state_names=tuple(model.state_names), input_names=inputs,
        output_names=tuple(model.state_names),
    )
    if outputs is not None:
        lin = lin.with_outputs(_names("outputs", outputs, model.state_names))
    return lin


# ---------------------------------------------------------------------------------------------
# FMU (FMI 2.0 Model Exchange)
# ---------------------------------------------------------------------------------------------

class _MeSession:
    """One Model Exchange instance in continuous-time mode, addressed by variable names."""

    def __init__(self, fmu_path: Path, parameters: Mapping[str, float], workdir: str):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Model

        self.md = read_model_description(str(fmu_path))
        if self.md.fmiVersion != "2.0":
            raise ValueError(f"fmu_path {fmu_path}: FMI version {self.md.fmiVersion}, expected 2.0")
        if self.md.modelExchange is None:
            raise ValueError(f"fmu_path {fmu_path}: the FMU does not support Model Exchange")
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.state_order = [d.variable.derivative.name for d in self.md.derivatives]
        self.derivative_vrs = [d.variable.valueReference for d in self.md.derivatives]
        self.nx = len(self.state_order)
        unzip = extract(str(fmu_path), unzipdir=workdir)
        self.fmu = FMU2Model(
            guid=self.md.guid, unzipDirectory=unzip,
            modelIdentifier=self.md.modelExchange.modelIdentifier, instanceName="linearize",
        )
        param_vrs = [self.vr(n, "parameters") for n in parameters]
        self.fmu.instantiate()
        try:
            self.fmu.setupExperiment(startTime=0.0)
            if parameters:
                self.fmu.setReal(param_vrs, [float(v) for v in parameters.values()])
            self.fmu.enterInitializationMode()
            self.fmu.exitInitializationMode()
            while self.fmu.newDiscreteStates()[0]:
                pass
            self.fmu.enterContinuousTimeMode()
        except Exception:
            self.fmu.freeInstance()
            raise
        self._x = (ctypes.c_double * self.nx)()
        self._dx = (ctypes.c_double * self.nx)()

    def vr(self, name: str, what: str) -> int:
        if name not in self.vars:
            raise ValueError(f"{what}: the FMU has no variable {name!r}")
        return self.vars[name].valueReference

    def set_states(self, x_fmu_order: np.ndarray) -> None:
        self._x[:] = [float(v) for v in x_fmu_order]
        self.fmu.setContinuousStates(self._x, self.nx)

    def derivatives(self) -> np.ndarray:
        self.fmu.getDerivatives(self._dx, self.nx)
        return np.array(self._dx[:], dtype=float)

    def close(self) -> None:
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


def linearize_fmu(
    fmu_path,
    states: Sequence[str],
    inputs: Sequence[str],
    outputs: Sequence[str] | None = None,
    parameters: Mapping[str, float] | None = None,
    x_op=None,
    u_op=None,
    method: str = "auto",
) -> LinearModel:
    """Linearize an FMI 2.0 Model Exchange FMU at an operating point.

    Parameters
    ----------
    fmu_path : path to the ``.fmu`` file
    states : names of the FMU's continuous states, in the order wanted for the model; they
        must be exactly the FMU's states (``<Derivatives>`` of its modelDescription), any order.
    inputs : names of the input variables that become the columns of B
    outputs : names of real variables that become the rows of C, D; default ``states`` (C = I)
    parameters : values to set before initialization, by name
    x_op : operating state in ``states`` order (default zeros)
    u_op : operating input in ``inputs`` order (default zeros); other inputs keep their start values
    method : ``"auto"`` (directional derivatives when the FMU declares
        ``providesDirectionalDerivative``, else finite differences), ``"directional"`` or
        ``"finite-difference"`` (central differences, step 1e-6·max(1, |value|))

    Returns
    -------
    LinearModel
        Continuous (``dt = 0``); A = ∂ẋ/∂x, B = ∂ẋ/∂u, C = ∂y/∂x, D = ∂y/∂u.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    fmu_path = Path(fmu_path)
    if not fmu_path.is_file():
        raise ValueError(f"fmu_path {str(fmu_path)!r} is not a file")
    states = tuple(states)
    inputs = tuple(inputs) if not isinstance(inputs, str) else (inputs,)
    outputs = states if outputs is None else (tuple(outputs) if not isinstance(outputs, str) else (outputs,))
    x0 = _vector("x_op", x_op, len(states))
    u0 = _vector("u_op", u_op, len(inputs))
    workdir = tempfile.mkdtemp(prefix="linearize_fmu_")
    session = None
    try:
        session = _MeSession(fmu_path, dict(parameters or {}), workdir)
        if sorted(states) != sorted(session.state_order):
            raise ValueError(
                f"states {list(states)} must be the FMU's continuous states {session.state_order} (any order)"
            )
        for n in inputs:
            v = session.vars.get(n)
            if v is None or v.causality != "input" or v.type != "Real":
                raise ValueError(f"inputs: {n!r} is not a real input of the FMU")
        for n in outputs:
            if n not in session.vars or session.vars[n].type != "Real":
                raise ValueError(f"outputs: {n!r} is not a real variable of the FMU")
        perm = [session.state_order.index(n) for n in states]  # FMU index of model state i
        in_vrs = [session.vr(n, "inputs") for n in inputs]
        out_vrs = [session.vr(n, "outputs") for n in outputs]
        state_vrs = [session.vr(n, "states") for n in states]
        der_vrs = [session.derivative_vrs[j] for j in perm]
        provides = bool(session.md.modelExchange.providesDirectionalDerivative)
        if method == "directional" and not provides:
            raise ValueError(f"method='directional' but {fmu_path.name} does not provide directional derivatives")
        use_dd = method == "directional" or (method == "auto" and provides)

        def set_point(x: np.ndarray, u: np.ndarray) -> None:
            x_fmu = np.empty(session.nx)
            x_fmu[perm] = x
            session.set_states(x_fmu)
            session.fmu.setReal(in_vrs, [float(v) for v in u])

        def evaluate(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            set_point(x, u)
            xdot_fmu = session.derivatives()
            y = np.array(session.fmu.getReal(out_vrs), dtype=float)
            return xdot_fmu[perm], y

        n_x, n_u, n_y = len(states), len(inputs), len(outputs)
        if use_dd:
            # Outputs that are states have the exact rows [e_i, 0]; only the others are asked for.
            set_point(x0, u0)
            asked = [i for i, n in enumerate(outputs) if n not in states]
            unknowns = der_vrs + [out_vrs[i] for i in asked]
            jac = np.zeros((n_x + n_y, n_x + n_u))
            for i, n in enumerate(outputs):
                if n in states:
                    jac[n_x + i, states.index(n)] = 1.0
            rows = list(range(n_x)) + [n_x + i for i in asked]
            for j, known in enumerate(state_vrs + in_vrs):
                jac[rows, j] = session.fmu.getDirectionalDerivative(unknowns, [known], [1.0])
        else:
            z0 = np.concatenate([x0, u0])
            jac = np.zeros((n_x + n_y, n_x + n_u))
            for j in range(n_x + n_u):
                h = 1e-6 * max(1.0, abs(z0[j]))
                zp, zm = z0.copy(), z0.copy()
                zp[j] += h
                zm[j] -= h
                fp = np.concatenate(evaluate(zp[:n_x], zp[n_x:]))
                fm = np.concatenate(evaluate(zm[:n_x], zm[n_x:]))
                jac[:, j] = (fp - fm) / (2 * h)
        A, B = jac[:n_x, :n_x], jac[:n_x, n_x:]
        C, D = jac[n_x:, :n_x], jac[n_x:, n_x:]
    finally:
        if session is not None:
            session.close()
        shutil.rmtree(workdir, ignore_errors=True)
    return LinearModel(
        A=A, B=B, C=C, D=D, dt=0.0, x_op=x0, u_op=u0,
        state_names=states, input_names=inputs, output_names=outputs,
    )
