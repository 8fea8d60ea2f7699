"""The seven sections of a report, each as the plain data its part of ``report.html`` shows.

Every builder takes the :class:`~reports.results.ExperimentResults` (and what earlier
sections produced) and returns dicts of text; figures go into a :class:`FigureBag` that hands
back the id of the ``<div>`` to draw them in.
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from cosim.protocol import STATUS_OK, STATUS_OK_RETRY
from reports import figures as fig
from reports import verdict_view
from reports.aggregate import NOT_CONFIGURED, NOT_SETTLED, RUN_FAILED, CellSummary, leader, summarize
from reports.display import UNDEFINED_MARKS, complex_text, flatten, fmt, margin_table, matrix_text, poles_array
from reports.results import ExperimentResults, Run

#: Metrics drawn as bar/box charts (section 4), when present in metrics.csv.
CHART_METRICS: tuple[str, ...] = (
    "cost_J", "effort_u2", "effort_abs", "u_variation", "settling_time_x", "settling_time_theta",
    "viol_force_time", "viol_track_time", "viol_angle_time", "viol_track_max", "viol_angle_max",
)
#: Runs per cell from which charts show distributions (boxes, ECDF) instead of mean ± spread.
DISTRIBUTION_MIN_SEEDS = 5
#: Percentiles of the shaded band in the all-runs trajectory envelopes.
ENVELOPE_BAND = (5.0, 95.0)
#: The metric whose Monte Carlo distribution is drawn as an ECDF, first one present.
DISTRIBUTION_METRICS: tuple[str, ...] = ("cost_J", "effort_u2", "settling_time_theta")


class FigureBag:
    """The figures of one page in drawing order; :meth:`add` returns the div id (or None)."""

    def __init__(self) -> None:
        self.items: list[tuple[str, dict]] = []
        self.lazy: set[str] = set()

    def add(self, figure: dict | None, lazy: bool = False) -> str | None:
        """Add ``figure``; a ``lazy`` one is drawn only when its ``<details>`` is opened."""
        if figure is None:
            return None
        fid = f"fig-{len(self.items)}"
        self.items.append((fid, figure))
        if lazy:
            self.lazy.add(fid)
        return fid


#: spellings of "no unit" in the metric definitions
DIMENSIONLESS = ("1", "-", "")


@dataclass(frozen=True)
class Context:
    """What every section needs: the results, metric definitions, names and colors."""

    results: ExperimentResults
    defs: dict[str, dict[str, str]]
    metrics: tuple[str, ...]
    colors: dict[str, str]
    cells: dict[str, dict[tuple[str, str], CellSummary]]

    def unit(self, metric: str) -> str:
        """Unit of ``metric`` as shown next to numbers and on axes; "" for a dimensionless one
        (the definitions spell it "1", which would read as a digit after a value)."""
        unit = self.defs.get(metric, {}).get("unit", "")
        return "" if unit in DIMENSIONLESS else unit


def make_context(results: ExperimentResults, defs: dict[str, dict[str, str]]) -> Context:
    """Metric order (definitions first, then other columns) and every cell's summary."""
    known = [m for m in defs if m in results.metric_columns]
    metrics = tuple(known + [m for m in results.metric_columns if m not in known])
    cells = {m: {(c, s): summarize(results, m, c, s) for c in results.controllers for s in results.scenarios}
             for m in metrics}
    return Context(results, defs, metrics, fig.colors_for(results.controllers), cells)


# ----------------------------------------------------------------------------- 1 headline

def headline(ctx: Context) -> dict[str, Any]:
    """The answer from the results' verdicts.json (:func:`reports.verdict_view.headline`)."""
    res = ctx.results
    means = {(m, c, s): cell.mean for m in ("viol_track_time", "viol_angle_time", "viol_force_time")
             if m in ctx.cells for (c, s), cell in ctx.cells[m].items()}
    units = {m: ctx.unit(m) for m in ctx.metrics}
    return verdict_view.headline(res.verdicts, units, ctx.colors, means)


