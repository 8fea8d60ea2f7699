"""Aggregation over seeds, the only arithmetic the reports do on metrics.

A cell of the metrics table is one (controller, scenario): the mean of a metric over the
successful runs' seeds, with the sample standard deviation (ddof = 1) as the spread. Failed
runs are counted and their reasons listed, never averaged in. NaN values (e.g. a settling time
of a run that never settles) are left out of the mean and counted separately.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from reports.results import ExperimentResults

#: Metrics the headline ranks, in the order shown; those missing from metrics.csv are skipped.
KEY_METRICS: tuple[str, ...] = (
    "cost_J", "effort_u2", "settling_time_theta", "settling_time_x", "ss_error_x",
    "viol_track_time", "viol_angle_time", "solve_ms_p95",
)

#: Relative difference below which two means are a tie (float noise of identical runs).
TIE_RTOL = 1e-9

#: Metrics compared by magnitude (signed errors): smaller |value| is better.
ABS_METRICS: frozenset[str] = frozenset({"ss_error_x", "overshoot_x"})


@dataclass(frozen=True)
class CellSummary:
    """One metric for one (controller, scenario) over its seeds.

    mean, spread : mean and sample standard deviation over finite values (NaN if none;
        spread NaN with fewer than two values)
    n_runs, n_failed, n_nan : runs in the cell, failed runs, successful runs whose value is NaN
    values : the finite values of successful runs, in seed order
    reasons : distinct failure reasons of the failed runs
    """

    mean: float
    spread: float
    n_runs: int
    n_failed: int
    n_nan: int
    values: tuple[float, ...]
    reasons: tuple[str, ...]

    @property
    def all_failed(self) -> bool:
        return self.n_runs > 0 and self.n_failed == self.n_runs


def summarize(results: ExperimentResults, metric: str, controller: str, scenario: str) -> CellSummary:
    """Aggregate ``metric`` over the seeds of (``controller``, ``scenario``)."""
    runs = sorted(results.runs_of(controller, scenario), key=lambda r: r.order)
    ok = [r for r in runs if r.success]
    raw = [r.metrics.get(metric, math.nan) for r in ok]
    finite = tuple(float(v) for v in raw if math.isfinite(v))
    reasons = tuple(dict.fromkeys(r.failure_reason or "no reason recorded" for r in runs if not r.success))
    if finite:
        mean = float(np.mean(finite))
        spread = float(np.std(finite, ddof=1)) if len(finite) > 1 else math.nan
    else:
        mean = spread = math.nan
    return CellSummary(mean=mean, spread=spread, n_runs=len(runs), n_failed=len(runs) - len(ok),
                       n_nan=len(raw) - len(finite), values=finite, reasons=reasons)


def lower_is_better(metric: str, definition: dict | None = None) -> bool:
    """Every shipped metric is a cost; a definition may say ``"better": "higher"``."""
    return not (definition and str(definition.get("better", "lower")).lower() == "higher")


def score(metric: str, value: float) -> float:
    """The number ranked for ``metric``: |value| for signed errors, else the value."""
    return abs(value) if metric in ABS_METRICS else value


def ranking(results: ExperimentResults, metric: str, scenario: str,
            definition: dict | None = None) -> list[tuple[str, float]]:
    """Controllers with a finite mean on ``metric`` in ``scenario``, best first.

    Controllers with any failed run in the scenario are left out (a failure is never "best").
    """
    ranked = []
    for c in results.controllers:
        cell = summarize(results, metric, c, scenario)
        if cell.n_runs and not cell.n_failed and math.isfinite(cell.mean):
            ranked.append((c, cell.mean))
    sign = 1.0 if lower_is_better(metric, definition) else -1.0
    ranked.sort(key=lambda cv: sign * score(metric, cv[1]))
    return ranked


@dataclass(frozen=True)
class Verdict:
    """Best controller on one metric in one scenario, and its margin over the runner-up.

    ``relative`` = (runner-up − best) / |runner-up| in score terms (NaN when undefined, e.g.
    a single controller or a runner-up of 0); ``tie`` when the two scores agree to
    :data:`TIE_RTOL` relative.
    """

    metric: str
    best: str
    best_value: float
    runner_up: str | None
    runner_up_value: float
    relative: float
    tie: bool


def verdict(results: ExperimentResults, metric: str, scenario: str,
            definition: dict | None = None) -> Verdict | None:
    """The headline's cell, or None when no controller has a value."""
    ranked = ranking(results, metric, scenario, definition)
    if not ranked:
        return None
    best, bv = ranked[0]
    if len(ranked) == 1:
        return Verdict(metric, best, bv, None, math.nan, math.nan, False)
    second, sv = ranked[1]
    b, s = score(metric, bv), score(metric, sv)
    tie = abs(s - b) <= TIE_RTOL * max(abs(b), abs(s))
    rel = (s - b) / abs(s) if s != 0 and math.isfinite(s) else math.nan
    if not lower_is_better(metric, definition) and b != 0:
        rel = (b - s) / abs(b)
    return Verdict(metric, best, bv, second, sv, rel, tie)
