"""Plotly figures as plain JSON-able dicts, functions of trajectories and metrics only.

Nothing is computed here beyond display: downsampling long traces (min/max per bucket, so peaks
survive; metrics always use the full data), marking samples outside a bound, binning solver
times, and the aggregation over seeds of :mod:`reports.aggregate`.

Arrays are written as plotly.js typed arrays (``{"dtype": "f4", "bdata": <base64>}``): compact,
and NaN stays a gap in the line. Every function returns ``{"data": [...], "layout": {...}}``.
"""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from cosim.trajectory import Trajectory
from plants.interface import PlantInterface
from reports.aggregate import CellSummary

#: Display budget per trace (points); metrics never see downsampled data.
MAX_POINTS = 2000

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
           "#17becf", "#7f7f7f", "#bcbd22")
#: Highlighter yellow of the stretches outside a bound: far from every colour of PALETTE (which
#: the controllers use) and from the black of references, so a stretch never reads as a trace.
VIOLATION_COLOR = "#ffff00"
#: The deadline line of the solve-time histogram and the crosses where failed runs stopped.
DEADLINE_COLOR = "#000000"
BOUND_COLOR = "#555555"
PARETO_COLOR = "#000000"
FONT = {"family": "system-ui, -apple-system, Segoe UI, Helvetica, Arial, sans-serif", "size": 12}


def colors_for(names: Sequence[str]) -> dict[str, str]:
    """A fixed color per controller, the same in every figure of a report."""
    return {n: PALETTE[i % len(PALETTE)] for i, n in enumerate(names)}


def typed(values) -> dict[str, str]:
    """A float32 plotly.js typed array of ``values`` (1-D)."""
    arr = np.ascontiguousarray(np.asarray(values, dtype="<f4").reshape(-1))
    return {"dtype": "f4", "bdata": base64.b64encode(arr.tobytes()).decode("ascii")}