def index_cells(results: ExperimentResults, href: str, defs: dict) -> dict[str, dict[str, Any]]:
    """The index matrix column of one experiment: controller -> verdict cell (see
    :func:`reports.verdict_view.index_cell`)."""
    units = {m: ("" if d.get("unit") in DIMENSIONLESS else str(d.get("unit", ""))) for m, d in defs.items()}
    out = {}
    for c in results.controllers:
        cell = verdict_view.index_cell(results.verdicts, c, href, units)
        if cell is not None:
            out[c] = cell
    return out


# ----------------------------------------------------------------------------- 2 metrics

def _table_cell(cell: CellSummary, best: bool, quantiles: bool = False) -> dict[str, Any]:
    """Text, sort value (NaN sorts last), flags and tooltip of one metrics-table cell.

    An undefined value shows its reason's mark (:data:`reports.display.UNDEFINED_MARKS`):
    "∞" never settled ("k/n settled" when some did), "—" limit not configured, "✕" run
    failed. With ``quantiles`` (a sweep, many runs per cell) the median and the 5–95 %
    range follow the mean, a never-settled run counting as +∞."""
    if cell.n_runs == 0:
        return {"text": "no run", "value": math.nan, "best": False, "failed": False, "title": "no run", "sub": ""}
    if cell.all_failed:
        return {"text": f"{UNDEFINED_MARKS[RUN_FAILED]} failed", "value": math.nan, "best": False, "failed": True,
                "title": "; ".join(cell.reasons), "sub": ""}
    notes = [f"{len(cell.values)} of {cell.n_runs} run(s) with a value"]
    sub = ""
    if not cell.values:
        reasons = sorted(cell.undefined, key=lambda k: -cell.undefined[k])
        why = reasons[0] if reasons else "n/a"
        mark = UNDEFINED_MARKS.get(why, "n/a")
        text = f"{mark} {why}" if why != "n/a" else "n/a"
        if why == NOT_SETTLED:
            text = f"{mark} 0/{cell.n_ok} settled"
        if why == NOT_CONFIGURED:
            text = f"{mark} no limit"
    else:
        text = fmt(cell.mean)
        if math.isfinite(cell.spread) and text != "n/a":
            text += f" ± {fmt(cell.spread, 2)}"
        if cell.n_unsettled:
            sub = f"{UNDEFINED_MARKS[NOT_SETTLED]} {cell.n_ok - cell.n_unsettled}/{cell.n_ok} settled"
        if quantiles:
            q = f"med {_q(cell.median)} [{_q(cell.q05)}–{_q(cell.q95)}]"
            sub = f"{q} · {sub}" if sub else q
    for why, k in cell.undefined.items():
        notes.append(f"{k} {why}")
    if cell.n_failed:
        notes.append(f"{cell.n_failed} failed: " + "; ".join(cell.reasons))
        text += f" {UNDEFINED_MARKS[RUN_FAILED]}{cell.n_failed}"
    return {"text": text, "value": cell.mean, "best": best, "failed": cell.n_failed > 0, "title": ", ".join(notes),
            "sub": sub}


def _q(v: float) -> str:
    return "∞" if v == math.inf else fmt(v, 3)


def metrics_table(ctx: Context) -> dict[str, Any]:
    """Rows (scenario, controller) × metric columns; best per scenario flagged; failures; every run."""
    res = ctx.results
    best: dict[tuple[str, str], str] = {}
    for m in ctx.metrics:
        for s in res.scenarios:
            v = leader(res, m, s, ctx.defs.get(m))
            if v is not None and not v.tie and v.runner_up is not None:
                best[(m, s)] = v.best
    rows = []
    for s in res.scenarios:
        for c in res.controllers:
            runs = res.runs_of(c, s)
            if not runs:
                continue
            n_ok = sum(r.success for r in runs)
            rows.append({"scenario": s, "controller": c, "runs": f"{n_ok}/{len(runs)}", "runs_value": n_ok,
                         "failed": n_ok < len(runs),
                         "cells": [_table_cell(ctx.cells[m][(c, s)], best.get((m, s)) == c,
                                               quantiles=len(runs) >= DISTRIBUTION_MIN_SEEDS) for m in ctx.metrics]})
    heads = [{"name": m, "unit": ctx.unit(m), "doc": ctx.defs.get(m, {}).get("doc", "")} for m in ctx.metrics]
    failures = [{"scenario": r.scenario, "controller": r.controller, "seed": r.seed,
                 "sweep": _sweep_text(r), "reason": r.failure_reason or "no reason recorded"}
                for r in sorted((r for r in res.runs if not r.success), key=lambda r: (r.scenario, r.controller, r.order))]
    all_runs = []
    for r in sorted(res.runs, key=lambda r: (r.scenario, r.controller, r.order)):
        all_runs.append({"scenario": r.scenario, "controller": r.controller, "seed": r.seed, "success": r.success,
                         "sweep": _sweep_text(r), "reason": r.failure_reason,
                         "metric_cells": [(_run_text(r, m), r.metrics.get(m, math.nan)) for m in ctx.metrics]})
    return {"heads": heads, "rows": rows, "failures": failures, "all_runs": all_runs,
            "failures_have_sweep": any(f["sweep"] for f in failures)}


