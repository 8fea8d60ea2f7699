"""Generate everything that names a variable from one :class:`~plants.variables.ModelTable`.

- :func:`model_description` -- ``modelDescription.xml`` for FMI 2.0 (ME + CS) or FMI 3.0
- :func:`c_header` / :func:`c_source` -- ``model_variables.h`` (sizes, value-reference enum,
  index constants ``X_<state>``, ``U_<input>``, ``P_<parameter>``) and ``model_variables.c``
  (names, bounds and start values read by the glue)
- :func:`build_description` -- ``sources/buildDescription.xml`` of FMI 3.0
"""

from __future__ import annotations

import math

import re
from xml.sax.saxutils import quoteattr

from plants.variables import ModelTable, Variable

GENERATION_TOOL = "cartpole-cosim plants.build"
#: The kind file linked next to the version-neutral core, per model kind.
KIND_SOURCES = {"continuous": "fmu_continuous.c", "sampled": "fmu_sampled.c"}
GLUE_SOURCES = {2: ("fmu_core.c", "fmi2_glue.c"), 3: ("fmu_core.c", "fmi3_glue.c")}
GENERATED_SOURCES = ("model_variables.c",)

# SI base-unit exponents (kg, m, s, A, K, mol, cd, rad) of the unit symbols a table may use.
_BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_SYMBOLS: dict[str, dict[str, int]] = {
    "kg": {"kg": 1}, "m": {"m": 1}, "s": {"s": 1}, "A": {"A": 1}, "K": {"K": 1},
    "mol": {"mol": 1}, "cd": {"cd": 1}, "rad": {"rad": 1},
    "N": {"kg": 1, "m": 1, "s": -2}, "J": {"kg": 1, "m": 2, "s": -2}, "W": {"kg": 1, "m": 2, "s": -3},
    "Hz": {"s": -1}, "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
}
_FACTOR = re.compile(r"^([A-Za-z]+)(-?\d+)?$")


def base_units(unit: str) -> dict[str, int]:
    """SI base-unit exponents of a Modelica unit string such as ``"N.m.s/rad"`` or ``"m/s2"``.

    Raises
    ------
    ValueError
        for a symbol outside {kg, m, s, A, K, mol, cd, rad, N, J, W, Hz}.
    """
    exponents = dict.fromkeys(_BASE, 0)
    numerator, _, denominator = unit.partition("/")
    for sign, part in ((1, numerator), (-1, denominator)):
        if not part or part == "1":
            continue
        for factor in part.split("."):
            match = _FACTOR.match(factor)
            if not match or match.group(1) not in _SYMBOLS:
                raise ValueError(f"unit {unit!r}: cannot read {factor!r}; allowed symbols: {sorted(_SYMBOLS)}")
            power = int(match.group(2) or 1)
            for base, exp in _SYMBOLS[match.group(1)].items():
                exponents[base] += sign * power * exp
    return {k: v for k, v in exponents.items() if v != 0}


def _fmt(value: float) -> str:
    """Shortest round-trip text of a float, valid in XML and C."""
    text = repr(float(value))
    return text if ("e" in text or "." in text or "inf" in text) else text + ".0"


def _units_xml(table: ModelTable) -> str:
    units = sorted({v.unit for v in table.variables if v.unit} | {"s"})
    lines = ["  <UnitDefinitions>"]
    for unit in units:
        attrs = " ".join(f'{k}="{v}"' for k, v in base_units(unit).items())
        lines.append(f"    <Unit name={quoteattr(unit)}><BaseUnit {attrs}/></Unit>")
    lines.append("  </UnitDefinitions>")
    return "\n".join(lines)


def _bounds(var: Variable) -> str:
    text = ""
    if var.min is not None:
        # FMI bounds are inclusive: a strict lower bound is the next double above it (M > 0
        # reads min="5e-324"), so an importer that checks min rejects exactly what the FMU does
        low = math.nextafter(var.min, math.inf) if var.min_exclusive else var.min
        text += f' min="{_fmt(low)}"'
    if var.max is not None:
        text += f' max="{_fmt(var.max)}"'
    return text


def _unit(var: Variable) -> str:
    return f" unit={quoteattr(var.unit)}" if var.unit else ""


def _log_categories() -> str:
    return ("  <LogCategories>\n"
            '    <Category name="logStatusError" description="Errors: rejected values, failed steps"/>\n'
            '    <Category name="logAll" description="Everything else"/>\n'
            "  </LogCategories>")


