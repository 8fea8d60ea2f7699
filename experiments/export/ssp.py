"""The closed loop as an SSP 1.0 archive: plant FMU + controller FMU, connected name to name.

``write_ssp`` writes ``SystemStructure.ssd`` (both components, every connection with its
``startElement``/``endElement``, the parameter bindings of the scenario: plant parameters, the
initial state as the plant's initial-state parameters ``<state>0``, and the controller's inputs
starting at the initial state, so that the controller latches the same first sample whatever
the engine passes it before its first step; default experiment) and the two FMUs under
``resources/``. Tested with fmpy's SSP runner and OSP libcosim.

Engines read the parameter bindings differently: libcosim applies the SSD's bindings (to
parameters and inputs) itself; fmpy's ``simulate_ssp`` applies only a parameter set passed to
it, which :func:`parameter_set` builds from the SSD.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence
from xml.sax.saxutils import quoteattr

NAMESPACES = ('xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon" '
              'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription" '
              'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
              'xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"')
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


@dataclass(frozen=True)
class SspComponent:
    """One FMU of the system: its instance name, file, connectors and parameter values."""

    name: str
    fmu: Path
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    parameters: Mapping[str, float]


def _real(value: float) -> str:
    return repr(float(value))


def _component(c: SspComponent) -> list[str]:
    out = [f'      <ssd:Component name={quoteattr(c.name)} type="application/x-fmu-sharedlibrary" '
           f'source="resources/{c.fmu.name}">', "        <ssd:Connectors>"]
    out += [f'          <ssd:Connector name={quoteattr(n)} kind="input"><ssc:Real/></ssd:Connector>' for n in c.inputs]
    out += [f'          <ssd:Connector name={quoteattr(n)} kind="output"><ssc:Real/></ssd:Connector>' for n in c.outputs]
    out += ["        </ssd:Connectors>"]
    if c.parameters:
        out += ["        <ssd:ParameterBindings>", "          <ssd:ParameterBinding>", "            <ssd:ParameterValues>",
                f'              <ssv:ParameterSet version="1.0" name={quoteattr(c.name + " values")}>',
                "                <ssv:Parameters>"]
        out += [f'                  <ssv:Parameter name={quoteattr(k)}><ssv:Real value="{_real(v)}"/></ssv:Parameter>'
                for k, v in c.parameters.items()]
        out += ["                </ssv:Parameters>", "              </ssv:ParameterSet>", "            </ssd:ParameterValues>",
                "          </ssd:ParameterBinding>", "        </ssd:ParameterBindings>"]
    out += ["      </ssd:Component>"]
    return out


def system_structure(name: str, components: Sequence[SspComponent],
                     connections: Sequence[tuple[str, str, str, str]], start: float, stop: float,
                     step: float) -> str:
    """The text of ``SystemStructure.ssd``; ``connections`` are (startElement, startConnector,
    endElement, endConnector)."""
    out = ['<?xml version="1.0" encoding="UTF-8"?>',
           f'<ssd:SystemStructureDescription {NAMESPACES} version="1.0" name={quoteattr(name)} '
           'generationTool="cartpole-cosim experiments export">',
           f"  <ssd:System name={quoteattr(name)}>", "    <ssd:Elements>"]
    for c in components:
        out += _component(c)
    out += ["    </ssd:Elements>", "    <ssd:Connections>"]
    out += [f'      <ssd:Connection startElement={quoteattr(a)} startConnector={quoteattr(b)} '
            f'endElement={quoteattr(c)} endConnector={quoteattr(d)}/>' for a, b, c, d in connections]
    out += ["    </ssd:Connections>", "  </ssd:System>",
            f'  <ssd:DefaultExperiment startTime="{_real(start)}" stopTime="{_real(stop)}">',
            "    <ssd:Annotations>",
            '      <ssc:Annotation type="com.opensimulationplatform">',
            f'        <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="{_real(step)}"/></osp:Algorithm>',
            "      </ssc:Annotation>", "    </ssd:Annotations>", "  </ssd:DefaultExperiment>",
            "</ssd:SystemStructureDescription>", ""]
    return "\n".join(out)


def write_ssp(target: Path, name: str, components: Sequence[SspComponent],
              connections: Sequence[tuple[str, str, str, str]], start: float, stop: float, step: float) -> Path:
    """Write the ``.ssp`` archive (SSD + the components' FMUs in ``resources/``)."""
    target = Path(target)
    tmp = target.with_name(f".{target.name}.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        members = [("SystemStructure.ssd", system_structure(name, components, connections, start, stop, step)
                    .encode("utf-8"))]
        members += [(f"resources/{c.fmu.name}", c.fmu.read_bytes()) for c in components]
        for member, data in members:
            info = zipfile.ZipInfo(member, date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, data)
    tmp.replace(target)
    return target


@dataclass(frozen=True)
class _Parameter:
    name: str
    value: float


@dataclass(frozen=True)
class _ParameterSet:
    name: str
    parameters: tuple[_Parameter, ...]


def parameter_set(ssp: str | Path):
    """The SSD's own parameter bindings as one parameter set with ``component.variable`` names,
    the form ``fmpy.ssp.simulation.simulate_ssp(..., parameter_set=...)`` applies."""
    from fmpy.ssp.ssd import find_components, read_ssd

    ssd = read_ssd(str(ssp))
    values = []
    for component in find_components(ssd.system):
        for binding in component.parameterBindings:
            for pset in binding.parameterValues:
                values += [_Parameter(f"{component.name}.{p.name}", float(p.value)) for p in pset.parameters]
    return _ParameterSet(name=ssd.name, parameters=tuple(values))
