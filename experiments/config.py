"""Experiment files: TOML in, frozen validated dataclasses out, and their expansion into runs.

The schema is documented in ``experiments/README.md``. Everything is checked on load, before
anything runs; a bad file raises :class:`ConfigError` (a ``ValueError``) whose message reads
``<file>: <key path>: <problem>; allowed: <what is allowed>``.

A *run* is one point of the matrix controllers × scenarios × sweep points × seeds, described
by a plain JSON-serializable dict (:func:`expand_runs`); the sha256 of that dict (plus the
FMU's sha256 and the code version) names its cached result.
"""

from __future__ import annotations

import copy
import itertools
import math
import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping, NoReturn

import numpy as np

from experiments.limits import check_limits
from experiments.metrics import VIOLATION_RTOL
from experiments.registry import KINDS, ParamSpec
from experiments.requirements import Requirements, parse_requirements

#: Keys allowed at each level of an experiment file.
TOP_KEYS = ("name", "question", "duration", "control_period", "comm_step", "delay_periods",
            "on_controller_error", "seeds", "plant", "design", "constraints", "cost", "settling", "controllers",
            "scenarios", "sweep", "requirements")
PLANT_KEYS = ("fmu", "states", "input", "disturbance_inputs", "parameters", "safe_set")
DESIGN_KEYS = ("model", "parameters")
CONSTRAINT_KEYS = ("force", "track", "angle", "rate", "violation_tolerance")
COST_KEYS = ("Q", "R")
SETTLING_KEYS = ("band", "x_abs", "theta_abs", "final_window")
SCENARIO_KEYS = ("name", "x0", "setpoints", "disturbances", "noise", "plant_parameters")
SETPOINT_KEYS = ("time", "value")
DISTURBANCE_KINDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # kind: (required keys, optional keys) besides "input" and "kind"
    # (the parameters of cosim.signals.Step, Pulse, Sine, SampledNoise; times in [s])
    "step": (("amplitude",), ("time",)),
    "pulse": (("amplitude", "start", "duration"), ()),
    "sine": (("amplitude", "frequency"), ("phase", "offset", "start")),
    "noise": (("std",), ("period", "start")),
}
SWEEP_KEYS = ("kind", "draws", "seed", "parameters")
SWEEP_KINDS = ("grid", "monte-carlo")
DESIGN_MODELS = ("casadi", "fmu")
#: What the master loop does when a controller raises (cosim.master.CONTROLLER_ERROR_POLICIES).
CONTROLLER_ERROR_POLICIES = ("fail", "hold_last")
#: The CartPole FMU's parameters and the CasADi twin's: only these can feed design.model = "casadi".
CARTPOLE_PARAMS = ("M", "m", "l", "J", "b_cart", "b_pole", "g")

#: Longest experiment name [bytes of UTF-8]: ``.<name>.html.tmp`` must fit a 255-byte file name.
MAX_NAME_BYTES = 240

#: Design-order roles of the four states: cart position, cart velocity, pole angle, angular rate.
N_STATES = 4
POSITION, ANGLE = 0, 2
#: Sweep paths below this prefix apply only to the controllers that have the parameter.
CONTROLLER_PARAMS = "controller.params."


class ConfigError(ValueError):
    """A bad experiment file; the message names the file, the key path and what is allowed."""


def _freeze(value):
    """Nested dicts/lists as read-only mappings/tuples (so the dataclasses are truly frozen)."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(_freeze(v) for v in value)
    return value


def thaw(value):
    """Inverse of :func:`_freeze`: plain dicts and lists (JSON-serializable)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return value


# --------------------------------------------------------------------------- dataclasses

@dataclass(frozen=True)
class PlantConfig:
    """The true plant: an FMU, its variable names in design order, and its parameters.

    fmu : path to the FMU file (resolved, absolute)
    fmu_source : the path as written in the file (relative to the working directory)
    states : FMU names of (cart position [m], cart velocity [m/s], pole angle [rad], rate [rad/s])
    input : FMU name of the control force [N]
    disturbance_inputs : FMU names of disturbance inputs (force on the cart, torque at the pivot)
    parameters : FMU start values of the true plant (before any scenario mismatch)
    safe_set : |state| bound per state name; leaving it stops the run as failed
    """

    fmu: Path
    fmu_source: str
    states: tuple[str, ...]
    input: str
    disturbance_inputs: tuple[str, ...]
    parameters: Mapping[str, float]
    safe_set: Mapping[str, float]


@dataclass(frozen=True)
class DesignConfig:
    """What the designs believe: the model they linearize and its parameters.

    model : "casadi" (the CasADi twin of the cart-pole) or "fmu" (linearize the FMU itself)
    parameters : design-model parameters; defaults to the plant's, so a mismatch is explicit
    """

    model: str
    parameters: Mapping[str, float]