def glue_sources(table: ModelTable, fmi_version: int) -> tuple[str, ...]:
    """The glue's C files that an FMU of ``table`` is compiled from (core, kind file, FMI version)."""
    core, version = GLUE_SOURCES[fmi_version]
    return (core, KIND_SOURCES[table.kind], version)


def c_files(table: ModelTable, fmi_version: int) -> tuple[str, ...]:
    """Every C file of the FMU's ``sources/``, in compilation order."""
    return glue_sources(table, fmi_version) + GENERATED_SOURCES + table.sources


def _sampled_variable_fmi2(var: Variable, vr: int, index: int) -> str:
    if var.kind == "input":
        head = 'causality="input" variability="continuous"'
        real = f'<Real start="{_fmt(var.start)}"{_unit(var)}{_bounds(var)}/>'
    elif var.kind == "output":
        head = 'causality="output" variability="discrete" initial="calculated"'
        real = f"<Real{_unit(var)}{_bounds(var)}/>"
    elif var.kind == "discrete":
        head = 'causality="local" variability="discrete" initial="calculated"'
        real = f"<Real{_unit(var)}{_bounds(var)}/>"
    else:
        head = 'causality="parameter" variability="fixed" initial="exact"'
        real = f'<Real start="{_fmt(var.start)}"{_unit(var)}{_bounds(var)}/>'
    return (f'    <!-- {index} --><ScalarVariable name={quoteattr(var.name)} valueReference="{vr}" {head} '
            f'description={quoteattr(var.description)}>{real}</ScalarVariable>')


def _sampled_fmi2_description(table: ModelTable) -> str:
    vr = table.value_references()
    index = {name: i + 1 for i, name in enumerate(vr)}
    sources = "".join(f'\n      <File name="{f}"/>' for f in c_files(table, 2))
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{table.fmi_model_name}" guid="{table.guid()}"',
        f"  description={quoteattr(table.description)} author={quoteattr(table.author)} version={quoteattr(table.version)}",
        f'  generationTool="{GENERATION_TOOL}" variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <CoSimulation modelIdentifier="{table.identifier}" needsExecutionTool="false" '
        'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
        'providesDirectionalDerivative="false">',
        f"    <SourceFiles>{sources}\n    </SourceFiles>",
        "  </CoSimulation>",
        _units_xml(table),
        _log_categories(),
        f'  <DefaultExperiment startTime="0.0" stopTime="{_fmt(table.default_stop)}" stepSize="{_fmt(table.default_step)}"/>',
        "  <ModelVariables>",
        f'    <!-- {index["time"]} --><ScalarVariable name="time" valueReference="0" causality="independent" '
        f'variability="continuous" description="simulation time"><Real unit="s"/></ScalarVariable>',
    ]
    out += [_sampled_variable_fmi2(v, vr[v.name], index[v.name]) for v in table.variables]
    initial = " ".join(str(index[v.name]) for v in table.inputs + table.parameters)
    kinds = " ".join("dependent" for _ in table.inputs + table.parameters)
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    # held between samples: an output does not follow an input set after the last sample
    out += [f'      <Unknown index="{index[y.name]}" dependencies=""/>' for y in table.outputs]
    out += ["    </Outputs>", "    <InitialUnknowns>"]
    out += [f'      <Unknown index="{index[y.name]}" dependencies="{initial}" dependenciesKind="{kinds}"/>'
            for y in table.outputs]
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def _sampled_variable_fmi3(var: Variable, vr: int) -> str:
    if var.kind == "input":
        head = f'causality="input" variability="continuous" start="{_fmt(var.start)}"'
    elif var.kind == "output":
        head = 'causality="output" variability="discrete" initial="calculated"'
    elif var.kind == "discrete":
        head = 'causality="local" variability="discrete" initial="calculated"'
    else:
        head = f'causality="parameter" variability="fixed" initial="exact" start="{_fmt(var.start)}"'
    return (f'    <Float64 name={quoteattr(var.name)} valueReference="{vr}" {head} '
            f'description={quoteattr(var.description)}{_unit(var)}{_bounds(var)}/>')


