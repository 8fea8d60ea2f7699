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

import collections
import ctypes
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from designs.linear_model import LinearModel
from plants.elements import ElementTable, element_names, shape as _shape

METHODS = ("auto", "directional", "finite-difference")

__all__ = ["linearize", "linearize_fmu", "trim_fmu", "element_names", "METHODS"]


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

def fmi3_provides_directional(fmu_path: Path) -> bool:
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
    """One Model Exchange instance in continuous-time mode, addressed by scalar *element* names.

    A scalar variable is one element named as in the model description; an FMI 3 array ``x``
    of n values is the n elements ``x[1]`` … ``x[n]`` (:func:`element_names`), and the array's
    own name stands for all of them. The continuous states are the FMU's, in its order: FMI 2
    ``<Derivatives>`` (``numberOfContinuousStates``), FMI 3 ``<ContinuousStateDerivative>``
    with arrays expanded. Subclasses wrap the FMI 2.0 and 3.0 calls: ``_set``, ``_get``,
    ``set_states``, ``derivatives``, ``directional``, ``close``.
    """

    #: name of the 64-bit real type in the model description
    real_type = ""

    def __init__(self, md, fmu_path: Path):
        if md.modelExchange is None:
            raise ValueError(f"fmu_path {fmu_path}: the FMU does not support Model Exchange")
        self.md = md
        self.vars = {v.name: v for v in md.modelVariables}
        #: element name -> (variable, offset in the flattened variable)
        self.elements: dict[str, tuple[object, int]] = ElementTable(md.modelVariables).elements
        self.state_order = [n for d in md.derivatives for n in element_names(d.variable.derivative)]
        self.nx = len(self.state_order)
        declared = getattr(md, "numberOfContinuousStates", self.nx) or self.nx
        if declared != self.nx:
            raise ValueError(f"fmu_path {fmu_path}: {declared} continuous states declared, but the derivatives "
                             f"list {self.nx} ({self.state_order})")
        self.has_arrays = any(_shape(d.variable) for d in md.derivatives)
        self.provides_directional = False
        self._x = (ctypes.c_double * self.nx)()
        self._dx = (ctypes.c_double * self.nx)()
        #: the FMU's log messages ("[status] text"), kept instead of printed
        self.messages: collections.deque[str] = collections.deque(maxlen=20)

    def expand(self, names: Sequence[str], what: str) -> tuple[str, ...]:
        """Element names of ``names`` (an array's own name stands for all its elements)."""
        out: list[str] = []
        for n in names:
            if n in self.vars and _shape(self.vars[n]):
                out += element_names(self.vars[n])
            else:
                out.append(n)  # unknown names are reported by the caller's check
        if len(set(out)) != len(out):
            raise ValueError(f"{what} has duplicate names: {out}")
        return tuple(out)

    def variable(self, element: str):
        return self.elements[element][0]

    def is_real(self, element: str) -> bool:
        return element in self.elements and self.variable(element).type == self.real_type

    def is_scalar(self, element: str) -> bool:
        return not _shape(self.variable(element))

    def vr(self, element: str) -> int:
        return self.variable(element).valueReference

    def set_reals(self, elements: Sequence[str], values) -> None:
        """Set elements by name; an array is written whole (its other elements kept)."""
        groups: dict[int, tuple[object, dict[int, float]]] = {}
        for n, value in zip(elements, values):
            var, k = self.elements[n]
            groups.setdefault(var.valueReference, (var, {}))[1][k] = float(value)
        scalars = [(vr, d[0]) for vr, (var, d) in groups.items() if not _shape(var)]
        if scalars:
            self._set([vr for vr, _ in scalars], [v for _, v in scalars])
        for vr, (var, d) in groups.items():
            if _shape(var):
                size = int(np.prod(_shape(var)))
                current = self._get([vr], size)
                for k, v in d.items():
                    current[k] = v
                self._set([vr], current)

    def get_reals(self, elements: Sequence[str]) -> np.ndarray:
        out = np.empty(len(elements))
        cache: dict[int, list] = {}
        for i, n in enumerate(elements):
            var, k = self.elements[n]
            shape = _shape(var)
            if var.valueReference not in cache:
                cache[var.valueReference] = self._get([var.valueReference], int(np.prod(shape)) if shape else 1)
            out[i] = cache[var.valueReference][k]
        return out

    def _start(self, parameters: Mapping[str, float]) -> None:
        """Instantiate, set parameters, initialize and enter continuous-time mode."""
        for n in parameters:
            if n not in self.elements:
                raise ValueError(f"parameters: the FMU has no variable {n!r}")
        self._instantiate_logged()
        try:
            self._initialize(list(parameters), [float(v) for v in parameters.values()])
        except Exception as exc:
            if self.messages and exc.args and isinstance(exc.args[0], str):
                exc.args = (f"{exc.args[0]} FMU log: {self.messages[-1]}",) + exc.args[1:]
            try:
                self.fmu.freeInstance()
            except Exception as free_error:  # noqa: BLE001 -- the initialization error is the one to see
                _log_cleanup(free_error)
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