def display_indices(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Sample indices to draw a series of length ``n`` with at most ~``max_points`` points.

    Index-uniform buckets; the caller takes min and max of each bucket (see :func:`decimate`).
    Returns all indices when ``n <= max_points``.
    """
    if n <= max_points:
        return np.arange(n)
    n_buckets = max(1, max_points // 2)
    return np.linspace(0, n, n_buckets + 1).astype(int)


def decimate(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Min/max decimation of the series (t, y), both shape (K,), for display.

    Each of ~``max_points``/2 buckets contributes its minimum and its maximum sample in time
    order, so spikes and saturation plateaus stay visible; a bucket holding a NaN also keeps
    its first NaN, so gaps stay gaps.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    n = len(t)
    if n <= max_points:
        return t, y
    edges = display_indices(n, max_points)
    keep: list[int] = []
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        seg = y[a:b]
        nan = np.isnan(seg)
        if np.all(nan):
            keep.append(a)
            continue
        picks = {a + int(np.nanargmin(seg)), a + int(np.nanargmax(seg))}
        if np.any(nan):  # keep a gap inside the bucket a gap
            picks.add(a + int(np.argmax(nan)))
        keep.extend(sorted(picks))
    idx = np.asarray(keep, dtype=int)
    return t[idx], y[idx]


def _line(t, y, name, color, *, dash="solid", width=1.6, group=None, showlegend=True,
          xaxis="x", yaxis="y", opacity=1.0, hover_unit="") -> dict[str, Any]:
    td, yd = decimate(t, y)
    return {
        "type": "scatter", "mode": "lines", "name": name, "x": typed(td), "y": typed(yd),
        "line": {"color": color, "dash": dash, "width": width}, "legendgroup": group or name,
        "showlegend": showlegend, "xaxis": xaxis, "yaxis": yaxis, "opacity": opacity,
        "hovertemplate": f"{name}<br>t=%{{x:.3f}} s<br>%{{y:.4g}} {hover_unit}<extra></extra>",
    }


def _markers(t, y, name, *, group, xaxis, yaxis, symbol="x", color=DEADLINE_COLOR, size=6,
             hover="") -> dict[str, Any]:
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if len(t) > MAX_POINTS // 4:
        idx = np.linspace(0, len(t) - 1, MAX_POINTS // 4).astype(int)
        t, y = t[idx], y[idx]
    return {
        "type": "scatter", "mode": "markers", "name": name, "x": typed(t), "y": typed(y),
        "marker": {"symbol": symbol, "color": color, "size": size, "line": {"width": 1.5, "color": color}},
        "legendgroup": group, "showlegend": False, "xaxis": xaxis, "yaxis": yaxis,
        "hovertemplate": f"{hover}<br>t=%{{x:.3f}} s<br>%{{y:.4g}}<extra></extra>",
    }


def _violations(t, y, outside, name, *, group, xaxis, yaxis, hover) -> dict[str, Any]:
    """The stretches of (t, y) where ``outside`` holds, as a wide translucent red line over
    the trace (NaN elsewhere, so each stretch is its own segment)."""
    y_out = np.where(outside, y, np.nan)
    # Keep one sample either side of each stretch so that single-sample violations show.
    edge = np.zeros_like(outside)
    edge[:-1] |= outside[1:] & ~outside[:-1]
    edge[1:] |= outside[:-1] & ~outside[1:]
    y_out = np.where(edge, y, y_out)
    td, yd = decimate(t, y_out)
    return {
        "type": "scatter", "mode": "lines", "name": f"{name} outside bound", "x": typed(td), "y": typed(yd),
        "line": {"color": VIOLATION_COLOR, "width": 9}, "opacity": 0.75, "legendgroup": group,
        "showlegend": False, "xaxis": xaxis, "yaxis": yaxis, "connectgaps": False,
        "hovertemplate": f"{hover}<br>t=%{{x:.3f}} s<br>%{{y:.4g}}<extra></extra>",
    }


def _stacked_axes(titles: Sequence[str], *, gap: float = 0.045, x_title: str = "time [s]") -> dict[str, Any]:
    """Layout axes for len(titles) rows sharing one x axis, top to bottom."""
    n = len(titles)
    h = (1.0 - gap * (n - 1)) / n
    layout: dict[str, Any] = {}
    for i, title in enumerate(titles):
        top = 1.0 - i * (h + gap)
        suffix = "" if i == 0 else str(i + 1)
        layout[f"yaxis{suffix}"] = {"domain": [max(0.0, top - h), top], "title": {"text": title},
                                    "zeroline": True, "zerolinecolor": "#ddd", "gridcolor": "#eee",
                                    "anchor": f"x{suffix}"}
        xa: dict[str, Any] = {"anchor": f"y{suffix}", "gridcolor": "#eee", "showticklabels": i == n - 1}
        if i > 0:
            xa["matches"] = "x"
        if i == n - 1:
            xa["title"] = {"text": x_title}
        layout[f"xaxis{suffix}"] = xa
    return layout


def _base_layout(title: str, height: int) -> dict[str, Any]:
    return {
        "title": {"text": title, "x": 0.0, "xanchor": "left", "font": {"size": 14}},
        "height": height, "autosize": True, "font": FONT,
        "margin": {"l": 70, "r": 20, "t": 60, "b": 50},
        "legend": {"orientation": "h", "y": 1.0, "yanchor": "bottom", "x": 0.0, "xanchor": "left",
                   "font": {"size": 11}},
        "hovermode": "closest", "plot_bgcolor": "white", "paper_bgcolor": "white",
    }


def _fit_legend(figure: dict[str, Any], width_px: int, bottom: bool = False) -> dict[str, Any]:
    """Reserve room for a horizontal legend of ``figure``: estimate its rows from the entry
    names at ~7 px per character in a plot ``width_px`` wide, and grow the top (or bottom)
    margin and the height by one line per row, so that title and legend never overlap."""
    names = [t.get("name", "") for t in figure["data"] if t.get("showlegend", True)]
    entry_px = [44 + 7 * len(str(n)) for n in names]
    rows, used = (1 if entry_px else 0), 0
    for w in entry_px:
        if used and used + w > width_px:
            rows, used = rows + 1, 0
        used += w
    layout = figure["layout"]
    extra = 22 * max(0, rows - 1)
    margin = dict(layout.get("margin", {}))
    if bottom:
        margin["b"] = margin.get("b", 40) + 22 * rows
        layout["height"] = layout["height"] + 22 * rows
    else:
        margin["t"] = margin.get("t", 60) + extra
        layout["height"] = layout["height"] + extra
    layout["margin"] = margin
    return figure


def _legend_below(figure: dict[str, Any]) -> dict[str, Any]:
    """A wide figure's legend under the x axis, room reserved for a plot ~700 px wide (a
    narrow window or a printed page): the legend can wrap without covering the title."""
    layout = figure["layout"]
    layout["legend"] = {**layout.get("legend", {}), "y": -0.085, "yanchor": "top", "x": 0.0, "xanchor": "left"}
    margin = dict(layout.get("margin", {}))
    margin["t"] = 40
    layout["margin"] = margin
    return _fit_legend(figure, 700, bottom=True)


def _hline(y: float, axis_suffix: str, color=BOUND_COLOR) -> dict[str, Any]:
    return {"type": "line", "xref": f"x{axis_suffix} domain", "yref": f"y{axis_suffix}",
            "x0": 0, "x1": 1, "y0": y, "y1": y,
            "line": {"color": color, "dash": "dash", "width": 1.2}}


@dataclass(frozen=True)
class Bounds:
    """Constraint bounds drawn on the trajectory plots (None = unconstrained), in the units of
    the variables they limit.

    u_max : |u| ≤ u_max (the control input's bound, the file's ``force``); track :
    |position − op| ≤ track; angle : |angle − op| ≤ angle; names, units : the variable and unit
    of each ({"u_max": "motor.u"}, {"u_max": "V"}; "" when unknown), as the results name them
    """

    u_max: float | None = None
    track: float | None = None
    angle: float | None = None
    tolerance: float = 1e-6
    names: dict = field(default_factory=dict)
    units: dict = field(default_factory=dict)

    def caption(self, which: str) -> str:
        """``|motor.u| ≤ 10 V``, ``|arm.phi − op| ≤ 1 rad``; ``arm.phi unbounded``."""
        default = {"u_max": "u", "track": "position", "angle": "angle"}[which]
        name = self.names.get(which) or default
        limit = getattr(self, which)
        if limit is None:
            return f"{name} unbounded"
        unit = self.units.get(which, "")
        centre = "" if which == "u_max" else " − op"
        return f"|{name}{centre}| ≤ {limit:g}" + (f" {unit}" if unit else "")

    def outside(self, y: np.ndarray, bound: float) -> np.ndarray:
        """Samples beyond ``bound`` by more than the results' violation tolerance
        (|y| > (1 + tolerance) · bound, as the violation metrics count them)."""
        return np.abs(np.asarray(y, dtype=float)) > bound * (1 + self.tolerance)


@dataclass(frozen=True)
class ShownRun:
    """A run drawn in a figure: its controller label, seed and trajectory (None = not saved)."""

    controller: str
    seed: str
    trajectory: Trajectory | None
    success: bool = True
    failure_reason: str = ""


def _column(traj: Trajectory, group: str, name: str, fallback_index: int | None, array: str) -> np.ndarray | None:
    data = np.asarray(getattr(traj, array), dtype=float)
    if data.ndim != 2 or data.shape[0] != len(traj.t) or data.shape[1] == 0:
        return None
    names = tuple(traj.names.get(group, ()))
    if name in names:
        return data[:, names.index(name)]
    if fallback_index is not None and data.shape[1] > fallback_index and not names:
        return data[:, fallback_index]
    return None


def plant_of(traj: Trajectory | None) -> PlantInterface:
    """The plant description a run recorded (``meta["plant"]``); for a trajectory recorded
    without one, its own state and input names with no roles and no units (nothing guessed)."""
    data = None if traj is None else traj.meta.get("plant")
    if data:
        try:
            return PlantInterface.from_dict(data)
        except (KeyError, TypeError, ValueError):
            pass
    names = tuple(traj.names.get("state_names", ())) if traj is not None else ()
    inputs = tuple(traj.names.get("input_names", ())) if traj is not None else ()
    return PlantInterface(states=names or ("state",), inputs=inputs[:1])


def role_label(traj: Trajectory | None, role: str) -> str:
    """Axis title of a role as the plant names it: ``arm.phi [rad]``, ``revolute.phi − π [rad]``;
    the control input as ``motor.u [V]`` (``role="input"``); the unit only when declared."""
    plant = plant_of(traj)
    if role == "input":
        name = plant.control_input
        if name is None:
            return "input (none)"
        unit = plant.unit(name)
        return f"{name} [{unit}]" if unit else name
    name = getattr(plant, role)
    return f"{role}: none" if name is None else plant.deviation_label(name)


def state_column(traj: Trajectory, role: str) -> np.ndarray | None:
    """The position (``role="position"``) or angle (``"angle"``) of ``traj`` measured from its
    operating value (the plant description's names, ``meta["plant"]``), (K,); None when the
    plant has no such role or the trajectory no such state."""
    return _state(traj, role)


def _state(traj: Trajectory, role: str) -> np.ndarray | None:
    plant = plant_of(traj)
    name = getattr(plant, role)
    if name is None:
        return None
    col = _column(traj, "state_names", name, None, "x")
    if col is None:
        return None
    op = plant.op(name) if name in plant.states else 0.0
    return col - op if op else col


def _force(traj: Trajectory, array: str) -> np.ndarray | None:
    data = np.asarray(getattr(traj, array), dtype=float)
    if data.ndim != 2 or data.shape[0] != len(traj.t) or data.shape[1] == 0:
        return None
    return data[:, 0]


def trajectory_figure(scenario: str, runs: Sequence[ShownRun], colors: dict[str, str],
                      bounds: Bounds, predictions: bool = True,
                      setpoints: Sequence[tuple[float, float]] = ()) -> dict[str, Any]:
    """Position, angle and control input (applied solid, commanded dotted) of ``runs`` overlaid.

    Bounds are dashed grey lines; stretches outside them are overdrawn in translucent red; a
    failed run ends with a black cross. A run's recorded MPC predictions (``meta["predictions"]``: list of
    ``{"t": t0 [s], "dt": step [s], "x": (N+1, n_x) nested list}``) are drawn as thick dotted
    lines on the position and angle rows, up to the end of the run. Non-zero disturbance inputs and a non-zero position
    reference of the first run are drawn in black (dash-dot and dashed); when no trajectory
    recorded a reference, the scenario's ``setpoints`` ((time [s], position) steps, the
    operating value before the first) are drawn instead. Axes and hovers name the roles and
    units as the plant a run recorded (``meta["plant"]``) declares them.
    """
    layout = _base_layout(f"Trajectories — {scenario}", 720)
    first_traj = next((r.trajectory for r in runs if r.trajectory is not None), None)
    unit_of = {role: _role_unit(first_traj, role) for role in ("position", "angle", "input")}
    layout.update(_stacked_axes([f"position {role_label(first_traj, 'position')}",
                                 f"angle {role_label(first_traj, 'angle')}",
                                 f"input {role_label(first_traj, 'input')}"]))
    shapes: list[dict] = []
    data: list[dict] = []
    ref_drawn = False
    dist_traces: list[dict] = []
    seen: set[str] = set()  # controllers already in the legend (each seed is one more run of it)
    for run in runs:
        traj = run.trajectory
        if traj is None or len(traj.t) == 0:
            continue
        repeat = run.controller in seen
        seen.add(run.controller)
        label = run.controller + ("" if run.success else " (failed)")
        color = colors.get(run.controller, PALETTE[0])
        group = run.controller
        t = np.asarray(traj.t, dtype=float)
        first = not repeat
        for row, role, bound, unit in (("", "position", bounds.track, unit_of["position"]),
                                       ("2", "angle", bounds.angle, unit_of["angle"])):
            y = _state(traj, role)
            if y is None:
                continue
            data.append(_line(t, y, label, color, group=group, showlegend=first,
                              xaxis=f"x{row}", yaxis=f"y{row}", hover_unit=unit))
            first = False
            if bound is not None:
                out = bounds.outside(y, bound)
                if np.any(out):
                    data.append(_violations(t, y, out, label, group=group, xaxis=f"x{row}", yaxis=f"y{row}",
                                            hover=f"{label}: outside ±{bound:g} {unit}"))
        u = _force(traj, "u")
        u_cmd = _force(traj, "u_cmd")
        if u_cmd is not None:
            data.append(_line(t, u_cmd, f"{label} commanded", color, dash="dot", width=1.2, group=group,
                              showlegend=False, xaxis="x3", yaxis="y3", opacity=0.8,
                              hover_unit=f"{unit_of['input']} (commanded)"))
        if u is not None:
            data.append(_line(t, u, label, color, group=group, showlegend=first, xaxis="x3", yaxis="y3",
                              hover_unit=f"{unit_of['input']} (applied)"))
            if bounds.u_max is not None:
                out = bounds.outside(u, bounds.u_max)
                if np.any(out):
                    data.append(_violations(t, u, out, label, group=group, xaxis="x3", yaxis="y3",
                                            hover=f"{label}: applied input outside ±{bounds.u_max:g} {unit_of['input']}"))
        if not run.success:
            end = {"position": "", "angle": "2"}
            for role, row in end.items():
                y = _state(traj, role)
                if y is not None and len(y):
                    data.append(_markers([t[-1]], [y[-1]], label, group=group, xaxis=f"x{row}", yaxis=f"y{row}",
                                         symbol="x-thin", color="#000000", size=12,
                                         hover=f"{label} stopped: {run.failure_reason or 'failed'}"))
        if not ref_drawn and traj.reference is not None:
            position = plant_of(traj).position or ""
            ref = _column(traj, "reference_names", position, None, "reference")
            recorded = np.asarray(traj.reference, dtype=float)
            if ref is None and recorded.ndim == 2 and recorded.shape == (len(t), 1):
                ref = recorded[:, 0]          # one reference component: the position's
            if ref is not None and np.any(np.isfinite(ref)) and np.nanmax(np.abs(ref)) > 0:
                ref = ref - (plant_of(traj).op(position) if position in plant_of(traj).states else 0.0)
                data.append(_line(t, ref, f"reference {position or 'position'}", "#000000", dash="dash", width=1.2,
                                  group="reference", hover_unit=_unit_text(unit_of["position"], "reference")))
                ref_drawn = True
        if not dist_traces:
            dist_traces = _disturbance_traces(traj)
        if predictions and not repeat:  # the horizons of the first seed only
            data.extend(_prediction_traces(traj, color, group))
    data.extend(dist_traces)
    t_end = max((float(r.trajectory.t[-1]) for r in runs if r.trajectory is not None and len(r.trajectory.t)),
                default=None)
    if not ref_drawn and setpoints and t_end is not None:
        data.append(_setpoint_line(setpoints, t_end, first_traj, unit_of["position"]))
    for bound, row in ((bounds.track, ""), (bounds.angle, "2"), (bounds.u_max, "3")):
        if bound is not None and math.isfinite(bound):
            shapes += [_hline(bound, row), _hline(-bound, row)]
    layout["shapes"] = shapes
    return _legend_below({"data": data, "layout": layout})


def _unit_text(unit: str, what: str) -> str:
    """A hover's unit: ``rad (setpoint)``, or ``(setpoint)`` for a variable without a unit."""
    return f"{unit} ({what})" if unit else f"({what})"


