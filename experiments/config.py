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
from typing import Any, Mapping

import numpy as np

from experiments.checks import ConfigError, Table, check_matrix, check_number, check_weight, freeze, thaw, type_name
from experiments.limits import check_limits, check_parameter_values
from experiments.metrics import VIOLATION_RTOL
from experiments.registry import KINDS, ParamSpec
from experiments.requirements import Requirements, parse_requirements
from experiments.resolve import resolve_operating_point
from plants.interface import cartpole_layout

#: Keys allowed at each level of an experiment file.
TOP_KEYS = ("name", "question", "duration", "control_period", "comm_step", "delay_periods",
            "on_controller_error", "coupling", "seeds", "plant", "design", "constraints", "cost", "settling",
            "controllers", "scenarios", "sweep", "requirements")
PLANT_KEYS = ("fmu", "states", "input", "disturbance_inputs", "parameters", "safe_set", "position", "angle",
              "measured", "operating_point")
DESIGN_KEYS = ("model", "parameters")
CONSTRAINT_KEYS = ("force", "track", "angle", "rate", "violation_tolerance", "bounds")
BOUND_KEYS = ("min", "max", "soft")
COST_KEYS = ("Q", "R", "max")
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
#: When a controller's command reaches the plant (cosim.master.COUPLINGS): at the same
#: communication point ("controller-first") or one communication step later ("jacobi", the
#: standard FMI master's coupling).
COUPLINGS = ("controller-first", "jacobi")
#: The CartPole FMU's parameters and the CasADi twin's: only these can feed design.model = "casadi".
CARTPOLE_PARAMS = ("M", "m", "l", "J", "b_cart", "b_pole", "g")

#: Default [cost] Q of a plant with the cart-pole's layout (Bryson: 0.5 m, 2 m/s, 0.1 rad, 1 rad/s).
CARTPOLE_Q = (4.0, 0.25, 100.0, 1.0)
#: Longest experiment name [bytes of UTF-8]: ``.<name>.html.tmp`` must fit a 255-byte file name.
MAX_NAME_BYTES = 240
#: Sweep paths below this prefix apply only to the controllers that have the parameter.
CONTROLLER_PARAMS = "controller.params."


# --------------------------------------------------------------------------- dataclasses

@dataclass(frozen=True)
class PlantConfig:
    """The true plant: an FMU, its variables by role, its operating point and its parameters.

    fmu : path to the FMU file (resolved, absolute)
    fmu_source : the path as written in the file (relative to the working directory)
    states : FMU names of the state variables in design order (n >= 1)
    input : FMU name of the control input (None for an FMU without inputs)
    disturbance_inputs : FMU names of disturbance inputs
    parameters : FMU start values of the true plant (before any scenario mismatch)
    safe_set : half-width b of |state − op| < b per state name; leaving it stops the run as failed
    position, angle : the states with these roles (None when the plant has none)
    measured : what partial-measurement controllers read (FMU outputs or states)
    operating_point : value of every state at the operating point (absolute FMU values)
    u_op : control input at the operating point (the trim solve's, unless given: ``u_op_given``);
        () without input
    trim_residual : max |ẋ| at the operating point (None when the FMU has no Model Exchange)
    fmu_outputs : the FMU's real outputs (what ``measured`` may name besides states)
    fmu_directional : whether the FMU's Model Exchange provides directional derivatives
    fmu_model_exchange, fmu_continuous_states : whether the FMU has Model Exchange (to
        linearize and trim) and its continuous states
    """

    fmu: Path
    fmu_source: str
    states: tuple[str, ...]
    input: str | None
    disturbance_inputs: tuple[str, ...]
    parameters: Mapping[str, float]
    safe_set: Mapping[str, float]
    position: str | None = None
    angle: str | None = None
    measured: tuple[str, ...] = ()
    operating_point: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    u_op: tuple[float, ...] = ()
    trim_residual: float | None = None
    fmu_outputs: tuple[str, ...] = ()
    fmu_directional: bool = False
    fmu_model_exchange: bool = False
    fmu_continuous_states: tuple[str, ...] = ()
    u_op_given: bool = False

    def op(self, state: str) -> float:
        """Operating value of ``state``."""
        return float(self.operating_point.get(state, 0.0))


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
    """Limits (None = none). force: |u| of the control input in its own unit (a force, a
    voltage, ...): actuator saturation and the MPC bound; track: |position − op|; angle:
    |angle − op|; rate: actuator rate limit [input unit/s]; violation_tolerance: relative
    tolerance of the violation metrics (|s| > (1 + tol) · limit violates); bounds: the
    ``[constraints.bounds]`` table, variable -> {"min", "max", "soft"} in absolute values of
    the variable's unit (``plants.problem.Bound``; the shorthands force, track, angle are
    bounds too)."""

    force: float | None = None
    track: float | None = None
    angle: float | None = None
    rate: float | None = None
    violation_tolerance: float = VIOLATION_RTOL
    bounds: Mapping[str, Mapping[str, Any]] = field(default_factory=lambda: MappingProxyType({}))

    def u_max(self, control_input: str | None) -> float | None:
        """|u| ≤ u_max of the control input: the ``force`` shorthand or the input's bound."""
        if self.force is not None:
            return self.force
        spec = self.bounds.get(control_input) if control_input is not None else None
        return None if spec is None else spec["max"]

    def limits(self) -> dict[str, float | None]:
        """{metric stem: limit} of every bound (None: the shorthand is not set): what the
        violation columns and the requirements on them refer to."""
        out = {"force": self.force, "track": self.track, "angle": self.angle}
        out.update({name: spec.get("max", spec.get("min")) for name, spec in self.bounds.items()})
        return out


