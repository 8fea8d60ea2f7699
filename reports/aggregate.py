"""Aggregation over seeds, the only arithmetic the reports do on metrics.

A cell of the metrics table is one (controller, scenario): the mean of a metric over the
successful runs' seeds, with the sample standard deviation (ddof = 1) as the spread. Failed
runs are counted and their reasons listed, never averaged in. An undefined value keeps the
reason the results give it (``not settled``, ``not configured``, ``run failed``): it is left
out of the mean and counted by reason, and a run that never settled counts as +∞ in the median
and quantiles, so a controller that rarely settles cannot look fast ("k/n settled").

The verdicts (requirements, pass/fail, ranking) are not computed here: the report shows
``verdicts.json`` of the results. The quantile, the undefined reasons and the tie rule are
those of :mod:`experiments.results` (the verdicts' own), so the metrics table's highlight
never calls a tie what the verdicts rank apart.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from experiments.results import NOT_CONFIGURED, NOT_SETTLED, RUN_FAILED, TIE_RTOL, quantile, rank, tied
from reports.results import ExperimentResults

#: Metrics the headline ranks, in the order shown; those missing from metrics.csv are skipped.
KEY_METRICS: tuple[str, ...] = (
    "cost_J", "effort_u2", "settling_time_theta", "settling_time_x", "ss_error_x",
    "viol_track_time", "viol_angle_time", "solve_ms_p95",
)

__all__ = ["ABS_METRICS", "KEY_METRICS", "NOT_CONFIGURED", "NOT_SETTLED", "RUN_FAILED", "TIE_RTOL", "CellSummary",
           "MetricLeader", "leader", "lower_is_better", "ranking", "score", "summarize", "undefined_reason"]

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
    ranked = finite + (math.inf,) * undefined.get(NOT_SETTLED, 0)   # never settled: +inf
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


def lower_is_better(metric: str, definition: dict | None = None) -> bool:
    """Every shipped metric is a cost; a definition may say ``"better": "higher"``."""
    return not (definition and str(definition.get("better", "lower")).lower() == "higher")


def score(metric: str, value: float) -> float:
    """The number ranked for ``metric``: |value| for signed errors, else the value."""
    return abs(value) if metric in ABS_METRICS else value


def _scored(results: ExperimentResults, metric: str, scenario: str, definition: dict | None) -> dict[str, dict]:
    """Controller -> ``{"median": signed score of its mean, "spread", "mean"}`` for the
    controllers with a finite mean on ``metric`` in ``scenario`` and no failed or
    never-settled run (a failure is never "best", and a mean over the settled runs only
    would flatter); lower is better."""
    sign = 1.0 if lower_is_better(metric, definition) else -1.0
    out = {}
    for c in results.controllers:
        cell = summarize(results, metric, c, scenario)
        if cell.n_runs and not cell.n_failed and not cell.n_unsettled and math.isfinite(cell.mean):
            out[c] = {"median": sign * score(metric, cell.mean), "mean": cell.mean,
                      "spread": cell.spread if math.isfinite(cell.spread) else 0.0}
    return out


def ranking(results: ExperimentResults, metric: str, scenario: str,
            definition: dict | None = None) -> list[tuple[str, float]]:
    """Controllers with a finite mean on ``metric`` in ``scenario``, best first (as
    :func:`experiments.results.rank` orders them); failed or never-settled ones left out."""
    scored = _scored(results, metric, scenario, definition)
    return [(c, scored[c]["mean"]) for group in rank(scored) for c in group]


@dataclass(frozen=True)
class MetricLeader:
    """Best controller on one metric in one scenario, and its margin over the runner-up
    (display only: which controllers pass is in the results' verdicts.json).

    ``relative`` = (runner-up − best) / |runner-up| in score terms (NaN when undefined, e.g.
    a single controller or a runner-up of 0); ``tie`` when the two are tied by the results'
    rule (:func:`experiments.results.tied`: within :data:`TIE_RTOL` relative or the larger of
    their seeds' spreads).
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
    scored = _scored(results, metric, scenario, definition)
    order = [c for group in rank(scored) for c in group]
    if not order:
        return None
    best = order[0]
    bv = scored[best]["mean"]
    if len(order) == 1:
        return MetricLeader(metric, best, bv, None, math.nan, math.nan, False)
    second = order[1]
    sv = scored[second]["mean"]
    b, s = score(metric, bv), score(metric, sv)
    rel = (s - b) / abs(s) if s != 0 and math.isfinite(s) else math.nan
    if not lower_is_better(metric, definition) and b != 0:
        rel = (b - s) / abs(b)
    return MetricLeader(metric, best, bv, second, sv, rel, tied(scored[best], scored[second]))