def _run_text(run: Run, metric: str) -> str:
    """One run's value, or the mark and reason of an undefined one."""
    v = run.metrics.get(metric, math.nan)
    if math.isfinite(v):
        return fmt(v, 6)
    from reports.aggregate import undefined_reason

    why = undefined_reason(run, metric)
    return f"{UNDEFINED_MARKS.get(why, '')} {why}".strip()


def _sweep_text(run) -> str:
    """The sweep draw of a run and its drawn values, "" outside a sweep."""
    if not run.sweep:
        return ""
    values = ", ".join(f"{k} = {fmt(v) if isinstance(v, (int, float)) else v}" for k, v in run.sweep.items())
    return f"draw {run.sweep_index}: {values}"


# ----------------------------------------------------------------------------- 3 trajectories

def constraint_bounds(results: ExperimentResults) -> fig.Bounds:
    """The force, track and angle limits from experiment.json ``constraints``, with the names
    of the variables they limit (experiment.json ``plant``) and their units (definitions.json,
    the units of ``viol_<bound>_max``)."""
    c = results.config.get("constraints") or {}
    plant = results.config.get("plant") or {}
    plant = plant if isinstance(plant, dict) else {}
    defs = results.definitions if isinstance(results.definitions, dict) else {}
    names = {k: plant.get(r) for k, r in (("u_max", "input"), ("track", "position"), ("angle", "angle"))
             if isinstance(plant.get(r), str)}
    units = {k: str((defs.get(f"viol_{c}_max") or {}).get("unit", ""))
             for k, c in (("u_max", "force"), ("track", "track"), ("angle", "angle"))}

    def num(key):
        v = c.get(key) if isinstance(c, dict) else None
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None

    tol = num("violation_tolerance")
    return fig.Bounds(u_max=num("force"), track=num("track"), angle=num("angle"),
                      tolerance=1e-6 if tol is None else tol, names=names, units=units)


def shown_runs(results: ExperimentResults, scenario: str) -> list[fig.ShownRun]:
    """The first run (sweep draw 0, lowest seed) of each controller in ``scenario``."""
    return [runs[0] for runs in seed_runs(results, scenario).values() if runs]


def seed_runs(results: ExperimentResults, scenario: str) -> dict[str, list[fig.ShownRun]]:
    """Every seed of the first sweep draw of each controller in ``scenario``, seed order."""
    out: dict[str, list[fig.ShownRun]] = {}
    for c in results.controllers:
        runs = sorted(results.runs_of(c, scenario), key=lambda r: r.order)
        if not runs:
            continue
        first = runs[0].sweep_index
        shown = []
        for run in (r for r in runs if r.sweep_index == first):
            label = run.seed if not run.sweep else f"{run.seed}, sweep draw {run.sweep_index}"
            shown.append(fig.ShownRun(c, label, run.load_trajectory(), run.success, run.failure_reason))
        out[c] = shown
    return out


def _seed_order(seed: str) -> tuple:
    try:
        return (0, float(seed), seed)
    except ValueError:
        return (1, 0.0, seed)