@dataclass(frozen=True)
class CostConfig:
    """The common quadratic cost J = ∫ eᵀQe + uᵀRu dt of every run (e = x − x_ref, x_ref the
    operating point with the position setpoint).

    Q : (n, n) symmetric positive semidefinite over plant.states; R : (1, 1) positive definite,
    as nested tuples.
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

    x0 : initial state by FMU state name, absolute values (missing states start at the operating point)
    setpoints : ((time [s], position), ...) piecewise constant, the operating value before the first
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
    coupling: str = "controller-first"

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
            "coupling": self.coupling,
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
            "parameters": thaw(p.parameters), "safe_set": thaw(p.safe_set),
            "position": p.position, "angle": p.angle, "measured": list(p.measured),
            "operating_point": {s: p.op(s) for s in p.states}, "u_op": list(p.u_op),
            "trim_residual": p.trim_residual}


def _constraints_dict(c: Constraints) -> dict:
    out = {"force": c.force, "track": c.track, "angle": c.angle, "rate": c.rate,
           "violation_tolerance": c.violation_tolerance}
    if c.bounds:   # only when given: a file without bounds keeps its resolved runs (and cache keys)
        out["bounds"] = thaw(c.bounds)
    return out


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


# --------------------------------------------------------------------------- FMU introspection

@dataclass(frozen=True)
class FmuVariables:
    """Names in an FMU's model description, grouped by what an experiment may use them for.

    Every group holds *element* names (:mod:`plants.elements`): a scalar's own name, ``x[1]`` …
    ``x[n]`` of an FMI 3 array ``x``; ``arrays`` maps each array's name to its elements.
    """

    model_identifier: str
    states: tuple[str, ...]       # real outputs and locals: what plant.states may name
    inputs: tuple[str, ...]
    parameters: tuple[str, ...]
    all_names: tuple[str, ...]
    outputs: tuple[str, ...] = ()              # real outputs: what plant.measured may name
    continuous_states: tuple[str, ...] = ()    # the FMU's continuous states, in its order
    model_exchange: bool = False
    directional: bool = False                  # Model Exchange provides directional derivatives
    arrays: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: MappingProxyType({}))

    def expand(self, names) -> list[tuple[int, str]]:
        """``(index in names, element name)`` of ``names``, an array's name giving all its elements."""
        return [(i, e) for i, n in enumerate(names) for e in self.arrays.get(n, (n,))]

    def bad_element(self, name: str) -> str | None:
        """The problem with ``x[4]`` or ``x[0]`` of an array ``x`` of 3 (which elements it has);
        None when ``name`` is not meant as an element of one of the FMU's arrays."""
        base = name.split("[", 1)[0]
        elements = self.arrays.get(base)
        if not name.endswith("]") or elements is None or name in elements:
            return None
        return (f"{name!r} is not an element of the array {base!r} of {len(elements)} values "
                f"({elements[0]} … {elements[-1]}, 1-based)")

    def unknown(self, name: str, what: str) -> str:
        """The problem text for a name that is not ``what`` (e.g. "an input") of the FMU."""
        return self.bad_element(name) or f"{name!r} is not {what} of {self.model_identifier}"