@dataclass(frozen=True)
class Constraints:
    """Limits (None = none). force [N]: actuator saturation and the MPC bound; track [m]: |x|;
    angle [rad]: |theta|; rate [N/s]: actuator rate limit; violation_tolerance: relative
    tolerance of the violation metrics (|s| > (1 + tol) · limit violates)."""

    force: float | None = None
    track: float | None = None
    angle: float | None = None
    rate: float | None = None
    violation_tolerance: float = VIOLATION_RTOL


@dataclass(frozen=True)
class CostConfig:
    """The common quadratic cost J = ∫ eᵀQe + uᵀRu dt of every run (e = x − x_ref).

    Q : (4, 4) symmetric positive semidefinite; R : (1, 1) positive definite, as nested tuples.
    """

    Q: tuple[tuple[float, ...], ...]
    R: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class SettlingConfig:
    """Settling bands: relative ``band`` (fraction of the peak error) floored by absolute bands
    ``x_abs`` [m] and ``theta_abs`` [rad]; ``final_window`` is the fraction of the duration
    over which the steady-state error is averaged."""

    band: float = 0.02
    x_abs: float = 0.005
    theta_abs: float = 0.002
    final_window: float = 0.1


@dataclass(frozen=True)
class ControllerConfig:
    """One controller: a unique name, a kind of :data:`experiments.registry.KINDS` and the
    kind's parameters (defaults filled in)."""

    name: str
    kind: str
    params: Mapping[str, Any]


@dataclass(frozen=True)
class Disturbance:
    """A profile on one FMU disturbance input (see :data:`DISTURBANCE_KINDS`)."""

    input: str
    kind: str
    params: Mapping[str, float]


@dataclass(frozen=True)
class Scenario:
    """Initial state, cart setpoint steps, disturbances, measurement noise and plant mismatch.

    x0 : initial state by FMU state name (missing states start at 0)
    setpoints : ((time [s], cart position [m]), ...) piecewise constant, 0 before the first
    disturbances : profiles applied to the FMU's disturbance inputs
    noise : measurement noise standard deviation by state name (units of the state)
    plant_parameters : FMU parameters that differ from ``[plant.parameters]`` in this scenario
    """

    name: str
    x0: Mapping[str, float]
    setpoints: tuple[tuple[float, float], ...] = ()
    disturbances: tuple[Disturbance, ...] = ()
    noise: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    plant_parameters: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))


@dataclass(frozen=True)
class SweepConfig:
    """A grid (Cartesian product of value lists) or Monte Carlo draws over run parameters.

    parameters : key path in the resolved run (e.g. ``plant.parameters.m``) -> a list of values
        (grid) or ``{"uniform": [low, high]}`` / ``{"normal": [mean, std]}`` (Monte Carlo)
    """

    kind: str
    parameters: Mapping[str, Any]
    draws: int = 0
    seed: int = 0


@dataclass(frozen=True)
class ExperimentConfig:
    """One validated experiment file."""

    name: str
    question: str
    source: str
    duration: float
    control_period: float
    comm_step: float
    delay_periods: int
    on_controller_error: str
    seeds: tuple[int, ...]
    plant: PlantConfig
    design: DesignConfig
    constraints: Constraints
    cost: CostConfig
    settling: SettlingConfig
    controllers: tuple[ControllerConfig, ...]
    scenarios: tuple[Scenario, ...]
    sweep: SweepConfig | None
    requirements: Requirements = Requirements()

    def to_dict(self) -> dict[str, Any]:
        """The resolved configuration as plain JSON-serializable data (for experiment.json)."""
        return {
            "name": self.name,
            "question": self.question,
            "source": self.source,
            "duration": self.duration,
            "control_period": self.control_period,
            "comm_step": self.comm_step,
            "delay_periods": self.delay_periods,
            "on_controller_error": self.on_controller_error,
            "seeds": list(self.seeds),
            "plant": _plant_dict(self.plant),
            "design": {"model": self.design.model, "parameters": thaw(self.design.parameters)},
            "constraints": _constraints_dict(self.constraints),
            "cost": {"Q": thaw(self.cost.Q), "R": thaw(self.cost.R)},
            "settling": _settling_dict(self.settling),
            "controllers": [_controller_dict(c) for c in self.controllers],
            "scenarios": [_scenario_dict(s) for s in self.scenarios],
            "sweep": None if self.sweep is None else {
                "kind": self.sweep.kind, "draws": self.sweep.draws, "seed": self.sweep.seed,
                "parameters": thaw(self.sweep.parameters)},
            "requirements": {**self.requirements.to_dict(), "objective": self.requirements.objective},
        }


def _plant_dict(p: PlantConfig) -> dict:
    return {"fmu": p.fmu_source, "states": list(p.states), "input": p.input,
            "disturbance_inputs": list(p.disturbance_inputs),
            "parameters": thaw(p.parameters), "safe_set": thaw(p.safe_set)}


def _constraints_dict(c: Constraints) -> dict:
    return {"force": c.force, "track": c.track, "angle": c.angle, "rate": c.rate,
            "violation_tolerance": c.violation_tolerance}


def _settling_dict(s: SettlingConfig) -> dict:
    return {"band": s.band, "x_abs": s.x_abs, "theta_abs": s.theta_abs, "final_window": s.final_window}


