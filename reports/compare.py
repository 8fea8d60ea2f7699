"""Two results folders compared: what a change did to the verdicts, the objectives and the
other metrics of every experiment × controller × scenario present on both sides.

:func:`compare` reads BASE and CANDIDATE (each a folder of experiment folders, or one
experiment folder) and returns a :class:`Comparison`; :mod:`reports.compare_page` draws it and
``Comparison.to_json()`` is ``compare.json``.

Rules
-----
* **Verdict flips** come from each side's ``verdicts.json`` (computed by the experiments
  runner, never here). A flip to a worse verdict (pass → fail, pass → partial, partial → fail)
  is a *regression*, to a better one an *improvement*; each is listed once per requirement
  that explains it (the requirements missed by a larger share of the runs, else the ones
  missed at all), with that requirement's worst value before → after.
* **The objective** (``verdicts.json`` ``objective``): its median over the runs before →
  after, with the seeds' spread each side recorded. It is *changed* only when the medians
  differ by more than the larger spread **and** by more than ``tolerance`` (relative, of the
  larger magnitude): the verdicts' tie rule with ``tolerance`` for its 1 %. A changed
  objective that got worse for a controller that passes on both sides is a regression with
  ``"requirement": "objective"``; one that got better, an improvement.
* **Other metrics**: the median over the successful runs (a never-settled run counts as +∞)
  and the seeds' spread (pooled over the sweep points), changed by the same rule. The
  wall-clock columns (:func:`is_timing`: ``solve_ms_*``, ``deadline_misses``) differ between
  any two executions; they are listed apart and judged only through a requirement that names
  them.
* Experiments, controllers and scenarios on one side only are listed, never errors.
* A folder that is not results, or holds damaged runs (:mod:`reports.results`), is a
  :class:`ComparisonError`: a comparison of damaged data would be no verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from experiments.results import objective_summary, tied
from reports.aggregate import ABS_METRICS
from reports.compare_diff import (Difference, config_changes, design_changes, provenance_changes,
                                  side_facts, union)
from reports.results import ExperimentResults, Run, find_experiment_dirs, is_experiment_dir, load_experiment
from reports.verdict_view import number

#: Default relative tolerance of a change (1 %, the verdicts' tie tolerance).
DEFAULT_TOLERANCE = 0.01
#: Verdicts from worst to best.
VERDICT_ORDER = ("fail", "partial", "pass")
#: The metric-column prefixes and names that hold wall-clock measurements of the controller's
#: computing time (different in every execution of the same run).
TIMING_PREFIXES = ("solve_ms_",)
TIMING_COLUMNS = ("deadline_misses",)


class ComparisonError(ValueError):
    """BASE or CANDIDATE cannot be compared: not results, unreadable, or damaged runs.
    ``lines`` are one ``<file>: <reason>`` per damage (empty for a plain usage error)."""

    def __init__(self, message: str, lines: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.lines = tuple(lines)


def is_timing(metric: str, definition: Mapping[str, Any] | None = None) -> bool:
    """Whether ``metric`` is a wall-clock column (its definition may say so with
    ``"wall_clock": true``; else by name: ``solve_ms_*``, ``deadline_misses``)."""
    if definition and isinstance(definition.get("wall_clock"), bool):
        return definition["wall_clock"]
    return metric.startswith(TIMING_PREFIXES) or metric in TIMING_COLUMNS


# ----------------------------------------------------------------------------- the rule of change

@dataclass(frozen=True)
class Change:
    """One number before → after and whether it changed beyond the seeds' spread and the
    tolerance. ``direction`` is "worse", "better" or None (unchanged, or defined on one side
    only); ``relative`` is (after − before) / |before| (NaN where undefined)."""

    before: float
    after: float
    spread_before: float
    spread_after: float
    changed: bool
    direction: str | None
    relative: float


def judge(before: float, after: float, spread_before: float, spread_after: float, tolerance: float,
          lower_is_better: bool = True, magnitude: bool = False) -> Change:
    """Whether ``before`` → ``after`` is a change: both undefined (NaN) or equal (also both
    +∞) is none; defined on one side only, or finite against +∞, is one; otherwise it is one
    when the two do not tie by the results' tie rule (:func:`experiments.results.tied` with
    ``tolerance`` as its relative tolerance): the difference exceeds the larger of the two
    spreads (NaN spreads count as 0) and is at least ``tolerance`` × the larger magnitude.
    ``magnitude``: compare |value| (signed errors)."""
    def score(v: float) -> float:
        return abs(v) if magnitude else v

    rel = (after - before) / abs(before) if math.isfinite(before) and math.isfinite(after) and before != 0 \
        else math.nan
    if math.isnan(before) and math.isnan(after):
        return Change(before, after, spread_before, spread_after, False, None, rel)
    if math.isnan(before) or math.isnan(after):
        return Change(before, after, spread_before, spread_after, True, None, rel)
    if before == after:
        return Change(before, after, spread_before, spread_after, False, None, rel)
    b, a = score(before), score(after)
    spreads = [x if math.isfinite(x) else 0.0 for x in (spread_before, spread_after)]
    changed = not tied({"median": b, "spread": spreads[0]}, {"median": a, "spread": spreads[1]}, rtol=tolerance)
    if not changed:
        return Change(before, after, spread_before, spread_after, False, None, rel)
    worse = a > b if lower_is_better else a < b
    return Change(before, after, spread_before, spread_after, True, "worse" if worse else "better", rel)


def limits_of(results: ExperimentResults) -> dict[str, float | None]:
    """The experiment's ``force``, ``track`` and ``angle`` limits (None = not configured), as
    the undefined reasons of its metrics need them."""
    c = results.config.get("constraints") if isinstance(results.config.get("constraints"), dict) else {}
    return {k: c.get(k) for k in ("force", "track", "angle")}


def median_and_spread(runs: Sequence[Run], metric: str, limits: Mapping[str, float | None]) -> tuple[float, float]:
    """(median, seeds' spread) of ``metric`` over ``runs``, as the verdicts summarize their
    objective (:func:`experiments.results.objective_summary`): a never-settled run counts as
    +∞, other undefined values (a failed run's) are left out; the spread is pooled over the
    sweep points."""
    summary = objective_summary([r.row for r in runs], metric, limits)
    return summary["median"], summary["spread"]


# ----------------------------------------------------------------------------- what is compared

@dataclass(frozen=True)
class MetricChange:
    """A metric of one cell before → after (:class:`Change`), with its unit."""

    experiment: str
    controller: str
    scenario: str
    metric: str
    unit: str
    change: Change
    objective: bool = False
    timing: bool = False

    def to_json(self) -> dict[str, Any]:
        c = self.change
        return {"experiment": self.experiment, "controller": self.controller, "scenario": self.scenario,
                "metric": self.metric, "unit": self.unit, "before": _strict(c.before), "after": _strict(c.after),
                "spread_before": _strict(c.spread_before), "spread_after": _strict(c.spread_after),
                "relative": _strict(c.relative), "direction": c.direction, "objective": self.objective}


@dataclass(frozen=True)
class Flip:
    """A regression or an improvement: a verdict that flipped (``requirement`` names a
    requirement that explains it; ``before``/``after`` its worst value as ``verdicts.json``
    records it), or a changed objective of a controller that passes on both sides
    (``requirement`` = "objective"; ``before``/``after`` the medians)."""

    experiment: str
    controller: str
    scenario: str
    requirement: str
    before: Any
    after: Any
    verdict_before: str
    verdict_after: str
    passing_before: str
    passing_after: str
    bound: dict = field(default_factory=dict)
    unit: str = ""

    @property
    def kind(self) -> str:
        """"pass → fail", "pass → partial", ..., or "objective"."""
        if self.requirement == "objective" and self.verdict_before == self.verdict_after:
            return "objective"
        return f"{self.verdict_before} → {self.verdict_after}"

    def to_json(self) -> dict[str, Any]:
        return {"experiment": self.experiment, "controller": self.controller, "scenario": self.scenario,
                "requirement": self.requirement, "before": _strict(self.before), "after": _strict(self.after),
                "verdict_before": self.verdict_before, "verdict_after": self.verdict_after,
                "runs_passing_before": self.passing_before, "runs_passing_after": self.passing_after,
                "bound": self.bound, "unit": self.unit}


@dataclass(frozen=True)
class Cell:
    """One controller in one scenario of one experiment, on both sides.

    verdict_before, verdict_after : "pass", "partial", "fail" or "n/a" (no verdicts.json)
    objective : the objective's change (None when the sides rank on different metrics or
        have no verdicts)
    changed : the other metrics that changed (timing columns only when a requirement names them)
    timing : the wall-clock columns that changed (not judged)
    """

    experiment: str
    scenario: str
    controller: str
    verdict_before: str
    verdict_after: str
    objective: MetricChange | None
    changed: tuple[MetricChange, ...]
    timing: tuple[MetricChange, ...]
    base_runs: tuple[Run, ...]
    candidate_runs: tuple[Run, ...]

    @property
    def flagged(self) -> bool:
        """A verdict flip or any judged change (the page draws these cells first)."""
        return (self.verdict_before != self.verdict_after or bool(self.changed)
                or (self.objective is not None and self.objective.change.changed))

    def to_json(self) -> dict[str, Any]:
        obj = self.objective.to_json() if self.objective else None
        return {"experiment": self.experiment, "controller": self.controller, "scenario": self.scenario,
                "verdict_before": self.verdict_before, "verdict_after": self.verdict_after,
                "runs_before": len(self.base_runs), "runs_after": len(self.candidate_runs), "objective": obj}


@dataclass(frozen=True)
class ExperimentComparison:
    """One experiment on both sides: its cells and what its file and designs changed."""

    name: str
    base: ExperimentResults
    candidate: ExperimentResults
    objective: str | None
    cells: tuple[Cell, ...]
    config_changes: tuple[Difference, ...]
    design_changes: tuple[Difference, ...]
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Comparison:
    """Everything ``compare.html`` and ``compare.json`` show."""

    base_path: Path
    candidate_path: Path
    tolerance: float
    experiments: tuple[ExperimentComparison, ...]
    regressions: tuple[Flip, ...]
    improvements: tuple[Flip, ...]
    only_in_base: tuple[dict[str, str], ...]
    only_in_candidate: tuple[dict[str, str], ...]
    provenance_changes: tuple[Difference, ...]
    base_facts: dict[str, dict[str, Any]]
    candidate_facts: dict[str, dict[str, Any]]

    @property
    def changed(self) -> list[MetricChange]:
        out = []
        for e in self.experiments:
            for c in e.cells:
                if c.objective is not None and c.objective.change.changed:
                    out.append(c.objective)
                out.extend(c.changed)
        return out

    @property
    def timing(self) -> list[MetricChange]:
        return [t for e in self.experiments for c in e.cells for t in c.timing]

    def to_json(self) -> dict[str, Any]:
        """The content of ``compare.json`` (strict JSON: non-finite numbers as
        ``{"float": "inf"}``, as the results write them)."""
        return {
            "base": _side_json(self.base_path, self.base_facts),
            "candidate": _side_json(self.candidate_path, self.candidate_facts),
            "tolerance": self.tolerance,
            "regressions": [f.to_json() for f in self.regressions],
            "improvements": [f.to_json() for f in self.improvements],
            "changed": [m.to_json() for m in self.changed],
            "timing": [m.to_json() for m in self.timing],
            "only_in_base": list(self.only_in_base),
            "only_in_candidate": list(self.only_in_candidate),
            "differences": {
                "provenance": [d.to_json() for d in self.provenance_changes],
                "experiment_files": [d.to_json() for e in self.experiments for d in e.config_changes],
                "designs": [d.to_json() for e in self.experiments for d in e.design_changes],
            },
            "cells": [c.to_json() for e in self.experiments for c in e.cells],
        }


def _side_json(path: Path, facts: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    commits = sorted({str(f["git_commit"]) for f in facts.values() if f.get("git_commit")})
    return {"path": str(path), "experiments": list(facts), "git_commits": commits,
            "git_dirty": any(f.get("git_dirty") is True for f in facts.values())}


def _strict(value: Any) -> Any:
    """A float as strict JSON: non-finite ones as the results spell them."""
    if isinstance(value, float) and not math.isfinite(value):
        return {"float": "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")}
    if isinstance(value, (np.floating, np.integer)):
        return _strict(float(value))
    return value


# ----------------------------------------------------------------------------- reading the sides

def load_side(path: str | Path) -> dict[str, ExperimentResults]:
    """The experiments of one side by name. Raises :class:`ComparisonError` for a path that
    is not results, an experiment folder that cannot be read, two folders of one name, or
    damaged runs (every damage named, ``<file>: <reason>``)."""
    p = Path(path)
    try:
        dirs = find_experiment_dirs([p])
    except ValueError as exc:
        raise ComparisonError(str(exc)) from exc
    out: dict[str, ExperimentResults] = {}
    damaged: list[str] = []
    for d in dirs:
        try:
            res = load_experiment(d)
        except ValueError as exc:
            raise ComparisonError(f"{d}: cannot be read: {exc}") from exc
        if res.name in out:
            raise ComparisonError(f"{p}: two experiment folders are named {res.name!r} "
                                  f"({out[res.name].path}, {d})")
        damaged += [f"{d / x.path}: {x.reason}" for x in res.damaged]
        out[res.name] = res
    if damaged:
        raise ComparisonError(f"{p}: {len(damaged)} damaged run(s); rerun `python -m experiments run` on it "
                              "to recompute them", damaged)
    return out


def _entries(verdicts: Mapping[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    """(scenario, controller) -> the controller's entry of ``verdicts.json``."""
    out = {}
    for sc in verdicts.get("scenarios") or []:
        for e in sc.get("controllers") or []:
            if isinstance(e, dict):
                out[(str(sc.get("scenario")), str(e.get("controller")))] = e
    return out


def _unit(defs: Mapping[str, Any], metric: str) -> str:
    d = defs.get(metric) if isinstance(defs, Mapping) else None
    unit = str(d.get("unit", "")) if isinstance(d, dict) else ""
    return "" if unit in ("1", "-") else unit


def _lower_is_better(defs: Mapping[str, Any], metric: str) -> bool:
    d = defs.get(metric) if isinstance(defs, Mapping) else None
    return not (isinstance(d, dict) and str(d.get("better", "lower")).lower() == "higher")


def _missed(entry: Mapping[str, Any] | None, requirement: str) -> float | None:
    """Share of the runs that miss ``requirement`` (fail or cannot be evaluated); None when
    the entry has no such check."""
    if not entry:
        return None
    check = (entry.get("requirements") or {}).get(requirement)
    runs = int(entry.get("runs") or 0)
    if not isinstance(check, dict) or runs == 0:
        return None
    return (int(check.get("fail", 0)) + int(check.get("undefined", 0))) / runs


def _passing(entry: Mapping[str, Any] | None) -> str:
    if not entry:
        return "n/a"
    return f"{int(entry.get('runs_passing', 0))}/{int(entry.get('runs', 0))}"


def _flip_rows(exp: str, scenario: str, controller: str, eb: Mapping, ea: Mapping, requirements: Sequence[str],
               bounds: Mapping[str, Any], units: Mapping[str, str], worse: bool) -> list[Flip]:
    """The rows of one verdict flip: one per requirement that explains it."""
    def share(e, r):
        m = _missed(e, r)
        return 0.0 if m is None else m

    if worse:
        explaining = [r for r in requirements if share(ea, r) > share(eb, r)] or \
                     [r for r in requirements if share(ea, r) > 0]
    else:
        explaining = [r for r in requirements if share(ea, r) < share(eb, r)] or \
                     [r for r in requirements if share(eb, r) > 0]
    rows = []
    for r in explaining or ["verdict"]:
        cb = (eb.get("requirements") or {}).get(r) or {}
        ca = (ea.get("requirements") or {}).get(r) or {}
        rows.append(Flip(exp, controller, scenario, r, cb.get("worst"), ca.get("worst"),
                         str(eb.get("verdict")), str(ea.get("verdict")), _passing(eb), _passing(ea),
                         dict(bounds.get(r) or {}), units.get(r, "")))
    return rows


def _compare_experiment(name: str, base: ExperimentResults, cand: ExperimentResults, tolerance: float
                        ) -> tuple[ExperimentComparison, list[Flip], list[Flip], list[dict], list[dict]]:
    defs = {**(base.definitions or {}), **(cand.definitions or {})}
    units = {m: _unit(defs, m) for m in union(base.metric_columns, cand.metric_columns)}
    vb, va = base.verdicts or {}, cand.verdicts or {}
    has_verdicts = bool(vb.get("scenarios") is not None and va.get("scenarios") is not None)
    entries_b, entries_a = _entries(vb), _entries(va)
    obj_b, obj_a = vb.get("objective"), va.get("objective")
    objective = str(obj_a) if has_verdicts and obj_a and obj_a == obj_b else None
    notes = []
    if not has_verdicts:
        notes.append("no verdicts.json on " + ("both sides" if not (vb or va) else "one side") +
                     ": verdicts are not compared (results written before requirements existed)")
    elif obj_a != obj_b:
        notes.append(f"the objective changed ({obj_b} → {obj_a}): medians of different metrics are not compared")
    bounds = {**(vb.get("requirements") or {}), **(va.get("requirements") or {})}
    requirements = union(va.get("requirements") or {}, vb.get("requirements") or {})
    metrics = [m for m in base.metric_columns if m in cand.metric_columns]
    limits_b, limits_a = limits_of(base), limits_of(cand)

    only_b, only_a = [], []
    for c in base.controllers:
        if c not in cand.controllers:
            only_b.append({"experiment": name, "controller": c})
    for c in cand.controllers:
        if c not in base.controllers:
            only_a.append({"experiment": name, "controller": c})
    for s in base.scenarios:
        if s not in cand.scenarios:
            only_b.append({"experiment": name, "scenario": s})
    for s in cand.scenarios:
        if s not in base.scenarios:
            only_a.append({"experiment": name, "scenario": s})

    cells, regressions, improvements = [], [], []
    for s in [s for s in union(base.scenarios, cand.scenarios) if s in base.scenarios and s in cand.scenarios]:
        for c in [c for c in union(base.controllers, cand.controllers)
                  if c in base.controllers and c in cand.controllers]:
            runs_b = tuple(sorted(base.runs_of(c, s), key=lambda r: r.order))
            runs_a = tuple(sorted(cand.runs_of(c, s), key=lambda r: r.order))
            if not runs_b or not runs_a:
                continue
            eb, ea = entries_b.get((s, c)), entries_a.get((s, c))
            verdict_b = str(eb.get("verdict")) if eb else "n/a"
            verdict_a = str(ea.get("verdict")) if ea else "n/a"
            obj_change = None
            if objective and eb and ea:
                ob, oa = eb.get("objective") or {}, ea.get("objective") or {}
                ch = judge(number(ob.get("median")), number(oa.get("median")), number(ob.get("spread")),
                           number(oa.get("spread")), tolerance)
                obj_change = MetricChange(name, c, s, objective, units.get(objective, ""), ch, objective=True)
                if ch.changed and ch.direction and verdict_b == verdict_a == "pass":
                    flip = Flip(name, c, s, "objective", ch.before, ch.after, "pass", "pass", _passing(eb),
                                _passing(ea), {}, units.get(objective, ""))
                    (regressions if ch.direction == "worse" else improvements).append(flip)
            if eb and ea and verdict_b in VERDICT_ORDER and verdict_a in VERDICT_ORDER and verdict_a != verdict_b:
                worse = VERDICT_ORDER.index(verdict_a) < VERDICT_ORDER.index(verdict_b)
                rows = _flip_rows(name, s, c, eb, ea, requirements, bounds, units, worse)
                (regressions if worse else improvements).extend(rows)
            changed, timing = [], []
            for m in metrics:
                if m == objective:
                    continue
                mb, sb = median_and_spread(runs_b, m, limits_b)
                ma, sa = median_and_spread(runs_a, m, limits_a)
                ch = judge(mb, ma, sb, sa, tolerance, _lower_is_better(defs, m), magnitude=m in ABS_METRICS)
                if not ch.changed:
                    continue
                apart = is_timing(m, defs.get(m)) and m not in requirements
                change = MetricChange(name, c, s, m, units.get(m, ""), ch, timing=apart)
                (timing if apart else changed).append(change)
            cells.append(Cell(name, s, c, verdict_b, verdict_a, obj_change, tuple(changed), tuple(timing),
                              runs_b, runs_a))
    ec = ExperimentComparison(name, base, cand, objective, tuple(cells), tuple(config_changes(base, cand)),
                              tuple(design_changes(base, cand)), tuple(notes))
    return ec, regressions, improvements, only_b, only_a


#: Order of the flips on the first screen: the worst regressions first, then the largest
#: improvements; objective changes of passing controllers after the verdict flips.
_REGRESSION_ORDER = ("pass → fail", "pass → partial", "partial → fail", "objective")
_IMPROVEMENT_ORDER = ("fail → pass", "partial → pass", "fail → partial", "objective")


def compare(base: str | Path, candidate: str | Path, tolerance: float = DEFAULT_TOLERANCE) -> Comparison:
    """Compare the results folders ``base`` and ``candidate`` (see the module docstring).

    Experiments are matched by name; when both paths are single experiment folders they are
    matched with each other whatever their names. Raises :class:`ComparisonError` when a side
    cannot be compared, ``ValueError`` for a tolerance outside [0, 1).
    """
    if not (0.0 <= tolerance < 1.0) or math.isnan(tolerance):
        raise ValueError(f"--tolerance must be in [0, 1) (a fraction: 0.01 = 1 %), not {tolerance}")
    side_b, side_a = load_side(base), load_side(candidate)
    if is_experiment_dir(Path(base)) and is_experiment_dir(Path(candidate)) and len(side_b) == len(side_a) == 1:
        (nb, rb), (na, ra) = next(iter(side_b.items())), next(iter(side_a.items()))
        if nb != na:
            side_b = {na: rb}
    experiments, regressions, improvements, only_b, only_a = [], [], [], [], []
    for name in union(side_b, side_a):
        if name not in side_a:
            only_b.append({"experiment": name})
            continue
        if name not in side_b:
            only_a.append({"experiment": name})
            continue
        ec, reg, imp, ob, oa = _compare_experiment(name, side_b[name], side_a[name], tolerance)
        experiments.append(ec)
        regressions += reg
        improvements += imp
        only_b += ob
        only_a += oa
    regressions.sort(key=lambda f: _REGRESSION_ORDER.index(f.kind) if f.kind in _REGRESSION_ORDER else 9)
    improvements.sort(key=lambda f: _IMPROVEMENT_ORDER.index(f.kind) if f.kind in _IMPROVEMENT_ORDER else 9)
    facts_b, facts_a = side_facts(side_b), side_facts(side_a)
    return Comparison(Path(base), Path(candidate), tolerance, tuple(experiments), tuple(regressions),
                      tuple(improvements), tuple(only_b), tuple(only_a),
                      tuple(provenance_changes(facts_b, facts_a)), facts_b, facts_a)