def fmu_variables(fmu: Path) -> FmuVariables:
    """Read the variable names of ``fmu`` (its modelDescription.xml, through fmpy); FMI 3
    arrays as their elements (``x[1]``, ``x[2]``, …)."""
    from fmpy import read_model_description

    from plants.elements import ElementTable, element_names

    md = read_model_description(str(fmu))
    real = ("Real", "Float64")
    table = ElementTable(md.modelVariables)
    inputs = table.names(lambda v: v.causality == "input" and v.type in real)
    params = table.names(lambda v: v.causality == "parameter")
    states = table.names(lambda v: v.causality in ("output", "local") and v.type in real)
    outputs = table.names(lambda v: v.causality == "output" and v.type in real)
    continuous = tuple(n for d in md.derivatives if d.variable.derivative is not None
                       for n in element_names(d.variable.derivative))
    arrays = {v.name: tuple(element_names(v)) for v in md.modelVariables if v.dimensions}
    ident = (md.coSimulation or md.modelExchange).modelIdentifier
    if md.modelExchange is None:
        directional = False
    elif md.fmiVersion.startswith("2"):
        directional = bool(md.modelExchange.providesDirectionalDerivative)
    else:
        from designs.linearize import fmi3_provides_directional

        directional = fmi3_provides_directional(fmu)
    return FmuVariables(ident, states, inputs, params, table.names(),
                        outputs=outputs, continuous_states=continuous,
                        model_exchange=md.modelExchange is not None, directional=directional,
                        arrays=MappingProxyType(arrays))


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
    config = parse_experiment(data, file, Path.cwd() if root is None else Path(root))
    return resolve_operating_point(config)


def parse_experiment(data: dict, file: str, root: Path) -> ExperimentConfig:
    """Validate the parsed TOML ``data`` of ``file`` (see :func:`load_experiment`)."""
    top = Table(file, "", data)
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
    coupling = top.string("coupling", "controller-first", choices=COUPLINGS)
    seeds = top.raw("seeds", [0])
    if (not isinstance(seeds, list) or not seeds
            or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)):
        top.fail("seeds", f"must be a non-empty list of non-negative integers, got {seeds!r}",
                 "e.g. [0, 1, 2]")
    if len(set(seeds)) != len(seeds):
        top.fail("seeds", f"has duplicates {seeds!r}", "distinct integers")

    plant, fmu_vars = _parse_plant(top, root)
    design = _parse_design(top, plant, fmu_vars)
    # the FMU's declared ranges first: the operating point below evaluates the FMU with them
    check_parameter_values(plant.fmu, [("plant.parameters", plant.parameters),
                                       ("design.parameters", design.parameters)], top.fail)
    constraints = _parse_constraints(top, plant, fmu_vars)
    cost = _parse_cost(top, plant)
    settling = _parse_settling(top)
    controllers = _parse_controllers(top, plant, design, constraints)
    scenarios = _parse_scenarios(top, plant, fmu_vars, duration)
    sweep = _parse_sweep(top, plant, fmu_vars, design)

    config = ExperimentConfig(
        name=name, question=question, source=file, duration=duration, control_period=period,
        comm_step=comm, delay_periods=delay, on_controller_error=on_error, seeds=tuple(seeds), plant=plant, design=design,
        constraints=constraints, cost=cost, settling=settling, controllers=controllers,
        scenarios=scenarios, sweep=sweep, coupling=coupling,
        requirements=parse_requirements(top.table("requirements"), constraints.limits()),
    )
    if sweep is not None:
        _check_sweep_paths(top, config)
    check_limits(config, top.fail)
    return config