def _sampled_fmi3_description(table: ModelTable) -> str:
    vr = table.value_references()
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName="{table.fmi_model_name}" instantiationToken="{table.guid()}"',
        f"  description={quoteattr(table.description)} author={quoteattr(table.author)} version={quoteattr(table.version)}",
        f'  generationTool="{GENERATION_TOOL}" variableNamingConvention="structured">',
        f'  <CoSimulation modelIdentifier="{table.identifier}" needsExecutionTool="false" '
        'canHandleVariableCommunicationStepSize="true" canGetAndSetFMUState="true" canSerializeFMUState="true" '
        'providesDirectionalDerivatives="false" providesAdjointDerivatives="false"/>',
        _units_xml(table),
        _log_categories(),
        f'  <DefaultExperiment startTime="0.0" stopTime="{_fmt(table.default_stop)}" stepSize="{_fmt(table.default_step)}"/>',
        "  <ModelVariables>",
        '    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" '
        'description="simulation time" unit="s"/>',
    ]
    out += [_sampled_variable_fmi3(v, vr[v.name]) for v in table.variables]
    initial = " ".join(str(vr[v.name]) for v in table.inputs + table.parameters)
    kinds = " ".join("dependent" for _ in table.inputs + table.parameters)
    out += ["  </ModelVariables>", "  <ModelStructure>"]
    out += [f'    <Output valueReference="{vr[y.name]}" dependencies=""/>' for y in table.outputs]
    out += [f'    <InitialUnknown valueReference="{vr[y.name]}" dependencies="{initial}" dependenciesKind="{kinds}"/>'
            for y in table.outputs]
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def _initial_dependencies(table: ModelTable, state: Variable) -> list[str]:
    """Knowns of der(state) in Initialization Mode: its run-time dependencies plus every
    parameter of the equations (all but the integration step; a safe over-approximation)."""
    return list(state.depends) + [p.name for p in table.parameters if p.name != table.integration_step]