def scenario_setpoints(results: ExperimentResults, scenario: str) -> list[tuple[float, float]]:
    """The scenario's position setpoint steps [(time [s], position)] from experiment.json."""
    for sc in results.config.get("scenarios", []) or []:
        if isinstance(sc, dict) and sc.get("name") == scenario:
            steps = []
            for step in sc.get("setpoints") or []:
                try:
                    pair = (step["time"], step["value"]) if isinstance(step, dict) else (step[0], step[1])
                    steps.append((float(pair[0]), float(pair[1])))
                except (TypeError, ValueError, IndexError, KeyError):
                    continue
            return steps
    return []


def trajectories(ctx: Context, figures: FigureBag) -> tuple[list[dict[str, Any]], fig.Bounds, list]:
    """Per scenario: the trajectory and estimate figures; also the bounds and trajectories drawn."""
    bounds = constraint_bounds(ctx.results)
    views, drawn = [], []
    for s in ctx.results.scenarios:
        per_controller = seed_runs(ctx.results, s)
        shown = [runs[0] for runs in per_controller.values() if runs]
        drawn += [r.trajectory for r in shown if r.trajectory is not None]
        missing = [r.controller for r in shown if r.trajectory is None]
        setpoints = scenario_setpoints(ctx.results, s)
        summary_id = figures.add(fig.trajectory_summary_figure(s, per_controller, ctx.colors, bounds, setpoints)) \
            if len(missing) < len(shown) else None
        every = [r for runs in per_controller.values() for r in runs]
        traj_id = figures.add(fig.trajectory_figure(f"every seed, {s}", every, ctx.colors, bounds,
                                                    setpoints=setpoints), lazy=True) \
            if len(missing) < len(shown) else None
        has_pred = any(r.trajectory is not None and isinstance(r.trajectory.meta.get("predictions"), list)
                       for r in shown)
        views.append({"name": s, "summary": summary_id, "traj": traj_id,
                      "n_every": len(every), "est": figures.add(fig.estimate_figure(s, shown, ctx.colors)),
                      "missing": missing, "has_pred": has_pred,
                      "seeds": sorted({str(r.seed).split(",")[0] for r in every}, key=_seed_order),
                      "draw": next((str(r.seed).split(", ", 1)[1] for r in every if ", " in str(r.seed)), "")})
    return views, bounds, drawn


# ----------------------------------------------------------------------------- 4 charts

def charts(ctx: Context, figures: FigureBag) -> dict[str, Any]:
    """Bar (few seeds) or box (many) charts of CHART_METRICS, and ECDFs for Monte Carlo cells."""
    res = ctx.results
    max_seeds = max((len(res.runs_of(c, s)) for c in res.controllers for s in res.scenarios), default=0)
    box = max_seeds >= DISTRIBUTION_MIN_SEEDS
    ids, quiet = [], []
    for m in CHART_METRICS:
        if m not in ctx.cells:
            continue
        vals = [v for cell in ctx.cells[m].values() for v in cell.values]
        if not vals:
            quiet.append(f"{m}: n/a in every run")
        elif all(v == 0 for v in vals):
            quiet.append(f"{m} = 0 in every run")
        else:
            ids.append(figures.add(fig.metric_chart(m, ctx.unit(m), res.scenarios, res.controllers,
                                                    ctx.cells[m], ctx.colors, box)))
    distributions, envelope_ids = [], []
    metric = next((m for m in DISTRIBUTION_METRICS if m in ctx.cells), None)
    if box and metric:
        for s in res.scenarios:
            if max(len(res.runs_of(c, s)) for c in res.controllers) >= DISTRIBUTION_MIN_SEEDS:
                distributions.append(figures.add(fig.ecdf_figure(metric, ctx.unit(metric), s, res.controllers,
                                                                 ctx.cells[metric], ctx.colors)))
        for s in res.scenarios:
            if max(len(res.runs_of(c, s)) for c in res.controllers) >= DISTRIBUTION_MIN_SEEDS:
                envelopes = {c: _envelopes(res.runs_of(c, s)) for c in res.controllers}
                envelopes = {c: e for c, e in envelopes.items() if e}
                if envelopes:
                    first = next((r for c in res.controllers for r in res.runs_of(c, s)), None)
                    envelope_ids.append(figures.add(fig.envelope_figure(
                        s, envelopes, ctx.colors, ENVELOPE_BAND, first.load_trajectory() if first else None)))
    return {"ids": ids, "quiet": quiet, "distributions": distributions, "envelopes": envelope_ids, "box": box,
            "max_seeds": max_seeds}