def _parse_plant(top: Table, root: Path) -> tuple[PlantConfig, FmuVariables]:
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
    if not states:
        t.fail(t.key("states"), "is empty", "one or more FMU state variables in design order")
    expanded = fv.expand(states)   # an array's name stands for all its elements
    for i, s in expanded:
        if s not in fv.states:
            t.fail(f"{t.key('states')}[{i}]", fv.unknown(s, "a state/output variable"), ", ".join(fv.states))
    states = tuple(s for _, s in expanded)
    if len(set(states)) != len(states):
        t.fail(t.key("states"), f"has duplicates {list(states)}", "distinct FMU variable names")
    roles = {}
    for role, default in (("position", states[0]), ("angle", states[2] if len(states) > 2 else None)):
        name = t.string(role, default)
        if name is not None and name not in states:
            t.fail(t.key(role), _not_in(fv, name, "one of plant.states"), ", ".join(states))
        roles[role] = name
    if fv.inputs:
        inp = t.string("input", required=True)
        if inp in fv.arrays:
            t.fail(t.key("input"), f"{inp!r} is an array of {len(fv.arrays[inp])} inputs; plant.input names one "
                   "control input", ", ".join(fv.inputs))
        if inp not in fv.inputs:
            t.fail(t.key("input"), fv.unknown(inp, "an input"), ", ".join(fv.inputs))
    else:
        inp = t.string("input")
        if inp is not None:
            t.fail(t.key("input"), f"{fv.model_identifier} has no inputs", "no plant.input (an open-loop plant)")
    default_dist = tuple(n for n in fv.inputs if n != inp)
    dist = t.strings("disturbance_inputs", default_dist)
    expanded = fv.expand(dist)
    for i, d in expanded:
        if d not in fv.inputs or d == inp:
            t.fail(f"{t.key('disturbance_inputs')}[{i}]", fv.unknown(d, "a disturbance input"),
                   ", ".join(default_dist))
    dist = tuple(d for _, d in expanded)
    measurable = states + tuple(n for n in fv.outputs if n not in states)
    default_measured = tuple(roles[r] for r in ("position", "angle") if roles[r] is not None)
    measured = t.strings("measured", default_measured)
    expanded = fv.expand(measured)
    for i, m in expanded:
        if m not in measurable:
            t.fail(f"{t.key('measured')}[{i}]", fv.unknown(m, "an output or a state"), ", ".join(measurable))
    measured = tuple(m for _, m in expanded)
    if len(set(measured)) != len(measured):
        t.fail(t.key("measured"), f"has duplicates {list(measured)}", "distinct FMU variable names")
    pt = t.table("parameters")
    params = {}
    for k, v in pt.data.items():
        if k not in fv.parameters:
            pt.fail(pt.key(k), fv.unknown(k, "a parameter"), ", ".join(fv.parameters))
        params[k] = check_number(pt, pt.key(k), v)
    st = t.table("safe_set")
    safe = {}
    for k, v in st.data.items():
        if k not in states:
            st.fail(st.key(k), _not_in(fv, k, "one of plant.states"), ", ".join(states))
        safe[k] = check_number(st, st.key(k), v, positive=True)
    if not t.has("safe_set") and roles["angle"] is not None:
        safe = {roles["angle"]: math.pi / 2}   # an explicitly empty [plant.safe_set] means none
    ot = t.table("operating_point")
    op_names = states + ((inp,) if inp is not None else ())
    op = {}
    for k, v in _by_element(ot, fv, states):
        if k not in op_names:
            ot.fail(ot.key(k), _not_in(fv, k, "one of plant.states or plant.input"), ", ".join(op_names))
        op[k] = check_number(ot, ot.key(k), v)
    u_given = (op.pop(inp),) if inp in op else None
    return PlantConfig(fmu=fmu, fmu_source=source, states=states, input=inp,
                       disturbance_inputs=tuple(dist), parameters=freeze(params),
                       safe_set=freeze(safe), position=roles["position"], angle=roles["angle"],
                       measured=tuple(measured), operating_point=freeze({s: op.get(s, 0.0) for s in states}),
                       u_op=u_given if u_given is not None else (() if inp is None else (0.0,)),
                       u_op_given=u_given is not None,
                       trim_residual=None, fmu_outputs=fv.outputs, fmu_directional=fv.directional,
                       fmu_model_exchange=fv.model_exchange, fmu_continuous_states=fv.continuous_states), fv


