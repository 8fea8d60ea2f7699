"""Render results folders into self-contained HTML reports and an index.

``build_reports(paths, out_dir)`` reads each experiment folder (:mod:`reports.results`),
aggregates its metrics over seeds (:mod:`reports.aggregate`), draws its figures
(:mod:`reports.figures`) and fills the Jinja2 templates of ``reports/templates/``. The plotly.js
bundle of the installed plotly package is embedded once per file, so a report opens from the
file system without network.
"""

from __future__ import annotations

import html
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import jinja2
import numpy as np

from reports import figures as fig
from reports.aggregate import KEY_METRICS, CellSummary, ranking, score, summarize, verdict
from reports.results import ExperimentResults, Run, find_experiment_dirs, load_experiment

TEMPLATES = Path(__file__).parent / "templates"

#: Metrics drawn as bar/box charts (section 4), when present in metrics.csv.
CHART_METRICS: tuple[str, ...] = (
    "cost_J", "effort_u2", "effort_abs", "u_variation", "settling_time_x", "settling_time_theta",
    "viol_force_time", "viol_track_time", "viol_angle_time", "viol_track_max", "viol_angle_max",
)
#: Seeds per cell from which charts show distributions (boxes, ECDF) instead of mean ± spread.
DISTRIBUTION_MIN_SEEDS = 5


def metric_definitions() -> dict[str, dict[str, str]]:
    """Metric name -> {"unit", "doc"} from :func:`experiments.metrics.metric_definitions`,
    or an empty dict when the experiments package does not provide it."""
    try:
        from experiments.metrics import metric_definitions as defs
    except ImportError:
        return {}
    try:
        out = defs()
    except Exception:  # a broken definition table must not stop the reports
        return {}
    return {str(k): dict(v) for k, v in out.items()}


def fmt(value: float, digits: int = 4) -> str:
    """A number with ``digits`` significant digits, or "n/a" when it is not finite."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "n/a"
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"


def constraint_bounds(results: ExperimentResults) -> fig.Bounds:
    """Force [N], track [m] and angle [rad] limits from experiment.json ``constraints``."""
    c = results.config.get("constraints") or {}

    def num(key):
        v = c.get(key) if isinstance(c, dict) else None
        return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None

    return fig.Bounds(force=num("force"), track=num("track"), angle=num("angle"))


def control_period_s(results: ExperimentResults, trajectories: Sequence[Any] = ()) -> float | None:
    """The controller period [s] from the config, else from the first trajectory's t_ctrl."""
    p = results.config.get("control_period")
    if isinstance(p, (int, float)) and p > 0:
        return float(p)
    for traj in trajectories:
        if traj is not None and len(traj.t_ctrl) > 1:
            return float(np.median(np.diff(traj.t_ctrl)))
    return None


# ----------------------------------------------------------------------------- table model

@dataclass(frozen=True)
class TableCell:
    text: str
    value: float  # sort key (NaN sorts last)
    best: bool
    failed: bool
    title: str


def _cell(cell: CellSummary, best: bool) -> TableCell:
    if cell.n_runs == 0:
        return TableCell("—", math.nan, False, False, "no run")
    if cell.all_failed:
        return TableCell("failed", math.nan, False, True, "; ".join(cell.reasons))
    text = fmt(cell.mean)
    if math.isfinite(cell.spread) and text != "n/a":
        text += f" ± {fmt(cell.spread, 2)}"
    notes = [f"{len(cell.values)} seed(s)"]
    if cell.n_nan:
        notes.append(f"{cell.n_nan} n/a")
    if cell.n_failed:
        notes.append(f"{cell.n_failed} failed: " + "; ".join(cell.reasons))
        text += f" ⚠{cell.n_failed}"
    return TableCell(text, cell.mean, best, cell.n_failed > 0, ", ".join(notes))


def _ordered_metrics(results: ExperimentResults, defs: dict) -> list[str]:
    known = [m for m in defs if m in results.metric_columns]
    return known + [m for m in results.metric_columns if m not in known]


# ----------------------------------------------------------------------------- report