#: The trade-off plots: (y metric, x metric candidates, first present wins), lower is better.
TRADEOFFS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("effort_u2", ("settling_time_x", "settling_time_theta")),
    ("cost_J", ("viol_track_max", "viol_angle_max", "viol_force_max")),
)


def _tradeoff_x(ctx: Context, candidates: tuple[str, ...]) -> str | None:
    """The x metric of a trade-off: the first candidate a requirement bounds, else the first
    that is not 0 in some run (a settling time that never settles counts); None when every
    candidate is undefined or 0 everywhere (nothing to trade)."""
    reqs = ctx.results.verdicts.get("requirements") or {} if ctx.results.verdicts else {}
    present = [m for m in candidates if m in ctx.cells]
    for m in present:
        if m in reqs:
            return m
    for m in present:
        if any(any(v != 0 for v in cell.values) or cell.n_unsettled for cell in ctx.cells[m].values()):
            return m
    return None


def tradeoffs(ctx: Context, figures: FigureBag) -> list[dict[str, Any]]:
    """Per scenario, effort against settling time and cost against the worst violation: a
    dot per successful run, each controller's median (never-settled as +∞) and the Pareto
    front of the medians."""
    res = ctx.results
    duration = res.config.get("duration")
    cap = float(duration) if isinstance(duration, (int, float)) and not isinstance(duration, bool) else None
    out = []
    for s in res.scenarios:
        ids, quiet = [], []
        for y_metric, candidates in TRADEOFFS:
            x_metric = _tradeoff_x(ctx, candidates)
            if x_metric is None or y_metric not in ctx.cells:
                quiet.append(f"{y_metric} against {' / '.join(candidates)}: 0 or n/a in every run, nothing to trade")
                continue
            points, medians = {}, {}
            for c in res.controllers:
                pts = []
                for r in sorted(res.runs_of(c, s), key=lambda r: r.order):
                    if not r.success:
                        continue
                    x, y = r.metrics.get(x_metric, math.nan), r.metrics.get(y_metric, math.nan)
                    if math.isnan(x) and NOT_SETTLED == _why(r, x_metric):
                        x = math.inf
                    label = f"seed {r.seed}" + (f", draw {r.sweep_index}" if r.sweep else "")
                    pts.append(fig.TradeoffPoint(float(x), float(y), label))
                if pts:
                    points[c] = pts
                    mx, my = ctx.cells[x_metric][(c, s)].median, ctx.cells[y_metric][(c, s)].median
                    if not math.isnan(mx) and not math.isnan(my):
                        medians[c] = (mx, my)
            if not points:
                continue
            ids.append(figures.add(fig.tradeoff_figure(f"{y_metric} against {x_metric} — {s}", x_metric,
                                                       ctx.unit(x_metric), y_metric, ctx.unit(y_metric),
                                                       points, medians, ctx.colors, x_cap=cap)))
        if ids or quiet:
            out.append({"scenario": s, "ids": ids, "quiet": quiet})
    return out


def _why(run: Run, metric: str) -> str:
    from reports.aggregate import undefined_reason

    return undefined_reason(run, metric)


def _envelopes(runs: Sequence[Run]) -> dict[str, fig.Envelope]:
    """Percentiles over ``runs`` of cart position and pole angle on the longest time grid;
    runs that stopped early count only while they ran."""
    trajs = [t for t in (r.load_trajectory() for r in runs) if t is not None and len(t.t)]
    if len(trajs) < 2:
        return {}
    longest = max(trajs, key=lambda t: len(t.t))
    k = len(longest.t)
    out = {}
    for role in ("position", "angle"):
        stack = np.full((len(trajs), k), np.nan)
        for i, traj in enumerate(trajs):
            y = fig.state_column(traj, role)
            if y is not None and np.allclose(traj.t, longest.t[:len(traj.t)]):
                stack[i, :len(y)] = y
        if np.all(np.isnan(stack)):
            continue
        with warnings.catch_warnings():  # all-NaN columns (every run stopped) stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            lo, med, hi = np.nanpercentile(stack, [ENVELOPE_BAND[0], 50.0, ENVELOPE_BAND[1]], axis=0)
        out[role] = fig.Envelope(np.asarray(longest.t, dtype=float), lo, med, hi, len(trajs))
    return out


