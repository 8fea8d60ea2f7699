"""Requirements of an experiment: the ``[requirements]`` table of its file.

A requirement bounds one metric column of ``metrics.csv`` for every run, or asks that every
run succeeds; the objective names the metric on which the controllers that meet every
requirement are ranked::

    [requirements]
    settling_time_theta = { max = 3.0 }
    viol_track_max = { max = 0.0 }          # "never leaves the track"
    u_peak = { max = 15.0 }
    success = true
    delay_margin_s = { min = 0.02 }         # a stability margin of the design's sampled loop
    objective = "effort_u2"                 # how passing controllers are ranked

A run meets ``metric = { min = a, max = b }`` when the metric is defined and a ≤ value ≤ b
(either bound may be left out). What an undefined value means depends on why it is undefined
(:func:`experiments.metrics.undefined_reason`): a settling time of a run that never settled
fails the requirement; a metric of a failed run, or of a limit that is not configured, cannot
be evaluated. The verdicts themselves are computed by :mod:`experiments.verdicts`.

:func:`parse_requirements` is called by the experiment loader with the file's table reader
(anything with ``data``, ``key(name)`` and ``fail(path, problem, allowed)``), so its messages
read like every other one: ``<file>: requirements.<key>: <problem>; allowed: <what>``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from experiments.checks import check_number
from experiments.margins import MARGIN_COLUMNS
from experiments.metrics import constraint_of, metric_columns

#: The keys of a metric requirement's table.
BOUND_KEYS = ("min", "max")
#: The ranking metric when the file names none.
DEFAULT_OBJECTIVE = "cost_J"


@dataclass(frozen=True)
class Bound:
    """``low ≤ metric ≤ high`` for every run (None = no bound on that side)."""

    metric: str
    low: float | None = None
    high: float | None = None

    def holds(self, value: float) -> bool:
        """Whether a defined (finite or infinite, not NaN) ``value`` lies within the bounds."""
        return (self.low is None or value >= self.low) and (self.high is None or value <= self.high)

    def excess(self, value: float) -> float:
        """How far ``value`` lies outside the bounds (0 inside), in the metric's unit."""
        over = value - self.high if self.high is not None else -math.inf
        under = self.low - value if self.low is not None else -math.inf
        return max(0.0, over, under)

    def to_dict(self) -> dict[str, float]:
        out = {}
        if self.low is not None:
            out["min"] = self.low
        if self.high is not None:
            out["max"] = self.high
        return out


@dataclass(frozen=True)
class Requirements:
    """What every run of a controller must achieve, and how passing controllers are ranked.

    bounds : metric bounds, in the order of the file
    success : every run must succeed (``success = true``, the default: a run whose pole fell or
        whose controller could not be built passes nothing; ``success = false`` waives it)
    objective : metric column ranked among the passing controllers (lower is better)
    """

    bounds: tuple[Bound, ...] = ()
    success: bool = True
    objective: str = DEFAULT_OBJECTIVE

    @property
    def names(self) -> tuple[str, ...]:
        """The requirement names as verdicts.json lists them: the metrics, then ``success``."""
        return tuple(b.metric for b in self.bounds) + (("success",) if self.success else ())

    def to_dict(self) -> dict[str, Any]:
        """``{metric: {"min"?, "max"?}, ..., "success": {"equals": true}}`` (the shape of verdicts.json)."""
        out: dict[str, Any] = {b.metric: b.to_dict() for b in self.bounds}
        if self.success:
            out["success"] = {"equals": True}
        return out


def parse_requirements(table: Any, constraints: Mapping[str, float | None]) -> Requirements:
    """Validate the ``[requirements]`` table read by ``table`` (empty when absent).

    ``constraints`` maps every bound's metric stem (force, track, angle and each
    ``[constraints.bounds]`` variable) to its limit: a requirement on ``viol_<c>_*`` needs the
    bound ``c`` configured, or it could never be evaluated.
    """
    data = table.data
    columns = metric_columns(tuple(constraints))
    allowed = ("success", "objective") + columns
    bounds = []
    success = True
    objective = DEFAULT_OBJECTIVE
    for key, value in data.items():
        path = table.key(key)
        if key == "success":
            if not isinstance(value, bool):
                table.fail(path, f"must be a boolean, got {value!r}", "true (every run must succeed) or false")
            success = value
        elif key == "objective":
            costs = tuple(m for m in columns if m not in MARGIN_COLUMNS)
            if isinstance(value, str) and value in MARGIN_COLUMNS:
                table.fail(path, f"{value!r} is a stability margin, not a cost: the ranking takes the lowest "
                           f"objective first; bound it instead (e.g. {value} = {{ min = ... }})", ", ".join(costs))
            if not isinstance(value, str) or value not in columns:
                table.fail(path, f"unknown metric {value!r}", ", ".join(costs))
            objective = value
        elif key in columns:
            bounds.append(_bound(table, path, key, value, constraints))
        else:
            table.fail(path, "unknown key (not a metric column)", ", ".join(allowed))
    return Requirements(bounds=tuple(bounds), success=success, objective=objective)


def _bound(table: Any, path: str, metric: str, value: Any, constraints) -> Bound:
    if "." in metric or "[" in metric:
        path = f"{table.key('')[:-1]}.{metric!r}"
    what = "a table { min = number } and/or { max = number }, e.g. { max = 3.0 }"
    if not isinstance(value, dict) or not value:
        table.fail(path, f"must be a table with min and/or max, got {value!r}", what)
    for k in value:
        if k not in BOUND_KEYS:
            table.fail(f"{path}.{k}", "unknown key", ", ".join(BOUND_KEYS))
    limits = {}
    for k in BOUND_KEYS:
        if k in value:
            limits[k] = check_number(table, f"{path}.{k}", value[k])
    if "min" in limits and "max" in limits and limits["min"] > limits["max"]:
        table.fail(path, f"min {limits['min']!r} is above max {limits['max']!r}", "min <= max")
    c = constraint_of(metric)
    if c is not None and constraints.get(c) is None:
        table.fail(path, f"the {c} limit is not configured, so {metric} is never defined",
                   f"set constraints.{c}, or bound another metric")
    return Bound(metric=metric, low=limits.get("min"), high=limits.get("max"))
