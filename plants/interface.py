"""The one description of a plant that every package reads: :class:`PlantInterface`.

A plant FMU is described once, by the names of its variables, not by positions:

* ``states`` — the FMU variables that make up the state, in *design order* (any n ≥ 1; they may
  be outputs, locals or continuous states of the FMU, read through their value references);
* ``inputs`` — the control input(s) (none for a plant without input), ``disturbance_inputs``;
* ``measured`` — what a partial-measurement controller (LQG, PID) reads: FMU outputs or states;
* ``units`` — the unit of every named variable, from the modelDescription;
* ``x_op``, ``u_op`` — the operating point (upright equilibrium) the designs linearize at,
  the controllers regulate to and the metrics measure from (``trim_residual``: max |ẋ| there);
* roles ``position`` and ``angle`` — which states are the cart position and the pole angle
  (None when the plant has no such state): metrics, track/angle bounds, setpoints, PID;
* ``safe_set`` — half-widths b of |state − op| < b; leaving it stops a run as failed.

For the cart-pole, :func:`cartpole_interface` reads ``plants/cartpole/model.toml`` (its
``[interface]`` table). For a foreign FMU the experiment's ``[plant]`` table gives the names
(``experiments.config``) and :func:`fmu_units` the units. The record travels with every run
(``Trajectory.meta["plant"]``, :meth:`PlantInterface.as_dict`), so reports never guess names.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

__all__ = ["PlantInterface", "cartpole_interface", "cartpole_layout", "fmu_units", "CARTPOLE_TABLE"]

CARTPOLE_TABLE = Path(__file__).resolve().parent / "cartpole" / "model.toml"


def cartpole_layout(states, position: str | None, angle: str | None, x_op) -> bool:
    """Whether a plant has the cart-pole's layout: four states (position, its rate, angle, its
    rate) with the position role at 0, the angle role at 2 and the operating point at zero
    (``x_op``: the operating values in ``states`` order) — the shape the cascade PID and the
    default cost weights assume. The one statement of that test."""
    states = tuple(states)
    return (len(states) == 4 and position == states[0] and angle == states[2]
            and all(float(v) == 0.0 for v in x_op))


def _frozen(mapping: Mapping) -> Mapping:
    return MappingProxyType(dict(mapping))


@dataclass(frozen=True)
class PlantInterface:
    """Names, units, operating point, roles and safe set of one plant (all in FMU names).

    states : state variables in design order, n ≥ 1
    inputs : control input(s), () when the plant has none
    disturbance_inputs : inputs that disturbance profiles may drive
    measured : variables a partial-measurement controller reads (FMU outputs or states)
    units : unit of each named variable ("" when the FMU declares none)
    x_op : operating state, in ``states`` order; u_op : operating input, in ``inputs`` order
    position, angle : the state names with these roles, or None
    safe_set : state name -> half-width b > 0 of the allowed band |state − op| < b
    trim_residual : max_i |ẋ_i| at (x_op, u_op) (0 for an exact equilibrium; None = not checked)
    """

    states: tuple[str, ...]
    inputs: tuple[str, ...] = ()
    disturbance_inputs: tuple[str, ...] = ()
    measured: tuple[str, ...] = ()
    units: Mapping[str, str] = field(default_factory=lambda: MappingProxyType({}))
    x_op: tuple[float, ...] = ()
    u_op: tuple[float, ...] = ()
    position: str | None = None
    angle: str | None = None
    safe_set: Mapping[str, float] = field(default_factory=lambda: MappingProxyType({}))
    trim_residual: float | None = None

    def __post_init__(self) -> None:
        for name in ("states", "inputs", "disturbance_inputs", "measured"):
            value = getattr(self, name)
            if isinstance(value, str) or not all(isinstance(v, str) for v in value):
                raise ValueError(f"PlantInterface.{name} must be a sequence of names, got {value!r}")
            object.__setattr__(self, name, tuple(value))
        if not self.states:
            raise ValueError("PlantInterface.states must name at least one state")
        if len(set(self.states)) != len(self.states):
            raise ValueError(f"PlantInterface.states repeats a name: {list(self.states)}")
        x_op = tuple(float(v) for v in self.x_op) or (0.0,) * len(self.states)
        u_op = tuple(float(v) for v in self.u_op) or (0.0,) * len(self.inputs)
        if len(x_op) != len(self.states) or len(u_op) != len(self.inputs):
            raise ValueError(f"PlantInterface: x_op has {len(x_op)} values for {len(self.states)} states, "
                             f"u_op {len(u_op)} for {len(self.inputs)} inputs")
        if not all(math.isfinite(v) for v in x_op + u_op):
            raise ValueError("PlantInterface: the operating point must be finite")
        object.__setattr__(self, "x_op", x_op)
        object.__setattr__(self, "u_op", u_op)
        for role in ("position", "angle"):
            name = getattr(self, role)
            if name is not None and name not in self.states:
                raise ValueError(f"PlantInterface.{role} = {name!r} is not one of the states {list(self.states)}")
        for name, bound in self.safe_set.items():
            if name not in self.states or not (float(bound) > 0):
                raise ValueError(f"PlantInterface.safe_set: {name!r} = {bound!r}; allowed: a state and a bound > 0")
        object.__setattr__(self, "safe_set", _frozen({k: float(v) for k, v in self.safe_set.items()}))
        object.__setattr__(self, "units", _frozen({str(k): str(v) for k, v in self.units.items()}))

    # ---- sizes and look-ups ------------------------------------------------------------
    @property
    def n_x(self) -> int:
        return len(self.states)

    @property
    def n_u(self) -> int:
        return len(self.inputs)

    @property
    def control_input(self) -> str | None:
        """The first control input (the one the single-input designs move), None without input."""
        return self.inputs[0] if self.inputs else None

    def index(self, state: str) -> int:
        """Position of ``state`` in design order."""
        if state not in self.states:
            raise KeyError(f"{state!r} is not one of the states {list(self.states)}")
        return self.states.index(state)

    def op(self, state: str) -> float:
        """Operating value of ``state``."""
        return self.x_op[self.index(state)]

    def unit(self, name: str) -> str:
        """Unit of a named variable ("" when unknown)."""
        return self.units.get(name, "")

    def safe_bounds(self) -> dict[str, tuple[float, float]]:
        """The safe set as absolute intervals (op − b, op + b) per state."""
        return {n: (self.op(n) - b, self.op(n) + b) for n, b in self.safe_set.items()}

    def deviation_label(self, state: str) -> str:
        """How a state is shown measured from its operating value: ``x``, ``revolute.phi − π``,
        ``T − 300``; the unit in brackets when known (``revolute.phi − π [rad]``)."""
        value = self.op(state) if state in self.states else 0.0
        label = state
        if value != 0.0:
            ratio = value / math.pi
            if abs(ratio - round(ratio)) < 1e-12 and round(ratio) != 0:
                k = round(ratio)
                text = "π" if abs(k) == 1 else f"{abs(k)}π"
                label = f"{state} {'−' if k > 0 else '+'} {text}"
            else:
                label = f"{state} {'−' if value > 0 else '+'} {abs(value):g}"
        unit = self.unit(state)
        return f"{label} [{unit}]" if unit else label

    @property
    def has_cartpole_layout(self) -> bool:
        """Four states (position, its rate, angle, its rate) with the roles at 0 and 2 and the
        operating point at zero: the shape the cascade PID and the CasADi twin assume."""
        return cartpole_layout(self.states, self.position, self.angle, self.x_op)

    # ---- records -------------------------------------------------------------------------
    def as_dict(self) -> dict[str, Any]:
        """Plain JSON data (``Trajectory.meta["plant"]``, experiment.json); :meth:`from_dict` inverts it."""
        return {
            "states": list(self.states), "inputs": list(self.inputs),
            "disturbance_inputs": list(self.disturbance_inputs), "measured": list(self.measured),
            "units": dict(self.units), "x_op": list(self.x_op), "u_op": list(self.u_op),
            "position": self.position, "angle": self.angle, "safe_set": dict(self.safe_set),
            "trim_residual": self.trim_residual,
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "PlantInterface":
        return cls(
            states=tuple(data["states"]), inputs=tuple(data.get("inputs", ())),
            disturbance_inputs=tuple(data.get("disturbance_inputs", ())),
            measured=tuple(data.get("measured", ())), units=dict(data.get("units", {})),
            x_op=tuple(data.get("x_op", ())), u_op=tuple(data.get("u_op", ())),
            position=data.get("position"), angle=data.get("angle"),
            safe_set=dict(data.get("safe_set", {})), trim_residual=data.get("trim_residual"),
        )


def fmu_units(fmu_path: str | Path) -> dict[str, str]:
    """Unit of every real variable of an FMU (FMI 2 ``unit`` or the declared type's unit; FMI 3
    the same on Float64), "" where none is declared; an FMI 3 array's unit also under each of
    its element names (``x[1]``, ...)."""
    from fmpy import read_model_description

    from plants.elements import element_names

    md = read_model_description(str(fmu_path), validate=False)
    out = {}
    for v in md.modelVariables:
        unit = getattr(v, "unit", None) or getattr(getattr(v, "declaredType", None), "unit", None) or ""
        out[v.name] = str(unit)
        if v.dimensions:
            out.update(dict.fromkeys(element_names(v), str(unit)))
    return out


def cartpole_interface(table: str | Path = CARTPOLE_TABLE) -> PlantInterface:
    """The cart-pole's interface from its variable table (``[interface]`` of ``model.toml``):
    the states, inputs and units of the table, the roles, measured outputs and safe set."""
    data = tomllib.loads(Path(table).read_text(encoding="utf-8"))
    iface = data.get("interface", {})
    states = tuple(s["name"] for s in data["states"])
    inputs = tuple(i["name"] for i in data.get("inputs", []))
    control = tuple(iface.get("control_inputs", inputs[:1]))
    units = {v["name"]: v.get("unit", "") for kind in ("states", "inputs", "parameters") for v in data.get(kind, [])}
    return PlantInterface(
        states=states, inputs=control, disturbance_inputs=tuple(n for n in inputs if n not in control),
        measured=tuple(iface.get("measured", states)), units=units,
        position=iface.get("position"), angle=iface.get("angle"),
        safe_set=dict(iface.get("safe_set", {})), trim_residual=0.0,
    )
