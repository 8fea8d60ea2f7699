"""Display helpers and aggregation, checked against direct computations."""

from __future__ import annotations

import base64
import math

import numpy as np
import pytest

from reports import figures as fig
from reports.aggregate import leader, summarize
from reports.display import fmt, json_script
from reports.results import load_experiment


def _decode(typed):
    assert typed["dtype"] == "f4"
    return np.frombuffer(base64.b64decode(typed["bdata"]), dtype="<f4")


def test_typed_array_round_trip_keeps_nan():
    x = np.array([0.0, 1.5, np.nan, -2.25])
    np.testing.assert_array_equal(_decode(fig.typed(x)), x.astype(np.float32))


def test_decimate_bounds_points_and_keeps_extremes_and_gaps():
    t = np.linspace(0.0, 10.0, 100_001)
    y = np.sin(t)
    y[54_321] = 7.0          # a one-sample spike
    y[70_000:70_010] = np.nan
    td, yd = fig.decimate(t, y)
    assert len(td) <= fig.MAX_POINTS + fig.MAX_POINTS // 2
    assert np.nanmax(yd) == 7.0 and np.nanmin(yd) == pytest.approx(np.nanmin(y))
    assert np.any(np.isnan(yd))
    assert np.all(np.diff(td) > 0)
    short_t, short_y = fig.decimate(t[:50], y[:50])
    np.testing.assert_array_equal(short_y, y[:50])


def test_summaries_equal_numpy_over_seeds(synthetic_results):
    res = load_experiment(synthetic_results)
    for c in res.controllers:
        for s in res.scenarios:
            runs = [r for r in res.runs if r.controller == c and r.scenario == s]
            cell = summarize(res, "effort_u2", c, s)
            ok = [r.metrics["effort_u2"] for r in runs if r.success]
            assert cell.n_runs == len(runs) and cell.n_failed == len(runs) - len(ok)
            if ok:
                assert cell.mean == pytest.approx(np.mean(ok), rel=1e-14)
                assert cell.spread == pytest.approx(np.std(ok, ddof=1), rel=1e-12, abs=1e-15)
            else:
                assert math.isnan(cell.mean) and cell.reasons


def test_leader_is_best_and_margin_is_relative(synthetic_results):
    res = load_experiment(synthetic_results)
    v = leader(res, "effort_u2", "large-tilt")
    means = {c: summarize(res, "effort_u2", c, "large-tilt").mean for c in res.controllers}
    ranked = sorted(means, key=means.get)
    assert v.best == ranked[0] and v.runner_up == ranked[1]
    assert v.relative == pytest.approx((means[ranked[1]] - means[ranked[0]]) / means[ranked[1]])
    # Where some controllers failed, only those without a failure are ranked.
    w = leader(res, "effort_u2", "extreme-tilt")
    clean = [c for c in res.controllers
             if all(r.success for r in res.runs if r.controller == c and r.scenario == "extreme-tilt")]
    assert w.best in clean


def test_json_script_cannot_close_its_script_element():
    text = json_script({"name": "</script><script>alert(1)</script>", "v": [1.0]})
    assert "</" not in text


def test_fmt_handles_non_numbers():
    assert fmt(float("nan")) == "n/a" and fmt(None) == "n/a" and fmt(math.inf) == "n/a"
    assert fmt(0.000123456) == "0.0001235"


def test_code_spans_escape_and_mark_literals():
    from reports.build import code_spans

    assert str(code_spans("calls ``step`` <fast>")) == "calls <code>step</code> &lt;fast&gt;"
    assert str(code_spans("odd `` count")) == "odd `` count"


def test_envelopes_are_percentiles_over_runs(synthetic_results):
    from reports.sections import ENVELOPE_BAND, _envelopes

    res = load_experiment(synthetic_results)
    runs = [r for r in res.runs if r.controller == "lqr" and r.scenario == "large-tilt"]
    env = _envelopes(runs)["angle"]
    thetas = np.stack([r.load_trajectory().x[:, 2] for r in runs])
    lo, med, hi = np.percentile(thetas, [ENVELOPE_BAND[0], 50.0, ENVELOPE_BAND[1]], axis=0)
    np.testing.assert_allclose(env.median, med, rtol=0, atol=1e-15)
    np.testing.assert_allclose(env.low, lo, rtol=0, atol=1e-15)
    np.testing.assert_allclose(env.high, hi, rtol=0, atol=1e-15)
    # A run that stopped early counts only while it ran.
    failed = [r for r in res.runs if r.controller == "lqr" and r.scenario == "extreme-tilt"]
    mixed = _envelopes([runs[0], failed[0]])["angle"]
    n_failed = len(failed[0].load_trajectory().t)
    assert mixed.median[n_failed + 5] == pytest.approx(thetas[0, n_failed + 5])