def _controller_dict(c: ControllerConfig) -> dict:
    return {"name": c.name, "kind": c.kind, "params": thaw(c.params)}


def _scenario_dict(s: Scenario) -> dict:
    return {
        "name": s.name, "x0": thaw(s.x0), "setpoints": [list(p) for p in s.setpoints],
        "disturbances": [{"input": d.input, "kind": d.kind, **thaw(d.params)} for d in s.disturbances],
        "noise": thaw(s.noise), "plant_parameters": thaw(s.plant_parameters),
    }


# --------------------------------------------------------------------------- checking helpers

class _Table:
    """A TOML table being read: typed getters that name the key path, then unknown-key check."""

    def __init__(self, file: str, path: str, data: Any):
        self.file = file
        self.path = path
        if not isinstance(data, dict):
            self.fail(path, f"must be a table, got {_type_name(data)}", "a TOML table")
        self.data = data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, path: str, problem: str, allowed: str) -> NoReturn:
        raise ConfigError(f"{self.file}: {path or '<top level>'}: {problem}; allowed: {allowed}")

    def check_keys(self, allowed: tuple[str, ...] | list[str]) -> None:
        for k in self.data:
            if k not in allowed:
                self.fail(self.key(k), "unknown key", ", ".join(allowed))

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        return self.data.get(name, default)

    def require(self, name: str) -> Any:
        if name not in self.data:
            self.fail(self.key(name), "missing required key", f"a value for {name!r}")
        return self.data[name]

    def number(self, name: str, default: float | None = None, *, required: bool = False,
               positive: bool = False, nonneg: bool = False) -> float | None:
        if name not in self.data:
            if required:
                self.require(name)
            return default
        return check_number(self, self.key(name), self.data[name], positive=positive, nonneg=nonneg)

    def integer(self, name: str, default: int, minimum: int | None = None) -> int:
        if name not in self.data:
            return default
        v = self.data[name]
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(self.key(name), f"must be an integer, got {_type_name(v)} {v!r}", "an integer")
        if minimum is not None and v < minimum:
            self.fail(self.key(name), f"must be >= {minimum}, got {v}", f"an integer >= {minimum}")
        return v

    def string(self, name: str, default: str | None = None, *, required: bool = False,
               choices: tuple[str, ...] | None = None) -> str | None:
        if name not in self.data:
            if required:
                self.require(name)
            return default
        v = self.data[name]
        if not isinstance(v, str):
            self.fail(self.key(name), f"must be a string, got {_type_name(v)} {v!r}",
                      ", ".join(choices) if choices else "a string")
        if choices is not None and v not in choices:
            self.fail(self.key(name), f"unknown value {v!r}", ", ".join(choices))
        if not v.strip():
            self.fail(self.key(name), "must not be empty", "a non-empty string")
        return v

    def strings(self, name: str, default: tuple[str, ...] | None = None) -> tuple[str, ...] | None:
        if name not in self.data:
            return default
        v = self.data[name]
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            self.fail(self.key(name), f"must be a list of strings, got {v!r}", "a list of strings")
        return tuple(v)

    def table(self, name: str) -> "_Table":
        return _Table(self.file, self.key(name), self.data.get(name, {}))


def _type_name(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def check_number(t: _Table, path: str, v: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        t.fail(path, f"must be a number, got {_type_name(v)} {v!r}", "a finite number")
    try:
        v = float(v)
    except OverflowError:
        t.fail(path, f"{v} is too large for a float", "a finite number")
    if not math.isfinite(v):
        t.fail(path, f"must be finite, got {v!r}", "a finite number")
    if positive and v <= 0:
        t.fail(path, f"must be > 0, got {v!r}", "a number > 0")
    if nonneg and v < 0:
        t.fail(path, f"must be >= 0, got {v!r}", "a number >= 0")
    return v


def check_matrix(t: _Table, path: str, v: Any, n: int, *, definite: bool) -> tuple[tuple[float, ...], ...]:
    """A weight: a number (times identity), a diagonal list of n numbers, or an n×n matrix;
    symmetric and positive semidefinite (``definite=False``) or positive definite."""
    kind = "definite" if definite else "semidefinite"
    what = ("a positive number (or [[r]])" if n == 1 and definite else
            f"a number, a list of {n} diagonal entries or a {n}x{n} matrix, symmetric positive {kind}")
    try:
        if isinstance(v, bool):
            raise TypeError
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        t.fail(path, f"must be a numeric matrix, got {v!r}", what)
    if not np.all(np.isfinite(arr)):
        t.fail(path, "has non-finite entries", what)
    if arr.ndim == 0:
        arr = arr * np.eye(n)
    elif arr.ndim == 1 and arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        t.fail(path, f"has shape {arr.shape}, expected ({n}, {n})", what)
    if not np.all(np.isfinite(arr)):
        t.fail(path, "has non-finite entries", what)
    if not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(arr).max())):
        t.fail(path, "is not symmetric", what)
    eig = np.linalg.eigvalsh(arr)
    tol = 1e-12 * max(1.0, np.abs(arr).max())
    if definite and eig.min() <= tol:
        t.fail(path, f"is not positive definite (smallest eigenvalue {eig.min():.6g})", what)
    if not definite and eig.min() < -tol:
        t.fail(path, f"is not positive semidefinite (smallest eigenvalue {eig.min():.6g})", what)
    return tuple(tuple(float(x) for x in row) for row in arr)