def _not_in(fv: FmuVariables, name: str, what: str) -> str:
    """``'x[4]' is not one of plant.states``, saying so when it is a bad element of an FMU array."""
    return fv.bad_element(name) or f"{name!r} is not {what}"


def _by_element(t: Table, fv: FmuVariables, states: tuple[str, ...]) -> list[tuple[str, Any]]:
    """The (key, value) pairs of a table of state values; a key naming a whole array of plant.states
    takes a list of one value per element (``x = [1.0, 0.0, -1.0]`` for ``x[1]`` … ``x[3]``)."""
    out = []
    for k, v in t.data.items():
        elements = fv.arrays.get(k)
        if elements is None or not all(e in states for e in elements):
            out.append((k, v))
            continue
        if not isinstance(v, list) or len(v) != len(elements):
            t.fail(t.key(k), f"{k!r} is an array of {len(elements)} states, got {v!r}",
                   f"a list of {len(elements)} numbers ({', '.join(elements)}), or the elements one by one")
        out += [(e, x) for e, x in zip(elements, v)]
    return out


def _parse_design(top: Table, plant: PlantConfig, fv: FmuVariables) -> DesignConfig:
    t = top.table("design")
    t.check_keys(DESIGN_KEYS)
    default_model = "casadi" if set(CARTPOLE_PARAMS) <= set(fv.parameters) else "fmu"
    model = t.string("model", default_model, choices=DESIGN_MODELS)
    allowed = CARTPOLE_PARAMS if model == "casadi" else fv.parameters
    if model == "casadi" and len(plant.states) != 4:
        t.fail(t.key("model"), f"the CasADi twin has the cart-pole's 4 states, plant.states has {len(plant.states)}",
               "design.model = 'fmu' (linearize the FMU itself)")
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
    return DesignConfig(model=model, parameters=freeze(params))


def _parse_constraints(top: Table, plant: PlantConfig, fv: FmuVariables) -> Constraints:
    t = top.table("constraints")
    t.check_keys(CONSTRAINT_KEYS)
    limits = {k: t.number(k, None, positive=True) for k in ("force", "track", "angle", "rate")}
    bounds = _parse_bounds(t, plant, fv, limits)
    return Constraints(**limits, violation_tolerance=t.number("violation_tolerance", VIOLATION_RTOL, nonneg=True),
                       bounds=freeze(bounds))