def _json_script(data: Any) -> str:
    """JSON safe to place inside a <script> element."""
    text = json.dumps(data, separators=(",", ":"), allow_nan=False, ensure_ascii=False, default=_json_default)
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating,)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def _finite_json(obj):
    """Replace NaN/inf floats by None, recursively (plotly treats null as a gap)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


class _Figures:
    """Collects figures for one page; each gets a div id."""

    def __init__(self) -> None:
        self.items: list[tuple[str, dict]] = []

    def add(self, figure: dict | None) -> str | None:
        if figure is None:
            return None
        fid = f"fig-{len(self.items)}"
        self.items.append((fid, _finite_json(figure)))
        return fid


def _shown_runs(results: ExperimentResults, scenario: str) -> tuple[list[fig.ShownRun], dict[str, str]]:
    """First seed (in seed order) of each controller in ``scenario``, with its trajectory."""
    shown, seeds = [], {}
    for c in results.controllers:
        runs = sorted(results.runs_of(c, scenario), key=lambda r: r.order)
        if not runs:
            continue
        run = runs[0]
        seeds[c] = run.seed if not run.sweep else f"{run.seed}, sweep draw {run.sweep_index}"
        shown.append(fig.ShownRun(c, run.seed, run.load_trajectory(), run.success, run.failure_reason))
    return shown, seeds


def _seed_order(seed: str):
    try:
        return (0, float(seed))
    except ValueError:
        return (1, seed)


def _solve_times_ms(runs: Sequence[Run]) -> np.ndarray:
    parts = []
    for run in runs:
        if run.trajectory_path is None:
            continue
        npz = run.trajectory_path.with_suffix(".npz")
        try:
            with np.load(npz, allow_pickle=False) as data:
                parts.append(np.asarray(data["solve_time"], dtype=float).reshape(-1) * 1e3)
        except (OSError, KeyError, ValueError):
            continue
    return np.concatenate(parts) if parts else np.array([])


def _poles(entry: dict, key: str) -> np.ndarray | None:
    p = entry.get(key)
    if not isinstance(p, list) or not p:
        return None
    try:
        arr = np.asarray(p, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.ndim == 2 and arr.shape[1] == 2:
        return arr[:, 0] + 1j * arr[:, 1]
    if arr.ndim == 1:
        return arr.astype(complex)
    return None


def _matrix_text(value: Any) -> str:
    """A gain or other numeric array as rows of 4-significant-digit numbers."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return html.escape(json.dumps(value, default=str))
    if arr.ndim == 0:
        return fmt(arr)
    arr = np.atleast_2d(arr)
    if arr.ndim > 2:
        return html.escape(json.dumps(value, default=str))
    return "\n".join("[" + ", ".join(fmt(v) for v in row) + "]" for row in arr)


def _design_view(name: str, entry: dict) -> dict[str, Any]:
    gains = entry.get("gains") if isinstance(entry.get("gains"), dict) else {}
    margins = entry.get("margins") if isinstance(entry.get("margins"), dict) else {}
    poles = _poles(entry, "poles")
    estimator = _poles(entry, "estimator_poles")
    extra = {k: v for k, v in entry.items() if k not in ("kind", "gains", "margins", "poles", "estimator_poles")}
    return {
        "name": name,
        "kind": str(entry.get("kind", "")),
        "gains": [(k, _matrix_text(v)) for k, v in gains.items()],
        "poles": [] if poles is None else [_complex_text(p) for p in poles],  # one per line
        "estimator_poles": [] if estimator is None else [_complex_text(p) for p in estimator],
        "margins": _margin_table(margins),
        "extra": _flatten(extra),
    }


def _margin_table(margins: dict) -> dict[str, Any]:
    """Margins as a table: one column per variant (e.g. continuous, sampled), one row per
    quantity, when ``margins`` is {variant: {quantity: value}}; else one "value" column."""
    variants = [k for k, v in margins.items() if isinstance(v, dict) and _special_float(v) is None]
    if variants and len(variants) == len(margins):
        quantities: list[str] = []
        for v in variants:
            quantities += [q for q in margins[v] if q not in quantities]
        cells = {v: dict(_flatten({q: margins[v][q] for q in margins[v]})) for v in variants}
        rows = [(q, [cells[v].get(q, "n/a") for v in variants]) for q in quantities]
        return {"columns": variants, "rows": rows}
    return {"columns": ["value"], "rows": [(k, [v]) for k, v in _flatten(margins)]}


