"""Linearization of a nonlinear plant around an operating point.

Two sources give the same :class:`~designs.linear_model.LinearModel`:

* :func:`linearize` — the CasADi twin, exact Jacobians by algorithmic differentiation;
* :func:`linearize_fmu` — any FMI 2.0 or 3.0 FMU with Model Exchange, through
  ``fmi2GetDirectionalDerivative`` / ``fmi3GetDirectionalDerivative`` when the FMU declares
  ``providesDirectionalDerivative`` (FMI 2.0) / ``providesDirectionalDerivatives`` (FMI 3.0),
  else central finite differences of ``fmi2GetDerivatives`` / ``fmi3GetContinuousStateDerivatives``
  (and of ``fmi2GetReal`` / ``fmi3GetFloat64`` on the outputs). The caller names the FMU's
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
# FMU (FMI 2.0 or 3.0 Model Exchange)
# ---------------------------------------------------------------------------------------------

def _fmi3_provides_directional(fmu_path: Path) -> bool:
    """``providesDirectionalDerivatives`` of the FMI 3.0 ``<ModelExchange>`` element.

    Read from modelDescription.xml here because fmpy 0.3 parses only the FMI 2.0 spelling
    (``providesDirectionalDerivative``) and reports False for every FMI 3.0 FMU.
    """
    import xml.etree.ElementTree as ET
    import zipfile

    with zipfile.ZipFile(fmu_path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    me = root.find("ModelExchange")
    return me is not None and me.get("providesDirectionalDerivatives", "false").strip().lower() in ("true", "1")


class _MeSession:
    """One Model Exchange instance in continuous-time mode, addressed by value references.

    Subclasses wrap the FMI 2.0 and 3.0 calls behind the same few methods: ``set_reals``,
    ``get_reals``, ``set_states``, ``derivatives``, ``directional``, ``close``.
    """

    #: name of the 64-bit real type in the model description
    real_type = ""

    def __init__(self, md, fmu_path: Path):
        if md.modelExchange is None:
            raise ValueError(f"fmu_path {fmu_path}: the FMU does not support Model Exchange")
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        self.state_order = [d.variable.derivative.name for d in md.derivatives]
        self.derivative_vrs = [d.variable.valueReference for d in md.derivatives]
        self.nx = len(self.state_order)
        self.provides_directional = False
        self._x = (ctypes.c_double * self.nx)()
        self._dx = (ctypes.c_double * self.nx)()

    def vr(self, name: str, what: str) -> int:
        if name not in self.vars:
            raise ValueError(f"{what}: the FMU has no variable {name!r}")
        return self.vars[name].valueReference

    def is_real(self, name: str) -> bool:
        return name in self.vars and self.vars[name].type == self.real_type

    def _start(self, parameters: Mapping[str, float]) -> None:
        """Instantiate, set parameters, initialize and enter continuous-time mode."""
        param_vrs = [self.vr(n, "parameters") for n in parameters]
        self.fmu.instantiate()
        try:
            self._initialize(param_vrs, [float(v) for v in parameters.values()])
        except Exception:
            self.fmu.freeInstance()
            raise

    def set_states(self, x_fmu_order: np.ndarray) -> None:
        self._x[:] = [float(v) for v in x_fmu_order]
        self.fmu.setContinuousStates(self._x, self.nx)

    def directional(self, unknowns: list[int], known: int) -> np.ndarray:
        """∂(unknowns)/∂(known) at the current point (same fmpy signature in FMI 2.0 and 3.0)."""
        return np.array(self.fmu.getDirectionalDerivative(unknowns, [known], [1.0]), dtype=float)

    def close(self) -> None:
        try:
            self.fmu.terminate()
        finally:
            self.fmu.freeInstance()


class _Fmi2Session(_MeSession):
    real_type = "Real"

    def __init__(self, md, fmu_path: Path, parameters: Mapping[str, float], workdir: str):
        from fmpy import extract
        from fmpy.fmi2 import FMU2Model

        super().__init__(md, fmu_path)
        self.provides_directional = bool(md.modelExchange.providesDirectionalDerivative)
        self.fmu = FMU2Model(guid=md.guid, unzipDirectory=extract(str(fmu_path), unzipdir=workdir),
                             modelIdentifier=md.modelExchange.modelIdentifier, instanceName="linearize")
        self._start(parameters)

    def _initialize(self, param_vrs: list[int], values: list[float]) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        if param_vrs:
            self.fmu.setReal(param_vrs, values)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        while self.fmu.newDiscreteStates()[0]:
            pass
        self.fmu.enterContinuousTimeMode()

    def set_reals(self, vrs: list[int], values) -> None:
        self.fmu.setReal(vrs, [float(v) for v in values])

    def get_reals(self, vrs: list[int]) -> np.ndarray:
        return np.array(self.fmu.getReal(vrs), dtype=float)

    def derivatives(self) -> np.ndarray:
        self.fmu.getDerivatives(self._dx, self.nx)
        return np.array(self._dx[:], dtype=float)


class _Fmi3Session(_MeSession):
    real_type = "Float64"

    def __init__(self, md, fmu_path: Path, parameters: Mapping[str, float], workdir: str):
        from fmpy import extract
        from fmpy.fmi3 import FMU3Model

        super().__init__(md, fmu_path)
        self.provides_directional = _fmi3_provides_directional(fmu_path)
        self.fmu = FMU3Model(guid=md.guid, unzipDirectory=extract(str(fmu_path), unzipdir=workdir),
                             modelIdentifier=md.modelExchange.modelIdentifier, instanceName="linearize")
        self._start(parameters)

    def _initialize(self, param_vrs: list[int], values: list[float]) -> None:
        if param_vrs:
            self.fmu.setFloat64(param_vrs, values)
        self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()  # -> Event Mode
        while self.fmu.updateDiscreteStates()[0]:
            pass
        self.fmu.enterContinuousTimeMode()

    def set_reals(self, vrs: list[int], values) -> None:
        self.fmu.setFloat64(vrs, [float(v) for v in values])

    def get_reals(self, vrs: list[int]) -> np.ndarray:
        return np.array(self.fmu.getFloat64(vrs), dtype=float)

    def derivatives(self) -> np.ndarray:
        self.fmu.getContinuousStateDerivatives(self._dx, self.nx)
        return np.array(self._dx[:], dtype=float)


def _open_session(fmu_path: Path, parameters: Mapping[str, float], workdir: str) -> _MeSession:
    from fmpy import read_model_description

    md = read_model_description(str(fmu_path))
    sessions = {"2.0": _Fmi2Session, "3.0": _Fmi3Session}
    if md.fmiVersion not in sessions:
        raise ValueError(f"fmu_path {fmu_path}: FMI version {md.fmiVersion}, expected one of {list(sessions)}")
    return sessions[md.fmiVersion](md, fmu_path, parameters, workdir)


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
    """Linearize an FMI 2.0 or 3.0 Model Exchange FMU at an operating point.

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
    method : ``"auto"`` (directional derivatives when the FMU declares them —
        ``providesDirectionalDerivative`` in FMI 2.0, ``providesDirectionalDerivatives`` in
        FMI 3.0 — else finite differences), ``"directional"`` or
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
        session = _open_session(fmu_path, dict(parameters or {}), workdir)
        if sorted(states) != sorted(session.state_order):
            raise ValueError(
                f"states {list(states)} must be the FMU's continuous states {session.state_order} (any order)"
            )
        for n in inputs:
            v = session.vars.get(n)
            if v is None or v.causality != "input" or v.type != session.real_type:
                raise ValueError(f"inputs: {n!r} is not a real input of the FMU")
        for n in outputs:
            if not session.is_real(n):
                raise ValueError(f"outputs: {n!r} is not a real variable of the FMU")
        perm = [session.state_order.index(n) for n in states]  # FMU index of model state i
        in_vrs = [session.vr(n, "inputs") for n in inputs]
        out_vrs = [session.vr(n, "outputs") for n in outputs]
        state_vrs = [session.vr(n, "states") for n in states]
        der_vrs = [session.derivative_vrs[j] for j in perm]
        provides = session.provides_directional
        if method == "directional" and not provides:
            raise ValueError(f"method='directional' but {fmu_path.name} does not provide directional derivatives")
        use_dd = method == "directional" or (method == "auto" and provides)

        def set_point(x: np.ndarray, u: np.ndarray) -> None:
            x_fmu = np.empty(session.nx)
            x_fmu[perm] = x
            session.set_states(x_fmu)
            session.set_reals(in_vrs, u)

        def evaluate(x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            set_point(x, u)
            xdot_fmu = session.derivatives()
            y = session.get_reals(out_vrs)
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
                jac[rows, j] = session.directional(unknowns, known)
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