def _fmi2_description(table: ModelTable) -> str:
    vr = table.value_references()
    index = {name: i + 1 for i, name in enumerate(vr)}  # FMI 2 refers to variables by 1-based index
    sources = "".join(f'\n      <File name="{f}"/>' for f in c_files(table, 2))
    flags = (f'canGetAndSetFMUstate="true" canSerializeFMUstate="true" '
             f'providesDirectionalDerivative="{"true" if table.directional_derivatives else "false"}"')
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="2.0" modelName="{table.fmi_model_name}" guid="{table.guid()}"',
        f"  description={quoteattr(table.description)} author={quoteattr(table.author)} version={quoteattr(table.version)}",
        f'  generationTool="{GENERATION_TOOL}" variableNamingConvention="structured" numberOfEventIndicators="0">',
        f'  <ModelExchange modelIdentifier="{table.identifier}" {flags}>',
        f"    <SourceFiles>{sources}\n    </SourceFiles>",
        "  </ModelExchange>",
        f'  <CoSimulation modelIdentifier="{table.identifier}" canHandleVariableCommunicationStepSize="true" {flags}>',
        f"    <SourceFiles>{sources}\n    </SourceFiles>",
        "  </CoSimulation>",
        _units_xml(table),
        _log_categories(),
        '  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.01"/>',
        "  <ModelVariables>",
        f'    <!-- {index["time"]} --><ScalarVariable name="time" valueReference="0" causality="independent" '
        f'variability="continuous" description="simulation time"><Real unit="s"/></ScalarVariable>',
    ]
    for s in table.states:
        out.append(f'    <!-- {index[s.name]} --><ScalarVariable name="{s.name}" valueReference="{vr[s.name]}" '
                   f'causality="output" variability="continuous" initial="exact" description={quoteattr(s.description)}>'
                   f'<Real start="{_fmt(s.start)}"{_unit(s)}{_bounds(s)} nominal="{_fmt(s.nominal)}"/></ScalarVariable>')
    for s in table.states:
        der = f"der({s.name})"
        out.append(f'    <!-- {index[der]} --><ScalarVariable name="{der}" valueReference="{vr[der]}" causality="local" '
                   f'variability="continuous" initial="calculated" description="time derivative of {s.name}">'
                   f'<Real derivative="{index[s.name]}"/></ScalarVariable>')
    for u in table.inputs:
        out.append(f'    <!-- {index[u.name]} --><ScalarVariable name="{u.name}" valueReference="{vr[u.name]}" '
                   f'causality="input" variability="continuous" description={quoteattr(u.description)}>'
                   f'<Real start="{_fmt(u.start)}"{_unit(u)}{_bounds(u)}/></ScalarVariable>')
    for p in table.parameters:
        out.append(f'    <!-- {index[p.name]} --><ScalarVariable name="{p.name}" valueReference="{vr[p.name]}" '
                   f'causality="parameter" variability="fixed" initial="exact" description={quoteattr(p.description)}>'
                   f'<Real start="{_fmt(p.start)}"{_unit(p)}{_bounds(p)}/></ScalarVariable>')
    out += ["  </ModelVariables>", "  <ModelStructure>", "    <Outputs>"]
    for s in table.states:
        out.append(f'      <Unknown index="{index[s.name]}" dependencies="{index[s.name]}" dependenciesKind="constant"/>')
    out += ["    </Outputs>", "    <Derivatives>"]
    for s in table.states:
        deps = " ".join(str(index[d]) for d in s.depends)
        kinds = " ".join("dependent" for _ in s.depends)
        out.append(f'      <Unknown index="{index[f"der({s.name})"]}" dependencies="{deps}" dependenciesKind="{kinds}"/>')
    out += ["    </Derivatives>", "    <InitialUnknowns>"]
    for s in table.states:
        deps = [index[d] for d in _initial_dependencies(table, s)]
        out.append(f'      <Unknown index="{index[f"der({s.name})"]}" dependencies="{" ".join(map(str, deps))}" '
                   f'dependenciesKind="{" ".join("dependent" for _ in deps)}"/>')
    out += ["    </InitialUnknowns>", "  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def _fmi3_description(table: ModelTable) -> str:
    vr = table.value_references()
    directional = "true" if table.directional_derivatives else "false"
    flags = (f'canGetAndSetFMUState="true" canSerializeFMUState="true" '
             f'providesDirectionalDerivatives="{directional}" providesAdjointDerivatives="{directional}"')
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<fmiModelDescription fmiVersion="3.0" modelName="{table.fmi_model_name}" instantiationToken="{table.guid()}"',
        f"  description={quoteattr(table.description)} author={quoteattr(table.author)} version={quoteattr(table.version)}",
        f'  generationTool="{GENERATION_TOOL}" variableNamingConvention="structured">',
        f'  <ModelExchange modelIdentifier="{table.identifier}" {flags}/>',
        f'  <CoSimulation modelIdentifier="{table.identifier}" canHandleVariableCommunicationStepSize="true" {flags}/>',
        _units_xml(table),
        _log_categories(),
        '  <DefaultExperiment startTime="0.0" stopTime="10.0" stepSize="0.01"/>',
        "  <ModelVariables>",
        '    <Float64 name="time" valueReference="0" causality="independent" variability="continuous" '
        'description="simulation time" unit="s"/>',
    ]
    for s in table.states:
        out.append(f'    <Float64 name="{s.name}" valueReference="{vr[s.name]}" causality="output" variability="continuous" '
                   f'initial="exact" description={quoteattr(s.description)} start="{_fmt(s.start)}"{_unit(s)}{_bounds(s)} '
                   f'nominal="{_fmt(s.nominal)}"/>')
    for s in table.states:
        der = f"der({s.name})"
        out.append(f'    <Float64 name="{der}" valueReference="{vr[der]}" causality="local" variability="continuous" '
                   f'initial="calculated" description="time derivative of {s.name}" derivative="{vr[s.name]}"/>')
    for u in table.inputs:
        out.append(f'    <Float64 name="{u.name}" valueReference="{vr[u.name]}" causality="input" variability="continuous" '
                   f'description={quoteattr(u.description)} start="{_fmt(u.start)}"{_unit(u)}{_bounds(u)}/>')
    for p in table.parameters:
        out.append(f'    <Float64 name="{p.name}" valueReference="{vr[p.name]}" causality="parameter" variability="fixed" '
                   f'initial="exact" description={quoteattr(p.description)} start="{_fmt(p.start)}"{_unit(p)}{_bounds(p)}/>')
    out += ["  </ModelVariables>", "  <ModelStructure>"]
    for s in table.states:
        out.append(f'    <Output valueReference="{vr[s.name]}" dependencies="{vr[s.name]}" dependenciesKind="constant"/>')
    for s in table.states:
        deps = " ".join(str(vr[d]) for d in s.depends)
        kinds = " ".join("dependent" for _ in s.depends)
        out.append(f'    <ContinuousStateDerivative valueReference="{vr[f"der({s.name})"]}" dependencies="{deps}" '
                   f'dependenciesKind="{kinds}"/>')
    for s in table.states:
        deps = [vr[d] for d in _initial_dependencies(table, s)]
        out.append(f'    <InitialUnknown valueReference="{vr[f"der({s.name})"]}" dependencies="{" ".join(map(str, deps))}" '
                   f'dependenciesKind="{" ".join("dependent" for _ in deps)}"/>')
    out += ["  </ModelStructure>", "</fmiModelDescription>", ""]
    return "\n".join(out)