def _log_cleanup(exc: BaseException) -> None:
    import logging

    logging.getLogger(__name__).warning("freeing the FMU after an error failed too: %s: %s",
                                        type(exc).__name__, exc)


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

    def _instantiate_logged(self) -> None:
        from cosim.fmu_plant import fmi2_logging_callbacks

        self.fmu.instantiate(callbacks=fmi2_logging_callbacks(self.messages))

    def _initialize(self, names: list[str], values: list[float]) -> None:
        self.fmu.setupExperiment(startTime=0.0)
        if names:
            self.set_reals(names, values)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        while self.fmu.newDiscreteStates()[0]:
            pass
        self.fmu.enterContinuousTimeMode()

    def _set(self, vrs: list[int], values) -> None:
        self.fmu.setReal(vrs, [float(v) for v in values])

    def _get(self, vrs: list[int], n_values: int) -> list:
        return list(self.fmu.getReal(vrs))

    def derivatives(self) -> np.ndarray:
        self.fmu.getDerivatives(self._dx, self.nx)
        return np.array(self._dx[:], dtype=float)


class _Fmi3Session(_MeSession):
    real_type = "Float64"

    def __init__(self, md, fmu_path: Path, parameters: Mapping[str, float], workdir: str):
        from fmpy import extract
        from fmpy.fmi3 import FMU3Model

        super().__init__(md, fmu_path)
        self.provides_directional = fmi3_provides_directional(fmu_path)
        self.fmu = FMU3Model(guid=md.guid, unzipDirectory=extract(str(fmu_path), unzipdir=workdir),
                             modelIdentifier=md.modelExchange.modelIdentifier, instanceName="linearize")
        self._start(parameters)

    def _instantiate_logged(self) -> None:
        from cosim.fmu_plant import fmi3_log_message

        self.fmu.instantiate(logMessage=fmi3_log_message(self.messages))

    def _initialize(self, names: list[str], values: list[float]) -> None:
        if names:
            self.set_reals(names, values)
        self.fmu.enterInitializationMode(startTime=0.0)
        self.fmu.exitInitializationMode()  # -> Event Mode
        while self.fmu.updateDiscreteStates()[0]:
            pass
        self.fmu.enterContinuousTimeMode()

    def _set(self, vrs: list[int], values) -> None:
        self.fmu.setFloat64(vrs, [float(v) for v in values])

    def _get(self, vrs: list[int], n_values: int) -> list:
        return list(self.fmu.getFloat64(vrs, n_values))

    def derivatives(self) -> np.ndarray:
        self.fmu.getContinuousStateDerivatives(self._dx, self.nx)
        return np.array(self._dx[:], dtype=float)


class _Session:
    """``with _Session(fmu, parameters) as session``: extract, instantiate, initialize; on the way
    out terminate, free and delete. A clean-up failure after an error is logged, never raised
    in its place, so the first error is the one the caller sees."""

    def __init__(self, fmu_path: Path, parameters: Mapping[str, float]):
        self.fmu_path = fmu_path
        self.parameters = dict(parameters)
        self.workdir = ""
        self.session: _MeSession | None = None

    def __enter__(self) -> _MeSession:
        from fmpy import read_model_description

        md = read_model_description(str(self.fmu_path))
        sessions = {"2.0": _Fmi2Session, "3.0": _Fmi3Session}
        if md.fmiVersion not in sessions:
            raise ValueError(f"fmu_path {self.fmu_path}: FMI version {md.fmiVersion}, expected one of {list(sessions)}")
        self.workdir = tempfile.mkdtemp(prefix="linearize_fmu_")
        try:
            self.session = sessions[md.fmiVersion](md, self.fmu_path, self.parameters, self.workdir)
        except BaseException:
            shutil.rmtree(self.workdir, ignore_errors=True)
            raise
        return self.session

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            self.session.close()
        except Exception as close_error:  # noqa: BLE001
            if exc is None:
                raise
            _log_cleanup(close_error)
        finally:
            shutil.rmtree(self.workdir, ignore_errors=True)