# ----------------------------------------------------------------------------- 5 solver time

def control_period_s(results: ExperimentResults, drawn: Sequence[Any] = ()) -> float | None:
    """The controller period [s] from the config, else from the first trajectory's t_ctrl."""
    p = results.config.get("control_period")
    if isinstance(p, (int, float)) and not isinstance(p, bool) and p > 0:
        return float(p)
    for traj in drawn:
        if len(traj.t_ctrl) > 1:
            return float(np.median(np.diff(traj.t_ctrl)))
    return None


def solver_records(runs: Sequence[Run]) -> tuple[np.ndarray, dict[str, int]]:
    """Every controller step of ``runs``: solve times [ms] and the count of each status
    (from the trajectories' ``solve_time`` and ``status`` arrays)."""
    parts, statuses = [], {}
    for run in runs:
        if run.trajectory_path is None:
            continue
        try:
            with np.load(run.trajectory_path.with_suffix(".npz"), allow_pickle=False) as data:
                parts.append(np.asarray(data["solve_time"], dtype=float).reshape(-1) * 1e3)
                names, counts = np.unique(np.asarray(data["status"]).astype(str), return_counts=True)
        except (OSError, KeyError, ValueError):
            continue
        for name, count in zip(names, counts):
            statuses[str(name)] = statuses.get(str(name), 0) + int(count)
    return (np.concatenate(parts) if parts else np.array([])), statuses


def solver(ctx: Context, figures: FigureBag, drawn: Sequence[Any]) -> dict[str, Any]:
    """Histogram of solve times per controller against the period, and a summary table."""
    period = control_period_s(ctx.results, drawn)
    period_ms = None if period is None else period * 1e3
    records = {c: solver_records(ctx.results.runs_of(c)) for c in ctx.results.controllers}
    samples = {c: rec[0] for c, rec in records.items()}
    fid = figures.add(fig.solve_time_figure(samples, ctx.colors, period_ms)) \
        if any(v.size for v in samples.values()) else None
    rows = []
    for c, v in samples.items():
        v = v[np.isfinite(v)]
        statuses = sorted(records[c][1].items(), key=lambda kv: (-kv[1], kv[0]))
        rows.append({"controller": c, "n": int(v.size),
                     "statuses": ", ".join(f"{name} {count}" for name, count in statuses) or "n/a",
                     "not_ok": any(name not in SOLVED_STATUSES for name, _ in statuses),
                     "median": fmt(np.median(v)) if v.size else "n/a",
                     "p95": fmt(np.percentile(v, 95)) if v.size else "n/a",
                     "max": fmt(v.max()) if v.size else "n/a",
                     "misses": int(np.sum(v > period_ms)) if (v.size and period_ms) else "n/a"})
    return {"id": fid, "rows": rows, "period_ms": None if period_ms is None else fmt(period_ms)}


#: Step statuses whose move came from a converged solver (primary or retry): not failures.
SOLVED_STATUSES = (STATUS_OK, STATUS_OK_RETRY)


# ----------------------------------------------------------------------------- 6 designs

def is_discrete(entry: dict, poles: np.ndarray) -> bool:
    """Whether a design's poles are z-plane poles: an explicit ``dt`` > 0, else all poles in
    the closed unit disc with one in the right half plane (impossible for a stable s-plane design)."""
    dt = entry.get("dt")
    if isinstance(dt, (int, float)) and not isinstance(dt, bool):
        return dt > 0
    return bool(np.all(np.abs(poles) <= 1 + 1e-9) and np.any(poles.real > 0))


