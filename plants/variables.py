"""The variable table of an FMU of ours: read into a frozen :class:`ModelTable`, in variable groups.

The table is the single source of truth for everything that names a variable: both
``modelDescription.xml`` files (FMI 2 and 3) and the C header ``model_variables.h`` with the
value-reference enum are generated from it (:mod:`plants.codegen`). A plant's table is a TOML
file (:func:`load_table`); a controller's is built in Python from its design
(:func:`make_table`, used by ``experiments.export``). Both pass the same checks.

Two model kinds share the glue in ``plants/fmi`` (see ``fmu_model.h``):

* ``continuous`` (a plant): groups ``states`` (also the outputs), ``inputs``, ``parameters``;
  needs ``integration_step``; ``initial_parameters = true`` adds one parameter ``<state>0`` per
  state, the state's initial value when its own start value is not set (so a tool that binds
  only parameters, e.g. an SSP, can choose the initial state);
* ``sampled`` (a controller): groups ``inputs``, ``outputs``, ``discrete`` (discrete states,
  local variables), ``parameters``; needs ``sample_period`` (a parameter [s]).

Layout of ``model.toml``::

    [model]
    identifier = "CartPole"              # FMI model identifier, also the binary's name
    kind = "continuous"                  # or "sampled" (default "continuous")
    description = "..."
    sources = ["model.c"]                # the model's C files (equations only)
    integration_step = "h_int"           # continuous: parameter bounding the RK4 sub-step [s]
    directional_derivatives = true       # continuous: model.c implements model_jacobian
    initial_parameters = true            # continuous: add <state>0 parameters

    [[states]]      name, description, unit, start, depends = [states/inputs its derivative uses]
    [[inputs]]      name, description, unit, start
    [[outputs]]     name, description, unit, start          (sampled)
    [[discrete]]    name, description, unit, start          (sampled)
    [[parameters]]  name, description, unit, start, min, min_exclusive, max

Value references are assigned in this order: ``time`` = 0, the states, the state derivatives
``der(<state>)``, the inputs, the outputs, the discrete states, the parameters (the generated
initial-state parameters last). A name may carry a structured index, ``K[1]`` or ``A[2,3]``; the
elements of one array are contiguous and row-major, and C reads them from ``P_K`` on.
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import tomllib
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

_IDENTIFIER = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_VARIABLE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[[1-9][0-9]*(,[1-9][0-9]*)*\])?$")
#: A variable's name: a C identifier, indexed (``K[1]``, ``A[2,3]``) and dotted as a Modelica
#: tool writes structured names (``arm.phi``, ``y[1]``); its C name replaces ``.[],`` by ``_``.
_STRUCTURED_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\[[1-9][0-9]*(,[1-9][0-9]*)*\])?"
                              r"(\.[A-Za-z_][A-Za-z0-9_]*(\[[1-9][0-9]*(,[1-9][0-9]*)*\])?)*$")
_KINDS = ("states", "inputs", "outputs", "discrete", "parameters")
MODEL_KINDS = ("continuous", "sampled")
#: Groups each model kind may fill.
_GROUPS = {"continuous": ("states", "inputs", "parameters"),
           "sampled": ("inputs", "outputs", "discrete", "parameters")}
_PLAIN = {"name", "description", "unit", "start", "min", "max", "min_exclusive"}
_ALLOWED_KEYS = {
    "states": _PLAIN | {"depends", "nominal"},
    "inputs": _PLAIN,
    "outputs": _PLAIN,
    "discrete": _PLAIN,
    "parameters": _PLAIN,
}
_MODEL_KEYS = {"identifier", "kind", "description", "author", "version", "sources", "integration_step",
               "directional_derivatives", "initial_parameters", "sample_period", "model_name"}


@dataclass(frozen=True)
class Variable:
    """One real scalar of the FMU.

    Attributes
    ----------
    name : FMI variable name: a C identifier, or one with a structured index (``K[1]``, ``A[2,3]``);
        a state, input or output also a structured name (``arm.phi``, ``y[1]``)
    kind : "state", "input", "output", "discrete" or "parameter"
    description, unit : documentation; ``unit`` in Modelica notation ("m/s2", "N.m")
    start : start value
    min, max : bounds (None = unbounded); ``min_exclusive`` makes the lower bound strict
    depends : states only: names of the states and inputs its derivative depends on
    nominal : states only: nominal magnitude reported to integrators
    """

    name: str
    kind: str
    description: str
    unit: str
    start: float
    min: float | None = None
    max: float | None = None
    min_exclusive: bool = False
    depends: tuple[str, ...] = ()
    nominal: float = 1.0

    def allows(self, value: float) -> bool:
        """True if ``value`` is finite and within the bounds."""
        if not math.isfinite(value):
            return False
        if self.min is not None and (value <= self.min if self.min_exclusive else value < self.min):
            return False
        return self.max is None or value <= self.max

    @property
    def base(self) -> str:
        """The name without its structured index (``K[2]`` -> ``K``)."""
        return self.name.split("[", 1)[0]

    @property
    def c_name(self) -> str:
        """A C identifier for the name (``K[2]`` -> ``K_2``, ``A[1,2]`` -> ``A_1_2``)."""
        return re.sub(r"[\[\],.]", "_", self.name).rstrip("_")


@dataclass(frozen=True)
class ModelTable:
    """A model's variable table, in groups, plus where its C sources live.

    ``folder`` holds the files in ``sources`` (and headers copied next to them). ``kind`` is
    ``"continuous"`` or ``"sampled"``; ``integration_step`` (continuous) and ``sample_period``
    (sampled) name parameters, "" where they do not apply. ``constants`` become
    ``#define NAME value`` in the generated header (sizes the C is written for), ``work_size``
    the doubles of scratch a sampled model's ``model_output`` gets. ``includes`` are files
    from elsewhere that the sources ``#include`` (e.g. a solver kernel shared with the Python
    side): shipped in ``sources/`` next to them, not compiled on their own.
    """

    identifier: str
    description: str
    author: str
    version: str
    folder: Path
    sources: tuple[str, ...]
    integration_step: str
    directional_derivatives: bool
    states: tuple[Variable, ...]
    inputs: tuple[Variable, ...]
    parameters: tuple[Variable, ...]
    kind: str = "continuous"
    outputs: tuple[Variable, ...] = ()
    discrete: tuple[Variable, ...] = ()
    sample_period: str = ""
    initial_parameters: bool = False
    constants: tuple[tuple[str, int], ...] = ()
    work_size: int = 0
    includes: tuple[Path, ...] = ()
    default_step: float = 0.01
    default_stop: float = 10.0
    model_name: str = ""

    @property
    def fmi_model_name(self) -> str:
        """The modelDescription's ``modelName``: ``model_name`` (e.g. a qualified Modelica class
        name, ``Pendulums.Furuta``) when the table gives one, else the identifier."""
        return self.model_name or self.identifier

    @property
    def variables(self) -> tuple[Variable, ...]:
        """Every variable in value-reference order (derivatives not included)."""
        return self.states + self.inputs + self.outputs + self.discrete + self.parameters

    @property
    def output_variables(self) -> tuple[Variable, ...]:
        """What the FMU declares as outputs: the states of a continuous model, else its outputs."""
        return self.states if self.kind == "continuous" else self.outputs

    def initial_parameter(self, state: Variable) -> Variable | None:
        """The generated parameter ``<state>0`` holding the initial value of ``state``, if any."""
        if not self.initial_parameters:
            return None
        return next((p for p in self.parameters if p.name == f"{state.name}0"), None)

    def value_references(self) -> dict[str, int]:
        """Name -> value reference: ``time``, states, ``der(state)``, inputs, outputs, discrete
        states, parameters."""
        names = (["time"] + [s.name for s in self.states] + [f"der({s.name})" for s in self.states]
                 + [v.name for v in self.inputs + self.outputs + self.discrete + self.parameters])
        return {name: vr for vr, name in enumerate(names)}

    def guid(self) -> str:
        """A GUID derived from the table contents (same table -> same GUID), in braces."""
        content = {
            "identifier": self.identifier, "description": self.description, "version": self.version,
            "integration_step": self.integration_step, "directional_derivatives": self.directional_derivatives,
            "variables": [asdict(v) for v in self.variables],
        }
        if self.model_name:
            content["model_name"] = self.model_name
        if self.kind != "continuous":
            content.update(kind=self.kind, sample_period=self.sample_period, constants=list(self.constants),
                           work_size=self.work_size, sources=list(self.sources),
                           includes=[p.name for p in self.includes])
        digest = hashlib.sha256(json.dumps(content, sort_keys=True).encode("utf-8")).digest()
        return "{" + str(uuid.UUID(bytes=digest[:16], version=4)) + "}"

    def source_paths(self) -> list[Path]:
        return [self.folder / name for name in self.sources]


def _number(where: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _variable(path: Path, kind: str, index: int, entry: object) -> Variable:
    where = f"{path}: [[{kind}]] #{index + 1}"
    if not isinstance(entry, dict):
        raise ValueError(f"{where} must be a table")
    unknown = set(entry) - _ALLOWED_KEYS[kind]
    if unknown:
        raise ValueError(f"{where}: unknown field(s) {sorted(unknown)}; allowed: {sorted(_ALLOWED_KEYS[kind])}")
    name = entry.get("name")
    pattern = _STRUCTURED_NAME
    if not isinstance(name, str) or not pattern.match(name):
        raise ValueError(f"{where}: field 'name' must be a C identifier, optionally indexed (K[1], A[2,3]) "
                         f"and dotted (arm.phi), got {name!r}")
    where = f"{path}: [[{kind}]] {name!r}"
    for key in ("description", "unit"):
        if not isinstance(entry.get(key, ""), str):
            raise ValueError(f"{where}: field {key!r} must be a string")
    if "start" not in entry:
        raise ValueError(f"{where}: field 'start' is required")
    depends = entry.get("depends", [])
    if not isinstance(depends, list) or not all(isinstance(d, str) for d in depends):
        raise ValueError(f"{where}: field 'depends' must be a list of state or input names")
    min_exclusive = entry.get("min_exclusive", False)
    if not isinstance(min_exclusive, bool):
        raise ValueError(f"{where}: field 'min_exclusive' must be true or false")
    var = Variable(
        name=name,
        kind="discrete" if kind == "discrete" else kind[:-1],
        description=entry.get("description", ""),
        unit=entry.get("unit", ""),
        start=_number(f"{where}: field 'start'", entry["start"]),
        min=_number(f"{where}: field 'min'", entry["min"]) if "min" in entry else None,
        max=_number(f"{where}: field 'max'", entry["max"]) if "max" in entry else None,
        min_exclusive=min_exclusive,
        depends=tuple(depends),
        nominal=_number(f"{where}: field 'nominal'", entry.get("nominal", 1.0)),
    )
    if min_exclusive and var.min is None:
        raise ValueError(f"{where}: 'min_exclusive' needs a 'min'")
    if not var.allows(var.start):
        raise ValueError(f"{where}: start = {var.start} is outside its bounds (min={var.min}, max={var.max})")
    if var.nominal <= 0:
        raise ValueError(f"{where}: field 'nominal' must be > 0")
    return var


def _model_name(path, name) -> str:
    """A ``model_name`` is any non-empty text without XML markup characters or control characters."""
    if not isinstance(name, str) or any(c in name for c in '<>&"') or any(ord(c) < 32 for c in name):
        raise ValueError(f"{path}: [model] field 'model_name' must be text without <, >, &, \" or control "
                         f"characters, got {name!r}")
    return name


def load_table(path: str | Path) -> ModelTable:
    """Read and validate a model's ``model.toml``.

    Raises
    ------
    ValueError
        naming the file and the field, when the table is malformed.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"variable table {path} does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from exc
    unknown = set(data) - {"model", "interface", *_KINDS}  # [interface]: plants.interface, not the FMU
    if unknown:
        raise ValueError(f"{path}: unknown section(s) {sorted(unknown)}; allowed: ['model', 'interface', {', '.join(map(repr, _KINDS))}]")
    model = data.get("model")
    if not isinstance(model, dict):
        raise ValueError(f"{path}: section [model] is required")
    return make_table(path, model, {kind: data.get(kind, []) for kind in _KINDS}, path.parent)