def test_predicted_horizons_stop_at_the_end_of_the_run():
    """A horizon predicted near the end would run past the run and stretch the time axis."""
    from cosim import Trajectory

    t = np.linspace(0.0, 1.0, 101)
    n = t.size
    horizon = np.zeros((51, 4))                      # 50 periods of 0.02 s = 1 s ahead
    preds = [{"t": 0.0, "dt": 0.02, "x": horizon.tolist()}, {"t": 0.9, "dt": 0.02, "x": horizon.tolist()}]
    traj = Trajectory(t=t, x=np.zeros((n, 4)), y=np.zeros((n, 4)), u_cmd=np.zeros((n, 1)), u=np.zeros((n, 1)),
                      d=np.zeros((n, 0)), x_hat=np.full((n, 4), np.nan), reference=np.zeros((n, 0)),
                      t_ctrl=t[::2], status=np.array(["ok"] * 51), solve_time=np.zeros(51),
                      names={"state_names": ("x", "v", "theta", "omega"), "input_names": ("F",)},
                      meta={"predictions": preds})
    figure = fig.trajectory_figure("s", [fig.ShownRun("MPC", "0", traj)], {"MPC": "#000"}, fig.Bounds())
    horizons = [tr for tr in figure["data"] if "predicted at" in tr.get("name", "")]
    assert len(horizons) == 4                        # two predictions, position and angle rows
    ends = sorted(float(_decode(tr["x"])[-1]) for tr in horizons)
    assert ends == pytest.approx([1.0] * 4)          # both clipped to t_end = 1 s
    assert len(_decode(horizons[-1]["x"])) == 6      # 0.9, 0.92, ..., 1.0


def test_margin_table_puts_the_sample_time_in_the_column_name():
    from reports.display import margin_table

    table = margin_table({"continuous": {"dt": 0.0, "pm_deg": 74.92, "gm_high": {"float": "inf"}},
                          "sampled": {"dt": 0.02, "pm_deg": 55.04, "gm_high": 2.826}})
    assert table["columns"] == ["continuous", "sampled, dt = 0.02 s"]
    assert table["rows"] == [("pm_deg", ["74.92", "55.04"]), ("gm_high", ["∞", "2.826"])]


def test_reports_read_the_results_through_their_owner_only():
    """A report is a pure view of the results folder: building one loads, of the experiments
    package, only the results' owner (experiments.results, with the metric definitions and
    failure classes it names), never the runner, the configuration or a QP solver."""
    import subprocess
    import sys

    code = ("import sys, reports.build, reports.__main__; "
            "print(sorted(m for m in sys.modules if m == 'experiments' or m.startswith('experiments.')));"
            "print(sorted(m for m in ('osqp', 'cvxpy', 'clarabel') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    loaded, solvers = proc.stdout.splitlines()
    allowed = {"experiments", "experiments.failures", "experiments.metrics", "experiments.margins",
               "experiments.results",
               "experiments.results.layout", "experiments.results.seal", "experiments.results.stats",
               "experiments.results.store"}
    assert set(eval(loaded)) <= allowed and "experiments.results" in loaded
    assert solvers == "[]"


def test_pareto_front_and_pole_window():
    from reports.figures import pareto_front, pole_window

    pts = [(1.0, 3.0), (2.0, 2.0), (3.0, 2.5), (0.5, 5.0), (2.0, 1.0), (float("inf"), 0.1)]
    # by hand: (3, 2.5) is beaten by (2, 1); (2, 2) too; +inf is never on the front
    assert pareto_front(pts) == [(0.5, 5.0), (1.0, 3.0), (2.0, 1.0)]
    poles = np.array([0.95 + 0.02j, 0.95 - 0.02j, 0.9, 0.99])
    (x0, x1), (y0, y1) = pole_window(poles)
    assert x0 < 0.9 and x1 > 0.99 and x1 - x0 < 0.2  # zoomed on the poles, not the unit disc
    assert y0 < -0.02 and y1 > 0.02 and y0 == pytest.approx(-y1)


def test_violation_shading_is_no_controller_colour():
    """The highlight of out-of-bound stretches is far (in RGB) from every controller colour and
    from the black of references and crosses, so it never reads as a trace."""
    from reports.figures import DEADLINE_COLOR, PALETTE, VIOLATION_COLOR

    def rgb(c):
        return np.array([int(c.lstrip("#")[i:i + 2], 16) for i in (0, 2, 4)], dtype=float)

    shade = rgb(VIOLATION_COLOR)
    for c in (*PALETTE, DEADLINE_COLOR):
        assert np.linalg.norm(shade - rgb(c)) > 95, c  # the nearest is the olive of a 10th controller
