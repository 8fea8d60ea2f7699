"""The reports' arithmetic on a hand-made results folder whose answers are known: the
quantiles with never-settled runs, and the order in which a cell's runs are listed."""

from __future__ import annotations

import math

import lxml.html

from reports.aggregate import summarize
from reports.build import build_reports
from reports.results import load_experiment
from synthetic_results import write_rows


def _run(seed, settle, sweep_index=0, m=0.1):
    return {"controller": "A", "scenario": "s", "seed": seed, "success": True, "failure_reason": "",
            "metrics": {"settling_time_theta": settle, "effort_u2": 1.0 + seed}, "sweep_index": sweep_index,
            "sweep": {"plant.parameters.m": m}}


def test_never_settled_runs_are_infinite_in_the_cell_quantiles(tmp_path):
    """Settling times 1, 2 s and three runs that never settle: the median and the 95 %
    quantile are +∞ (three of five runs), the 5 % quantile interpolates 1 → 2 s; the mean of
    the settled runs is 1.5 s and the cell says 2/5 settled. Dropping the never-settled runs
    would give a median of 1.5 s."""
    exp = write_rows(tmp_path / "settle", [_run(0, 1.0), _run(1, 2.0), _run(2, math.nan), _run(3, math.nan),
                                           _run(4, math.nan)])
    cell = summarize(load_experiment(exp), "settling_time_theta", "A", "s")
    assert cell.n_unsettled == 3 and cell.values == (1.0, 2.0) and cell.mean == 1.5
    assert cell.median == math.inf and cell.q95 == math.inf
    assert cell.q05 == 1.0 + 0.05 * 4 * (2.0 - 1.0)


def test_runs_are_listed_by_sweep_point_then_seed(tmp_path):
    """Two sweep points × two seeds written in the order (point 1, seed 0), (point 0, seed 1),
    (point 1, seed 1), (point 0, seed 0): listed point 0 seeds 0, 1, then point 1 seeds 0, 1."""
    rows = [_run(0, 1.0, 1, 0.2), _run(1, 1.0, 0, 0.1), _run(1, 1.0, 1, 0.2), _run(0, 1.0, 0, 0.1)]
    exp = write_rows(tmp_path / "order", rows)
    results = load_experiment(exp)
    ordered = sorted(results.runs_of("A", "s"), key=lambda r: r.order)
    assert [(r.sweep_index, r.seed) for r in ordered] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    built = build_reports([exp], tmp_path / "out")
    doc = lxml.html.fromstring(built.reports[0].read_text(encoding="utf-8"))
    shown = [(tr.xpath("string(td[4])"), tr.get("data-seed")) for tr in doc.xpath('//tr[@data-seed]')
             if tr.xpath("string(td[4])").startswith("draw")]
    assert [(s.split(":")[0], seed) for s, seed in shown] == [("draw 0", "0"), ("draw 0", "1"), ("draw 1", "0"),
                                                             ("draw 1", "1")]