def make_table(where: str | Path, model: dict, groups: dict, folder: str | Path, *,
               constants: dict[str, int] | None = None, work_size: int = 0, includes=(),
               default_step: float = 0.01, default_stop: float = 10.0) -> ModelTable:
    """Validate a table given as data (the content of ``model.toml``) and build it.

    ``where`` names the table in error messages (its file, or what generated it); ``groups``
    maps ``states``/``inputs``/``outputs``/``discrete``/``parameters`` to lists of entries as
    in the TOML file; ``folder`` holds the C sources.
    """
    path = where
    folder = Path(folder)
    unknown = set(model) - _MODEL_KEYS
    if unknown:
        raise ValueError(f"{path}: [model] has unknown field(s) {sorted(unknown)}; allowed: {sorted(_MODEL_KEYS)}")
    identifier = model.get("identifier")
    if not isinstance(identifier, str) or not _IDENTIFIER.match(identifier):
        raise ValueError(f"{path}: [model] field 'identifier' must be a C identifier, got {identifier!r}")
    kind = model.get("kind", "continuous")
    if kind not in MODEL_KINDS:
        raise ValueError(f"{path}: [model] field 'kind' is {kind!r}; allowed: {', '.join(MODEL_KINDS)}")
    sources = model.get("sources")
    if not isinstance(sources, list) or not sources or not all(isinstance(s, str) and s.endswith(".c") for s in sources):
        raise ValueError(f"{path}: [model] field 'sources' must be a non-empty list of .c file names")
    for name in sources:
        if not (folder / name).is_file():
            raise ValueError(f"{path}: [model] source {name!r} not found in {folder}")
    flags = {}
    for key in ("directional_derivatives", "initial_parameters"):
        flags[key] = model.get(key, False)
        if not isinstance(flags[key], bool):
            raise ValueError(f"{path}: [model] field {key!r} must be true or false")
        if flags[key] and kind != "continuous":
            raise ValueError(f"{path}: [model] field {key!r} applies to continuous models only")
    for group, entries in groups.items():
        if entries and group not in _GROUPS[kind]:
            raise ValueError(f"{path}: a {kind} model has no [[{group}]]; allowed: "
                             f"{', '.join(f'[[{g}]]' for g in _GROUPS[kind])}")
        if not isinstance(entries, list):
            raise ValueError(f"{path}: [[{group}]] must be a list of tables")

    tables = {g: tuple(_variable(path, g, i, e) for i, e in enumerate(groups.get(g, []))) for g in _KINDS}
    if kind == "continuous" and not tables["states"]:
        raise ValueError(f"{path}: at least one [[states]] entry is required")
    if kind == "sampled" and not tables["outputs"]:
        raise ValueError(f"{path}: a sampled model needs at least one [[outputs]] entry")
    if flags["initial_parameters"]:
        tables["parameters"] += tuple(
            Variable(name=f"{s.name}0", kind="parameter", description=f"initial {s.description or s.name}, "
                     f"used when the start value of {s.name} is not set", unit=s.unit, start=s.start,
                     min=s.min, max=s.max, min_exclusive=s.min_exclusive)
            for s in tables["states"])
    names = [v.name for g in _KINDS for v in tables[g]]
    duplicates = sorted({n for n in names if names.count(n) > 1} | ({"time"} & set(names)))
    if duplicates:
        raise ValueError(f"{path}: variable names must be unique and not 'time', got duplicates {duplicates}")
    c_names = [v.c_name for g in _KINDS for v in tables[g]]
    if len(set(c_names)) != len(c_names):
        raise ValueError(f"{path}: variable names must stay distinct as C identifiers (K[1] and K_1 clash)")
    _check_arrays(path, tables["parameters"])
    _check_arrays(path, tables["discrete"])
    knowns = {v.name for v in tables["states"] + tables["inputs"]}
    for state in tables["states"]:
        bad = sorted(set(state.depends) - knowns)
        if bad:
            raise ValueError(f"{path}: [[states]] {state.name!r}: 'depends' names {bad}, allowed: states and inputs")
    params = {p.name: p for p in tables["parameters"]}

    def positive_parameter(field: str) -> str:
        name = model.get(field)
        p = params.get(name)
        if p is None or p.min is None or p.min < 0 or (p.min == 0 and not p.min_exclusive):
            raise ValueError(f"{path}: [model] field {field!r} must name a parameter with min = 0 and "
                             f"min_exclusive = true (or min > 0), got {name!r}")
        return name

    integration_step = positive_parameter("integration_step") if kind == "continuous" else ""
    sample_period = positive_parameter("sample_period") if kind == "sampled" else ""
    for other, applies in (("integration_step", "continuous"), ("sample_period", "sampled")):
        if kind != applies and other in model:
            raise ValueError(f"{path}: [model] field {other!r} applies to {applies} models only")
    constants = dict(constants or {})
    for name, value in constants.items():
        if not _IDENTIFIER.match(name) or isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{path}: constant {name!r} = {value!r} must be a C identifier and an integer")
    if isinstance(work_size, bool) or not isinstance(work_size, int) or work_size < 0:
        raise ValueError(f"{path}: work_size must be an integer >= 0, got {work_size!r}")
    includes = tuple(Path(f).resolve() for f in includes)
    for f in includes:
        if not f.is_file():
            raise ValueError(f"{path}: included file {f} not found")
        if f.name in sources or f.name in {"model_variables.h", "model_variables.c"}:
            raise ValueError(f"{path}: included file {f.name!r} has the name of a source of the model")
    return ModelTable(
        identifier=identifier,
        description=str(model.get("description", "")),
        author=str(model.get("author", "")),
        version=str(model.get("version", "1.0.0")),
        folder=folder.resolve(),
        sources=tuple(sources),
        integration_step=integration_step,
        directional_derivatives=flags["directional_derivatives"],
        states=tables["states"],
        inputs=tables["inputs"],
        parameters=tables["parameters"],
        kind=kind,
        outputs=tables["outputs"],
        discrete=tables["discrete"],
        sample_period=sample_period,
        initial_parameters=flags["initial_parameters"],
        constants=tuple(sorted(constants.items())),
        work_size=work_size,
        includes=includes,
        default_step=float(default_step),
        default_stop=float(default_stop),
        model_name=_model_name(path, model.get("model_name", "")),
    )


def _check_arrays(path, parameters: tuple[Variable, ...]) -> None:
    """The elements of an array (parameter or discrete state) are contiguous, start at [1...]
    and count up row-major."""
    seen: dict[str, list[tuple[int, ...]]] = {}
    last = None
    for p in parameters:
        if "[" not in p.name:
            last = None
            continue
        index = tuple(int(i) for i in p.name[len(p.base) + 1:-1].split(","))
        if p.base in seen and last != p.base:
            raise ValueError(f"{path}: the elements of parameter array {p.base!r} must be contiguous")
        seen.setdefault(p.base, []).append(index)
        last = p.base
    for base, indices in seen.items():
        if indices != sorted(indices) or len(set(indices)) != len(indices) or indices[0] != (1,) * len(indices[0]):
            raise ValueError(f"{path}: parameter array {base!r} must list its elements from "
                             f"[{','.join('1' * len(indices[0]))}] on in row-major order")