# --------------------------------------------------------------------------- FMU introspection

@dataclass(frozen=True)
class FmuVariables:
    """Names in an FMU's model description, grouped by what an experiment may use them for."""

    model_identifier: str
    states: tuple[str, ...]       # continuous states (or outputs) with settable start values
    inputs: tuple[str, ...]
    parameters: tuple[str, ...]
    all_names: tuple[str, ...]


def fmu_variables(fmu: Path) -> FmuVariables:
    """Read the variable names of ``fmu`` (its modelDescription.xml, through fmpy)."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu))
    inputs = tuple(v.name for v in md.modelVariables if v.causality == "input")
    params = tuple(v.name for v in md.modelVariables if v.causality == "parameter")
    states = tuple(v.name for v in md.modelVariables
                   if v.causality in ("output", "local") and v.type in ("Real", "Float64"))
    ident = (md.coSimulation or md.modelExchange).modelIdentifier
    return FmuVariables(ident, states, inputs, params, tuple(v.name for v in md.modelVariables))


# --------------------------------------------------------------------------- loading

def load_experiment(path: str | os.PathLike, root: str | os.PathLike | None = None) -> ExperimentConfig:
    """Read and validate one experiment file.

    Parameters
    ----------
    path : the TOML file
    root : directory against which a relative ``plant.fmu`` is resolved (default: the working
        directory, the repository root when run through ``make``)

    Raises
    ------
    ConfigError
        naming the file, the key path and what is allowed, for any invalid content.
    """
    path = Path(path)
    file = str(path)
    if not path.is_file():
        raise ConfigError(f"{file}: <file>: not found; allowed: an existing TOML file")
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{file}: <file>: not valid TOML ({exc}); allowed: TOML 1.0") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{file}: <file>: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset "
                          f"{exc.start}); allowed: a TOML file encoded in UTF-8") from None
    except OSError as exc:
        raise ConfigError(f"{file}: <file>: cannot be read ({exc.strerror or exc}); "
                          "allowed: a readable TOML file") from None
    return parse_experiment(data, file, Path.cwd() if root is None else Path(root))


def parse_experiment(data: dict, file: str, root: Path) -> ExperimentConfig:
    """Validate the parsed TOML ``data`` of ``file`` (see :func:`load_experiment`)."""
    top = _Table(file, "", data)
    top.check_keys(TOP_KEYS)
    name = top.string("name", required=True)
    if not all(c.isalnum() or c in "-_" for c in name):
        top.fail("name", f"{name!r} is not usable as a folder name", "letters, digits, '-' and '_'")
    if len(name.encode()) > MAX_NAME_BYTES:
        top.fail("name", f"is {len(name.encode())} bytes long, too long for the file names made from it",
                 f"at most {MAX_NAME_BYTES} bytes (the report <name>.html and its temporary file must fit "
                 "the 255-byte limit of a file name)")
    question = top.string("question", default=f"How do the controllers compare in {name}?")
    duration = top.number("duration", required=True, positive=True)
    period = top.number("control_period", required=True, positive=True)
    comm = top.number("comm_step", default=period, positive=True)
    for key, steps in (("control_period", period / comm), ("duration", duration / comm)):
        if not math.isfinite(steps):
            top.fail(key, f"{steps!r} communication steps of {comm!r} s", "a finite number of steps")
    ratio = period / comm
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        top.fail("control_period", f"{period!r} s is not an integer multiple of comm_step {comm!r} s",
                 f"k * comm_step for an integer k >= 1 (e.g. {comm * max(1, round(ratio))!r})")
    if duration < period:
        top.fail("duration", f"{duration!r} s is shorter than one control period {period!r} s",
                 "a duration >= control_period")
    n_comm = duration / comm
    if abs(n_comm - round(n_comm)) > 1e-9 * max(1.0, n_comm):
        top.fail("duration", f"{duration!r} s is not an integer multiple of comm_step {comm!r} s",
                 "k * comm_step for an integer k")
    delay = top.integer("delay_periods", 0, minimum=0)
    on_error = top.string("on_controller_error", "fail", choices=CONTROLLER_ERROR_POLICIES)
    seeds = top.raw("seeds", [0])
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        top.fail("seeds", f"must be a non-empty list of non-negative integers, got {seeds!r}",
                 "e.g. [0, 1, 2]")
    if len(set(seeds)) != len(seeds):
        top.fail("seeds", f"has duplicates {seeds!r}", "distinct integers")

    plant, fmu_vars = _parse_plant(top, root)
    design = _parse_design(top, plant, fmu_vars)
    constraints = _parse_constraints(top)
    cost = _parse_cost(top)
    settling = _parse_settling(top)
    controllers = _parse_controllers(top, plant, design, constraints)
    scenarios = _parse_scenarios(top, plant, fmu_vars, duration)
    sweep = _parse_sweep(top, plant, fmu_vars, design)

    config = ExperimentConfig(
        name=name, question=question, source=file, duration=duration, control_period=period,
        comm_step=comm, delay_periods=delay, on_controller_error=on_error, seeds=tuple(seeds), plant=plant, design=design,
        constraints=constraints, cost=cost, settling=settling, controllers=controllers,
        scenarios=scenarios, sweep=sweep,
        requirements=parse_requirements(top.table("requirements"), _constraints_dict(constraints)),
    )
    if sweep is not None:
        _check_sweep_paths(top, config)
    check_limits(config, top.fail)
    return config


def _parse_plant(top: _Table, root: Path) -> tuple[PlantConfig, FmuVariables]:
    if not top.has("plant"):
        top.require("plant")
    t = top.table("plant")
    t.check_keys(PLANT_KEYS)
    source = t.string("fmu", required=True)
    fmu = Path(source)
    if not fmu.is_absolute():
        fmu = (root / fmu).resolve()
    if not fmu.is_file():
        t.fail(t.key("fmu"), f"FMU file {str(fmu)!r} does not exist",
               "the path of an existing .fmu (build ours with `make fmu`)")
    try:
        fv = fmu_variables(fmu)
    except Exception as exc:  # fmpy raises many kinds for a broken archive
        t.fail(t.key("fmu"), f"cannot read {str(fmu)!r} as an FMU ({exc})", "a valid FMI 2/3 FMU")
    states = t.strings("states")
    if states is None:
        t.require("states")
    if len(states) != N_STATES:
        t.fail(t.key("states"), f"has {len(states)} names, expected {N_STATES}",
               "[cart position, cart velocity, pole angle, angular rate] FMU variable names")
    for i, s in enumerate(states):
        if s not in fv.states:
            t.fail(f"{t.key('states')}[{i}]", f"{s!r} is not a state/output variable of {fv.model_identifier}",
                   ", ".join(fv.states))
    if len(set(states)) != len(states):
        t.fail(t.key("states"), f"has duplicates {list(states)}", "distinct FMU variable names")
    inp = t.string("input", required=True)
    if inp not in fv.inputs:
        t.fail(t.key("input"), f"{inp!r} is not an input of {fv.model_identifier}", ", ".join(fv.inputs))
    default_dist = tuple(n for n in fv.inputs if n != inp)
    dist = t.strings("disturbance_inputs", default_dist)
    for i, d in enumerate(dist):
        if d not in fv.inputs or d == inp:
            t.fail(f"{t.key('disturbance_inputs')}[{i}]", f"{d!r} is not a disturbance input of "
                   f"{fv.model_identifier}", ", ".join(default_dist))
    pt = t.table("parameters")
    params = {}
    for k, v in pt.data.items():
        if k not in fv.parameters:
            pt.fail(pt.key(k), f"{k!r} is not a parameter of {fv.model_identifier}", ", ".join(fv.parameters))
        params[k] = check_number(pt, pt.key(k), v)
    st = t.table("safe_set")
    safe = {}
    for k, v in st.data.items():
        if k not in states:
            st.fail(st.key(k), f"{k!r} is not one of plant.states", ", ".join(states))
        safe[k] = check_number(st, st.key(k), v, positive=True)
    if not st.data:
        safe = {states[ANGLE]: math.pi / 2}
    return PlantConfig(fmu=fmu, fmu_source=source, states=states, input=inp,
                       disturbance_inputs=tuple(dist), parameters=_freeze(params),
                       safe_set=_freeze(safe)), fv


def _parse_design(top: _Table, plant: PlantConfig, fv: FmuVariables) -> DesignConfig:
    t = top.table("design")
    t.check_keys(DESIGN_KEYS)
    default_model = "casadi" if set(CARTPOLE_PARAMS) <= set(fv.parameters) else "fmu"
    model = t.string("model", default_model, choices=DESIGN_MODELS)
    allowed = CARTPOLE_PARAMS if model == "casadi" else fv.parameters
    if model == "casadi":
        for k in plant.parameters:
            if k not in CARTPOLE_PARAMS and k != "h_int":
                t.fail("plant.parameters." + k, f"{k!r} has no counterpart in the CasADi twin "
                       "(design.model = 'casadi')", "design.model = 'fmu', or parameters " + ", ".join(CARTPOLE_PARAMS))
    params = {k: v for k, v in plant.parameters.items() if k in allowed}
    pt = t.table("parameters")
    for k, v in pt.data.items():
        if k not in allowed:
            pt.fail(pt.key(k), f"{k!r} is not a parameter of the design model ({model})", ", ".join(allowed))
        params[k] = check_number(pt, pt.key(k), v)
    return DesignConfig(model=model, parameters=_freeze(params))


def _parse_constraints(top: _Table) -> Constraints:
    t = top.table("constraints")
    t.check_keys(CONSTRAINT_KEYS)
    limits = {k: t.number(k, None, positive=True) for k in CONSTRAINT_KEYS if k != "violation_tolerance"}
    return Constraints(**limits, violation_tolerance=t.number("violation_tolerance", VIOLATION_RTOL, nonneg=True))


def _parse_cost(top: _Table) -> CostConfig:
    t = top.table("cost")
    t.check_keys(COST_KEYS)
    Q = check_matrix(t, t.key("Q"), t.raw("Q", [4.0, 0.25, 100.0, 1.0]), N_STATES, definite=False)
    R = check_matrix(t, t.key("R"), t.raw("R", 1 / 400), 1, definite=True)
    return CostConfig(Q=Q, R=R)


def _parse_settling(top: _Table) -> SettlingConfig:
    t = top.table("settling")
    t.check_keys(SETTLING_KEYS)
    band = t.number("band", 0.02, positive=True)
    if band >= 1:
        t.fail(t.key("band"), f"{band!r} is not a fraction of the peak", "0 < band < 1 (0.02 = 2 %)")
    fw = t.number("final_window", 0.1, positive=True)
    if fw > 1:
        t.fail(t.key("final_window"), f"{fw!r} is more than the whole run", "0 < final_window <= 1")
    return SettlingConfig(band=band, x_abs=t.number("x_abs", 0.005, nonneg=True),
                          theta_abs=t.number("theta_abs", 0.002, nonneg=True), final_window=fw)


def _array_of_tables(top: _Table, name: str) -> list[_Table]:
    if name not in top.data:
        top.fail(name, "missing", f"one or more [[{name}]] tables")
    items = top.data[name]
    if not isinstance(items, list) or not items:
        top.fail(name, f"must be a non-empty array of tables ([[{name}]]), got {_type_name(items)}",
                 f"one or more [[{name}]] tables")
    return [_Table(top.file, f"{name}[{i}]", item) for i, item in enumerate(items)]


def _parse_controllers(top, plant, design, constraints) -> tuple[ControllerConfig, ...]:
    out = []
    for t in _array_of_tables(top, "controllers"):
        name = t.string("name", required=True)
        kind = t.string("kind", required=True, choices=tuple(KINDS))
        spec: dict[str, ParamSpec] = KINDS[kind].params
        t.check_keys(("name", "kind") + tuple(spec))
        params = {}
        for key, ps in spec.items():
            params[key] = ps.check(t, key, plant=plant)
        problem = KINDS[kind].check(params, plant=plant, design=design, constraints=constraints)
        if problem is not None:
            path, what, allowed = problem
            t.fail(t.key(path), what, allowed)
        if any(c.name == name for c in out):
            t.fail(t.key("name"), f"duplicate controller name {name!r}", "a name unique in the file")
        out.append(ControllerConfig(name=name, kind=kind, params=_freeze(params)))
    return tuple(out)


def _parse_scenarios(top, plant: PlantConfig, fv: FmuVariables, duration: float) -> tuple[Scenario, ...]:
    out = []
    for t in _array_of_tables(top, "scenarios"):
        t.check_keys(SCENARIO_KEYS)
        name = t.string("name", required=True)
        if any(s.name == name for s in out):
            t.fail(t.key("name"), f"duplicate scenario name {name!r}", "a name unique in the file")
        if not t.has("x0"):
            t.require("x0")
        xt = t.table("x0")
        x0 = {}
        for k, v in xt.data.items():
            if k not in plant.states:
                xt.fail(xt.key(k), f"{k!r} is not one of plant.states", ", ".join(plant.states))
            x0[k] = check_number(xt, xt.key(k), v)
        for k, bound in plant.safe_set.items():
            if abs(x0.get(k, 0.0)) >= bound:
                xt.fail(xt.key(k), f"|{x0[k]!r}| is outside the safe set |{k}| < {bound!r}",
                        f"|{k}| < {bound!r} (plant.safe_set)")
        setpoints = []
        raw_sp = t.raw("setpoints", [])
        if not isinstance(raw_sp, list):
            t.fail(t.key("setpoints"), f"must be an array of tables, got {_type_name(raw_sp)}",
                   "[[scenarios.setpoints]] tables with time, value")
        last = -math.inf
        for i, item in enumerate(raw_sp):
            st = _Table(t.file, f"{t.key('setpoints')}[{i}]", item)
            st.check_keys(SETPOINT_KEYS)
            time = st.number("time", required=True, nonneg=True)
            value = st.number("value", required=True)
            if time <= last:
                st.fail(st.key("time"), f"{time!r} s is not after the previous setpoint", "increasing times")
            if time >= duration:
                st.fail(st.key("time"), f"{time!r} s is not before the end of the run", f"time < duration = {duration!r}")
            last = time
            setpoints.append((time, value))
        dists = []
        raw_d = t.raw("disturbances", [])
        if not isinstance(raw_d, list):
            t.fail(t.key("disturbances"), f"must be an array of tables, got {_type_name(raw_d)}",
                   "[[scenarios.disturbances]] tables")
        for i, item in enumerate(raw_d):
            dt_ = _Table(t.file, f"{t.key('disturbances')}[{i}]", item)
            kind = dt_.string("kind", required=True, choices=tuple(DISTURBANCE_KINDS))
            required, optional = DISTURBANCE_KINDS[kind]
            dt_.check_keys(("input", "kind") + required + optional)
            inp = dt_.string("input", required=True)
            if inp not in plant.disturbance_inputs:
                dt_.fail(dt_.key("input"), f"{inp!r} is not one of plant.disturbance_inputs",
                         ", ".join(plant.disturbance_inputs))
            params = {}
            for k in required:
                params[k] = dt_.number(k, required=True, positive=k in ("duration", "frequency"),
                                      nonneg=k == "std")
            for k in optional:
                if dt_.has(k):
                    params[k] = dt_.number(k, nonneg=k in ("start", "time"), positive=k == "period")
            dists.append(Disturbance(input=inp, kind=kind, params=_freeze(params)))
        nt = t.table("noise")
        noise = {}
        for k, v in nt.data.items():
            if k not in plant.states:
                nt.fail(nt.key(k), f"{k!r} is not one of plant.states", ", ".join(plant.states))
            noise[k] = check_number(nt, nt.key(k), v, nonneg=True)
        pt = t.table("plant_parameters")
        pp = {}
        for k, v in pt.data.items():
            if k not in fv.parameters:
                pt.fail(pt.key(k), f"{k!r} is not a parameter of {fv.model_identifier}", ", ".join(fv.parameters))
            pp[k] = check_number(pt, pt.key(k), v)
        out.append(Scenario(name=name, x0=_freeze(x0), setpoints=tuple(setpoints),
                            disturbances=tuple(dists), noise=_freeze(noise), plant_parameters=_freeze(pp)))
    return tuple(out)


def _parse_sweep(top: _Table, plant, fv, design) -> SweepConfig | None:
    if not top.has("sweep"):
        return None
    t = top.table("sweep")
    t.check_keys(SWEEP_KEYS)
    kind = t.string("kind", required=True, choices=SWEEP_KINDS)
    pt = t.table("parameters")
    if not pt.data:
        t.fail(t.key("parameters"), "is empty", "a table of key path = values or distribution")
    params = {}
    for path, spec in pt.data.items():
        p = f"{pt.key('')[:-1]}.{path!r}" if "." in path else pt.key(path)
        if kind == "grid":
            if not isinstance(spec, list) or not spec:
                pt.fail(p, f"must be a non-empty list of values for a grid, got {spec!r}", "e.g. [0.1, 0.2]")
            params[path] = [check_number(pt, f"{p}[{i}]", v) for i, v in enumerate(spec)]
        else:
            if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in ("uniform", "normal"):
                pt.fail(p, f"must be one distribution for Monte Carlo, got {spec!r}",
                        "{uniform = [low, high]} or {normal = [mean, std]}")
            dist, args = next(iter(spec.items()))
            if not isinstance(args, list) or len(args) != 2:
                pt.fail(f"{p}.{dist}", f"must be a list of 2 numbers, got {args!r}", "[low, high] or [mean, std]")
            a, b = (check_number(pt, f"{p}.{dist}[{i}]", v) for i, v in enumerate(args))
            if (dist == "uniform" and not a < b) or (dist == "normal" and b < 0):
                pt.fail(f"{p}.{dist}", f"invalid arguments {args!r}", "low < high (uniform), std >= 0 (normal)")
            params[path] = {dist: [a, b]}
    draws = t.integer("draws", 0, minimum=1 if kind == "monte-carlo" else 0)
    if kind == "monte-carlo" and draws == 0:
        t.require("draws")
    if kind == "grid" and t.has("draws"):
        t.fail(t.key("draws"), "is only used by a Monte Carlo sweep", "kind = 'monte-carlo' with draws")
    seed = t.integer("seed", 0, minimum=0)
    return SweepConfig(kind=kind, parameters=_freeze(params), draws=draws, seed=seed)


# --------------------------------------------------------------------------- expansion into runs

def sweep_points(sweep: SweepConfig | None) -> list[dict[str, float]]:
    """The sweep's points as a list of {key path: value}; ``[{}]`` without a sweep.

    A grid is the Cartesian product of the value lists, in the order of the file. Monte Carlo
    draws ``draws`` points from ``numpy.random.default_rng(seed)``, each path independently,
    path after path in file order within a draw, so the draws depend only on the file.
    """
    if sweep is None:
        return [{}]
    paths = list(sweep.parameters)
    if sweep.kind == "grid":
        lists = [list(sweep.parameters[p]) for p in paths]
        return [dict(zip(paths, combo)) for combo in itertools.product(*lists)]
    rng = np.random.default_rng(sweep.seed)
    points = []
    for _ in range(sweep.draws):
        point = {}
        for p in paths:
            (dist, (a, b)), = sweep.parameters[p].items()
            point[p] = float(rng.uniform(a, b) if dist == "uniform" else rng.normal(a, b))
        points.append(point)
    return points


def base_run(config: ExperimentConfig, controller: ControllerConfig, scenario: Scenario, seed: int) -> dict:
    """The resolved description of one run before any sweep values are applied.

    ``plant.parameters`` is the true plant of this scenario (file parameters overridden by the
    scenario's ``plant_parameters``); ``design.parameters`` is what the designs believe.
    """
    plant = _plant_dict(config.plant)
    plant["parameters"] = {**plant["parameters"], **thaw(scenario.plant_parameters)}
    x0 = {s: float(scenario.x0.get(s, 0.0)) for s in config.plant.states}
    sc = _scenario_dict(scenario)
    sc["x0"] = x0
    return {
        "experiment": config.name,
        "duration": config.duration,
        "control_period": config.control_period,
        "comm_step": config.comm_step,
        "delay_periods": config.delay_periods,
        "on_controller_error": config.on_controller_error,
        "plant": plant,
        "design": {"model": config.design.model, "parameters": thaw(config.design.parameters)},
        "constraints": _constraints_dict(config.constraints),
        "cost": {"Q": thaw(config.cost.Q), "R": thaw(config.cost.R)},
        "settling": _settling_dict(config.settling),
        "controller": _controller_dict(controller),
        "scenario": sc,
        "seed": seed,
        "sweep": {"index": 0, "values": {}},
    }


def apply_path(run: dict, path: str, value: float) -> None:
    """Set ``run[a][b][c] = value`` for ``path = "a.b.c"`` (the key path must exist, except a
    last component naming a plant/design parameter or an initial state, which may be added)."""
    parts = path.split(".")
    node = run
    for i, part in enumerate(parts[:-1]):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(".".join(parts[: i + 1]))
        node = node[part]
    last = parts[-1]
    addable = parts[:-1] in (["plant", "parameters"], ["design", "parameters"], ["scenario", "x0"])
    if not isinstance(node, dict) or (last not in node and not addable):
        raise KeyError(path)
    old = node.get(last)
    if old is not None and (isinstance(old, bool) or not isinstance(old, (int, float))):
        raise TypeError(f"{path} holds {_type_name(old)} {old!r}, not a number")
    node[last] = int(value) if isinstance(old, int) and float(value).is_integer() else float(value)


def _check_sweep_paths(top: _Table, config: ExperimentConfig) -> None:
    probe = base_run(config, config.controllers[0], config.scenarios[0], config.seeds[0])
    fv_params = fmu_variables(config.plant.fmu).parameters
    for path in config.sweep.parameters:
        where = f"sweep.parameters.{path!r}"
        parts = path.split(".")
        if parts[:2] == ["plant", "parameters"] and len(parts) == 3 and parts[2] not in fv_params:
            top.fail(where, f"{parts[2]!r} is not a parameter of the FMU", ", ".join(fv_params))
        if parts[:2] == ["design", "parameters"] and len(parts) == 3 and parts[2] not in (
                CARTPOLE_PARAMS if config.design.model == "casadi" else fv_params):
            top.fail(where, f"{parts[2]!r} is not a design parameter", ", ".join(CARTPOLE_PARAMS))
        if parts[:2] == ["scenario", "x0"] and len(parts) == 3 and parts[2] not in config.plant.states:
            top.fail(where, f"{parts[2]!r} is not one of plant.states", ", ".join(config.plant.states))
        if parts[0] in ("experiment", "seed", "sweep"):
            top.fail(where, f"{parts[0]!r} cannot be swept", "a numeric key path of the resolved run")
        problems = []
        probes = ([base_run(config, c, config.scenarios[0], config.seeds[0]) for c in config.controllers]
                  if path.startswith(CONTROLLER_PARAMS) else [probe])
        for trial in probes:
            try:
                apply_path(copy.deepcopy(trial), path, 1.0)
            except (KeyError, TypeError) as exc:
                problems.append(exc)
        if len(problems) == len(probes):
            top.fail(where, f"is not a numeric key path of a run ({problems[0]})",
                     "e.g. plant.parameters.m, design.parameters.l, scenario.x0.theta, "
                     "constraints.force, controller.params.horizon, duration")


def expand_runs(config: ExperimentConfig) -> list[dict]:
    """All runs of the experiment: controllers × scenarios × sweep points × seeds, in that
    nesting order, each a resolved JSON-serializable dict (see :func:`base_run`)."""
    runs = []
    points = sweep_points(config.sweep)
    for c in config.controllers:
        for s in config.scenarios:
            for index, point in enumerate(points):
                for seed in config.seeds:
                    run = base_run(config, c, s, seed)
                    for path, value in point.items():
                        if path.startswith(CONTROLLER_PARAMS) and path[len(CONTROLLER_PARAMS):] not in run["controller"]["params"]:
                            continue  # a parameter of other kinds: this controller runs unchanged
                        apply_path(run, path, value)
                    run["sweep"] = {"index": index, "values": dict(point)}
                    runs.append(run)
    return runs
