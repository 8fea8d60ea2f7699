"""The comparison of two results folders as one offline HTML page and a JSON file.

:func:`write_comparison` writes ``<out>/compare.html`` (the report's styles, scripts and the
plotly.js of the installed plotly package inline, as every report) and ``<out>/compare.json``
(:meth:`reports.compare.Comparison.to_json`). The page, in reading order:

1. verdict flips: the regressions first (pass → fail, pass → partial, partial → fail, then
   objectives that got worse for controllers passing on both sides), then the improvements,
   each with the requirement and its worst value before → after;
2. what differs between the sides: code, FMU, packages (provenance), the experiment files key
   by key, the designs;
3. per experiment, a row per controller × scenario: verdicts, the objective's median ± the
   seeds' spread before → after, the other metrics that changed, the wall-clock columns apart,
   and the median trajectories of both sides overlaid (position, angle, input);
4. what is on one side only.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from reports import figures as fig
from reports.build import TEMPLATES, environment
from reports.compare import Cell, Comparison, ExperimentComparison, Flip, MetricChange
from reports.display import fmt, json_script, percent
from reports.sections import FigureBag, constraint_bounds, scenario_setpoints
from reports.verdict_view import bound_text, slug, value_text

#: Colours of the two sides in the trajectory figures: the base grey, the candidate blue.
SIDE_COLORS = {"before (base)": "#7f7f7f", "after (candidate)": fig.PALETTE[0]}
BEFORE, AFTER = tuple(SIDE_COLORS)


def cell_anchor(cell: Cell | Flip) -> str:
    """The id of a cell's row on the page (flips link to it)."""
    return f"cell-{slug(cell.experiment)}--{slug(cell.scenario)}--{slug(cell.controller)}"


def _number_text(value: Any, unit: str) -> str:
    """A median or worst value with its unit; +∞ reads "∞ (never settled)"."""
    return value_text(value, unit)


def _worst_text(requirement: str, value: Any, unit: str) -> str:
    if requirement == "success":
        return "n/a" if value is None else ("every run succeeded" if value is True else "a run failed")
    return "n/a" if value is None else _number_text(value, unit)


def _relative_text(change) -> str:
    """The relative change as "+12 %", "−0.5 %", or as a factor beyond ten-fold ("×240")."""
    r = change.relative
    if not math.isfinite(r):
        return ""
    if r >= 9.0:
        return f"×{fmt(change.after / change.before, 3)}"
    return f"{'+' if r > 0 else '−'}{percent(r)}"


def flip_row(f: Flip, objective_of: dict[str, str]) -> dict[str, Any]:
    """A row of the flips table (``objective_of``: experiment -> its objective metric)."""
    if f.requirement == "objective":
        req = f"objective {objective_of.get(f.experiment, '')}".strip()
        before, after = _number_text(f.before, f.unit), _number_text(f.after, f.unit)
    else:
        req = f"{f.requirement} {bound_text(f.bound, f.unit)}" if f.bound else f.requirement
        before, after = _worst_text(f.requirement, f.before, f.unit), _worst_text(f.requirement, f.after, f.unit)
    return {"experiment": f.experiment, "scenario": f.scenario, "controller": f.controller, "kind": f.kind,
            "verdict_before": f.verdict_before, "verdict_after": f.verdict_after, "requirement": req,
            "before": before, "after": after, "passing_before": f.passing_before, "passing_after": f.passing_after,
            "href": "#" + cell_anchor(f), "objective": f.requirement == "objective"}


def _change_text(m: MetricChange) -> str:
    c = m.change
    rel = _relative_text(c)
    return (f"{m.metric}: {_number_text(c.before, m.unit)} → {_number_text(c.after, m.unit)}"
            + (f" ({rel})" if rel else "") + (f", {c.direction}" if c.direction else ""))


def _spread_text(median: float, spread: float, unit: str) -> str:
    text = _number_text(median, unit)
    if math.isfinite(median) and math.isfinite(spread) and spread > 0:
        text += f" ± {fmt(spread)}"
    return text


def _cell_row(cell: Cell) -> dict[str, Any]:
    obj = cell.objective
    row = {"anchor": cell_anchor(cell), "scenario": cell.scenario, "controller": cell.controller,
           "verdict_before": cell.verdict_before, "verdict_after": cell.verdict_after,
           "flip": cell.verdict_before != cell.verdict_after, "flagged": cell.flagged,
           "changed": [_change_text(m) for m in cell.changed],
           "changed_worse": [m.change.direction == "worse" for m in cell.changed],
           "runs": f"{len(cell.base_runs)} → {len(cell.candidate_runs)}"}
    if obj is None:
        row.update({"obj_before": "n/a", "obj_after": "n/a", "obj_delta": "", "obj_changed": False, "obj_dir": None})
    else:
        c = obj.change
        row.update({"obj_before": _spread_text(c.before, c.spread_before, obj.unit),
                    "obj_after": _spread_text(c.after, c.spread_after, obj.unit),
                    "obj_delta": _relative_text(c), "obj_changed": c.changed, "obj_dir": c.direction})
    return row


def _shown(runs) -> list[fig.ShownRun]:
    return [fig.ShownRun("", str(r.seed), r.load_trajectory(), r.success, r.failure_reason) for r in runs]


