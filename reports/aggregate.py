"""Aggregation over seeds, the only arithmetic the reports do on metrics.

A cell of the metrics table is one (controller, scenario): the mean of a metric over the
successful runs' seeds, with the sample standard deviation (ddof = 1) as the spread. Failed
runs are counted and their reasons listed, never averaged in. An undefined value keeps the
reason the results give it (``not settled``, ``not configured``, ``run failed``): it is left
out of the mean and counted by reason, and a run that never settled counts as +∞ in the median
and quantiles, so a controller that rarely settles cannot look fast ("k/n settled").

The verdicts (requirements, pass/fail, ranking) are not computed here: the report shows
``verdicts.json`` of the results.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from reports.results import ExperimentResults

#: Metrics the headline ranks, in the order shown; those missing from metrics.csv are skipped.
KEY_METRICS: tuple[str, ...] = (
    "cost_J", "effort_u2", "settling_time_theta", "settling_time_x", "ss_error_x",
    "viol_track_time", "viol_angle_time", "solve_ms_p95",
)

#: Relative difference below which two means are a tie (as in the verdicts' ranking: 1 %;
#: a difference within the seeds' spread is a tie too).
TIE_RTOL = 0.01
#: The results' reasons for an undefined metric (``experiments.metrics.undefined_reason``).
NOT_SETTLED, NOT_CONFIGURED, RUN_FAILED = "not settled", "not configured", "run failed"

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
    undefined : {reason: count} of the successful runs whose value is undefined
    median, q05, q95 : median and 5 %/95 % quantiles over the successful runs, a run that
        never settled counting as +∞ (NaN when no run has a value)
    """

    mean: float
    spread: float
    n_runs: int
    n_failed: int
    n_nan: int
    values: tuple[float, ...]
    reasons: tuple[str, ...]
    undefined: dict = field(default_factory=dict)
    median: float = math.nan
    q05: float = math.nan
    q95: float = math.nan

    @property
    def n_unsettled(self) -> int:
        return int(self.undefined.get(NOT_SETTLED, 0))

    @property
    def n_ok(self) -> int:
        return self.n_runs - self.n_failed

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
    undefined: dict[str, int] = {}
    for r, v in zip(ok, raw):
        if not math.isfinite(v):
            why = undefined_reason(r, metric)
            undefined[why] = undefined.get(why, 0) + 1
    if finite:
        mean = float(np.mean(finite))
        spread = float(np.std(finite, ddof=1)) if len(finite) > 1 else math.nan
    else:
        mean = spread = math.nan
    ranked = np.sort(np.asarray(finite + (math.inf,) * undefined.get(NOT_SETTLED, 0), dtype=float))
    med, q05, q95 = (quantile(ranked, q) for q in (0.5, 0.05, 0.95))
    return CellSummary(mean=mean, spread=spread, n_runs=len(runs), n_failed=len(runs) - len(ok),
                       n_nan=len(raw) - len(finite), values=finite, reasons=reasons, undefined=undefined,
                       median=med, q05=q05, q95=q95)


def undefined_reason(run, metric: str) -> str:
    """Why ``metric`` of ``run`` is undefined, as the results record it; results written
    without reasons: ``run failed`` for a failed run, ``not settled`` for a settling time,
    else ``n/a``."""
    if metric in run.undefined:
        return run.undefined[metric]
    if not run.success:
        return RUN_FAILED
    return NOT_SETTLED if metric.startswith("settling_time") else "n/a"


def quantile(sorted_values: np.ndarray, q: float) -> float:
    """The ``q`` quantile (linear between order statistics) of ascending ``sorted_values``,
    which may end in +∞ (never settled); NaN when empty."""
    v = sorted_values
    if v.size == 0:
        return math.nan
    pos = q * (v.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if lo == hi or v[lo] == v[hi]:
        return float(v[lo])
    if not math.isfinite(v[hi]):
        return math.inf
    return float(v[lo] + (pos - lo) * (v[hi] - v[lo]))


def lower_is_better(metric: str, definition: dict | None = None) -> bool:
    """Every shipped metric is a cost; a definition may say ``"better": "higher"``."""
    return not (definition and str(definition.get("better", "lower")).lower() == "higher")


def score(metric: str, value: float) -> float:
    """The number ranked for ``metric``: |value| for signed errors, else the value."""
    return abs(value) if metric in ABS_METRICS else value


def ranking(results: ExperimentResults, metric: str, scenario: str,
            definition: dict | None = None) -> list[tuple[str, float]]:
    """Controllers with a finite mean on ``metric`` in ``scenario``, best first.

    Controllers with any failed run in the scenario, or any run that never settled, are left
    out (a failure is never "best", and a mean over the settled runs only would flatter).
    """
    ranked = []
    for c in results.controllers:
        cell = summarize(results, metric, c, scenario)
        if cell.n_runs and not cell.n_failed and not cell.n_unsettled and math.isfinite(cell.mean):
            ranked.append((c, cell.mean))
    sign = 1.0 if lower_is_better(metric, definition) else -1.0
    ranked.sort(key=lambda cv: sign * score(metric, cv[1]))
    return ranked


@dataclass(frozen=True)
class MetricLeader:
    """Best controller on one metric in one scenario, and its margin over the runner-up
    (display only: which controllers pass is in the results' verdicts.json).

    ``relative`` = (runner-up − best) / |runner-up| in score terms (NaN when undefined, e.g.
    a single controller or a runner-up of 0); ``tie`` when the two scores differ by less than
    :data:`TIE_RTOL` relative or by no more than the larger of their seeds' spreads.
    """

    metric: str
    best: str
    best_value: float
    runner_up: str | None
    runner_up_value: float
    relative: float
    tie: bool


def leader(results: ExperimentResults, metric: str, scenario: str,
           definition: dict | None = None) -> MetricLeader | None:
    """The best controller on ``metric`` (the metrics table's highlight), or None when no
    controller has a value."""
    ranked = ranking(results, metric, scenario, definition)
    if not ranked:
        return None
    best, bv = ranked[0]
    if len(ranked) == 1:
        return MetricLeader(metric, best, bv, None, math.nan, math.nan, False)
    second, sv = ranked[1]
    b, s = score(metric, bv), score(metric, sv)
    spreads = [summarize(results, metric, c, scenario).spread for c in (best, second)]
    spread = max([x for x in spreads if math.isfinite(x)], default=0.0)
    tie = abs(s - b) <= max(TIE_RTOL * max(abs(b), abs(s)), spread)
    rel = (s - b) / abs(s) if s != 0 and math.isfinite(s) else math.nan
    if not lower_is_better(metric, definition) and b != 0:
        rel = (b - s) / abs(b)
    return MetricLeader(metric, best, bv, second, sv, rel, tie)