def _parse_bounds(t: Table, plant: PlantConfig, fv: FmuVariables, limits: dict) -> dict[str, dict]:
    """``[constraints.bounds]``: variable = {min, max, soft}, absolute values in the variable's
    unit, on a state, an FMU output or the control input (hard, and symmetric like ``force``)."""
    bt = t.table("bounds")
    allowed = plant.states + tuple(n for n in fv.outputs if n not in plant.states) + (
        (plant.input,) if plant.input else ())
    shorthand = {"force": plant.input, "track": plant.position, "angle": plant.angle}
    out = {}
    for var, spec in bt.data.items():
        path = f"{bt.key('')[:-1]}.{var!r}" if "." in var or "[" in var else bt.key(var)
        if var not in allowed:
            bt.fail(path, _not_in(fv, var, "a state, an output or the input of the plant"), ", ".join(allowed))
        if not isinstance(spec, dict) or not spec:
            bt.fail(path, f"must be a table {{ min = ..., max = ..., soft = ... }}, got {spec!r}",
                    "e.g. { min = -8.0, max = 8.0 } (absolute values in the variable's unit)")
        for k in spec:
            if k not in BOUND_KEYS:
                bt.fail(f"{path}.{k}", "unknown key", ", ".join(BOUND_KEYS))
        for key, role_var in shorthand.items():
            if role_var == var and limits[key] is not None:
                bt.fail(path, f"bounds {var!r}, which constraints.{key} bounds already",
                        f"either constraints.{key} or a bound on {var!r}")
        entry = {}
        for k in ("min", "max"):
            if k in spec:
                entry[k] = check_number(bt, f"{path}.{k}", spec[k])
        if not entry:
            bt.fail(path, "gives neither min nor max", "min and/or max (absolute values in the variable's unit)")
        if "min" in entry and "max" in entry and not entry["min"] < entry["max"]:
            bt.fail(path, f"min {entry['min']!r} is not below max {entry['max']!r}", "min < max")
        soft = spec.get("soft", var != plant.input)
        if not isinstance(soft, bool):
            bt.fail(f"{path}.soft", f"must be a boolean, got {soft!r}", "true (soft, the default for states and outputs) "
                    "or false (hard)")
        if var == plant.input:
            if soft:
                bt.fail(f"{path}.soft", "the control input's bound is the actuator's saturation, a hard bound",
                        "soft = false (or no soft key) on the input")
            if entry.get("min") is None or entry.get("max") is None or entry["min"] != -entry["max"]:
                bt.fail(path, f"the input's bound must be symmetric about 0 (|{var}| <= max), got {spec!r}",
                        f"{{ min = -b, max = b }}, or constraints.force = b")
        entry["soft"] = soft
        out[var] = entry
    return out


def _parse_cost(top: Table, plant: PlantConfig) -> CostConfig:
    t = top.table("cost")
    t.check_keys(COST_KEYS)
    mt = t.table("max")
    maxima = {}
    allowed = plant.states + ((plant.input,) if plant.input else ())
    for k, v in mt.data.items():
        if k not in allowed:
            mt.fail(mt.key(k), f"{k!r} is not one of plant.states or plant.input", ", ".join(allowed))
        maxima[k] = check_number(mt, mt.key(k), v, positive=True)
    if maxima and t.has("Q"):
        t.fail(t.key("Q"), "given together with [cost.max]", "either Q or [cost.max] (Bryson: Q_ii = 1/max_i²)")
    if maxima and plant.input in maxima and t.has("R"):
        t.fail(t.key("R"), f"given together with cost.max.{plant.input}", "either R or the input's maximum")
    cartpole = cartpole_layout(plant.states, plant.position, plant.angle, [plant.op(s) for s in plant.states])
    if maxima:
        Q_raw = {s: 1.0 / maxima[s] ** 2 for s in plant.states if s in maxima}
    else:
        Q_raw = t.raw("Q", list(CARTPOLE_Q) if cartpole else 1.0)
    Q = check_weight(t, t.key("Q"), Q_raw, plant.states)
    R_raw = 1.0 / maxima[plant.input] ** 2 if plant.input in maxima else t.raw("R", 1 / 400)
    R = check_matrix(t, t.key("R"), R_raw, 1, definite=True)
    return CostConfig(Q=Q, R=R)


def _parse_settling(top: Table) -> SettlingConfig:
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