def _role_unit(traj: Trajectory | None, role: str) -> str:
    """The declared unit of a role's variable ("" when none or unknown)."""
    label = role_label(traj, role)
    return label.rpartition("[")[2].rstrip("]") if label.endswith("]") else ""


def _setpoint_line(setpoints, t_end: float, traj: Trajectory | None, unit: str) -> dict[str, Any]:
    """The scenario's position setpoint steps as a dashed black line, measured as the position
    axis is (from the position's operating value, in its unit); the operating value before the
    first step."""
    plant = plant_of(traj)
    position = plant.position
    op = plant.op(position) if position in plant.states else 0.0
    ts, xs = [0.0], [0.0]
    for t_step, x_ref in sorted(setpoints):
        ts += [float(t_step), float(t_step)]
        xs += [xs[-1], float(x_ref) - op]
    ts.append(max(t_end, ts[-1]))
    xs.append(xs[-1])
    return _line(np.array(ts), np.array(xs), f"setpoint {position or 'position'}", "#000000", dash="dash",
                 width=1.2, group="reference", hover_unit=_unit_text(unit, "setpoint"))


def _stack(trajs: Sequence[Trajectory], column) -> tuple[np.ndarray, np.ndarray] | None:
    """(t of the longest run (K,), values (n_runs, K) with NaN after a run's end) of
    ``column(traj)``; None when no run has the signal or the grids differ."""
    trajs = [t for t in trajs if t is not None and len(t.t)]
    if not trajs:
        return None
    longest = max(trajs, key=lambda t: len(t.t))
    k = len(longest.t)
    stack = np.full((len(trajs), k), np.nan)
    for i, traj in enumerate(trajs):
        y = column(traj)
        if y is None or not np.allclose(traj.t, longest.t[:len(traj.t)]):
            continue
        stack[i, :len(y)] = y
    if np.all(np.isnan(stack)):
        return None
    return np.asarray(longest.t, dtype=float), stack


