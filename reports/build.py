"""Render results folders into self-contained HTML reports and an index.

``build_reports(paths, out_dir)`` reads each experiment folder (:mod:`reports.results`),
builds the sections (:mod:`reports.sections`: aggregation over seeds and figures) and
fills the Jinja2 templates of ``reports/templates/``. The plotly.js bundle of the installed
plotly package is embedded once per file, so a report opens from the file system offline.

A report is a pure view of its results folder, read and verified through
:mod:`experiments.results` (the owner of the results on disk): the metric definitions come
from the folder's ``definitions.json`` and the verdicts from its ``verdicts.json``, both
written by the experiments runner; nothing else of the experiments package is imported.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import jinja2
from markupsafe import Markup, escape

from experiments.results import ResultsError
from reports import figures as fig
from reports import sections
from reports.display import UNDEFINED_MARKS, fmt, json_script
from reports.results import ExperimentResults, find_experiment_dirs, load_experiment

TEMPLATES = Path(__file__).parent / "templates"


def metric_definitions(results: ExperimentResults) -> dict[str, dict[str, Any]]:
    """Metric name -> {"unit", "doc", ...} from the results' ``definitions.json``; an empty
    dict when the folder has none (the report then says "n/a" where they would be)."""
    table = results.definitions
    if not isinstance(table, dict):
        return {}
    defs = {str(k): dict(v) for k, v in table.items() if isinstance(v, dict)}
    position = {k: (v.get("order") if isinstance(v.get("order"), int) else len(defs)) for k, v in defs.items()}
    return dict(sorted(defs.items(), key=lambda kv: position[kv[0]]))


def code_spans(text: str) -> Markup:
    """Escape ``text`` and show its reStructuredText ````literal```` spans as <code>."""
    parts = str(text).split("``")
    return Markup("").join(Markup("<code>{}</code>").format(p) if i % 2 else escape(p)
                           for i, p in enumerate(parts)) if len(parts) % 2 else escape(text)


def environment() -> jinja2.Environment:
    """Jinja2 environment over ``reports/templates`` (HTML autoescaped, undefined names fail)."""
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                             autoescape=jinja2.select_autoescape(["html"]),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["code_spans"] = code_spans
    return env


def render_report(results: ExperimentResults, env: jinja2.Environment, plotly_js: str,
                  defs: dict[str, dict[str, str]] | None = None, index_href: str = "index.html") -> str:
    """The HTML text of one experiment's report (``defs`` default: the results' own)."""
    ctx = sections.make_context(results, metric_definitions(results) if defs is None else defs)
    figures = sections.FigureBag()
    table = sections.metrics_table(ctx)
    scenario_views, bounds, drawn = sections.trajectories(ctx, figures)
    charts = sections.charts(ctx, figures)
    tradeoffs = sections.tradeoffs(ctx, figures)
    solver = sections.solver(ctx, figures, drawn)
    designs = sections.designs(ctx, figures)
    return env.get_template("report.html").render(
        title=results.name, question=results.question or "n/a",
        n_runs=len(results.runs), n_failed=sum(not r.success for r in results.runs),
        controllers=results.controllers, scenarios=results.scenarios,
        kinds={c: results.kind_of(c) for c in results.controllers}, colors=ctx.colors,
        headline=sections.headline(ctx), index_href=index_href, tradeoffs=tradeoffs,
        undefined_marks=UNDEFINED_MARKS,
        metric_heads=table["heads"], table_rows=table["rows"], failures=table["failures"],
        failures_have_sweep=table["failures_have_sweep"],
        all_runs=table["all_runs"], metrics=ctx.metrics,
        scenario_views=scenario_views, bounds=bounds, shading=fig.VIOLATION_COLOR, damaged=results.damaged,
        charts=charts["ids"], quiet=charts["quiet"], distributions=charts["distributions"], envelopes=charts["envelopes"],
        box=charts["box"], max_seeds=charts["max_seeds"],
        solve_id=solver["id"], solve_rows=solver["rows"], period_ms=solver["period_ms"],
        designs=designs["cards"], pole_figs=designs["pole_ids"],
        provenance=sections.provenance(results),
        figures=[(fid, json_script(f), fid in figures.lazy) for fid, f in figures.items],
        plotly_js=plotly_js, css=(TEMPLATES / "report.css").read_text(encoding="utf-8"),
        script=(TEMPLATES / "report.js").read_text(encoding="utf-8"), fmt=fmt,
    )


def _index_row(results: ExperimentResults, report: Path, defs: dict) -> dict[str, Any]:
    n = len(results.damaged)
    return {"name": results.name, "href": report.name, "question": results.question or "n/a",
            "n_runs": len(results.runs), "n_failed": sum(not r.success for r in results.runs),
            "objective": str(results.verdicts.get("objective", "n/a")) if results.verdicts else "n/a",
            "cells": sections.index_cells(results, report.name, defs), "controllers": results.controllers,
            "date": results.provenance.get("date") or "n/a",
            "damaged": f"{n} run(s) left out" if n else ""}


def _broken_row(folder: Path, reason: str) -> dict[str, Any]:
    """The index row of an experiment folder that could not be read or rendered."""
    return {"name": folder.name, "href": "", "question": "n/a", "n_runs": 0, "n_failed": 0,
            "objective": "n/a", "cells": {}, "controllers": (), "date": "n/a",
            "damaged": f"no report ({reason})"}


def verdict_matrix(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Controllers (in order of first appearance) × experiments: one row per controller with
    its cell in each experiment (None where the experiment does not run it)."""
    names: list[str] = []
    for r in rows:
        names += [c for c in r["controllers"] if c not in names]
    return [{"controller": c, "cells": [r["cells"].get(c) for r in rows]} for c in names]