def _check_point(session: _MeSession, states: Sequence[str], inputs: Sequence[str], outputs: Sequence[str]):
    """Element names of states, inputs and outputs checked against the FMU."""
    states = session.expand(states, "states")
    if sorted(states) != sorted(session.state_order):
        raise ValueError(
            f"states {list(states)} must be the FMU's continuous states {session.state_order} (any order)"
        )
    inputs = session.expand(inputs, "inputs")
    for n in inputs:
        if n not in session.elements or session.variable(n).causality != "input" or not session.is_real(n):
            raise ValueError(f"inputs: {n!r} is not a real input of the FMU")
    outputs = session.expand(outputs, "outputs")
    for n in outputs:
        if not session.is_real(n):
            raise ValueError(f"outputs: {n!r} is not a real variable of the FMU")
    return states, inputs, outputs


class _Point:
    """f(x, u) and h(x, u) of a session in the caller's state order."""

    def __init__(self, session: _MeSession, states, inputs, outputs):
        self.session, self.states, self.inputs, self.outputs = session, states, inputs, outputs
        self.perm = [session.state_order.index(n) for n in states]  # FMU index of model state i

    def set(self, x: np.ndarray, u: np.ndarray) -> None:
        x_fmu = np.empty(self.session.nx)
        x_fmu[self.perm] = x
        self.session.set_states(x_fmu)
        if self.inputs:
            self.session.set_reals(self.inputs, u)

    def __call__(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.set(x, u)
        xdot = self.session.derivatives()[self.perm]
        y = self.session.get_reals(self.outputs) if self.outputs else np.zeros(0)
        return xdot, y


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
        must be exactly the FMU's states (FMI 2 ``<Derivatives>``, FMI 3
        ``<ContinuousStateDerivative>``), any order. The states may be outputs or locals; an
        FMI 3 array state ``x`` of n values is given as ``x[1]`` … ``x[n]`` or as ``x`` (all
        n, in order); the model's state names are then the element names.
    inputs : names of the input variables that become the columns of B; may be empty (an FMU
        without inputs: B has shape (n_x, 0))
    outputs : names of real variables (outputs, locals, states) that become the rows of C, D;
        default ``states`` (C = I)
    parameters : values to set before initialization, by name (start values of parameters,
        and of states with ``initial = "exact"/"approx"``)
    x_op : operating state in ``states`` order (default zeros)
    u_op : operating input in ``inputs`` order (default zeros); other inputs keep their start values
    method : ``"auto"`` (directional derivatives when the FMU declares them —
        ``providesDirectionalDerivative`` in FMI 2.0, ``providesDirectionalDerivatives`` in
        FMI 3.0 — and all variables involved are scalars, else finite differences),
        ``"directional"`` or ``"finite-difference"`` (central differences, step
        1e-6·max(1, |value|))

    Returns
    -------
    LinearModel
        Continuous (``dt = 0``); A = ∂ẋ/∂x, B = ∂ẋ/∂u, C = ∂y/∂x, D = ∂y/∂u.

    Raises
    ------
    ValueError
        for a name that is not what it must be, or a method the FMU does not offer. An FMU
        error is raised as fmpy raises it; an error while freeing the FMU after a first error
        is logged, so the first one is what the caller sees.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {list(METHODS)}, got {method!r}")
    fmu_path = Path(fmu_path)
    if not fmu_path.is_file():
        raise ValueError(f"fmu_path {str(fmu_path)!r} is not a file")
    states = (states,) if isinstance(states, str) else tuple(states)
    inputs = (inputs,) if isinstance(inputs, str) else tuple(inputs)
    outputs = states if outputs is None else ((outputs,) if isinstance(outputs, str) else tuple(outputs))
    with _Session(fmu_path, parameters or {}) as session:
        states, inputs, outputs = _check_point(session, states, inputs, outputs)
        x0 = _vector("x_op", x_op, len(states))
        u0 = _vector("u_op", u_op, len(inputs))
        point = _Point(session, states, inputs, outputs)
        scalar = all(session.is_scalar(n) for n in states + inputs + outputs)
        provides = session.provides_directional
        if method == "directional" and not (provides and scalar):
            raise ValueError(f"method='directional' but {fmu_path.name} does not provide directional derivatives"
                             + ("" if provides else "") + (" for array variables" if provides else ""))
        use_dd = method == "directional" or (method == "auto" and provides and scalar)

        n_x, n_u, n_y = len(states), len(inputs), len(outputs)
        jac = np.zeros((n_x + n_y, n_x + n_u))
        if use_dd:
            # Outputs that are states have the exact rows [e_i, 0]; only the others are asked for.
            point.set(x0, u0)
            der_vrs = [session.md.derivatives[j].variable.valueReference for j in point.perm]
            asked = [i for i, n in enumerate(outputs) if n not in states]
            unknowns = der_vrs + [session.vr(outputs[i]) for i in asked]
            for i, n in enumerate(outputs):
                if n in states:
                    jac[n_x + i, states.index(n)] = 1.0
            rows = list(range(n_x)) + [n_x + i for i in asked]
            for j, known in enumerate([session.vr(n) for n in states + inputs]):
                jac[rows, j] = session.directional(unknowns, known)
        else:
            z0 = np.concatenate([x0, u0])
            for j in range(n_x + n_u):
                h = 1e-6 * max(1.0, abs(z0[j]))
                zp, zm = z0.copy(), z0.copy()
                zp[j] += h
                zm[j] -= h
                fp = np.concatenate(point(zp[:n_x], zp[n_x:]))
                fm = np.concatenate(point(zm[:n_x], zm[n_x:]))
                jac[:, j] = (fp - fm) / (2 * h)
        y_op = point(x0, u0)[1]   # the outputs at the operating point (h(x_op, u_op))
    A, B = jac[:n_x, :n_x], jac[:n_x, n_x:]
    C, D = jac[n_x:, :n_x], jac[n_x:, n_x:]
    return LinearModel(
        A=A, B=B, C=C, D=D, dt=0.0, x_op=x0, u_op=u0,
        state_names=states, input_names=inputs, output_names=outputs, y_op=y_op,
    )