def _band(t, stack, name, color, *, group, xaxis, yaxis) -> list[dict[str, Any]]:
    """The min–max band over the rows of ``stack`` as two traces (the upper one filled)."""
    import warnings

    with warnings.catch_warnings():  # columns where every run had stopped stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        lo, hi = np.nanmin(stack, axis=0), np.nanmax(stack, axis=0)
    common = {"legendgroup": group, "xaxis": xaxis, "yaxis": yaxis, "hoverinfo": "skip", "showlegend": False}
    td, lo_d = decimate(t, lo)
    th, hi_d = decimate(t, hi)
    return [{"type": "scatter", "mode": "lines", "name": f"{name} min", "x": typed(td), "y": typed(lo_d),
             "line": {"width": 0, "color": color}, **common},
            {"type": "scatter", "mode": "lines", "name": f"{name} max", "x": typed(th), "y": typed(hi_d),
             "line": {"width": 0, "color": color}, "fill": "tonexty", "fillcolor": _rgba(color, 0.2), **common}]


def trajectory_summary_figure(scenario: str, runs: dict[str, Sequence[ShownRun]], colors: dict[str, str],
                              bounds: Bounds, setpoints: Sequence[tuple[float, float]] = ()) -> dict[str, Any]:
    """One line per controller: the median over its seeds of the position, the angle and the
    applied input, in a band from the smallest to the largest seed (``runs[controller]``: the
    runs of one sweep point). Stretches where the median is outside a bound are highlighted
    in :data:`VIOLATION_COLOR` under the line; a cross marks where a failed run stopped; the
    scenario's setpoint is the dashed black line. Every seed, the commanded force and MPC
    horizons are in :func:`trajectory_figure` (drawn on demand)."""
    import warnings

    n_max = max((len(r) for r in runs.values()), default=0)
    layout = _base_layout(f"Trajectories — {scenario}" + (f": median over {n_max} seeds, band min–max"
                                                          if n_max > 1 else ""), 720)
    first_traj = next((r.trajectory for shown in runs.values() for r in shown if r.trajectory is not None), None)
    layout.update(_stacked_axes([f"position {role_label(first_traj, 'position')}",
                                 f"angle {role_label(first_traj, 'angle')}",
                                 f"input {role_label(first_traj, 'input')}"]))
    data: list[dict] = []
    rows = (("", "position", bounds.track, _role_unit(first_traj, "position"), lambda tr: _state(tr, "position")),
            ("2", "angle", bounds.angle, _role_unit(first_traj, "angle"), lambda tr: _state(tr, "angle")),
            ("3", "input", bounds.u_max, _role_unit(first_traj, "input"), lambda tr: _force(tr, "u")))
    t_end = None
    for c, shown in runs.items():
        trajs = [r.trajectory for r in shown if r.trajectory is not None]
        if not trajs:
            continue
        color = colors.get(c, PALETTE[0])
        failed = sum(not r.success for r in shown)
        label = c + (f" ({failed}/{len(shown)} failed)" if failed else "")
        first = True
        for row, role, bound, unit, column in rows:
            stacked = _stack(trajs, column)
            if stacked is None:
                continue
            t, stack = stacked
            t_end = max(t_end or 0.0, float(t[-1]))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                med = np.nanmedian(stack, axis=0)
            if stack.shape[0] > 1:
                data.extend(_band(t, stack, c, color, group=c, xaxis=f"x{row}", yaxis=f"y{row}"))
            if bound is not None:
                out = bounds.outside(med, bound) & np.isfinite(med)
                if np.any(out):
                    data.append(_violations(t, med, out, label, group=c, xaxis=f"x{row}", yaxis=f"y{row}",
                                            hover=f"{label}: median outside ±{bound:g} {unit}"))
            data.append(_line(t, med, label, color, group=c, showlegend=first, xaxis=f"x{row}", yaxis=f"y{row}",
                              hover_unit=f"{unit} (median)"))
            first = False
        for r in shown:
            if r.success or r.trajectory is None or not len(r.trajectory.t):
                continue
            for role, row in (("position", ""), ("angle", "2")):
                y = _state(r.trajectory, role)
                if y is not None and len(y):
                    data.append(_markers([r.trajectory.t[-1]], [y[-1]], label, group=c, xaxis=f"x{row}",
                                         yaxis=f"y{row}", symbol="x-thin", color=DEADLINE_COLOR, size=12,
                                         hover=f"{c} (failed, seed {r.seed}) stopped: {r.failure_reason or 'failed'}"))
    if setpoints and t_end is not None:
        data.append(_setpoint_line(setpoints, t_end, first_traj, _role_unit(first_traj, "position")))
    shapes = []
    for bound, row in ((bounds.track, ""), (bounds.angle, "2"), (bounds.u_max, "3")):
        if bound is not None and math.isfinite(bound):
            shapes += [_hline(bound, row), _hline(-bound, row)]
    layout["shapes"] = shapes
    return _legend_below({"data": data, "layout": layout})