def model_description(table: ModelTable, fmi_version: int) -> str:
    """The text of ``modelDescription.xml`` for ``fmi_version`` 2 or 3."""
    sampled = table.kind == "sampled"
    if fmi_version == 2:
        return _sampled_fmi2_description(table) if sampled else _fmi2_description(table)
    if fmi_version == 3:
        return _sampled_fmi3_description(table) if sampled else _fmi3_description(table)
    raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version!r}")


def build_description(table: ModelTable) -> str:
    """``sources/buildDescription.xml`` (FMI 3.0) listing the C files of the FMI 3 FMU."""
    files = "".join(f'\n      <SourceFile name="{f}"/>' for f in c_files(table, 3))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n<fmiBuildDescription fmiVersion="3.0">\n'
            f'  <BuildConfiguration modelIdentifier="{table.identifier}">\n'
            f'    <SourceFileSet language="C99">{files}\n    </SourceFileSet>\n'
            "  </BuildConfiguration>\n</fmiBuildDescription>\n")


def c_enum_names(table: ModelTable) -> dict[str, str]:
    """FMI variable name -> C enumerator name (``der(x)`` -> ``vr_der_x``, ``K[2]`` -> ``vr_K_2``)."""
    c = {v.name: v.c_name for v in table.variables}
    return {name: "vr_" + c.get(name, re.sub(r"[\[\],.]", "_", name.replace("der(", "der_").rstrip(")")).rstrip("_"))
            for name in table.value_references()}


def _index_enum(prefix: str, what: str, group) -> list[str]:
    """``enum { <prefix>_<name> = i }`` for a group; an array parameter also gets ``<prefix>_<base>``
    (its first element) and ``N_<prefix>_<base>`` (its size)."""
    if not group:
        return []
    lines = [f"/* positions in the {what} */", "enum {"]
    lines += [f"    {prefix}_{v.c_name} = {i}," for i, v in enumerate(group)]
    lines += ["};"]
    arrays: dict[str, list[int]] = {}
    for i, v in enumerate(group):
        if "[" in v.name:
            arrays.setdefault(v.base.replace(".", "_"), []).append(i)
    for base, at in arrays.items():
        lines.append(f"#define {prefix}_{base} {at[0]}")
        lines.append(f"#define N_{prefix}_{base} {len(at)}")
    return lines + [""]


def c_header(table: ModelTable) -> str:
    """``model_variables.h``: sizes, value references and index constants for glue and model."""
    vr = table.value_references()
    enum = c_enum_names(table)
    n_x, n_u, n_p = len(table.states), len(table.inputs), len(table.parameters)
    n_y, n_z = len(table.outputs), len(table.discrete)
    kind = {"continuous": "MODEL_KIND_CONTINUOUS", "sampled": "MODEL_KIND_SAMPLED"}[table.kind]
    lines = [
        f"/* Generated by {GENERATION_TOOL} from {table.identifier}'s variable table; do not edit. */",
        "#ifndef MODEL_VARIABLES_H",
        "#define MODEL_VARIABLES_H",
        "",
        f'#define MODEL_IDENTIFIER_STRING "{table.identifier}"',
        f'#define MODEL_INSTANTIATION_TOKEN "{table.guid()}"',
        f"#define MODEL_KIND {kind}",
        f"#define N_STATES {n_x}",
        f"#define N_INPUTS {n_u}",
        f"#define N_OUTPUTS {n_y}",
        f"#define N_DISCRETE {n_z}",
        f"#define N_PARAMETERS {n_p}",
        f"#define N_STATES_ALLOC {max(n_x, 1)}",
        f"#define N_INPUTS_ALLOC {max(n_u, 1)}",
        f"#define N_OUTPUTS_ALLOC {max(n_y, 1)}",
        f"#define N_DISCRETE_ALLOC {max(n_z, 1)}",
        f"#define N_PARAMETERS_ALLOC {max(n_p, 1)}",
        f"#define MODEL_WORK_ALLOC {max(table.work_size, 1)}",
        f"#define N_VALUE_REFERENCES {len(vr)}",
        f"#define MODEL_HAS_JACOBIAN {1 if table.directional_derivatives else 0}",
        "",
    ]
    if table.constants:
        lines += ["/* sizes the model's C is written for */"]
        lines += [f"#define {name} {value}" for name, value in table.constants]
        lines += [""]
    lines += ["/* value references, as in modelDescription.xml */", "typedef enum {"]
    lines += [f"    {enum[name]} = {ref}," for name, ref in vr.items()]
    lines += ["} ValueReference;", ""]
    lines += _index_enum("X", "state vector x (and its derivative dx)", table.states)
    lines += _index_enum("U", "input vector u", table.inputs)
    lines += _index_enum("Y", "output vector y", table.outputs)
    lines += _index_enum("Z", "discrete state vector z", table.discrete)
    lines += _index_enum("P", "parameter vector p", table.parameters)
    if table.kind == "continuous":
        lines += [f"#define P_INTEGRATION_STEP P_{table.integration_step}", ""]
    else:
        lines += [f"#define P_SAMPLE_PERIOD P_{table.sample_period}", ""]
    lines += ["#endif /* MODEL_VARIABLES_H */", ""]
    return "\n".join(lines)


