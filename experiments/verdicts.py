"""Verdicts: an experiment's requirements checked against every run, per scenario and controller.

:func:`compute_verdicts` turns the rows of ``metrics.csv`` (one per run) and the experiment's
:class:`~experiments.requirements.Requirements` into the content of ``verdicts.json``::

    {"experiment": "large_tilt", "objective": "effort_u2",
     "requirements": {"viol_track_max": {"max": 0.0}, "success": {"equals": true}},
     "scenarios": [{"scenario": "tilt 0.3 rad",
       "controllers": [{"controller": "LQR", "runs": 3, "verdict": "fail",
         "requirements": {"viol_track_max": {"pass": 0, "fail": 3, "undefined": 0, "worst": 0.039}}}],
       "ranking": [["MPC (OSQP)"], ["NMPC (CasADi)"]]}]}

Rules
-----
* A run meets a metric requirement when the metric is defined and within its bounds. A
  settling time that is undefined because the run never settled *fails* the requirement
  (its value counts as +∞); a metric of a failed run, or of an unconfigured limit, is
  ``undefined`` (cannot be evaluated, reason counted in ``undefined_reasons``). ``success``
  passes for a successful run, fails otherwise.
* ``verdict``: ``pass`` when every run meets every requirement; ``fail`` when no run does;
  ``partial`` otherwise (``runs_passing`` says how many do).
* ``ranking``: the controllers whose verdict is ``pass``, ordered by the median of the
  objective over their runs (lower is better; never-settled counts as +∞), as groups of
  ties, best first. A controller joins the group of the best controller above it when their
  medians differ by no more than the larger of the two seeds' spreads (the standard
  deviation over seeds, pooled over the sweep points) or by less than
  :data:`TIE_RTOL` (1 %) of the larger magnitude.
* ``worst``: the run value furthest on the failing side (the largest value for a ``max``
  bound, the smallest for a ``min``); +∞ (``{"float": "inf"}``) when a run never settled.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from experiments.metrics import NOT_SETTLED, row_roles, undefined_reason
from experiments.requirements import Bound, Requirements

#: Two passing controllers whose objective medians differ by less than this fraction of the
#: larger magnitude are tied (besides ties within the seeds' spread).
TIE_RTOL = 0.01
#: Quantiles reported with the objective's median and mean.
QUANTILES = (0.05, 0.25, 0.75, 0.95)


def run_value(row: Mapping[str, Any], metric: str, limits: Mapping[str, float | None]) -> tuple[float, str | None]:
    """(value, reason): the metric of one run as requirements and rankings see it.

    A defined value is returned as is (reason None); a never-settled settling time is
    (+∞, ``not settled``); any other undefined value is (NaN, its reason).
    """
    value = float(row.get(metric, math.nan))
    reason = undefined_reason(metric, value, success=bool(row["success"]), limits=dict(limits),
                              roles=row_roles(dict(row)), kind=row.get("kind"),
                              failure_reason=str(row.get("failure_reason", "")))
    if reason == NOT_SETTLED:
        return math.inf, reason
    return value, reason


def _check_bound(bound: Bound, rows: Sequence[Mapping], limits) -> dict[str, Any]:
    passed = failed = 0
    reasons: Counter = Counter()
    values = []
    for row in rows:
        v, reason = run_value(row, bound.metric, limits)
        if reason is not None and not math.isinf(v):
            reasons[reason] += 1
            continue
        values.append(v)
        if reason is None and bound.holds(v):
            passed += 1
        else:
            failed += 1
    out: dict[str, Any] = {"pass": passed, "fail": failed, "undefined": sum(reasons.values())}
    if values:
        if bound.low is not None and bound.high is not None:
            out["worst"] = max(values, key=bound.excess) if any(bound.excess(v) > 0 for v in values) \
                else max(values)
        else:
            out["worst"] = max(values) if bound.high is not None else min(values)
        out["median"] = _quantile(np.asarray(values), 0.5)
    else:
        out["worst"] = math.nan
        out["median"] = math.nan
    if reasons:
        out["undefined_reasons"] = dict(sorted(reasons.items()))
    n_unsettled = sum(1 for r in rows if run_value(r, bound.metric, limits)[1] == NOT_SETTLED)
    if bound.metric.startswith("settling_time"):
        out["settled"] = len(rows) - n_unsettled - sum(reasons.values())
    return out


def _check_success(rows: Sequence[Mapping]) -> dict[str, Any]:
    failed = [r for r in rows if not r["success"]]
    out: dict[str, Any] = {"pass": len(rows) - len(failed), "fail": len(failed), "undefined": 0,
                           "worst": not failed}
    if failed:
        out["reasons"] = list(dict.fromkeys(str(r.get("failure_reason") or "no reason recorded")
                                            for r in failed))[:3]
    return out


def _run_passes(row: Mapping, req: Requirements, limits) -> bool:
    if req.success and not row["success"]:
        return False
    for b in req.bounds:
        v, reason = run_value(row, b.metric, limits)
        if reason is not None or not b.holds(v):
            return False
    return True


def seed_spread(rows: Sequence[Mapping], metric: str, limits) -> float:
    """Standard deviation over seeds of ``metric``, pooled over the sweep points (the square
    root of the mean within-point sample variance; 0 with one seed per point or when a point
    holds a non-finite value)."""
    groups: dict[Any, list[float]] = {}
    for r in rows:
        groups.setdefault(r.get("sweep_index", 0), []).append(run_value(r, metric, limits)[0])
    variances = []
    for vals in groups.values():
        v = np.asarray(vals, dtype=float)
        if v.size > 1 and np.all(np.isfinite(v)):
            variances.append(float(np.var(v, ddof=1)))
    return math.sqrt(float(np.mean(variances))) if variances else 0.0


def objective_summary(rows: Sequence[Mapping], metric: str, limits) -> dict[str, Any]:
    """Median, mean, quantiles and seeds' spread of the objective over ``rows`` (never-settled
    as +∞, other undefined values left out and counted)."""
    vals = [run_value(r, metric, limits)[0] for r in rows]
    defined = np.asarray([v for v in vals if not math.isnan(v)], dtype=float)
    out: dict[str, Any] = {"metric": metric, "n": int(defined.size), "undefined": len(vals) - int(defined.size)}
    if defined.size:
        out["median"] = _quantile(defined, 0.5)
        out["mean"] = float(np.mean(defined))
        for q in QUANTILES:
            out[f"q{round(q * 100):02d}"] = _quantile(defined, q)
    else:
        out.update({"median": math.nan, "mean": math.nan, **{f"q{round(q * 100):02d}": math.nan for q in QUANTILES}})
    out["spread"] = seed_spread(rows, metric, limits)
    return out


def _quantile(values: np.ndarray, q: float) -> float:
    """The ``q`` quantile (linear interpolation between order statistics) of ``values``,
    which may hold +∞ (never settled): +∞ when it falls among the infinite values."""
    v = np.sort(np.asarray(values, dtype=float))
    pos = q * (v.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if lo == hi or v[lo] == v[hi]:
        return float(v[lo])
    if not math.isfinite(v[hi]):
        return math.inf
    return float(v[lo] + (pos - lo) * (v[hi] - v[lo]))


def tied(a: Mapping[str, float], b: Mapping[str, float], rtol: float = TIE_RTOL) -> bool:
    """Whether two objective summaries tie: equal medians (also both +∞), a difference within
    the larger seeds' spread, or below ``rtol`` of the larger magnitude."""
    x, y = a["median"], b["median"]
    if x == y:
        return True
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    d = abs(x - y)
    return d <= max(a["spread"], b["spread"]) or d < rtol * max(abs(x), abs(y))