def trim_fmu(
    fmu_path,
    states: Sequence[str],
    inputs: Sequence[str],
    x_op,
    parameters: Mapping[str, float] | None = None,
    u_guess=None,
    solve: bool = True,
) -> tuple[np.ndarray, float, str]:
    """The input that makes ``x_op`` an equilibrium: u_op = argmin_u ‖f(x_op, u)‖² (least squares).

    Parameters as :func:`linearize_fmu`; ``u_guess`` starts the search (default zeros); with
    ``solve=False`` the input is ``u_guess`` as given and only the residual is evaluated.

    Returns
    -------
    (u_op, residual, worst) : u_op in ``inputs`` order (shape (0,) without inputs), the residual
        max_i |ẋ_i| at (x_op, u_op) [state units per second] and the name of the state whose
        derivative it is. The caller decides what residual is too large.
    """
    from scipy.optimize import least_squares

    fmu_path = Path(fmu_path)
    if not fmu_path.is_file():
        raise ValueError(f"fmu_path {str(fmu_path)!r} is not a file")
    states = (states,) if isinstance(states, str) else tuple(states)
    inputs = (inputs,) if isinstance(inputs, str) else tuple(inputs)
    with _Session(fmu_path, parameters or {}) as session:
        states, inputs, _ = _check_point(session, states, inputs, ())
        x0 = _vector("x_op", x_op, len(states))
        u = _vector("u_guess", u_guess, len(inputs))
        point = _Point(session, states, inputs, ())
        if inputs and solve:
            sol = least_squares(lambda v: point(x0, v)[0], u, method="lm" if len(states) >= len(inputs) else "trf",
                                xtol=1e-14, ftol=1e-14, gtol=1e-14)
            u = np.asarray(sol.x, dtype=float)
        xdot = point(x0, u)[0]
    worst = int(np.argmax(np.abs(xdot)))
    return u, float(np.abs(xdot)[worst]), states[worst]