def _c_double(value: float | None, default: str) -> str:
    return default if value is None else _fmt(value)


def c_source(table: ModelTable) -> str:
    """``model_variables.c``: the variable table, start values, nominals and, per state, the
    parameter holding its initial value (-1: none)."""
    vr = table.value_references()
    kinds = {"state": "VAR_STATE", "input": "VAR_INPUT", "output": "VAR_OUTPUT", "discrete": "VAR_DISCRETE",
             "parameter": "VAR_PARAMETER"}

    def row(name: str, kind: str, index: int, v: Variable | None) -> str:
        lo = "-HUGE_VAL" if v is None else _c_double(v.min, "-HUGE_VAL")
        hi = "HUGE_VAL" if v is None else _c_double(v.max, "HUGE_VAL")
        excl = 0 if v is None else int(v.min_exclusive)
        return f'    {{"{name}", {kind}, {index}, {lo}, {excl}, {hi}}},'

    rows = [row("time", "VAR_TIME", 0, None)]
    rows += [row(s.name, "VAR_STATE", i, s) for i, s in enumerate(table.states)]
    rows += [row(f"der({s.name})", "VAR_DERIVATIVE", i, None) for i, s in enumerate(table.states)]
    for group in (table.inputs, table.outputs, table.discrete, table.parameters):
        rows += [row(v.name, kinds[v.kind], i, v) for i, v in enumerate(group)]
    assert len(rows) == len(vr)
    p_index = {p.name: i for i, p in enumerate(table.parameters)}
    initial = [p_index[table.initial_parameter(s).name] if table.initial_parameter(s) else -1 for s in table.states]

    def array(values: list[float]) -> str:
        return "{" + ", ".join(_fmt(v) for v in values) + "}" if values else "{0.0}"

    return "\n".join([
        f"/* Generated by {GENERATION_TOOL} from {table.identifier}'s variable table; do not edit. */",
        "#include <math.h>",
        "",
        '#include "fmu_model.h"',
        "",
        "const VariableInfo MODEL_VARIABLES[N_VALUE_REFERENCES] = {",
        *rows,
        "};",
        "",
        f"const double MODEL_START_STATES[N_STATES_ALLOC] = {array([s.start for s in table.states])};",
        f"const double MODEL_START_INPUTS[N_INPUTS_ALLOC] = {array([u.start for u in table.inputs])};",
        f"const double MODEL_START_OUTPUTS[N_OUTPUTS_ALLOC] = {array([y.start for y in table.outputs])};",
        f"const double MODEL_START_DISCRETE[N_DISCRETE_ALLOC] = {array([z.start for z in table.discrete])};",
        f"const double MODEL_START_PARAMETERS[N_PARAMETERS_ALLOC] = {array([p.start for p in table.parameters])};",
        f"const double MODEL_NOMINAL_STATES[N_STATES_ALLOC] = {array([s.nominal for s in table.states])};",
        "const int MODEL_STATE_INITIAL_PARAMETER[N_STATES_ALLOC] = {"
        + ", ".join(str(i) for i in (initial or [-1])) + "};",
        "",
    ])
