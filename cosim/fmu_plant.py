"""A plant FMU (FMI 2.0 or 3.0 Co-Simulation) driven by variable *names*.

The FMU is read and extracted once; ``reset()`` brings the same instance back to the start of a
run (``fmi2Reset``/``fmi3Reset``, then start values, parameters and initialization again), so a
batch of runs never re-extracts or reloads the shared library. The caller names which variables
are the states (in the order the designs use), the control input(s), the disturbance inputs and
the measured outputs; the defaults fit our CartPole FMU.

FMI 3 array variables are addressed by *element*: ``x[1]``, ``x[2]`` … (1-based, row-major,
:mod:`plants.elements`), and an array's own name stands for all its elements in a list of
names (states, outputs, inputs). FMI 3 reads and writes an array whole: one ``fmi3GetFloat64``
call reads every variable named, and an input array is kept in a buffer (its start values,
then what was last written) that is written whole when one of its elements changes.

The master loop uses :meth:`FmuPlant.hot_path` — the raw ctypes entry points with value
references and buffers prepared once — so that a communication step costs little more than
the FMU's own ``doStep``.
"""

from __future__ import annotations

import collections
import itertools
import ctypes
import hashlib
import math
import multiprocessing.util
import os
import shutil
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import fmpy
from fmpy import extract, fmi2, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave

try:  # fmpy's native helper that formats the FMI 2 logger's variadic arguments
    from fmpy.logging import addLoggerProxy
except Exception:  # pragma: no cover - platform without the helper: messages stay unformatted
    addLoggerProxy = None

from plants.elements import ElementTable, element_names, start_values
from plants.interface import PlantInterface, cartpole_interface

#: The defaults of :class:`FmuPlant`: our CartPole FMU, as ``plants/cartpole/model.toml`` describes it.
_CARTPOLE = cartpole_interface()
STATE_NAMES, CONTROL_INPUT, DISTURBANCE_INPUTS = _CARTPOLE.states, _CARTPOLE.inputs[0], _CARTPOLE.disturbance_inputs

__all__ = ["FmuPlant", "FmuError", "HotPath"]

_OK, _WARNING, _DISCARD = 0, 1, 2
_STATUS_LABEL = ("ok", "warning", "discard", "error", "fatal", "pending")
_REAL_TYPES = ("Real", "Float64")


def _fmi2_log(env, name, status, category, message) -> None:
    """The one FMI 2 logger of every FmuPlant: appends to the log of the instance whose
    component environment ``env`` is. One function for the process, never freed, because fmpy's
    logger proxy (which formats the printf-style arguments) forwards every proxied callback,
    fmpy's default ones included, to the logger proxied last, kept in one C global."""
    log = _FMI2_LOGS.get(env or 0)
    if log is not None:
        log.append(f"[{_label(status)}] {message.decode('utf-8', 'replace')}")


_FMI2_LOGS: "weakref.WeakValueDictionary[int, collections.deque]" = weakref.WeakValueDictionary()
_LOG_KEYS = itertools.count(1)
_FMI2_LOGGER = fmi2.fmi2CallbackLoggerTYPE(_fmi2_log)


def fmi2_logging_callbacks(messages: "collections.deque[str]") -> fmi2.fmi2CallbackFunctions:
    """FMI 2 callbacks whose logger appends the FMU's messages to ``messages`` (formatted
    ``[status] text``) instead of printing them. The caller keeps ``messages`` alive for as
    long as the instance lives (the registry holds it weakly) and the returned structure too
    (fmpy's ``instantiate`` keeps it on the FMU object)."""
    callbacks = fmi2.fmi2CallbackFunctions()
    callbacks.logger = _FMI2_LOGGER
    callbacks.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(fmpy.calloc)
    callbacks.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(fmpy.free)
    # The component environment names this instance's log (see _fmi2_log).
    key = next(_LOG_KEYS)
    _FMI2_LOGS[key] = messages
    callbacks.componentEnvironment = ctypes.c_void_p(key)
    if addLoggerProxy is not None:
        addLoggerProxy(ctypes.byref(callbacks))  # formats the printf-style arguments
    return callbacks


def fmi3_log_message(messages: "collections.deque[str]") -> Callable:
    """An FMI 3 ``logMessage`` callback for fmpy's ``instantiate`` that appends to ``messages``."""

    def log(env, status: int, category, message: bytes) -> None:
        messages.append(f"[{_label(status)}] {message.decode('utf-8', 'replace')}")

    return log