def _complex_text(p: complex) -> str:
    if abs(p.imag) < 1e-12 * max(1.0, abs(p.real)):
        return fmt(p.real)
    return f"{fmt(p.real)} {'+' if p.imag >= 0 else '−'} {fmt(abs(p.imag))}j"


def _special_float(v: Any) -> float | None:
    """The runner's JSON spelling of a non-finite number, ``{"float": "inf"}``, as a float."""
    if isinstance(v, dict) and set(v) == {"float"}:
        try:
            return float(v["float"])
        except (TypeError, ValueError):
            return None
    return None


def _flatten(d: Any, prefix: str = "") -> list[tuple[str, str]]:
    """Nested dicts as (dotted key, display text) rows; numbers formatted, lists as matrices."""
    rows: list[tuple[str, str]] = []
    if not isinstance(d, dict):
        return rows
    for k, v in d.items():
        key = f"{prefix}{k}"
        special = _special_float(v)
        if special is not None:
            rows.append((key, "∞" if special == math.inf else "−∞" if special == -math.inf else "n/a"))
        elif isinstance(v, dict):
            rows += _flatten(v, key + ".")
        elif isinstance(v, bool) or v is None or isinstance(v, str):
            rows.append((key, "n/a" if v is None else str(v)))
        elif isinstance(v, (int, float)):
            rows.append((key, fmt(v)))
        else:
            rows.append((key, _matrix_text(v)))
    return rows


def _percent(fraction: float) -> str:
    """|fraction| as a percentage: whole percent from 10 %, two significant digits below."""
    p = abs(fraction) * 100
    if p < 0.01:
        return "< 0.01 %"
    return f"{p:.0f} %" if p >= 10 else f"{p:.2g} %"


def _headline(results: ExperimentResults, defs: dict) -> dict[str, Any]:
    """Per scenario and key metric: the best controller, its value and its margin."""
    metrics = [m for m in KEY_METRICS if m in results.metric_columns
               and any(math.isfinite(r.metrics.get(m, math.nan)) for r in results.runs)]
    rows = []
    for s in results.scenarios:
        runs = results.runs_of(scenario=s)
        failures = [r for r in runs if not r.success]
        if runs and len(failures) == len(runs):
            reasons = list(dict.fromkeys(r.failure_reason or "no reason recorded" for r in failures))
            rows.append({"scenario": s, "cells": [], "n_failed": len(failures), "failed_by": "",
                         "all_failed": "every run failed: " + "; ".join(reasons[:3])
                         + (f" (+{len(reasons) - 3} more)" if len(reasons) > 3 else "")})
            continue
        cells = []
        for m in metrics:
            unit = defs.get(m, {}).get("unit", "")
            ranked = ranking(results, m, s, defs.get(m))
            v = verdict(results, m, s, defs.get(m))
            if v is None:
                cells.append({"best": None, "detail": "no successful run with a value"})
                continue
            present = {r.controller for r in runs}
            if len(ranked) > 1 and len(ranked) == len(present) and all(
                    score(m, x) == score(m, ranked[0][1]) for _, x in ranked):
                cells.append({"best": None, "text": "all equal", "detail": f"{fmt(v.best_value)} {unit}".strip()})
                continue
            if v.runner_up is None:
                others_failed = any(r.controller != v.best and not r.success for r in runs)
                detail = "the only controller without a failed run" if others_failed else "only controller with a value"
            elif v.tie:
                detail = f"tied with {v.runner_up} ({fmt(v.runner_up_value)})"
            elif math.isfinite(v.relative):
                detail = f"{_percent(v.relative)} better than {v.runner_up} ({fmt(v.runner_up_value)})"
            else:
                detail = f"next: {v.runner_up} ({fmt(v.runner_up_value)})"
            cells.append({"best": v.best, "value": fmt(v.best_value), "unit": unit, "detail": detail,
                          "tie": v.tie})
        per_controller = [f"{c} {sum(not r.success for r in results.runs_of(c, s))}/{len(results.runs_of(c, s))}"
                          for c in results.controllers
                          if any(not r.success for r in results.runs_of(c, s))]
        rows.append({"scenario": s, "cells": cells, "n_failed": len(failures), "all_failed": "",
                     "failed_by": ", ".join(per_controller)})
    return {"metrics": metrics, "rows": rows}