def _array_of_tables(top: Table, name: str) -> list[Table]:
    if name not in top.data:
        top.fail(name, "missing", f"one or more [[{name}]] tables")
    items = top.data[name]
    if not isinstance(items, list) or not items:
        top.fail(name, f"must be a non-empty array of tables ([[{name}]]), got {type_name(items)}",
                 f"one or more [[{name}]] tables")
    return [Table(top.file, f"{name}[{i}]", item) for i, item in enumerate(items)]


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
        out.append(ControllerConfig(name=name, kind=kind, params=freeze(params)))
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
        for k, v in _by_element(xt, fv, plant.states):
            if k not in plant.states:
                xt.fail(xt.key(k), _not_in(fv, k, "one of plant.states"), ", ".join(plant.states))
            x0[k] = check_number(xt, xt.key(k), v)
        for k, bound in plant.safe_set.items():
            op = plant.op(k)
            if abs(x0.get(k, op) - op) >= bound:
                centre = f" - {op!r}" if op else ""
                xt.fail(xt.key(k), f"|{x0[k]!r}{centre}| is outside the safe set |{k}{centre}| < {bound!r}",
                        f"|{k}{centre}| < {bound!r} (plant.safe_set{', about the operating point' if op else ''})")
        setpoints = []
        raw_sp = t.raw("setpoints", [])
        if raw_sp and plant.position is None:
            t.fail(t.key("setpoints"), "the plant has no position state to move", "set plant.position, or no setpoints")
        if not isinstance(raw_sp, list):
            t.fail(t.key("setpoints"), f"must be an array of tables, got {type_name(raw_sp)}",
                   "[[scenarios.setpoints]] tables with time, value")
        last = -math.inf
        for i, item in enumerate(raw_sp):
            st = Table(t.file, f"{t.key('setpoints')}[{i}]", item)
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
            t.fail(t.key("disturbances"), f"must be an array of tables, got {type_name(raw_d)}",
                   "[[scenarios.disturbances]] tables")
        for i, item in enumerate(raw_d):
            dt_ = Table(t.file, f"{t.key('disturbances')}[{i}]", item)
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
            dists.append(Disturbance(input=inp, kind=kind, params=freeze(params)))
        nt = t.table("noise")
        noise = {}
        measurable = plant.states + tuple(m for m in plant.measured if m not in plant.states)
        for k, v in nt.data.items():
            if k not in measurable:
                nt.fail(nt.key(k), _not_in(fv, k, "one of plant.states or plant.measured"), ", ".join(measurable))
            noise[k] = check_number(nt, nt.key(k), v, nonneg=True)
        pt = t.table("plant_parameters")
        pp = {}
        for k, v in pt.data.items():
            if k not in fv.parameters:
                pt.fail(pt.key(k), fv.unknown(k, "a parameter"), ", ".join(fv.parameters))
            pp[k] = check_number(pt, pt.key(k), v)
        out.append(Scenario(name=name, x0=freeze(x0), setpoints=tuple(setpoints),
                            disturbances=tuple(dists), noise=freeze(noise), plant_parameters=freeze(pp)))
    return tuple(out)


def _parse_sweep(top: Table, plant, fv, design) -> SweepConfig | None:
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
    return SweepConfig(kind=kind, parameters=freeze(params), draws=draws, seed=seed)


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
    x0 = {s: float(scenario.x0.get(s, config.plant.op(s))) for s in config.plant.states}
    sc = _scenario_dict(scenario)
    sc["x0"] = x0
    return {
        "experiment": config.name,
        "duration": config.duration,
        "control_period": config.control_period,
        "comm_step": config.comm_step,
        "delay_periods": config.delay_periods,
        "on_controller_error": config.on_controller_error,
        "coupling": config.coupling,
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


def experiment_problem(config: ExperimentConfig):
    """The :class:`plants.problem.Problem` of the experiment's first run (the names, units and
    bounds every run of it shares; a sweep may move a bound's value, never its name)."""
    from plants.problem import problem_from_run

    run = base_run(config, config.controllers[0], config.scenarios[0], config.seeds[0])
    return problem_from_run(run, config.plant.fmu)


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
        raise TypeError(f"{path} holds {type_name(old)} {old!r}, not a number")
    node[last] = int(value) if isinstance(old, int) and float(value).is_integer() else float(value)


def _check_sweep_paths(top: Table, config: ExperimentConfig) -> None:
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