class FmuError(RuntimeError):
    """The FMU returned an error status (or refused a call) at run time."""


def _label(status: int) -> str:
    return _STATUS_LABEL[status] if 0 <= status < len(_STATUS_LABEL) else f"status {status}"


def file_sha256(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


class _Layout:
    """Where a list of element names lives in one FMI get/set call: the variables they belong to,
    in order of first appearance (value references and value counts, an array counted whole),
    and the position of each element among the concatenated values. ``direct`` when the values
    are the elements themselves, in order (all scalars, or whole arrays named in order)."""

    def __init__(self, table: ElementTable, names: Sequence[str]) -> None:
        base: dict[str, int] = {}
        self.variables: list = []
        n_values = 0
        for n in names:
            var = table[n].variable
            if var.name not in base:
                base[var.name] = n_values
                self.variables.append(var)
                n_values += len(element_names(var))
        #: where each variable's values start among the concatenated values, by variable name
        self.base = base
        self.vrs = [v.valueReference for v in self.variables]
        self.n_values = n_values
        self.positions = tuple(base[table[n].variable.name] + table[n].offset for n in names)
        self.direct = self.positions == tuple(range(n_values))

    def start(self) -> list[float]:
        """The declared start values of the variables, concatenated."""
        return [x for v in self.variables for x in start_values(v)]


@dataclass(frozen=True)
class HotPath:
    """Raw per-step entry points of an initialized FMU, for the master loop.

    ``inputs`` is a ctypes double array holding the control inputs followed by the disturbance
    inputs (``FmuPlant.input_names + FmuPlant.disturbance_names``); write into it, then call
    ``set_inputs()``. ``do_step(t, h)`` returns the FMI status (0 ok, 1 warning, >= 2 failed)
    and, for FMI 3.0, whether the FMU asked to terminate. ``read()`` returns the values of
    ``FmuPlant.read_names`` (states first, then outputs that are not states) as a list of floats,
    or None when the FMU refuses the read. Array elements cost one read of their arrays (all
    variables in one ``fmi3GetFloat64``); an input element is written with its whole array.
    """

    inputs: ctypes.Array
    set_inputs: Callable[[], int]
    do_step: Callable[[float, float], int]
    read: Callable[[], list]


class FmuPlant:
    """A Co-Simulation FMU as a plant with named states, inputs and outputs.

    Parameters
    ----------
    fmu_path : path of the ``.fmu`` file (FMI 2.0 or 3.0 with Co-Simulation)
    states : names of the state variables in design order (their start values must be
        settable when ``reset`` is given ``x0``); default ``("x", "v", "theta", "omega")``.
        Everywhere, an element of an FMI 3 array is named ``x[1]``, ``A[2,3]`` (1-based,
        row-major) and an array's own name in a list stands for all its elements.
    control_input : name (or names) of the control input(s), causality ``input``; default ``"F"``;
        ``()`` for an FMU without inputs (an open-loop run)
    disturbance_inputs : names of the disturbance inputs, causality ``input``;
        default ``("F_dist", "tau_dist")``
    outputs : names of the measured variables (outputs, locals or states, read by value
        reference), default = ``states``; may be empty (nothing measured)
    parameters : start values of parameters (causality ``parameter``) by name, e.g.
        ``{"M": 1.2}`` or an array element ``{"A[1,2]": 5.0}``; overridable per run in
        :meth:`reset`. Others keep the FMU's defaults.
    instance_name : FMU instance name (default: the model identifier)

    Raises
    ------
    ValueError
        naming the FMU and the variable when a name is unknown, has the wrong causality or is
        not a real variable, or when the FMU does not support Co-Simulation.

    Use as a context manager (or call :meth:`close`) to free the instance and delete the
    extracted directory.
    """

    def __init__(
        self,
        fmu_path: str | os.PathLike,
        states: Sequence[str] = STATE_NAMES,
        control_input: str | Sequence[str] = CONTROL_INPUT,
        disturbance_inputs: Sequence[str] = DISTURBANCE_INPUTS,
        outputs: Sequence[str] | None = None,
        parameters: Mapping[str, float] | None = None,
        instance_name: str | None = None,
    ) -> None:
        path = Path(fmu_path)
        if not path.is_file():
            raise ValueError(f"fmu_path: no FMU file at {str(path)!r}")
        self.fmu_path = path.resolve()
        self._label = self.fmu_path.name
        try:
            md = read_model_description(str(self.fmu_path), validate=False)
        except Exception as exc:  # a broken archive or XML
            raise ValueError(f"{self._label}: cannot read modelDescription.xml: {exc}") from exc
        self.model_description = md
        if md.coSimulation is None:
            raise ValueError(
                f"{self._label}: the FMU does not support Co-Simulation (model '{md.modelName}' "
                f"offers only Model Exchange); FmuPlant needs an FMI 2.0/3.0 Co-Simulation FMU"
            )
        self.fmi_version = md.fmiVersion
        if not (self.fmi_version.startswith("2.") or self.fmi_version.startswith("3.")):
            raise ValueError(f"{self._label}: FMI version {self.fmi_version} is not supported (2.0 or 3.0)")
        self.model_name = md.modelName
        self._vars = {v.name: v for v in md.modelVariables}
        try:
            self._elements = ElementTable(md.modelVariables)
        except ValueError as exc:  # an array whose size is a structural parameter
            raise ValueError(f"{self._label}: {exc}") from None

        self.state_names = self._names_arg("states", states)
        self.input_names = self._names_arg("control_input", (control_input,) if isinstance(control_input, str) else control_input,
                                           allow_empty=True)
        self.disturbance_names = self._names_arg("disturbance_inputs", disturbance_inputs, allow_empty=True)
        self.output_names = self.state_names if outputs is None else self._names_arg("outputs", outputs, allow_empty=True)
        #: the plant's description when built by :meth:`from_interface` (None otherwise)
        self.interface: PlantInterface | None = None
        for arg, names in (("control_input", self.input_names), ("disturbance_inputs", self.disturbance_names)):
            for n in names:
                self._require(n, arg, causality=("input",))
        for arg, names in (("states", self.state_names), ("outputs", self.output_names)):
            for n in names:
                self._require(n, arg)
        overlap = set(self.input_names) & set(self.disturbance_names)
        if overlap:
            raise ValueError(f"{self._label}: {sorted(overlap)} named both as control_input and disturbance_inputs")

        #: names read after every step: the states, then the outputs that are not states
        self.read_names = self.state_names + tuple(n for n in self.output_names if n not in self.state_names)
        self.state_index = tuple(range(len(self.state_names)))
        self.output_index = tuple(self.read_names.index(n) for n in self.output_names)
        self._read_layout = _Layout(self._elements, self.read_names)
        self._in_layout = _Layout(self._elements, self.input_names + self.disturbance_names)
        #: the input variables' values as last written (start values until the first reset)
        self._in_values = (ctypes.c_double * self._in_layout.n_values)(*self._in_layout.start())

        self._param_names = tuple(v.name for v in md.modelVariables if v.causality == "parameter")
        self._base_parameters = self._check_parameters("parameters", parameters or {})
        self.parameters: dict[str, float] = {}

        self._instance_name = instance_name
        self._unzipdir: str | None = None
        self._fmu = None
        self._initialized = False
        self._finalizer = None
        self.messages: collections.deque[str] = collections.deque(maxlen=20)
        self._sha256: str | None = None

    @classmethod
    def from_interface(cls, fmu_path: str | os.PathLike, interface: PlantInterface,
                       outputs: Sequence[str] | None = None, parameters: Mapping[str, float] | None = None,
                       instance_name: str | None = None) -> "FmuPlant":
        """The FMU as ``interface`` describes it: its states, control inputs and disturbance
        inputs; ``outputs`` default to ``interface.measured``."""
        plant = cls(fmu_path, states=interface.states, control_input=interface.inputs,
                    disturbance_inputs=interface.disturbance_inputs,
                    outputs=interface.measured if outputs is None else outputs,
                    parameters=parameters, instance_name=instance_name)
        plant.interface = interface
        return plant

    # ------------------------------------------------------------------ names
    def _var(self, name: str, arg: str):
        """The variable of the element ``name`` (a scalar's own name, or ``x[2]`` of an array)."""
        element = self._elements.get(name)
        if element is None:
            array = self._vars.get(name.split("[", 1)[0]) if name.endswith("]") else None
            if array is not None and array.dimensions:
                names = element_names(array)
                raise ValueError(f"{self._label}: {name!r} (argument {arg}) is not an element of the array "
                                 f"{array.name!r} of {len(names)} values; its elements are {names[0]} … {names[-1]}")
            known = sorted(self._vars)
            shown = ", ".join(known[:30]) + (", ..." if len(known) > 30 else "")
            raise ValueError(f"{self._label}: no variable named {name!r} (argument {arg}); variables are: {shown}")
        return element.variable

    def _require(self, name: str, arg: str, causality: tuple[str, ...] | None = None):
        var = self._var(name, arg)
        if causality is not None and var.causality not in causality:
            raise ValueError(
                f"{self._label}: variable {name!r} (argument {arg}) has causality {var.causality!r}, "
                f"expected {' or '.join(repr(c) for c in causality)}"
            )
        if var.type not in _REAL_TYPES:
            raise ValueError(f"{self._label}: variable {name!r} (argument {arg}) is of type {var.type}, expected a real variable")
        return var

    def _names_arg(self, arg: str, names, allow_empty: bool = False) -> tuple[str, ...]:
        if isinstance(names, str) or not all(isinstance(n, str) for n in names):
            raise ValueError(f"{self._label}: {arg} must be a sequence of variable names, got {names!r}")
        names = self._elements.expand(names)
        if len(set(names)) != len(names):
            raise ValueError(f"{self._label}: {arg} repeats a name: {list(names)}")
        if not names and not allow_empty:
            raise ValueError(f"{self._label}: {arg} must not be empty")
        return names

    def _check_parameters(self, arg: str, parameters: Mapping[str, float]) -> dict[str, float]:
        out = {}
        for name, value in dict(parameters).items():
            var = self._var(name, arg)
            if var.causality != "parameter":
                raise ValueError(
                    f"{self._label}: variable {name!r} (argument {arg}) has causality {var.causality!r}, "
                    f"expected 'parameter'"
                )
            if var.variability == "constant":
                raise ValueError(f"{self._label}: parameter {name!r} (argument {arg}) is a constant and cannot be set")
            try:
                fvalue = float(value)
            except (TypeError, ValueError):
                raise ValueError(f"{self._label}: parameter {name!r} (argument {arg}) must be a number, got {value!r}") from None
            if not math.isfinite(fvalue):
                raise ValueError(f"{self._label}: parameter {name!r} (argument {arg}) must be finite, got {value!r}")
            out[name] = fvalue
        return out

    def value_reference(self, name: str) -> int:
        """Value reference of the variable called ``name``."""
        return self._var(name, "name").valueReference

    # ------------------------------------------------------------------ provenance
    @property
    def sha256(self) -> str:
        """SHA-256 of the FMU file (computed once)."""
        if self._sha256 is None:
            self._sha256 = file_sha256(self.fmu_path)
        return self._sha256

    @property
    def n_x(self) -> int:
        return len(self.state_names)

    @property
    def n_u(self) -> int:
        return len(self.input_names)

    @property
    def n_d(self) -> int:
        return len(self.disturbance_names)

    @property
    def n_y(self) -> int:
        return len(self.output_names)

    def default_parameters(self) -> dict[str, float]:
        """Start values of all real parameters as declared in the model description."""
        out = {}
        for name in self._param_names:
            var = self._vars[name]
            if var.type in _REAL_TYPES and var.start is not None and not var.dimensions:
                out[name] = float(var.start)
        return out

    def describe(self) -> dict:
        """JSON-serializable provenance: path, sha256, FMI version, model, names, parameters."""
        return {
            "path": str(self.fmu_path),
            "sha256": self.sha256,
            "fmi_version": self.fmi_version,
            "model_name": self.model_name,
            "generation_tool": self.model_description.generationTool,
            "states": list(self.state_names),
            "control_input": list(self.input_names),
            "disturbance_inputs": list(self.disturbance_names),
            "outputs": list(self.output_names),
            **({} if self.interface is None else {"interface": self.interface.as_dict()}),
        }

    # ------------------------------------------------------------------ lifecycle
    def _instantiate(self) -> None:
        if self._unzipdir is None:
            self._unzipdir = extract(str(self.fmu_path))
            # multiprocessing's Finalize, not weakref.finalize: worker processes of a pool leave
            # through os._exit and skip atexit, but they do run multiprocessing's exit finalizers
            # (as does the main process), so the extracted files never outlive the process.
            self._finalizer = multiprocessing.util.Finalize(
                self, shutil.rmtree, args=(self._unzipdir, True), exitpriority=0)
        md = self.model_description
        kwargs = dict(
            guid=md.guid,
            unzipDirectory=self._unzipdir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName=self._instance_name,
        )
        messages = self.messages  # the FMU's log; the callbacks do not hold a reference to self
        if self.fmi_version.startswith("2."):
            fmu = FMU2Slave(**kwargs)
            fmu.instantiate(callbacks=fmi2_logging_callbacks(messages))
        else:
            fmu = FMU3Slave(**kwargs)
            fmu.instantiate(logMessage=fmi3_log_message(messages))
        self._fmu = fmu

    def _free(self) -> None:
        if self._fmu is not None:
            fmu, self._fmu = self._fmu, None
            if self._initialized:
                try:
                    fmu.terminate()
                except Exception:
                    pass
            self._initialized = False
            try:
                fmu.freeInstance()
            except Exception:
                pass

    def reset(
        self,
        x0: Sequence[float] | None = None,
        parameters: Mapping[str, float] | None = None,
        start_time: float = 0.0,
        inputs: Sequence[float] | None = None,
    ) -> None:
        """Bring the FMU to the start of a run and initialize it.

        Parameters
        ----------
        x0 : initial values of ``states`` (design order), shape (n_x,); None keeps the FMU's
            start values
        parameters : parameter values by name for this run, on top of the constructor's
        start_time : start time of the run [s]
        inputs : initial control inputs followed by disturbance inputs, shape (n_u + n_d,);
            default zeros

        The first call instantiates the FMU; later calls use ``fmi2Reset``/``fmi3Reset`` and
        fall back to a new instance (same extracted files) when the FMU cannot reset.
        Raises ``ValueError`` for bad arguments and :class:`FmuError` when the FMU refuses.
        """
        params = dict(self._base_parameters)
        params.update(self._check_parameters("parameters", parameters or {}))
        start_values: dict[str, float] = dict(params)
        if x0 is not None:
            x0 = [float(v) for v in x0]
            if len(x0) != self.n_x:
                raise ValueError(f"{self._label}: x0 has {len(x0)} values, expected {self.n_x} for states {list(self.state_names)}")
            for name, value in zip(self.state_names, x0):
                var = self._elements[name].variable
                if var.variability == "constant" or var.initial not in ("exact", "approx"):
                    raise ValueError(
                        f"{self._label}: cannot set the start value of state {name!r} (argument x0): "
                        f"variability {var.variability!r}, initial {var.initial!r}"
                    )
                if not math.isfinite(value):
                    raise ValueError(f"{self._label}: x0[{name!r}] must be finite, got {value}")
                start_values[name] = value
        n_in = self.n_u + self.n_d
        in_values = [0.0] * n_in if inputs is None else [float(v) for v in inputs]
        if len(in_values) != n_in:
            raise ValueError(f"{self._label}: inputs has {len(in_values)} values, expected {n_in}")

        full = self.default_parameters()
        full.update(params)
        self.parameters = full  # what this run asks for (kept for the record even if refused)
        try:
            if self._fmu is None:
                self._instantiate()
            else:
                try:
                    self._fmu.reset()
                except Exception:
                    self._free()
                    self._instantiate()
            self._initialized = False
            fmu = self._fmu
            vrs, values = self._whole(start_values)
            layout = self._in_layout
            inputs_now = layout.start()  # an input array's other elements keep their start values
            for p, v in zip(layout.positions, in_values):
                inputs_now[p] = v
            self._in_values = (ctypes.c_double * layout.n_values)(*inputs_now)
            if self.fmi_version.startswith("2."):
                fmu.setupExperiment(startTime=start_time)
                if vrs:
                    fmu.setReal(vrs, values)
                fmu.enterInitializationMode()
                fmu.setReal(layout.vrs, inputs_now)
                fmu.exitInitializationMode()
            else:
                if vrs:
                    fmu.setFloat64(vrs, values)
                fmu.enterInitializationMode(startTime=start_time)
                if layout.vrs:
                    fmu.setFloat64(layout.vrs, inputs_now)
                fmu.exitInitializationMode()
            self._initialized = True
        except FMICallException as exc:
            raise FmuError(f"{self._label}: initialization failed: {exc}{self._last_message()}") from exc
        except OSError as exc:
            raise FmuError(f"{self._label}: initialization failed: {exc}{self._last_message()}") from exc

    def _whole(self, values: Mapping[str, float]) -> tuple[list[int], list[float]]:
        """Value references and values that set the elements ``values`` (name -> value) before
        initialization: a scalar as itself, an array whole (its declared start values with the
        given elements written over them)."""
        vrs, flat, arrays = [], [], {}
        for name, value in values.items():
            element = self._elements[name]
            var = element.variable
            if element.is_scalar:
                vrs.append(var.valueReference)
                flat.append(value)
            else:
                arrays.setdefault(var.name, (var, start_values(var)))[1][element.offset] = value
        for var, whole in arrays.values():
            vrs.append(var.valueReference)
            flat += whole
        return vrs, flat

    def _last_message(self) -> str:
        return f" (FMU log: {self.messages[-1]})" if self.messages else ""

    def close(self) -> None:
        """Terminate and free the instance, unload the library and delete the extracted files."""
        self._free()
        if self._finalizer is not None:
            self._finalizer()
            self._finalizer = None
        self._unzipdir = None

    def __enter__(self) -> "FmuPlant":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        try:
            self._free()
        except Exception:
            pass

    def _require_initialized(self) -> None:
        if self._fmu is None or not self._initialized:
            raise RuntimeError(f"{self._label}: call reset() before stepping or reading the FMU")

    # ------------------------------------------------------------------ by name
    def get(self, name: str) -> float:
        """Current value of the real variable ``name``."""
        return self.get_many((name,))[0]

    def get_many(self, names: Sequence[str]) -> list[float]:
        """Current values of the real variables ``names`` (an array's name: all its elements)."""
        self._require_initialized()
        names = self._elements.expand(names)
        for n in names:
            self._require(n, "names")
        layout = _Layout(self._elements, names)
        try:
            if self.fmi_version.startswith("2."):
                values = self._fmu.getReal(layout.vrs)
            else:
                values = self._fmu.getFloat64(layout.vrs, layout.n_values)
            return [float(values[p]) for p in layout.positions]
        except FMICallException as exc:
            raise FmuError(f"{self._label}: reading {list(names)} failed: {exc}{self._last_message()}") from exc

    def set(self, name: str, value: float) -> None:
        """Set the input (or tunable parameter) ``name`` to ``value``."""
        self.set_many({name: value})

    def set_many(self, values: Mapping[str, float]) -> None:
        """Set several inputs or tunable parameters by name."""
        self._require_initialized()
        vrs, vals, arrays = [], [], {}
        in_layout = self._in_layout
        for name, value in values.items():
            var = self._require(name, "name")
            if not (var.causality == "input" or var.variability == "tunable"):
                raise ValueError(
                    f"{self._label}: cannot set {name!r} during a run: causality {var.causality!r}, "
                    f"variability {var.variability!r} (only inputs and tunable parameters)"
                )
            element = self._elements[name]
            if element.is_scalar:
                vrs.append(var.valueReference)
                vals.append(float(value))
            else:  # an array is written whole: from the input buffer, or as the FMU has it now
                if var.name not in arrays:
                    at = in_layout.base.get(var.name)
                    whole = (self.get_many([var.name]) if at is None
                             else self._in_values[at:at + len(element_names(var))])
                    arrays[var.name] = (var, whole)
                arrays[var.name][1][element.offset] = float(value)
        for var, whole in arrays.values():
            vrs.append(var.valueReference)
            vals += whole
        try:
            if self.fmi_version.startswith("2."):
                self._fmu.setReal(vrs, vals)
            else:
                self._fmu.setFloat64(vrs, vals)
        except FMICallException as exc:
            raise FmuError(f"{self._label}: setting {list(values)} failed: {exc}{self._last_message()}") from exc
        # keep the input buffer equal to what the FMU has (the hot path writes input arrays whole)
        for name, value in values.items():
            element = self._elements[name]
            at = in_layout.base.get(element.variable.name)
            if at is not None:
                self._in_values[at + element.offset] = float(value)

    def do_step(self, t: float, h: float) -> None:
        """Advance from communication point ``t`` [s] by ``h`` [s]; raises :class:`FmuError`."""
        self._require_initialized()
        try:
            result = self._fmu.doStep(t, h)
        except FMICallException as exc:
            raise FmuError(f"{self._label}: doStep(t={t:.9g}, h={h:.9g}) failed: {exc}{self._last_message()}") from exc
        if self.fmi_version.startswith("3.") and result[1]:
            raise FmuError(f"{self._label}: doStep(t={t:.9g}) asked to terminate the simulation{self._last_message()}")

    def states(self) -> list[float]:
        """Current values of ``states`` in design order."""
        return self.get_many(self.state_names)

    def outputs(self) -> list[float]:
        """Current values of the measured ``outputs``."""
        return self.get_many(self.output_names)

    # ------------------------------------------------------------------ hot path
    def hot_path(self) -> HotPath:
        """Raw entry points for the master loop (valid until the next ``reset`` or ``close``)."""
        self._require_initialized()
        fmu = self._fmu
        comp = fmu.component
        dll = fmu.dll
        c_uint, c_double = ctypes.c_uint32, ctypes.c_double
        n_in = len(self.input_names) + len(self.disturbance_names)
        inp, rd = self._in_layout, self._read_layout
        # inputs: the master writes in_buf; an element of an input array reaches the FMU with
        # its whole array (in_all: every input variable's values, as last written)
        n_in_vr, n_in_all = len(inp.vrs), inp.n_values
        in_vr = (c_uint * n_in_vr)(*inp.vrs)
        in_all = self._in_values
        in_buf = in_all if inp.direct else (c_double * n_in)(*[self._in_values[p] for p in inp.positions])
        in_pairs = tuple(enumerate(inp.positions))
        # reads: every variable once in one call; elements picked when not already in order
        n_rd_vr, n_rd_all = len(rd.vrs), rd.n_values
        rd_vr = (c_uint * n_rd_vr)(*rd.vrs)
        rd_buf = (c_double * n_rd_all)()
        rd_pick = rd.positions
        if self.fmi_version.startswith("2."):
            f_set, f_get, f_step = dll.fmi2SetReal, dll.fmi2GetReal, dll.fmi2DoStep

            def set_inputs() -> int:
                return f_set(comp, in_vr, n_in, in_buf)

            def do_step(t: float, h: float) -> int:
                return f_step(comp, t, h, 1)

            def read() -> list | None:
                if f_get(comp, rd_vr, n_rd_vr, rd_buf) > _WARNING:
                    return None
                return rd_buf[:]
        else:
            f_set, f_get, f_step = dll.fmi3SetFloat64, dll.fmi3GetFloat64, dll.fmi3DoStep
            event, terminate, early = ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool()
            last = ctypes.c_double()
            p_event, p_term, p_early, p_last = (ctypes.byref(v) for v in (event, terminate, early, last))

            if inp.direct:
                def set_inputs() -> int:
                    return f_set(comp, in_vr, n_in_vr, in_buf, n_in_all)
            else:
                def set_inputs() -> int:
                    for i, p in in_pairs:
                        in_all[p] = in_buf[i]
                    return f_set(comp, in_vr, n_in_vr, in_all, n_in_all)

            def do_step(t: float, h: float) -> int:
                status = f_step(comp, t, h, True, p_event, p_term, p_early, p_last)
                if terminate.value and status <= _WARNING:
                    return _DISCARD
                return status

            if rd.direct:
                def read() -> list | None:
                    if f_get(comp, rd_vr, n_rd_vr, rd_buf, n_rd_all) > _WARNING:
                        return None
                    return rd_buf[:]
            else:
                def read() -> list | None:
                    if f_get(comp, rd_vr, n_rd_vr, rd_buf, n_rd_all) > _WARNING:
                        return None
                    return [rd_buf[p] for p in rd_pick]

        return HotPath(inputs=in_buf, set_inputs=set_inputs, do_step=do_step, read=read)

    def status_message(self, function: str, status: int, t: float) -> str:
        """Failure text for a raw call that returned ``status`` at time ``t`` [s]."""
        return f"{self._label}: {function} at t={t:.9g} s returned {_label(status)}{self._last_message()}"

    def __repr__(self) -> str:
        return (f"FmuPlant({str(self.fmu_path)!r}, FMI {self.fmi_version}, states={list(self.state_names)}, "
                f"control_input={list(self.input_names)}, disturbance_inputs={list(self.disturbance_names)})")
