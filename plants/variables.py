"""The variable table of a plant FMU: one TOML file per plant, read into a frozen :class:`ModelTable`.

The table is the single source of truth for everything that names a variable: both
``modelDescription.xml`` files (FMI 2 and 3) and the C header ``model_variables.h`` with the
value-reference enum are generated from it (:mod:`plants.codegen`).

Layout of ``model.toml``::

    [model]
    identifier = "CartPole"              # FMI model identifier, also the binary's name
    description = "..."
    sources = ["model.c"]                # the plant's C files (equations only)
    integration_step = "h_int"           # parameter bounding the Co-Simulation RK4 sub-step [s]
    directional_derivatives = true       # model.c implements model_jacobian

    [[states]]      name, description, unit, start, depends = [states/inputs its derivative uses]
    [[inputs]]      name, description, unit, start
    [[parameters]]  name, description, unit, start, min, min_exclusive, max

Value references are assigned in this order: ``time`` = 0, the states, the state derivatives
``der(<state>)``, the inputs, the parameters. States are also the FMU's outputs.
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
_KINDS = ("states", "inputs", "parameters")
_ALLOWED_KEYS = {
    "states": {"name", "description", "unit", "start", "depends", "nominal", "min", "max", "min_exclusive"},
    "inputs": {"name", "description", "unit", "start", "min", "max", "min_exclusive"},
    "parameters": {"name", "description", "unit", "start", "min", "max", "min_exclusive"},
}
_MODEL_KEYS = {"identifier", "description", "author", "version", "sources", "integration_step",
               "directional_derivatives"}


@dataclass(frozen=True)
class Variable:
    """One real scalar of the FMU.

    Attributes
    ----------
    name : C identifier, also the FMI variable name
    kind : "state", "input" or "parameter"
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


@dataclass(frozen=True)
class ModelTable:
    """A plant's variable table plus where its C sources live.

    ``folder`` is the plant folder (it holds ``model.toml`` and the files in ``sources``).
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

    @property
    def variables(self) -> tuple[Variable, ...]:
        """States, inputs and parameters in value-reference order (derivatives not included)."""
        return self.states + self.inputs + self.parameters

    def value_references(self) -> dict[str, int]:
        """Name -> value reference for ``time``, states, ``der(state)``, inputs and parameters."""
        names = (["time"] + [s.name for s in self.states] + [f"der({s.name})" for s in self.states]
                 + [v.name for v in self.inputs] + [p.name for p in self.parameters])
        return {name: vr for vr, name in enumerate(names)}

    def guid(self) -> str:
        """A GUID derived from the table contents (same table -> same GUID), in braces."""
        content = {
            "identifier": self.identifier, "description": self.description, "version": self.version,
            "integration_step": self.integration_step, "directional_derivatives": self.directional_derivatives,
            "variables": [asdict(v) for v in self.variables],
        }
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
    if not isinstance(name, str) or not _IDENTIFIER.match(name):
        raise ValueError(f"{where}: field 'name' must be a C identifier, got {name!r}")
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
        kind=kind[:-1],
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


def load_table(path: str | Path) -> ModelTable:
    """Read and validate a plant's ``model.toml``.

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
    unknown = set(model) - _MODEL_KEYS
    if unknown:
        raise ValueError(f"{path}: [model] has unknown field(s) {sorted(unknown)}; allowed: {sorted(_MODEL_KEYS)}")
    identifier = model.get("identifier")
    if not isinstance(identifier, str) or not _IDENTIFIER.match(identifier):
        raise ValueError(f"{path}: [model] field 'identifier' must be a C identifier, got {identifier!r}")
    sources = model.get("sources")
    if not isinstance(sources, list) or not sources or not all(isinstance(s, str) and s.endswith(".c") for s in sources):
        raise ValueError(f"{path}: [model] field 'sources' must be a non-empty list of .c file names")
    for name in sources:
        if not (path.parent / name).is_file():
            raise ValueError(f"{path}: [model] source {name!r} not found in {path.parent}")
    directional = model.get("directional_derivatives", False)
    if not isinstance(directional, bool):
        raise ValueError(f"{path}: [model] field 'directional_derivatives' must be true or false")

    groups = {kind: tuple(_variable(path, kind, i, e) for i, e in enumerate(data.get(kind, []))) for kind in _KINDS}
    if not groups["states"]:
        raise ValueError(f"{path}: at least one [[states]] entry is required")
    names = [v.name for kind in _KINDS for v in groups[kind]]
    duplicates = sorted({n for n in names if names.count(n) > 1} | ({"time"} & set(names)))
    if duplicates:
        raise ValueError(f"{path}: variable names must be unique and not 'time', got duplicates {duplicates}")
    knowns = {v.name for v in groups["states"] + groups["inputs"]}
    for state in groups["states"]:
        bad = sorted(set(state.depends) - knowns)
        if bad:
            raise ValueError(f"{path}: [[states]] {state.name!r}: 'depends' names {bad}, allowed: states and inputs")
    integration_step = model.get("integration_step")
    params = {p.name: p for p in groups["parameters"]}
    if integration_step not in params or params[integration_step].min is None or params[integration_step].min < 0 \
            or (params[integration_step].min == 0 and not params[integration_step].min_exclusive):
        raise ValueError(f"{path}: [model] field 'integration_step' must name a parameter with min = 0 and "
                         f"min_exclusive = true (or min > 0), got {integration_step!r}")
    return ModelTable(
        identifier=identifier,
        description=str(model.get("description", "")),
        author=str(model.get("author", "")),
        version=str(model.get("version", "1.0.0")),
        folder=path.parent.resolve(),
        sources=tuple(sources),
        integration_step=integration_step,
        directional_derivatives=directional,
        states=groups["states"],
        inputs=groups["inputs"],
        parameters=groups["parameters"],
    )