def rank(summaries: Mapping[str, Mapping[str, float]]) -> list[list[str]]:
    """Controllers (name -> objective summary) as groups of ties, best (lowest median) first;
    each group is led by its best member and holds those tied with it."""
    order = sorted(summaries, key=lambda c: (math.isnan(summaries[c]["median"]),
                                             summaries[c]["median"] if not math.isnan(summaries[c]["median"]) else 0.0))
    groups: list[list[str]] = []
    for c in order:
        if groups and tied(summaries[groups[-1][0]], summaries[c]):
            groups[-1].append(c)
        else:
            groups.append([c])
    return groups


def _decisive(entry: dict, req: Requirements) -> dict[str, Any]:
    """The number that decides a controller's verdict: the objective's median for a pass,
    else the requirement that the most runs miss, with its worst value."""
    if entry["verdict"] == "pass" or not req.names:
        return {"kind": "objective", "name": req.objective, "value": entry["objective"]["median"]}
    name = max(req.names, key=lambda n: (entry["requirements"][n]["fail"] + entry["requirements"][n]["undefined"],
                                         -req.names.index(n)))
    r = entry["requirements"][name]
    return {"kind": "requirement", "name": name, "value": r["worst"], "missed": r["fail"] + r["undefined"]}


def compute_verdicts(experiment: str, requirements: Requirements, controllers: Sequence[str],
                     scenarios: Sequence[str], rows: Iterable[Mapping[str, Any]],
                     limits: Mapping[str, float | None]) -> dict[str, Any]:
    """The content of ``verdicts.json`` (see the module docstring).

    rows : one mapping per run with ``controller``, ``scenario``, ``success``,
        ``failure_reason``, ``sweep_index`` and the metric columns (floats, NaN = undefined)
    limits : the experiment's ``force``, ``track``, ``angle`` limits (None = not configured)
    """
    rows = list(rows)
    out_scenarios = []
    for s in scenarios:
        entries, summaries = [], {}
        for c in controllers:
            runs = [r for r in rows if r["controller"] == c and r["scenario"] == s]
            if not runs:
                continue
            checks = {b.metric: _check_bound(b, runs, limits) for b in requirements.bounds}
            if requirements.success:
                checks["success"] = _check_success(runs)
            n_pass = sum(_run_passes(r, requirements, limits) for r in runs)
            verdict = "pass" if n_pass == len(runs) else ("fail" if n_pass == 0 else "partial")
            entry = {"controller": c, "runs": len(runs), "verdict": verdict, "runs_passing": n_pass,
                     "requirements": checks,
                     "objective": objective_summary(runs, requirements.objective, limits)}
            entry["decisive"] = _decisive(entry, requirements)
            entries.append(entry)
            if verdict == "pass":
                summaries[c] = entry["objective"]
        ranking = rank(summaries)
        for e in entries:
            e["rank"] = next((i + 1 for i, g in enumerate(ranking) if e["controller"] in g), None)
        by_rate = sorted(entries, key=lambda e: -e["runs_passing"] / e["runs"])
        out_scenarios.append({"scenario": s, "controllers": entries, "ranking": ranking,
                              "passing": [e["controller"] for e in entries if e["verdict"] == "pass"],
                              "by_pass_rate": [e["controller"] for e in by_rate]})
    return {"experiment": experiment, "objective": requirements.objective,
            "requirements": requirements.to_dict(), "tie_rtol": TIE_RTOL, "scenarios": out_scenarios}


def verdicts_of(config, rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """:func:`compute_verdicts` for an :class:`~experiments.config.ExperimentConfig`."""
    c = config.constraints
    return compute_verdicts(config.name, config.requirements, [x.name for x in config.controllers],
                            [x.name for x in config.scenarios], rows,
                            {"force": c.force, "track": c.track, "angle": c.angle})
