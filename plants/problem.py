"""What one run is about, said once: :class:`Problem` (the plant interface, the operating point
and trim, the cost, the bounds keyed by variable) and the one function that builds it from a
resolved run, :func:`problem_from_run`.

Designs, the master's signals, the metrics, the verdicts, the reports and the export read this
record; none of them knows a plant's names, indices or units. A bound is keyed by the FMU name
of the variable it limits (:class:`Bound`): a state, an output or the control input, in
absolute values of the variable's own unit. The experiment file's shorthands are bounds too:
``force`` on the control input (hard, |u| ≤ force), ``track`` on the position role and
``angle`` on the angle role (soft, |s − op| ≤ limit about the operating point); their metric
columns keep the names ``viol_force_*``, ``viol_track_*``, ``viol_angle_*``, every other bound
gets ``viol_<variable>_*``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from plants.interface import PlantInterface, fmu_units

__all__ = ["Bound", "Problem", "SHORTHANDS", "problem_from_run", "bounds_from_constraints", "symmetric_bounds"]

#: The experiment file's shorthand bounds: key of ``[constraints]`` -> the role it limits.
SHORTHANDS = {"force": "input", "track": "position", "angle": "angle"}


@dataclass(frozen=True)
class Bound:
    """min ≤ variable ≤ max, in absolute values of the variable's unit (None: no limit that side).

    variable : FMU name of a state, an output or the control input
    soft : a soft bound may be exceeded at a price (the MPCs' slack); a hard one may not
    name : the stem of its metric columns ``viol_<name>_*`` ("force", "track", "angle" for the
        shorthands, else the variable's name)

    A sample s violates the bound beyond a relative tolerance ``tol`` when, with c = (min + max)/2
    and h = (max − min)/2, |s − c| > (1 + tol) · h (two-sided), s > max + tol · |max| or
    s < min − tol · |min| (one-sided); its excess is its distance to the violated limit.
    """

    variable: str
    min: float | None = None
    max: float | None = None
    soft: bool = True
    name: str = ""

    def __post_init__(self) -> None:
        lo = None if self.min is None else float(self.min)
        hi = None if self.max is None else float(self.max)
        if lo is None and hi is None:
            raise ValueError(f"Bound on {self.variable!r}: give min, max or both")
        for v in (lo, hi):
            if v is not None and not math.isfinite(v):
                raise ValueError(f"Bound on {self.variable!r}: limits must be finite, got {v!r}")
        if lo is not None and hi is not None and not lo < hi:
            raise ValueError(f"Bound on {self.variable!r}: min {lo!r} is not below max {hi!r}")
        object.__setattr__(self, "min", lo)
        object.__setattr__(self, "max", hi)
        object.__setattr__(self, "soft", bool(self.soft))
        object.__setattr__(self, "name", self.name or self.variable)

    @property
    def two_sided(self) -> bool:
        return self.min is not None and self.max is not None

    @property
    def center(self) -> float | None:
        """(min + max) / 2 of a two-sided bound, None otherwise."""
        return 0.5 * (self.min + self.max) if self.two_sided else None

    @property
    def half_width(self) -> float | None:
        """(max − min) / 2 of a two-sided bound, None otherwise."""
        return 0.5 * (self.max - self.min) if self.two_sided else None

    def width(self, op: float) -> float:
        """The size that expresses a violation as a fraction (the MPCs' slack σ): the half-width
        of a two-sided bound, else the distance of the limit from the operating value ``op`` (its
        own magnitude when that is 0, 1 when both are)."""
        if self.two_sided:
            return self.half_width
        limit = self.max if self.max is not None else self.min
        return abs(limit - op) or abs(limit) or 1.0

    def excess(self, s: np.ndarray, rtol: float) -> tuple[np.ndarray, np.ndarray]:
        """(violating, excess) of samples ``s`` (any shape): whether each sample violates the
        bound beyond ``rtol`` (class docstring) and its distance past the limit (0 if it does not)."""
        s = np.asarray(s, dtype=float)
        if self.two_sided:
            c, h = self.center, self.half_width
            dev = np.abs(s - c) if c != 0.0 else np.abs(s)
            over = dev > (1.0 + rtol) * h
            return over, np.where(over, dev - h, 0.0)
        if self.max is not None:
            over = s > self.max + rtol * abs(self.max)
            return over, np.where(over, s - self.max, 0.0)
        over = s < self.min - rtol * abs(self.min)
        return over, np.where(over, self.min - s, 0.0)

    def as_dict(self) -> dict[str, Any]:
        return {"variable": self.variable, "min": self.min, "max": self.max, "soft": self.soft, "name": self.name}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Bound":
        return cls(variable=data["variable"], min=data.get("min"), max=data.get("max"),
                   soft=data.get("soft", True), name=data.get("name", ""))


@dataclass(frozen=True)
class Problem:
    """One run's problem: the plant, the cost and the bounds (everything in FMU names).

    plant : the :class:`~plants.interface.PlantInterface` (states in design order, roles, input,
        measured outputs, units, operating point x_op/u_op and the trim residual, safe set)
    Q : (n, n) state weight over ``plant.states`` [1/unit²], R : (1, 1) input weight [1/unit²]
    bounds : the limits of the run, one :class:`Bound` per variable (a name at most once)
    rate : slew limit of the control input [input unit/s], None = none
    violation_tolerance : relative tolerance of every bound's violation metrics
    """

    plant: PlantInterface
    Q: tuple[tuple[float, ...], ...]
    R: tuple[tuple[float, ...], ...]
    bounds: tuple[Bound, ...] = ()
    rate: float | None = None
    violation_tolerance: float = 1e-6

    def __post_init__(self) -> None:
        object.__setattr__(self, "bounds", tuple(self.bounds))
        Q = tuple(tuple(float(v) for v in row) for row in np.atleast_2d(np.asarray(self.Q, dtype=float)))
        R = tuple(tuple(float(v) for v in row) for row in np.atleast_2d(np.asarray(self.R, dtype=float)))
        if len(Q) != self.plant.n_x or any(len(r) != self.plant.n_x for r in Q):
            raise ValueError(f"Problem.Q must be {self.plant.n_x}×{self.plant.n_x} over {list(self.plant.states)}")
        object.__setattr__(self, "Q", Q)
        object.__setattr__(self, "R", R)
        names = [b.name for b in self.bounds]
        if len(set(names)) != len(names):
            raise ValueError(f"Problem.bounds repeats a name: {names}")
        known = set(self.plant.states) | set(self.plant.measured) | set(self.plant.inputs) | set(self.plant.units)
        for b in self.bounds:
            if b.variable not in known:
                raise ValueError(f"Problem.bounds: {b.variable!r} is not a state, output or input of the plant")

    # ---- look-ups -------------------------------------------------------------------------
    def bound(self, name: str) -> Bound | None:
        """The bound whose metric stem is ``name`` ("force", "motor.i", ...), None if none."""
        return next((b for b in self.bounds if b.name == name), None)

    @property
    def input_bound(self) -> Bound | None:
        """The bound on the control input (the actuator's saturation), None if none."""
        u = self.plant.control_input
        return next((b for b in self.bounds if b.variable == u), None) if u is not None else None

    @property
    def u_max(self) -> float | None:
        """|u| ≤ u_max, the symmetric saturation of the control input [input unit]."""
        b = self.input_bound
        return None if b is None else b.max

    @property
    def signal_bounds(self) -> tuple[Bound, ...]:
        """The bounds on states and outputs (everything but the input), in file order."""
        u = self.plant.control_input
        return tuple(b for b in self.bounds if b.variable != u)

    def is_state(self, variable: str) -> bool:
        return variable in self.plant.states

    def unit(self, variable: str | None) -> str:
        """The declared unit of a variable ("" when the FMU declares none)."""
        return "" if variable is None else self.plant.unit(variable)

    @property
    def input_unit(self) -> str:
        return self.unit(self.plant.control_input)

    def op_value(self, variable: str, y_op: Mapping[str, float] | None = None) -> float:
        """The value of a state, the input or an output at the operating point (an output's from
        ``y_op``, e.g. the linearization's; 0 when unknown)."""
        if variable in self.plant.states:
            return self.plant.op(variable)
        if variable in self.plant.inputs:
            return self.plant.u_op[self.plant.inputs.index(variable)]
        return float((y_op or {}).get(variable, 0.0))

    def monitored_outputs(self) -> tuple[str, ...]:
        """Bounded outputs that are not states: the plant must record them for the metrics."""
        return tuple(b.variable for b in self.signal_bounds if b.variable not in self.plant.states)

    # ---- records --------------------------------------------------------------------------
    def as_dict(self) -> dict[str, Any]:
        return {"plant": self.plant.as_dict(), "Q": [list(r) for r in self.Q], "R": [list(r) for r in self.R],
                "bounds": [b.as_dict() for b in self.bounds], "rate": self.rate,
                "violation_tolerance": self.violation_tolerance}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Problem":
        return cls(plant=PlantInterface.from_dict(data["plant"]), Q=data["Q"], R=data["R"],
                   bounds=tuple(Bound.from_dict(b) for b in data.get("bounds", ())), rate=data.get("rate"),
                   violation_tolerance=data.get("violation_tolerance", 1e-6))


def symmetric_bounds(limits: Mapping[str, float | None], op: Mapping[str, float] | None = None, *,
                     soft: bool = True, names: Mapping[str, str] | None = None) -> tuple[Bound, ...]:
    """|v − op_v| ≤ b for each ``variable: b`` of ``limits`` (None: no bound), about the operating
    value ``op[v]`` (0 when not given); ``names`` gives a bound its metric stem."""
    op, names = op or {}, names or {}
    out = []
    for var, b in limits.items():
        if b is None:
            continue
        centre = float(op.get(var, 0.0))
        out.append(Bound(var, centre - float(b), centre + float(b), soft=soft, name=names.get(var, "")))
    return tuple(out)


def bounds_from_constraints(constraints: Mapping[str, Any], *, control_input: str | None,
                            position: str | None, angle: str | None,
                            op: Mapping[str, float]) -> tuple[Bound, ...]:
    """The bounds of a resolved run's ``constraints`` table: the shorthands ``force`` (hard,
    |input| ≤ force), ``track`` and ``angle`` (soft, |role − op| ≤ limit) first, then
    ``constraints["bounds"]`` ({variable: {"min", "max", "soft"}}) in file order. A shorthand of a
    role the plant lacks is no bound."""
    out = []
    role_var = {"input": control_input, "position": position, "angle": angle}
    for key, role in SHORTHANDS.items():
        limit = constraints.get(key)
        var = role_var[role]
        if limit is None or var is None:
            continue
        out += symmetric_bounds({var: limit}, {} if role == "input" else op, soft=role != "input", names={var: key})
    for var, spec in (constraints.get("bounds") or {}).items():
        out.append(Bound(var, spec.get("min"), spec.get("max"), soft=spec.get("soft", var != control_input)))
    return tuple(out)


#: Units of each FMU's variables in this process, by (path, size, mtime).
_UNITS: dict[tuple, dict[str, str]] = {}


def _units(fmu_path: str) -> dict[str, str]:
    st = os.stat(fmu_path)
    key = (str(fmu_path), st.st_size, st.st_mtime_ns)
    if key not in _UNITS:
        _UNITS[key] = fmu_units(fmu_path)
    return _UNITS[key]


def problem_from_run(run: Mapping[str, Any], fmu_path: str | os.PathLike) -> Problem:
    """The :class:`Problem` of a resolved run (``experiments.config.expand_runs``), the units
    read from the FMU's modelDescription: the one place a run's description becomes a problem."""
    p, c = run["plant"], run["constraints"]
    units = _units(str(fmu_path))
    x_op = {s: float(p["operating_point"][s]) for s in p["states"]}
    bounds = bounds_from_constraints(c, control_input=p["input"], position=p["position"], angle=p["angle"], op=x_op)
    names = (set(p["states"]) | set(p["measured"]) | set(p["disturbance_inputs"]) | {p["input"]}
             | {b.variable for b in bounds})
    plant = PlantInterface(
        states=tuple(p["states"]), inputs=() if p["input"] is None else (p["input"],),
        disturbance_inputs=tuple(p["disturbance_inputs"]), measured=tuple(p["measured"]),
        units={n: u for n, u in units.items() if n in names},
        x_op=tuple(x_op[s] for s in p["states"]), u_op=tuple(p["u_op"]),
        position=p["position"], angle=p["angle"], safe_set=p["safe_set"], trim_residual=p["trim_residual"],
    )
    return Problem(plant=plant, Q=run["cost"]["Q"], R=run["cost"]["R"], bounds=bounds, rate=c.get("rate"),
                   violation_tolerance=c.get("violation_tolerance", 1e-6))