def _cell_figure(ec: ExperimentComparison, cell: Cell) -> dict[str, Any] | None:
    """The median trajectories of both sides of ``cell`` in one figure (None when neither
    side saved a trajectory)."""
    before, after = _shown(cell.base_runs), _shown(cell.candidate_runs)
    if not any(r.trajectory is not None for r in before + after):
        return None
    runs = {BEFORE: before, AFTER: after}
    figure = fig.trajectory_summary_figure(cell.scenario, runs, SIDE_COLORS, constraint_bounds(ec.candidate),
                                           scenario_setpoints(ec.candidate, cell.scenario))
    n_b, n_a = len(before), len(after)
    what = "median, band min–max" if max(n_b, n_a) > 1 else "one run each"
    figure["layout"]["title"]["text"] = f"{cell.controller} — {cell.scenario} ({n_b} → {n_a} runs, {what})"
    figure["layout"]["height"] = min(figure["layout"]["height"], 600)
    return figure


def _experiment_view(ec: ExperimentComparison, figures: FigureBag) -> dict[str, Any]:
    rows = [_cell_row(c) for c in ec.cells]
    flagged, quiet = [], []
    for cell, row in zip(ec.cells, rows):
        fid = figures.add(_cell_figure(ec, cell), lazy=not cell.flagged)
        if fid is None:
            continue
        (flagged if cell.flagged else quiet).append({"id": fid, "label": f"{cell.controller} — {cell.scenario}",
                                                     "anchor": row["anchor"]})
    timing = [{"scenario": m.scenario, "controller": m.controller, "metric": m.metric,
               "before": _number_text(m.change.before, m.unit), "after": _number_text(m.change.after, m.unit),
               "delta": _relative_text(m.change)} for c in ec.cells for m in c.timing]
    return {"name": ec.name, "anchor": f"exp-{slug(ec.name)}", "objective": ec.objective or "n/a",
            "question": ec.candidate.question or ec.base.question or "n/a", "rows": rows,
            "n_flagged": sum(r["flagged"] for r in rows), "flagged_figures": flagged, "quiet_figures": quiet,
            "timing": timing, "config": [_diff_row(d) for d in ec.config_changes],
            "designs": [_diff_row(d) for d in ec.design_changes], "notes": list(ec.notes)}


def _diff_row(d) -> dict[str, str]:
    return {"key": d.key, "before": d.before_text, "after": d.after_text,
            "experiments": ", ".join(d.experiments) if d.experiments else "all"}


def _side_text(path: Path, facts: dict[str, dict[str, Any]]) -> dict[str, str]:
    commits = sorted({str(f["git_commit"]) for f in facts.values() if f.get("git_commit")})
    dirty = any(f.get("git_dirty") is True for f in facts.values())
    commit = ", ".join(c[:12] for c in commits) or "n/a"
    return {"path": str(path), "commit": commit + (" (uncommitted changes)" if dirty else ""),
            "n": str(len(facts))}


def _one_side(items) -> list[str]:
    out = []
    for item in items:
        if "controller" in item:
            out.append(f"{item['experiment']}: controller {item['controller']}")
        elif "scenario" in item:
            out.append(f"{item['experiment']}: scenario {item['scenario']}")
        else:
            out.append(f"experiment {item['experiment']}")
    return out


def render_comparison(comp: Comparison, plotly_js: str) -> str:
    """The HTML text of ``compare.html``."""
    env = environment()
    figures = FigureBag()
    objective_of = {e.name: e.objective for e in comp.experiments if e.objective}
    # the experiments with a flip or a change first, each group in the order of the results
    ordered = sorted(comp.experiments, key=lambda e: not any(c.flagged for c in e.cells))
    experiments = [_experiment_view(e, figures) for e in ordered]
    changed = comp.changed
    return env.get_template("compare.html").render(
        base=_side_text(comp.base_path, comp.base_facts), candidate=_side_text(comp.candidate_path,
                                                                               comp.candidate_facts),
        tolerance=percent(comp.tolerance) if comp.tolerance else "0 %",
        regressions=[flip_row(f, objective_of) for f in comp.regressions],
        improvements=[flip_row(f, objective_of) for f in comp.improvements],
        n_changed=len(changed), n_changed_cells=len({(m.experiment, m.scenario, m.controller) for m in changed}),
        n_timing=len(comp.timing), n_cells=sum(len(e.cells) for e in comp.experiments),
        provenance=[_diff_row(d) for d in comp.provenance_changes],
        experiments=experiments,
        only_in_base=_one_side(comp.only_in_base), only_in_candidate=_one_side(comp.only_in_candidate),
        figures=[(fid, json_script(f), fid in figures.lazy) for fid, f in figures.items],
        generated=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
        plotly_js=plotly_js, css=(TEMPLATES / "report.css").read_text(encoding="utf-8"),
        script=(TEMPLATES / "report.js").read_text(encoding="utf-8"), shading=fig.VIOLATION_COLOR,
        side_colors=SIDE_COLORS,
    )


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


def write_comparison(comp: Comparison, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``compare.html`` and ``compare.json`` into ``out_dir`` (created); returns their paths."""
    from plotly.offline import get_plotlyjs

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    html, data = out / "compare.html", out / "compare.json"
    _write_atomic(data, json.dumps(comp.to_json(), indent=1, ensure_ascii=False, allow_nan=False) + "\n")
    _write_atomic(html, render_comparison(comp, get_plotlyjs()))
    return html, data


def remove_outputs(out_dir: str | Path) -> None:
    """Remove a previous ``compare.html``/``compare.json`` of ``out_dir`` (a comparison that
    could not be made must not leave an older verdict behind)."""
    for name in ("compare.html", "compare.json"):
        path = Path(out_dir) / name
        if path.is_file():
            path.unlink()
