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
* Runs that never executed (an ``environment`` failure: lost with a worker, not run,
  interrupted, the machine out of memory) say nothing about the controller: they are left
  out of every count and counted in ``not_executed`` (with ``not_executed_reasons``).
* ``verdict`` over the executed runs: ``pass`` when every run meets every requirement;
  ``fail`` when no run does; ``partial`` otherwise (``runs_passing`` says how many do);
  ``incomplete`` when every executed run passes but some never executed; ``not run`` when
  no run executed. Only ``pass`` is ranked.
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

from experiments.failures import ENVIRONMENT
from experiments.requirements import Bound, Requirements
from experiments.results.stats import (
    NOT_SETTLED, TIE_RTOL, objective_summary, quantile, rank, run_value,
)

__all__ = ["INCOMPLETE", "NOT_RUN", "TIE_RTOL", "VERDICTS", "compute_verdicts", "executed", "verdicts_of"]

#: Verdict of a controller whose executed runs all pass while others never executed.
INCOMPLETE = "incomplete"
#: Verdict of a controller none of whose runs executed.
NOT_RUN = "not run"
#: Every verdict, worst first.
VERDICTS = ("fail", "partial", NOT_RUN, INCOMPLETE, "pass")


def executed(row: Mapping[str, Any]) -> bool:
    """Whether a run ran to a result of its own: False for an ``environment`` failure (lost
    with its worker, not run, interrupted, out of memory: the machine's fault), which says
    nothing about the controller and is counted apart (``not_executed``)."""
    return bool(row["success"]) or row.get("failure_class") != ENVIRONMENT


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
        out["median"] = quantile(values, 0.5)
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


def _decisive(entry: dict, req: Requirements) -> dict[str, Any]:
    """The number that decides a controller's verdict: the objective's median for a pass or
    an incomplete pass, the number of runs that never executed when none did, else the
    requirement that the most runs miss, with its worst value."""
    if entry["verdict"] == NOT_RUN:
        return {"kind": "not_executed", "name": "not executed", "value": entry["runs"]}
    if entry["verdict"] in ("pass", INCOMPLETE) or not req.names:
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
            every = [r for r in rows if r["controller"] == c and r["scenario"] == s]
            if not every:
                continue
            runs = [r for r in every if executed(r)]
            checks = {b.metric: _check_bound(b, runs, limits) for b in requirements.bounds}
            if requirements.success:
                checks["success"] = _check_success(runs)
            n_pass = sum(_run_passes(r, requirements, limits) for r in runs)
            entry = {"controller": c, "runs": len(every), "verdict": _verdict(n_pass, len(runs), len(every)),
                     "runs_passing": n_pass, "requirements": checks,
                     "objective": objective_summary(runs, requirements.objective, limits)}
            if len(runs) < len(every):
                entry["not_executed"] = len(every) - len(runs)
                entry["not_executed_reasons"] = list(dict.fromkeys(
                    str(r.get("failure_reason") or "no reason recorded") for r in every if not executed(r)))[:3]
            entry["decisive"] = _decisive(entry, requirements)
            entries.append(entry)
            if entry["verdict"] == "pass":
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


def _verdict(n_pass: int, n_executed: int, n_runs: int) -> str:
    """``pass`` / ``partial`` / ``fail`` over the executed runs; ``incomplete`` when every
    executed run passes but some runs never executed; ``not run`` when none executed."""
    if n_executed == 0:
        return NOT_RUN
    if n_pass == n_executed:
        return "pass" if n_executed == n_runs else INCOMPLETE
    return "fail" if n_pass == 0 else "partial"


def verdicts_of(config, rows: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """:func:`compute_verdicts` for an :class:`~experiments.config.ExperimentConfig`."""
    return compute_verdicts(config.name, config.requirements, [x.name for x in config.controllers],
                            [x.name for x in config.scenarios], rows, config.constraints.limits())