def render_experiment(results: ExperimentResults, out_dir: Path, env: jinja2.Environment,
                      plotly_js: str) -> Path:
    """Write ``<out_dir>/<experiment>.html`` and return its path."""
    defs = metric_definitions()
    controllers = results.controllers
    scenarios = results.scenarios
    colors = fig.colors_for(controllers)
    metrics = _ordered_metrics(results, defs)
    figures = _Figures()

    # 2. metrics table: one row per (scenario, controller); best per scenario highlighted.
    cells: dict[str, dict[tuple[str, str], CellSummary]] = {
        m: {(c, s): summarize(results, m, c, s) for c in controllers for s in scenarios} for m in metrics}
    best: dict[tuple[str, str], str] = {}
    for m in metrics:
        for s in scenarios:
            v = verdict(results, m, s, defs.get(m))
            if v is not None and not v.tie and v.runner_up is not None:
                best[(m, s)] = v.best
    table_rows = []
    for s in scenarios:
        for c in controllers:
            runs = results.runs_of(c, s)
            if not runs:
                continue
            n_ok = sum(r.success for r in runs)
            table_rows.append({
                "scenario": s, "controller": c, "kind": results.kind_of(c),
                "runs": f"{n_ok}/{len(runs)}", "runs_value": n_ok, "failed": n_ok < len(runs),
                "cells": [_cell(cells[m][(c, s)], best.get((m, s)) == c) for m in metrics],
            })
    failures = sorted((r for r in results.runs if not r.success),
                      key=lambda r: (r.scenario, r.controller, r.order))
    metric_heads = [{"name": m, "unit": defs.get(m, {}).get("unit", ""),
                     "doc": defs.get(m, {}).get("doc", "")} for m in metrics]

    # 3. trajectories and estimates per scenario (first seed of each controller).
    bounds = constraint_bounds(results)
    first_trajs = []
    scenario_views = []
    for s in scenarios:
        shown, seeds = _shown_runs(results, s)
        first_trajs += [r.trajectory for r in shown]
        missing = [r.controller for r in shown if r.trajectory is None]
        traj_id = figures.add(fig.trajectory_figure(s, shown, colors, bounds)) if len(missing) < len(shown) else None
        est_id = figures.add(fig.estimate_figure(s, shown, colors))
        has_pred = any(r.trajectory is not None and isinstance(r.trajectory.meta.get("predictions"), list)
                       for r in shown)
        scenario_views.append({"name": s, "traj": traj_id, "est": est_id, "missing": missing,
                               "seeds": sorted(set(seeds.values()), key=_seed_order), "has_pred": has_pred})

    # 4. bar/box charts and Monte Carlo distributions.
    max_seeds = max((len(results.runs_of(c, s)) for c in controllers for s in scenarios), default=0)
    box = max_seeds >= DISTRIBUTION_MIN_SEEDS
    charts, quiet = [], []
    for m in CHART_METRICS:
        if m not in cells:
            continue
        vals = [v for cell in cells[m].values() for v in cell.values]
        unit = defs.get(m, {}).get("unit", "")
        if not vals:
            quiet.append(f"{m}: n/a in every run")
            continue
        if all(v == 0 for v in vals):
            quiet.append(f"{m} = 0 in every run")
            continue
        charts.append(figures.add(fig.metric_chart(m, unit, scenarios, controllers, cells[m], colors, box)))
    distributions = []
    if box:
        dist_metric = next((m for m in ("cost_J", "effort_u2", "settling_time_theta") if m in cells), None)
        if dist_metric:
            unit = defs.get(dist_metric, {}).get("unit", "")
            for s in scenarios:
                if max(len(results.runs_of(c, s)) for c in controllers) >= DISTRIBUTION_MIN_SEEDS:
                    distributions.append(figures.add(
                        fig.ecdf_figure(dist_metric, unit, s, controllers, cells[dist_metric], colors)))

    # 5. solver time against the period.
    period = control_period_s(results, first_trajs)
    samples = {c: _solve_times_ms(results.runs_of(c)) for c in controllers}
    solve_id = figures.add(fig.solve_time_figure(samples, colors, None if period is None else period * 1e3)) \
        if any(v.size for v in samples.values()) else None
    solve_rows = []
    for c in controllers:
        v = samples[c]
        v = v[np.isfinite(v)]
        solve_rows.append({
            "controller": c, "n": int(v.size),
            "median": fmt(np.median(v)) if v.size else "n/a",
            "p95": fmt(np.percentile(v, 95)) if v.size else "n/a",
            "max": fmt(v.max()) if v.size else "n/a",
            "misses": int(np.sum(v > period * 1e3)) if (v.size and period) else "n/a",
        })

    # 6. designs.
    order = {c: i for i, c in enumerate(controllers)}
    design_items = sorted(((n, e) for n, e in results.designs.items() if isinstance(e, dict)),
                          key=lambda ne: (order.get(ne[0], len(order)), ne[0]))
    designs = [_design_view(n, e) for n, e in design_items]
    cont: dict[str, np.ndarray] = {}
    disc: dict[str, np.ndarray] = {}
    for d, e in design_items:
        for key, label in (("poles", d), ("estimator_poles", f"{d} estimator")):
            p = _poles(e, key)
            if p is not None:
                (disc if _is_discrete(e, p) else cont)[label] = p
    design_colors = fig.colors_for(list(cont) + [d for d in disc if d not in cont])
    design_colors.update({d: colors[d] for d in colors})
    pole_figs = []
    if cont:
        pole_figs.append(figures.add(fig.poles_figure(cont, design_colors, discrete=False)))
    if disc:
        pole_figs.append(figures.add(fig.poles_figure(disc, design_colors, discrete=True)))

    # 7. provenance.
    prov = results.provenance
    fmu = prov.get("fmu") if isinstance(prov.get("fmu"), dict) else {}
    reproduce = prov.get("command") or (
        f"python -m experiments run {results.config.get('source', '<experiment file>')} --out build/results")
    provenance = {
        "fmu_name": Path(str(fmu.get("path"))).name if fmu.get("path") else "n/a",
        "fmu_path": fmu.get("path") or "n/a",
        "fmu_sha256": fmu.get("sha256") or "n/a",
        "git_commit": prov.get("git_commit") or "n/a",
        "git_dirty": _yes_no(prov.get("git_dirty")),
        "date": prov.get("date") or "n/a",
        "machine": _machine_text(prov.get("machine")),
        "python": prov.get("python") or "n/a",
        "wall_time": (fmt(prov["wall_time_s"]) + " s") if isinstance(prov.get("wall_time_s"), (int, float)) else "n/a",
        "command": reproduce,
        "source": results.config.get("source") or "n/a",
        "packages": sorted((str(k), str(v)) for k, v in (prov.get("packages") or {}).items()),
        "other": [(k, v) for k, v in _flatten({k: v for k, v in prov.items() if k not in (
            "fmu", "git_commit", "git_dirty", "date", "machine", "python", "wall_time_s", "command", "packages")})],
        "config_json": json.dumps(results.config, indent=2, sort_keys=False, default=str) if results.config else "n/a",
    }

    n_failed = sum(not r.success for r in results.runs)
    page = env.get_template("report.html").render(
        title=results.name, question=results.question or "n/a",
        n_runs=len(results.runs), n_failed=n_failed, controllers=controllers, scenarios=scenarios,
        kinds={c: results.kind_of(c) for c in controllers}, colors=colors,
        headline=_headline(results, defs), metric_heads=metric_heads, table_rows=table_rows,
        failures=failures, all_runs=_run_rows(results, metrics), metrics=metrics,
        scenario_views=scenario_views, bounds=bounds, charts=charts, quiet=quiet,
        distributions=distributions, box=box, max_seeds=max_seeds,
        period_ms=None if period is None else fmt(period * 1e3), solve_id=solve_id, solve_rows=solve_rows,
        designs=designs, pole_figs=pole_figs, provenance=provenance,
        figures=[(fid, _json_script(f)) for fid, f in figures.items],
        plotly_js=plotly_js, css=(TEMPLATES / "report.css").read_text(),
        script=(TEMPLATES / "report.js").read_text(), fmt=fmt,
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{_safe_name(results.name)}.html"
    _write_atomic(out, page)
    return out


def _is_discrete(entry: dict, poles: np.ndarray) -> bool:
    """Whether a design's poles are z-plane poles: an explicit ``dt`` > 0, else all poles in
    the closed unit disc with one of them in the right half plane (no stable s-plane design)."""
    dt = entry.get("dt")
    if isinstance(dt, (int, float)) and not isinstance(dt, bool):
        return dt > 0
    return bool(np.all(np.abs(poles) <= 1 + 1e-9) and np.any(poles.real > 0))


def _machine_text(machine: Any) -> str:
    if isinstance(machine, dict):
        return ", ".join(f"{k}: {v}" for k, v in machine.items()) or "n/a"
    return str(machine) if machine else "n/a"


def _yes_no(v) -> str:
    if isinstance(v, bool):
        return "yes (uncommitted changes)" if v else "no"
    return "n/a"


def _run_rows(results: ExperimentResults, metrics: Sequence[str]) -> list[dict]:
    rows = []
    for r in sorted(results.runs, key=lambda r: (r.scenario, r.controller, r.order)):
        sweep = ", ".join(f"{k} = {fmt(v) if isinstance(v, (int, float)) else v}" for k, v in r.sweep.items())
        rows.append({"scenario": r.scenario, "controller": r.controller, "seed": r.seed, "success": r.success,
                     "sweep": sweep,
                     "reason": r.failure_reason,
                     "metric_cells": [(fmt(r.metrics.get(m, math.nan), 6), r.metrics.get(m, math.nan)) for m in metrics]})
    return rows


def _safe_name(name: str) -> str:
    keep = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name).strip("._")
    return keep or "experiment"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def _index_row(results: ExperimentResults, report: Path, defs: dict) -> dict[str, Any]:
    """One headline row: question, counts, and the best controller on the first key metric."""
    metric = next((m for m in KEY_METRICS if m in results.metric_columns), None)
    bests = []
    if metric:
        for s in results.scenarios:
            v = verdict(results, metric, s, defs.get(metric))
            if v is None:
                bests.append(f"{s}: n/a")
            elif v.runner_up is None or v.tie or not math.isfinite(v.relative):
                bests.append(f"{s}: {v.best}" + (f" (tied with {v.runner_up})" if v.tie else ""))
            else:
                bests.append(f"{s}: {v.best} ({_percent(v.relative)} below {v.runner_up})")
    return {"name": results.name, "href": report.name, "question": results.question or "n/a",
            "n_runs": len(results.runs), "n_failed": sum(not r.success for r in results.runs),
            "controllers": len(results.controllers), "scenarios": len(results.scenarios),
            "metric": metric or "n/a", "bests": bests,
            "date": results.provenance.get("date") or "n/a"}