@dataclass(frozen=True)
class TradeoffPoint:
    """One run in a trade-off plot: its two metric values (+∞ = never settled) and label."""

    x: float
    y: float
    label: str


def pareto_front(points: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """The points no other point beats on both coordinates (lower is better on both), sorted
    by x. Points with a non-finite coordinate are never on the front."""
    finite = sorted((float(x), float(y)) for x, y in points if math.isfinite(x) and math.isfinite(y))
    front: list[tuple[float, float]] = []
    for x, y in finite:
        if not front or y < front[-1][1]:
            if front and x == front[-1][0]:
                front[-1] = (x, y)
            else:
                front.append((x, y))
    return front


def tradeoff_figure(title: str, x_metric: str, x_unit: str, y_metric: str, y_unit: str,
                    points: dict[str, Sequence[TradeoffPoint]], medians: dict[str, tuple[float, float]],
                    colors: dict[str, str], x_cap: float | None = None) -> dict[str, Any]:
    """One small dot per run and a large diamond at each controller's median, y against x
    (lower is better on both), with the Pareto front of the medians as a black step line. A
    run with x = +∞ (never settled) is drawn at ``x_cap`` (the run's end) as an open
    triangle pointing right; so is a median that is +∞."""
    data = []

    def cap(v):
        return (x_cap if x_cap is not None else None) if v == math.inf else v

    for c, pts in points.items():
        color = colors.get(c, PALETTE[0])
        settled = [p for p in pts if math.isfinite(p.x) and math.isfinite(p.y)]
        unsettled = [p for p in pts if p.x == math.inf and math.isfinite(p.y)]
        common = {"type": "scatter", "mode": "markers", "legendgroup": c, "showlegend": False}
        if settled:
            data.append({**common, "name": f"{c} runs", "x": [p.x for p in settled], "y": [p.y for p in settled],
                         "text": [p.label for p in settled], "marker": {"color": color, "size": 6, "opacity": 0.5},
                         "hovertemplate": f"{c} %{{text}}<br>{x_metric} %{{x:.4g}}<br>{y_metric} %{{y:.4g}}<extra></extra>"})
        if unsettled and x_cap is not None:
            data.append({**common, "name": f"{c} never settled", "x": [x_cap] * len(unsettled),
                         "y": [p.y for p in unsettled], "text": [p.label for p in unsettled],
                         "marker": {"color": color, "size": 8, "symbol": "triangle-right-open", "opacity": 0.7},
                         "hovertemplate": f"{c} %{{text}}: never settled<br>{y_metric} %{{y:.4g}}<extra></extra>"})
        if c in medians:
            mx, my = medians[c]
            if cap(mx) is not None and math.isfinite(my):
                data.append({"type": "scatter", "mode": "markers", "name": c, "legendgroup": c, "x": [cap(mx)],
                             "y": [my], "marker": {"color": color, "size": 14, "symbol": "diamond",
                                                   "line": {"color": "#000", "width": 1}},
                             "hovertemplate": f"{c} median<br>{x_metric} " + ("never settled" if mx == math.inf
                                                                             else "%{x:.4g}")
                             + f"<br>{y_metric} %{{y:.4g}}<extra></extra>"})
    front = pareto_front(list(medians.values()))
    if front:
        xs, ys = zip(*front)
        data.append({"type": "scatter", "mode": "lines", "name": "Pareto front (medians)", "x": list(xs),
                     "y": list(ys), "line": {"color": PARETO_COLOR, "dash": "dot", "width": 1.5, "shape": "hv"},
                     "hoverinfo": "skip"})
    layout = _base_layout(title, 420)
    layout.update({"xaxis": {"title": {"text": f"{x_metric} [{x_unit}]" if x_unit else x_metric}, "gridcolor": "#eee"},
                   "yaxis": {"title": {"text": f"{y_metric} [{y_unit}]" if y_unit else y_metric}, "gridcolor": "#eee"},
                   "margin": {"l": 70, "r": 20, "t": 40, "b": 50},
                   "legend": {"orientation": "h", "y": -0.18, "yanchor": "top", "x": 0.0, "xanchor": "left",
                              "font": {"size": 10}}})
    return _fit_legend({"data": data, "layout": layout}, 560, bottom=True)


def _disturbance_traces(traj: Trajectory) -> list[dict]:
    """The run's non-zero disturbance inputs as traces of the force row."""
    d = np.asarray(traj.d, dtype=float)
    if d.ndim != 2 or d.shape[0] != len(traj.t):
        return []
    names = tuple(traj.names.get("disturbance_names", ())) or tuple(f"d{i}" for i in range(d.shape[1]))
    out = []
    for i in range(min(d.shape[1], len(names))):
        col = d[:, i]
        if np.any(np.isfinite(col)) and np.nanmax(np.abs(col)) > 0:
            out.append(_line(traj.t, col, f"disturbance {names[i]}", "#000000", dash="dashdot", width=1.2,
                              group=f"disturbance {names[i]}", xaxis="x3", yaxis="y3",
                             hover_unit="(disturbance input)"))
    return out


def _prediction_traces(traj: Trajectory, color: str, group: str) -> list[dict]:
    preds = traj.meta.get("predictions") if isinstance(traj.meta, dict) else None
    if not isinstance(preds, list):
        return []
    out = []
    names = tuple(traj.names.get("state_names", ()))
    t_end = float(traj.t[-1])
    for k, pred in enumerate(preds[:8]):
        try:
            t0 = float(pred["t"])
            dt = float(pred["dt"])
            xp = np.asarray(pred["x"], dtype=float)
        except (KeyError, TypeError, ValueError):
            continue
        if xp.ndim != 2 or xp.shape[1] != len(names):
            continue
        tp = t0 + dt * np.arange(xp.shape[0])
        inside = tp <= t_end + 1e-9 * max(1.0, abs(t_end))  # a horizon past the run would stretch the time axis
        tp, xp = tp[inside], xp[inside]
        if tp.size < 2:
            continue
        for row, idx in (("", 0), ("2", 2)):
            out.append({
                "type": "scatter", "mode": "lines", "name": f"{group} predicted at t={t0:.2f} s",
                "x": typed(tp), "y": typed(xp[:, idx]), "legendgroup": group, "showlegend": False,
                "line": {"color": color, "dash": "dot", "width": 2.2}, "opacity": 0.65,
                "xaxis": f"x{row}", "yaxis": f"y{row}",
                "hovertemplate": f"{group}: horizon predicted at t={t0:.2f} s<br>t=%{{x:.3f}} s<br>%{{y:.4g}}<extra></extra>",
            })
    return out


def has_estimates(traj: Trajectory | None) -> bool:
    if traj is None:
        return False
    xh = np.asarray(traj.x_hat, dtype=float)
    return xh.ndim == 2 and xh.shape[0] == len(traj.t) and xh.size > 0 and bool(np.any(np.isfinite(xh)))


def estimate_figure(scenario: str, runs: Sequence[ShownRun], colors: dict[str, str]) -> dict[str, Any] | None:
    """Each state's truth (solid) and the controller's estimate x̂ (dashed), per estimating run.

    Returns None when no run in ``runs`` recorded an estimate.
    """
    shown = [r for r in runs if has_estimates(r.trajectory)]
    if not shown:
        return None
    names = tuple(shown[0].trajectory.names.get("state_names", ())) or tuple(
        f"x{i}" for i in range(shown[0].trajectory.x.shape[1]))
    plant = plant_of(shown[0].trajectory)
    titles = [f"{n} [{plant.unit(n)}]" if plant.unit(n) else n for n in names]
    layout = _base_layout(f"Estimates against truth — {scenario}", 150 * len(names) + 120)
    layout.update(_stacked_axes(titles, gap=0.04))
    data = []
    for run in shown:
        traj = run.trajectory
        color = colors.get(run.controller, PALETTE[0])
        t = np.asarray(traj.t, dtype=float)
        for i in range(min(len(names), traj.x.shape[1], traj.x_hat.shape[1])):
            row = "" if i == 0 else str(i + 1)
            data.append(_line(t, traj.x[:, i], f"{run.controller} true", color, group=f"{run.controller} true",
                              showlegend=i == 0, xaxis=f"x{row}", yaxis=f"y{row}"))
            data.append(_line(t, traj.x_hat[:, i], f"{run.controller} estimate", color, dash="dash", width=1.4,
                              group=f"{run.controller} estimate", showlegend=i == 0, xaxis=f"x{row}",
                              yaxis=f"y{row}", opacity=0.85))
    return _legend_below({"data": data, "layout": layout})


def metric_chart(metric: str, unit: str, scenarios: Sequence[str], controllers: Sequence[str],
                 cells: dict[tuple[str, str], CellSummary], colors: dict[str, str],
                 box: bool) -> dict[str, Any]:
    """Bars of the mean ± spread (few seeds) or boxes of every seed (``box``) per controller,
    grouped by scenario. ``cells[(controller, scenario)]`` holds the seeds' values."""
    data = []
    for c in controllers:
        xs, ys, errs, texts = [], [], [], []
        bx, by = [], []
        for s in scenarios:
            cell = cells.get((c, s))
            if cell is None:
                continue
            if box:
                bx += [s] * len(cell.values)
                by += list(cell.values)
            else:
                xs.append(s)
                ys.append(cell.mean if math.isfinite(cell.mean) else None)
                errs.append(cell.spread if math.isfinite(cell.spread) else 0.0)
                texts.append("failed" if cell.all_failed else
                             ("∞ never settled" if cell.n_unsettled and not cell.values else
                              ("n/a" if not math.isfinite(cell.mean) else
                               (f"{cell.n_ok - cell.n_unsettled}/{cell.n_ok} settled" if cell.n_unsettled else ""))))
        if box:
            unsettled = sum(cells[(c, s)].n_unsettled for s in scenarios if (c, s) in cells)
            n_ok = sum(cells[(c, s)].n_ok for s in scenarios if (c, s) in cells)
            name = c + (f" ({n_ok - unsettled}/{n_ok} settled)" if unsettled else "")
            data.append({"type": "box", "name": name, "x": bx, "y": by, "marker": {"color": colors.get(c)},
                         "boxpoints": "all", "jitter": 0.4, "pointpos": 0, "line": {"width": 1.2},
                         "legendgroup": c, "hovertemplate": f"{c}<br>%{{x}}<br>%{{y:.4g}} {unit}<extra></extra>"})
        else:
            data.append({"type": "bar", "name": c, "x": xs, "y": ys, "marker": {"color": colors.get(c)},
                         "error_y": {"type": "data", "array": errs, "visible": True, "thickness": 1.2},
                         "text": texts, "textposition": "outside", "legendgroup": c,
                         "hovertemplate": f"{c}<br>%{{x}}<br>%{{y:.4g}} {unit}<extra></extra>"})
    layout = _base_layout(f"{metric}" + (f" [{unit}]" if unit else ""), 380)
    layout.update({"xaxis": {"type": "category", "automargin": True},
                   "yaxis": {"title": {"text": unit}, "gridcolor": "#eee", "rangemode": "tozero"},
                   "margin": {"l": 60, "r": 10, "t": 40, "b": 40},
                   "legend": {"orientation": "h", "y": -0.12, "yanchor": "top", "x": 0.0, "xanchor": "left",
                              "font": {"size": 10}}})
    if box:
        layout["boxmode"] = "group"
    else:
        layout["barmode"] = "group"
    return _fit_legend({"data": data, "layout": layout}, 560, bottom=True)


def ecdf_figure(metric: str, unit: str, scenario: str, controllers: Sequence[str],
                cells: dict[tuple[str, str], CellSummary], colors: dict[str, str]) -> dict[str, Any]:
    """Monte Carlo distribution: empirical CDF of ``metric`` over the seeds, per controller."""
    data = []
    for c in controllers:
        cell = cells.get((c, scenario))
        if cell is None or not cell.values:
            continue
        v = np.sort(np.asarray(cell.values, dtype=float))
        p = np.arange(1, len(v) + 1) / len(v)
        data.append({"type": "scatter", "mode": "lines+markers", "name": c, "x": typed(v), "y": typed(p),
                     "line": {"shape": "hv", "color": colors.get(c), "width": 1.6}, "marker": {"size": 4},
                     "hovertemplate": f"{c}<br>%{{x:.4g}} {unit}<br>F=%{{y:.2f}}<extra></extra>"})
    layout = _base_layout(f"Distribution over seeds — {metric}, {scenario}", 340)
    layout.update({"xaxis": {"title": {"text": f"{metric} [{unit}]" if unit else metric}, "gridcolor": "#eee"},
                   "yaxis": {"title": {"text": "fraction of runs ≤"}, "range": [0, 1.05], "gridcolor": "#eee"}})
    return _fit_legend({"data": data, "layout": layout}, 560)


def solve_time_figure(samples_ms: dict[str, np.ndarray], colors: dict[str, str],
                      period_ms: float | None) -> dict[str, Any]:
    """Histogram of per-step controller solve times [ms], log-spaced bins shared by all
    controllers, with the controller period drawn as the deadline."""
    finite = {c: v[np.isfinite(v) & (v > 0)] for c, v in samples_ms.items()}
    allv = np.concatenate([v for v in finite.values() if v.size] or [np.array([1e-3])])
    lo = min(float(allv.min()), period_ms or np.inf)
    hi = max(float(allv.max()), period_ms or 0.0)
    edges = np.logspace(math.log10(lo * 0.8), math.log10(hi * 1.25), 61)
    data = []
    for c, v in finite.items():
        if not v.size:
            continue
        counts, _ = np.histogram(v, bins=edges)
        frac = counts / v.size
        x = np.repeat(edges, 2)[1:-1]
        y = np.repeat(frac, 2)
        data.append({"type": "scatter", "mode": "lines", "name": c, "x": typed(x), "y": typed(y),
                     "line": {"color": colors.get(c), "width": 1.5}, "fill": "tozeroy", "opacity": 0.5,
                     "hovertemplate": f"{c}<br>%{{x:.3g}} ms<br>%{{y:.3f}} of steps<extra></extra>"})
    layout = _base_layout("Controller solve time per step (all runs)", 380)
    layout.update({"xaxis": {"type": "log", "title": {"text": "solve time [ms] (log scale)"}, "gridcolor": "#eee"},
                   "yaxis": {"title": {"text": "fraction of steps"}, "gridcolor": "#eee", "rangemode": "tozero"}})
    if period_ms:
        layout["shapes"] = [{"type": "line", "xref": "x", "yref": "paper", "x0": period_ms, "x1": period_ms,
                             "y0": 0, "y1": 1, "line": {"color": DEADLINE_COLOR, "width": 2, "dash": "dash"}}]
        layout["annotations"] = [{"x": math.log10(period_ms), "xref": "x", "y": 1, "yref": "paper",
                                  "text": f"deadline = period {period_ms:g} ms", "showarrow": False,
                                  "xanchor": "right", "yanchor": "top", "font": {"color": DEADLINE_COLOR}}]
    return _legend_below({"data": data, "layout": layout})


def poles_figure(poles: dict[str, np.ndarray], colors: dict[str, str], discrete: bool) -> dict[str, Any]:
    """Closed-loop poles per design in the s-plane (or z-plane with the unit circle); names
    ending in " estimator" are estimator poles, drawn as open circles in the design's color."""
    data = []
    for name, p in poles.items():
        p = np.asarray(p, dtype=complex)
        base = name[: -len(" estimator")] if name.endswith(" estimator") else name
        symbol = "circle-open" if base != name else "x"
        data.append({"type": "scatter", "mode": "markers", "name": name, "x": list(map(float, p.real)),
                     "y": list(map(float, p.imag)), "marker": {"symbol": symbol, "size": 10,
                                                             "color": colors.get(base),
                                                             "line": {"width": 2, "color": colors.get(base)}},
                     "hovertemplate": f"{name}<br>%{{x:.4g}} %{{y:+.4g}}j<extra></extra>"})
    plane = "z" if discrete else "s"
    layout = _base_layout(f"Closed-loop poles ({plane}-plane{', sampled' if discrete else ', continuous'})", 380)
    layout.update({"xaxis": {"title": {"text": "Re"}, "zerolinecolor": "#999", "gridcolor": "#eee",
                             "constrain": "domain" if discrete else None},
                   "yaxis": {"title": {"text": "Im"}, "zerolinecolor": "#999", "gridcolor": "#eee",
                             "scaleanchor": "x" if discrete else None}})
    layout["xaxis"] = {k: v for k, v in layout["xaxis"].items() if v is not None}
    if discrete:
        layout["shapes"] = [{"type": "circle", "xref": "x", "yref": "y", "x0": -1, "x1": 1, "y0": -1, "y1": 1,
                             "line": {"color": BOUND_COLOR, "dash": "dash", "width": 1}}]
    else:
        layout["shapes"] = [{"type": "line", "xref": "x", "yref": "paper", "x0": 0, "x1": 0, "y0": 0, "y1": 1,
                             "line": {"color": BOUND_COLOR, "dash": "dash", "width": 1}}]
    layout["yaxis"] = {k: v for k, v in layout["yaxis"].items() if v is not None}
    if discrete and poles:
        (x0, x1), (y0, y1) = pole_window(np.concatenate([np.asarray(p, dtype=complex) for p in poles.values()]))
        layout["xaxis"]["range"] = [x0, x1]
        layout["yaxis"]["range"] = [y0, y1]
        layout["xaxis"].pop("constrain", None)
        layout["yaxis"].pop("scaleanchor", None)  # zoomed in, equal scales would undo the zoom
    return _fit_legend({"data": data, "layout": layout}, 560)


def nyquist_figure(name: str, nyquist: dict, color: str | None) -> dict[str, Any] | None:
    """The Nyquist plot of one design's sampled loop broken at the plant input, as the design
    summary records it (``nyquist``: ``re``, ``im``, ``w_rad_s`` of L(e^{jωT}) for 0 < ω ≤ π/T,
    the exclusion ``disk`` {center, radius} of its disk margin, ``delay_periods``): the curve
    for ω > 0 and its mirror image for ω < 0, the critical point −1, the disk, which the curve
    touches at its worst frequency, and the unit circle. A window around −1 (the curve of an unstable plant
    runs far out at low frequencies). None when nothing was recorded."""
    if not isinstance(nyquist, dict) or not nyquist.get("re"):
        return None
    re = np.asarray(nyquist["re"], dtype=float)
    im = np.asarray(nyquist["im"], dtype=float)
    w = np.asarray(nyquist.get("w_rad_s", np.full(re.size, np.nan)), dtype=float)
    data = [
        {"type": "scatter", "mode": "lines", "name": "L(e^{jωT}), ω > 0", "x": typed(re), "y": typed(im),
         "customdata": typed(w), "line": {"color": color, "width": 1.8},
         "hovertemplate": "ω = %{customdata:.4g} rad/s<br>L = %{x:.4g} %{y:+.4g}j<extra></extra>"},
        {"type": "scatter", "mode": "lines", "name": "ω < 0", "x": typed(re), "y": typed(-im),
         "line": {"color": color, "width": 1.0, "dash": "dot"}, "hoverinfo": "skip"},
        {"type": "scatter", "mode": "markers", "name": "−1", "x": [-1.0], "y": [0.0],
         "marker": {"symbol": "cross", "size": 9, "color": DEADLINE_COLOR}, "hoverinfo": "skip"},
    ]
    shapes = []
    disk = nyquist.get("disk")
    title = f"Nyquist, {name}"
    delay = nyquist.get("delay_periods")
    if delay:
        title += f" (delay {delay} sample{'s' if delay != 1 else ''})"
    if isinstance(disk, dict):
        c, r = float(disk["center"]), float(disk["radius"])
        shapes.append({"type": "circle", "xref": "x", "yref": "y", "x0": c - r, "x1": c + r, "y0": -r, "y1": r,
                       "line": {"color": BOUND_COLOR, "width": 1}, "fillcolor": "rgba(85,85,85,0.15)"})
        title += f", disk margin {float(nyquist.get('disk_margin', math.nan)):.3g}"
        lo, hi = min(-3.0, c - 1.2 * r), max(1.0, c + 1.2 * r)
    else:
        lo, hi = -3.0, 1.0
    # the unit circle: where it meets the curve, the phase margin is read off against −1
    shapes.append({"type": "circle", "xref": "x", "yref": "y", "x0": -1, "x1": 1, "y0": -1, "y1": 1,
                   "line": {"color": BOUND_COLOR, "width": 0.8, "dash": "dot"}})
    half = (hi - lo) / 2
    layout = _base_layout(title, 320)
    layout.update({"showlegend": False, "shapes": shapes,
                   "xaxis": {"title": {"text": "Re L"}, "range": [lo, hi], "zerolinecolor": "#999",
                             "gridcolor": "#eee"},
                   "yaxis": {"title": {"text": "Im L"}, "range": [-half, half], "zerolinecolor": "#999",
                             "gridcolor": "#eee", "scaleanchor": "x"}})
    return {"data": data, "layout": layout}


def pole_window(poles: np.ndarray, pad: float = 0.15) -> tuple[tuple[float, float], tuple[float, float]]:
    """Axis ranges (re, im) that hold every pole with ``pad`` of the spread on each side
    (at least 0.02 wide, so a cluster near z = 1 is not squeezed into a point)."""
    p = np.asarray(poles, dtype=complex)
    p = p[np.isfinite(p)]
    if p.size == 0:
        return (-1.1, 1.1), (-1.1, 1.1)
    lo_r, hi_r = float(p.real.min()), float(p.real.max())
    lo_i, hi_i = float(p.imag.min()), float(p.imag.max())
    span = max(hi_r - lo_r, hi_i - lo_i, 0.02)
    m = pad * span
    return (lo_r - m, hi_r + m), (min(lo_i, -hi_i) - m, max(hi_i, -lo_i) + m)


def _rgba(color: str, alpha: float) -> str:
    h = color.lstrip("#")
    r, g, b = (int(h[i:i + 2], 16) for i in (0, 2, 4))
    return f"rgba({r},{g},{b},{alpha})"


@dataclass(frozen=True)
class Envelope:
    """Percentiles over runs of one signal on a common time grid, shape (K,) each."""

    t: np.ndarray
    low: np.ndarray
    median: np.ndarray
    high: np.ndarray
    n_runs: int


def envelope_figure(scenario: str, envelopes: dict[str, dict[str, Envelope]], colors: dict[str, str],
                    band: tuple[float, float], traj: Trajectory | None = None) -> dict[str, Any]:
    """Median (line) and ``band`` percentiles (shaded) over all runs of each controller, for
    the position and the angle, named and in the units of the plant a run of them recorded
    (``traj``). ``envelopes[controller]["position" | "angle"]``."""
    layout = _base_layout(f"All runs — {scenario}: median and {band[0]:g}–{band[1]:g} % band", 560)
    layout.update(_stacked_axes([f"position {role_label(traj, 'position')}", f"angle {role_label(traj, 'angle')}"]))
    data = []
    for c, rows in envelopes.items():
        color = colors.get(c, PALETTE[0])
        first = True
        for row, role, unit in (("", "position", _role_unit(traj, "position")), ("2", "angle", _role_unit(traj, "angle"))):
            env = rows.get(role)
            if env is None:
                continue
            common = {"legendgroup": c, "xaxis": f"x{row}", "yaxis": f"y{row}", "hoverinfo": "skip"}
            td, lo = decimate(env.t, env.low)
            data.append({"type": "scatter", "mode": "lines", "name": f"{c} {band[0]:g} %", "x": typed(td),
                         "y": typed(lo), "line": {"width": 0, "color": color}, "showlegend": False, **common})
            td, hi = decimate(env.t, env.high)
            data.append({"type": "scatter", "mode": "lines", "name": f"{c} {band[1]:g} %", "x": typed(td),
                         "y": typed(hi), "line": {"width": 0, "color": color}, "fill": "tonexty",
                         "fillcolor": _rgba(color, 0.18), "showlegend": False, **common})
            line = _line(env.t, env.median, f"{c} (median of {env.n_runs})", color, group=c, showlegend=first,
                         xaxis=f"x{row}", yaxis=f"y{row}", hover_unit=unit)
            data.append(line)
            first = False
    return _legend_below({"data": data, "layout": layout})