def _safe_name(name: str) -> str:
    keep = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name).strip("._")
    return keep or "experiment"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)


@dataclass(frozen=True)
class BuildResult:
    """What :func:`build_reports` wrote: the index, the reports, and seconds spent per report;
    ``damaged`` says, one line each, which experiment folders or runs were damaged."""

    index: Path
    reports: tuple[Path, ...]
    seconds: tuple[float, ...]
    damaged: tuple[str, ...] = ()


def build_reports(paths: Sequence[str | Path], out_dir: str | Path) -> BuildResult:
    """Write ``<out_dir>/<experiment>.html`` for every experiment under ``paths`` and
    ``<out_dir>/index.html`` with one headline row each.

    ``paths`` are results folders holding experiment folders, or experiment folders. Raises
    ``ValueError`` naming a path that is neither.
    """
    from plotly.offline import get_plotlyjs

    dirs = find_experiment_dirs(paths)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    env = environment()
    plotly_js = get_plotlyjs()
    reports, seconds, rows, damaged = [], [], [], []
    for d in dirs:
        t0 = time.perf_counter()
        try:   # one unreadable experiment must not cost the others their reports, nor the index
            results = load_experiment(d)
            defs = metric_definitions(results)
            path = out / f"{_safe_name(results.name)}.html"
            _write_atomic(path, render_report(results, env, plotly_js, defs))
        except ResultsError as exc:   # names the file: "<folder>/manifest.json: ..."
            damaged.append(f"{exc}; no report")
            rows.append(_broken_row(d, str(exc)))
            continue
        except Exception as exc:  # noqa: BLE001 -- reported in the index and by the exit code
            reason = f"{type(exc).__name__}: {exc}" if not isinstance(exc, ValueError) else str(exc)
            damaged.append(f"{d}: no report: {reason}")
            rows.append(_broken_row(d, reason))
            continue
        damaged.extend(f"{d / x.path}: {x.reason}" for x in results.damaged)
        seconds.append(time.perf_counter() - t0)
        reports.append(path)
        rows.append(_index_row(results, path, defs))
    index = out / "index.html"
    _write_atomic(index, env.get_template("index.html").render(
        rows=rows, matrix=verdict_matrix(rows), css=(TEMPLATES / "report.css").read_text(encoding="utf-8"),
        generated=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())))
    return BuildResult(index=index, reports=tuple(reports), seconds=tuple(seconds), damaged=tuple(damaged))