@dataclass(frozen=True)
class BuildResult:
    """What :func:`build_reports` wrote: the index, the reports, and seconds per report."""

    index: Path
    reports: tuple[Path, ...]
    seconds: tuple[float, ...]


def environment() -> jinja2.Environment:
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                              autoescape=jinja2.select_autoescape(["html"]),
                              undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)


def build_reports(paths: Sequence[str | Path], out_dir: str | Path) -> BuildResult:
    """Render one report per experiment found under ``paths`` and an index into ``out_dir``.

    Raises ``ValueError`` naming a path that is not a results folder.
    """
    from plotly.offline import get_plotlyjs

    dirs = find_experiment_dirs(paths)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = environment()
    plotly_js = get_plotlyjs()
    defs = metric_definitions()
    reports, seconds, rows = [], [], []
    for d in dirs:
        t0 = time.perf_counter()
        results = load_experiment(d)
        path = render_experiment(results, out, env, plotly_js)
        seconds.append(time.perf_counter() - t0)
        reports.append(path)
        rows.append(_index_row(results, path, defs))
    index = out / "index.html"
    _write_atomic(index, env.get_template("index.html").render(
        rows=rows, css=(TEMPLATES / "report.css").read_text(),
        generated=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())))
    return BuildResult(index=index, reports=tuple(reports), seconds=tuple(seconds))
