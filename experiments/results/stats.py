"""How stored runs are summarized and compared: undefined values, quantiles, ties and ranks.

The verdicts of the runner, the reports and the comparison of two result sets all use these,
so a never-settled run, a quantile or a tie means the same everywhere:

* **Undefined values.** Every NaN metric of a stored row has one reason
  (:func:`undefined_reason`): ``not settled`` (a settling time still outside its band at the
  end), ``not configured`` (a violation metric of a limit the file does not set), ``no such
  role`` (a metric of a role the plant does not have), ``run failed``. In a requirement, a
  ranking or a quantile a never-settled value counts as +∞ (:func:`run_value`), so a
  controller that rarely settles cannot look fast; the other undefined values are left out
  and counted.
* **Quantiles** (:func:`quantile`): linear interpolation between order statistics; +∞ when
  the quantile falls among the never-settled runs.
* **Ties and ranks** (:func:`tied`, :func:`rank`): two summaries tie when their medians are
  equal, differ by no more than the larger seeds' spread, or by less than :data:`TIE_RTOL`
  of the larger magnitude; a ranking is a list of groups of ties, best first, each led by
  its best member and holding the members tied *with that leader*.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import numpy as np

from experiments.metrics import (
    NO_SUCH_ROLE, NOT_CONFIGURED, NOT_SETTLED, RUN_FAILED, UNDEFINED_REASONS, row_roles,
    undefined_reason as _undefined_reason, undefined_reasons,
)

__all__ = ["NO_SUCH_ROLE", "NOT_CONFIGURED", "NOT_SETTLED", "RUN_FAILED", "UNDEFINED_REASONS", "QUANTILES",
           "TIE_RTOL", "objective_summary", "quantile", "rank", "run_value", "seed_spread", "tied",
           "undefined_reason", "undefined_reasons"]

#: Two summaries whose medians differ by less than this fraction of the larger magnitude are
#: tied (besides ties within the seeds' spread).
TIE_RTOL = 0.01
#: Quantiles reported with a median and a mean.
QUANTILES = (0.05, 0.25, 0.75, 0.95)


def undefined_reason(row: Mapping[str, Any], metric: str, limits: Mapping[str, float | None]) -> str | None:
    """Why ``metric`` of the stored ``row`` is undefined (None when it is a number).

    limits : the experiment's ``force``, ``track``, ``angle`` limits (None = not configured)
    """
    return _undefined_reason(metric, float(row.get(metric, math.nan)), success=bool(row["success"]),
                             limits=dict(limits), roles=row_roles(dict(row)), kind=row.get("kind"),
                             failure_reason=str(row.get("failure_reason", "")))


def run_value(row: Mapping[str, Any], metric: str, limits: Mapping[str, float | None]) -> tuple[float, str | None]:
    """(value, reason): the metric of one run as requirements, rankings and quantiles see it.

    A defined value is returned as is (reason None); a never-settled settling time is
    (+∞, ``not settled``); any other undefined value is (NaN, its reason).
    """
    value = float(row.get(metric, math.nan))
    reason = undefined_reason(row, metric, limits)
    if reason == NOT_SETTLED:
        return math.inf, reason
    return value, reason


def quantile(values: Sequence[float] | np.ndarray, q: float) -> float:
    """The ``q`` quantile (linear interpolation between order statistics) of ``values``, which
    may hold +∞ (never settled): +∞ when it falls among the infinite values; NaN when empty."""
    v = np.sort(np.asarray(values, dtype=float))
    if v.size == 0:
        return math.nan
    pos = q * (v.size - 1)
    lo, hi = int(math.floor(pos)), int(math.ceil(pos))
    if lo == hi or v[lo] == v[hi]:
        return float(v[lo])
    if not math.isfinite(v[hi]):
        return math.inf
    return float(v[lo] + (pos - lo) * (v[hi] - v[lo]))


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
    """``{"metric", "n", "undefined", "median", "mean", "q05", "q25", "q75", "q95", "spread"}``
    of ``metric`` over ``rows`` (never settled as +∞, other undefined values left out and
    counted in ``undefined``)."""
    vals = [run_value(r, metric, limits)[0] for r in rows]
    defined = np.asarray([v for v in vals if not math.isnan(v)], dtype=float)
    out: dict[str, Any] = {"metric": metric, "n": int(defined.size), "undefined": len(vals) - int(defined.size)}
    out["median"] = quantile(defined, 0.5)
    out["mean"] = float(np.mean(defined)) if defined.size else math.nan
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = quantile(defined, q)
    out["spread"] = seed_spread(rows, metric, limits)
    return out


def tied(a: Mapping[str, float], b: Mapping[str, float], rtol: float = TIE_RTOL) -> bool:
    """Whether two summaries (``{"median", "spread"}``) tie: equal medians (also both +∞), a
    difference within the larger of the two spreads, or below ``rtol`` of the larger magnitude."""
    x, y = a["median"], b["median"]
    if x == y:
        return True
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    d = abs(x - y)
    spread = max(s for s in (a.get("spread", 0.0), b.get("spread", 0.0), 0.0) if math.isfinite(s))
    return d <= spread or d < rtol * max(abs(x), abs(y))


def rank(summaries: Mapping[str, Mapping[str, float]], rtol: float = TIE_RTOL) -> list[list[str]]:
    """Names (name -> ``{"median", "spread"}``, lower median is better) as groups of ties,
    best first; each group is led by its best member and holds those tied with that leader
    (NaN medians last, each alone)."""
    def key(c: str) -> tuple:
        m = summaries[c]["median"]
        return (math.isnan(m), 0.0 if math.isnan(m) else m)

    groups: list[list[str]] = []
    for c in sorted(summaries, key=key):
        if groups and tied(summaries[groups[-1][0]], summaries[c], rtol):
            groups[-1].append(c)
        else:
            groups.append([c])
    return groups