def _design_card(name: str, entry: dict, nyquist_id: str | None = None) -> dict[str, Any]:
    gains = entry.get("gains") if isinstance(entry.get("gains"), dict) else {}
    margins = entry.get("margins") if isinstance(entry.get("margins"), dict) else {}
    poles = poles_array(entry.get("poles"))
    estimator = poles_array(entry.get("estimator_poles"))
    extra = {k: v for k, v in entry.items()
             if k not in ("kind", "gains", "margins", "poles", "estimator_poles", "nyquist")}
    return {"name": name, "kind": str(entry.get("kind", "")),
            "gains": [(k, matrix_text(v)) for k, v in gains.items()],
            "poles": [] if poles is None else [complex_text(p) for p in poles],
            "estimator_poles": [] if estimator is None else [complex_text(p) for p in estimator],
            "margins": margin_table(margins), "extra": flatten(extra), "nyquist_id": nyquist_id}


def designs(ctx: Context, figures: FigureBag) -> dict[str, Any]:
    """A card per design (controller order) with the Nyquist plot of its sampled loop where one
    was recorded, and pole maps (s-plane and z-plane as recorded)."""
    order = {c: i for i, c in enumerate(ctx.results.controllers)}
    items = sorted(((n, e) for n, e in ctx.results.designs.items() if isinstance(e, dict)),
                   key=lambda ne: (order.get(ne[0], len(order)), ne[0]))
    planes: dict[bool, dict[str, np.ndarray]] = {False: {}, True: {}}
    for name, entry in items:
        for key, label in (("poles", name), ("estimator_poles", f"{name} estimator")):
            p = poles_array(entry.get(key))
            if p is not None:
                planes[is_discrete(entry, p)][label] = p
    colors = fig.colors_for([n for n, _ in items])
    colors.update(ctx.colors)
    pole_ids = [figures.add(fig.poles_figure(planes[d], colors, discrete=d)) for d in (False, True) if planes[d]]
    cards = [_design_card(n, e, figures.add(fig.nyquist_figure(n, e.get("nyquist"), colors.get(n))))
             for n, e in items]
    return {"cards": cards, "pole_ids": pole_ids}


# ----------------------------------------------------------------------------- 7 provenance

def _machine_text(machine: Any) -> str:
    if isinstance(machine, dict):
        return ", ".join(f"{k}: {v}" for k, v in machine.items()) or "n/a"
    return str(machine) if machine else "n/a"


def _yes_no(v: Any) -> str:
    if isinstance(v, bool):
        return "yes (uncommitted changes)" if v else "no"
    return "n/a"


_PROVENANCE_SHOWN = ("fmu", "git_commit", "git_dirty", "date", "machine", "python", "wall_time_s", "command",
                     "packages")


def provenance(results: ExperimentResults) -> dict[str, Any]:
    """Reproduce command, FMU and hash, git state, date, machine, run time, versions, config."""
    prov = results.provenance
    fmu = prov.get("fmu") if isinstance(prov.get("fmu"), dict) else {}
    source = results.config.get("source")
    command = prov.get("command") or (
        f"python -m experiments run {source} --out build/results" if source else "n/a")
    wall = prov.get("wall_time_s")
    return {
        "fmu_name": Path(str(fmu["path"])).name if fmu.get("path") else "n/a",
        "fmu_path": fmu.get("path") or "n/a",
        "fmu_sha256": fmu.get("sha256") or "n/a",
        "git_commit": prov.get("git_commit") or "n/a",
        "git_dirty": _yes_no(prov.get("git_dirty")),
        "date": prov.get("date") or "n/a",
        "machine": _machine_text(prov.get("machine")),
        "python": prov.get("python") or "n/a",
        "wall_time": f"{fmt(wall)} s" if isinstance(wall, (int, float)) and not isinstance(wall, bool) else "n/a",
        "command": command,
        "source": source or "n/a",
        "packages": sorted((str(k), str(v)) for k, v in (prov.get("packages") or {}).items()),
        "other": flatten({k: v for k, v in prov.items() if k not in _PROVENANCE_SHOWN}),
        "config_json": json.dumps(results.config, indent=2, default=str) if results.config else "n/a",
    }
