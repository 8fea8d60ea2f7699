"""Metrics of one closed-loop run: pure functions of a :class:`cosim.trajectory.Trajectory`.

Each metric column of ``metrics.csv`` is computed by one function below, and that function's
docstring is its definition (:func:`metric_definitions` collects them for the reports).

Conventions shared by all metrics
---------------------------------
* Time integrals use the rectangle rule on the communication grid,
  ``∫ g dt ≈ Σ_{k=0}^{K-2} g(t_k) (t_{k+1} − t_k)``: exact for the zero-order-held force, a
  first-order approximation for the states (the grid is the FMU communication step).
* "The input" u is the control input the plant received (``Trajectory.u``, after saturation,
  rate limit and delay) unless the definition says *commanded* (``Trajectory.u_cmd``).
* The plant is read by role and by name through the run's :class:`plants.problem.Problem`
  (``MetricSettings.problem``) and measured from the operating point: "x" below is the
  position role, "θ" the angle role minus its operating value (e.g. revolute.phi − π), "u"
  the control input, each in the unit the FMU declares. A metric of a role the plant does not
  have is NaN.
* The position reference r(t) is the scenario's piecewise-constant setpoint (the position's
  operating value before the first step), so every controller is judged against the same
  reference.
* Behaviour metrics (settling times, overshoot, steady-state error, cost) are NaN for a run
  that failed (``success`` false): a truncated run must not look cheap or settled.
* An undefined (NaN) value always has one reason (:func:`undefined_reason`): ``not settled``
  (a settling time whose error is still outside its band at the end), ``not configured``
  (a violation metric of a limit the experiment does not set) or ``run failed``.
* The stability-margin columns (``gain_margin_low`` … ``delay_margin_s``) are not functions of
  the trajectory but of the run's design: :mod:`experiments.margins` defines them and their
  reasons (``no linear law``, ``loop unstable``); they follow the trajectory metrics.
* Every bound of the problem (``plants.problem.Bound``: the shorthands ``force``, ``track``,
  ``angle`` and each ``[constraints.bounds]`` variable) has four violation columns
  ``viol_<name>_count|time|max|integral``. A bound is violated only beyond a tolerance,
  |s − c| > (1 + tol) · h for min ≤ s ≤ max (c, h its centre and half-width), with
  tol = ``violation_tolerance`` (default 1e-6, ``[constraints] violation_tolerance``), so a
  solver that meets a hard bound to its own tolerance is not counted as violating it.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from cosim.protocol import (
    STATUS_ERROR, STATUS_FALLBACK_LQR, STATUS_HOLD_LAST, STATUS_OK_RETRY, STATUS_SOLVER_FAILED,
)
from cosim.trajectory import Trajectory
from experiments.margins import MARGIN_COLUMNS, margin_definitions, margin_undefined_reason
from plants.problem import SHORTHANDS, Bound, Problem

#: Controller statuses counted by ``solver_failures`` (``ok_retry`` is not one: it is counted
#: by ``solver_retries``).
FAILURE_STATUSES = (STATUS_SOLVER_FAILED, STATUS_HOLD_LAST, STATUS_FALLBACK_LQR, STATUS_ERROR)
#: Relative tolerance for "the applied force is at its bound" (saturation_frac).
SATURATION_RTOL = 1e-6
#: A setpoint step at time T applies from t ≥ T − SETPOINT_TIME_TOL [s].
SETPOINT_TIME_TOL = 1e-12
#: Default relative tolerance of the violation metrics: |s| > (1 + tol) · limit violates.
VIOLATION_RTOL = 1e-6

#: Why a metric can be undefined (NaN), as written into the results and shown by the reports.
NOT_SETTLED = "not settled"
NOT_CONFIGURED = "not configured"
RUN_FAILED = "run failed"
NO_SUCH_ROLE = "no such role"
UNDEFINED_REASONS = (NOT_SETTLED, NOT_CONFIGURED, RUN_FAILED, NO_SUCH_ROLE)


@dataclass(frozen=True)
class MetricSettings:
    """What the metrics need besides the trajectory: the run's :class:`plants.problem.Problem`
    (names, roles, operating point, cost, bounds, units) and the experiment's settling rules.

    Attributes
    ----------
    problem : the run's problem (``plants.problem.problem_from_run``)
    control_period : controller period [s] (the deadline of one ``step`` call)
    setpoints : ((time [s], position [its unit]), ...), piecewise constant, the position's
        operating value before the first
    band : relative settling band (fraction of the peak error), e.g. 0.02
    x_abs, theta_abs : absolute floors of the settling bands of the position and the angle,
        in their units
    final_window : fraction of the run at its end over which ``ss_error_x`` averages
    """

    problem: Problem
    control_period: float
    setpoints: tuple[tuple[float, float], ...] = ()
    band: float = 0.02
    x_abs: float = 0.005
    theta_abs: float = 0.002
    final_window: float = 0.1

    @property
    def states(self) -> tuple[str, ...]:
        return self.problem.plant.states

    @property
    def control_input(self) -> str | None:
        return self.problem.plant.control_input

    @property
    def position(self) -> str | None:
        return self.problem.plant.position

    @property
    def angle(self) -> str | None:
        return self.problem.plant.angle

    @property
    def Q(self) -> tuple[tuple[float, ...], ...]:
        return self.problem.Q

    @property
    def R(self) -> float:
        return float(self.problem.R[0][0])

    @property
    def violation_tolerance(self) -> float:
        return self.problem.violation_tolerance

    @property
    def u_max(self) -> float | None:
        """|u| ≤ u_max, the saturation of the control input (None = none)."""
        return self.problem.u_max

    def op(self, state: str | None) -> float:
        """Operating value of ``state`` (0 for None)."""
        return 0.0 if state is None else self.problem.plant.op(state)


# --------------------------------------------------------------------------- building blocks

def _dt(t: np.ndarray) -> np.ndarray:
    """Interval lengths t_{k+1} − t_k, shape (K−1,) [s]."""
    return np.diff(np.asarray(t, dtype=float))


def rect_integral(t: np.ndarray, g: np.ndarray) -> float:
    """Σ_{k<K−1} g_k (t_{k+1} − t_k): the zero-order-hold integral of samples ``g`` (K,)."""
    g = np.asarray(g, dtype=float)
    if g.size < 2:
        return 0.0
    return float(np.sum(g[:-1] * _dt(t)))


def settling_time(t: np.ndarray, e: np.ndarray, band: float, band_abs: float,
                  start: float | None = None) -> float:
    """Settling time of the error ``e`` (K,) sampled at ``t`` (K,) [s].

    The band is ``max(band · max_k |e_k|, band_abs)``. The settling time is the first sample
    time after the last sample outside the band, measured from ``start`` [s] (default
    ``t[0]``): 0 if the error never leaves the band, NaN if it is still outside at the last
    sample (never settles).
    """
    e = np.abs(np.asarray(e, dtype=float))
    if e.size == 0 or not np.all(np.isfinite(e)):
        return math.nan
    t0 = float(t[0]) if start is None else float(start)
    width = max(band * float(e.max()), band_abs)
    outside = np.flatnonzero(e > width)
    if outside.size == 0:
        return 0.0
    last = int(outside[-1])
    if last == e.size - 1:
        return math.nan
    return float(t[last + 1] - t0)


def violation_stats(t: np.ndarray, s: np.ndarray, limit: "float | Bound | None",
                    rtol: float = VIOLATION_RTOL) -> tuple[float, float, float, float]:
    """(count, time [s], max, integral) of the excess of samples ``s`` over a bound.

    ``limit`` is a :class:`plants.problem.Bound` or a number b for |s| ≤ b. A sample violates
    the bound beyond the tolerance (for |s| ≤ b: |s_k| > (1 + rtol) · b; ``Bound.excess`` in
    general); its excess is then its distance past the limit (|s_k| − b), else 0. count:
    violating samples; time: Σ Δt over intervals whose left sample violates; max: largest
    excess (0 if none); integral: rectangle-rule ∫ excess dt. All NaN when ``limit`` is None
    (not configured).
    """
    if limit is None:
        return (math.nan,) * 4
    bound = limit if isinstance(limit, Bound) else Bound("s", -float(limit), float(limit))
    over, excess = bound.excess(np.asarray(s, dtype=float), rtol)
    count = float(np.count_nonzero(over))
    time = rect_integral(t, over.astype(float))
    peak = float(excess.max()) if excess.size else 0.0
    return count, time, peak, rect_integral(t, excess)


# --------------------------------------------------------------------------- signals of a run

def _column(traj: Trajectory, group: str, name: str, array: np.ndarray) -> np.ndarray:
    names = tuple(traj.names.get(group, ()))
    array = np.asarray(array, dtype=float)
    if array.ndim == 1:
        return array
    if name in names:
        return array[:, names.index(name)]
    if array.shape[1] == 1:
        return array[:, 0]
    raise KeyError(f"{name!r} is not one of the trajectory's {group}: {list(names)}")


def force_applied(traj: Trajectory, s: MetricSettings) -> np.ndarray:
    """Applied control input u_k [input unit], shape (K,); zeros for a plant without input."""
    if s.control_input is None:
        return np.zeros(np.asarray(traj.t).shape)
    return _column(traj, "input_names", s.control_input, traj.u)


def force_commanded(traj: Trajectory, s: MetricSettings) -> np.ndarray:
    """Commanded control input [input unit], shape (K,); zeros for a plant without input."""
    if s.control_input is None:
        return np.zeros(np.asarray(traj.t).shape)
    return _column(traj, "input_names", s.control_input, traj.u_cmd)


def setpoint_values(setpoints: Sequence[tuple[float, float]], t: np.ndarray, before: float = 0.0) -> np.ndarray:
    """The piecewise-constant position setpoint r(t) [position unit] at times ``t`` [s] (any
    shape, same shape out).

    ``setpoints`` = ((time [s], value), ...): r = ``before`` (the position's operating value)
    before the first step; from each step's time on (within :data:`SETPOINT_TIME_TOL`, so
    t = k·h rounding cannot delay a step by a sample) r is its value, a later entry overriding
    an earlier one. The one definition of the reference: the controllers' reference function
    and the metrics both use it."""
    t = np.asarray(t, dtype=float)
    r = np.full(t.shape, float(before))
    for time, value in setpoints:
        r[t >= float(time) - SETPOINT_TIME_TOL] = float(value)
    return r


def cart_reference(traj: Trajectory, s: MetricSettings) -> np.ndarray:
    """r(t_k): the scenario's position setpoint at each sample, shape (K,)."""
    return setpoint_values(s.setpoints, traj.t, before=s.op(s.position))


def last_setpoint_time(traj: Trajectory, s: MetricSettings) -> float:
    """Time [s] of the last setpoint step at or before the end of the run; ``t[0]`` (0) when
    there is none (regulation). Settling time and overshoot of x are measured from it."""
    t = np.asarray(traj.t, dtype=float)
    t_end = float(t[-1]) if t.size else 0.0
    times = [float(time) for time, _ in s.setpoints if float(time) <= t_end + SETPOINT_TIME_TOL]
    start = float(t[0]) if t.size else 0.0
    return max([start, *times])


def _since_last_setpoint(traj: Trajectory, s: MetricSettings) -> tuple[float, np.ndarray]:
    """(t_s, mask of the samples t_k ≥ t_s) with t_s = :func:`last_setpoint_time`."""
    t_s = last_setpoint_time(traj, s)
    return t_s, np.asarray(traj.t, dtype=float) >= t_s - SETPOINT_TIME_TOL


def position_error(traj: Trajectory, s: MetricSettings) -> np.ndarray:
    """x_k − r_k [position unit], shape (K,)."""
    return traj.state(s.position) - cart_reference(traj, s)


def angle_deviation(traj: Trajectory, s: MetricSettings) -> np.ndarray:
    """θ_k − θ_op [angle unit], shape (K,): the angle from its operating value."""
    return traj.state(s.angle) - s.op(s.angle)


# --------------------------------------------------------------------------- the metric columns
# Each function (traj, settings) -> number; its docstring is the definition shown in reports.
# "x" is the position role, "θ" the angle role minus its operating value, "u" the control input.

def effort_u2(traj: Trajectory, s: MetricSettings) -> float:
    """Control energy ∫ u² dt of the applied input over the run."""
    return rect_integral(traj.t, force_applied(traj, s) ** 2)


def effort_abs(traj: Trajectory, s: MetricSettings) -> float:
    """Control effort ∫ |u| dt of the applied input over the run."""
    return rect_integral(traj.t, np.abs(force_applied(traj, s)))


def u_peak(traj: Trajectory, s: MetricSettings) -> float:
    """Peak applied input max_k |u_k|."""
    f = force_applied(traj, s)
    return float(np.max(np.abs(f))) if f.size else math.nan


def saturation_frac(traj: Trajectory, s: MetricSettings) -> float:
    """Fraction of the run time during which the applied input is at its bound
    (|u| ≥ (1 − 1e-6) u_max); 0 without an input bound."""
    limit = s.u_max
    if limit is None or traj.t.size < 2:
        return 0.0
    at_bound = np.abs(force_applied(traj, s)) >= (1 - SATURATION_RTOL) * limit
    return rect_integral(traj.t, at_bound.astype(float)) / float(traj.t[-1] - traj.t[0])


def u_variation(traj: Trajectory, s: MetricSettings) -> float:
    """Total variation Σ_k |u_{k+1} − u_k| of the applied input (actuator wear)."""
    return float(np.sum(np.abs(np.diff(force_applied(traj, s)))))


def settling_time_x(traj: Trajectory, s: MetricSettings) -> float:
    """Settling time of the position error e = x − r after the last setpoint change:
    with t_s the time of the last setpoint step at or before the end of the run (the start
    of the run, 0, when there is none), the time from t_s to the first sample after the last
    one (at t ≥ t_s) where |e| exceeds max(band · max_{t ≥ t_s} |e|, x_abs), band = 2 % by
    default. The wait before the step is not counted. NaN if |e| is outside the band at the
    end (never settles) or the run failed.
    Differs from MATLAB's ``stepinfo`` (band = 2 % of the peak |y − y_final| around the
    final *DC value*, interpolated between samples) and python-control's ``step_info``
    (band = 2 % of |y_final| or of the step size): the latter is a zero-width band when
    regulating to zero, and neither has an absolute floor, so measurement-level wiggles
    after a small excursion count as "not settled"."""
    if not traj.success or s.position is None:
        return math.nan
    t_s, sel = _since_last_setpoint(traj, s)
    t = np.asarray(traj.t, dtype=float)
    return settling_time(t[sel], position_error(traj, s)[sel], s.band, s.x_abs, start=t_s)


def settling_time_theta(traj: Trajectory, s: MetricSettings) -> float:
    """Settling time of the angle deviation θ (reference: its operating value), from the start
    of the run: the first sample after the last one where |θ| exceeds max(band · max|θ|,
    theta_abs), band = 2 % by default. NaN if never settles or the run failed (the band rule
    of settling_time_x, but always counted from t = 0)."""
    if not traj.success or s.angle is None:
        return math.nan
    return settling_time(traj.t, angle_deviation(traj, s), s.band, s.theta_abs)


def overshoot_x(traj: Trajectory, s: MetricSettings) -> float:
    """Largest excursion of the position past its final reference r_end after the last setpoint
    change (time t_s as in settling_time_x; the start of the run when there is none), in the
    direction of travel d = sign(r_end − x_s), x_s the position at the first sample at or
    after t_s: max(0, max_{t ≥ t_s} d (x − r_end)). Excursions before t_s do not count.
    With no travel (d = 0, e.g. regulation from x = r_end) the peak deviation
    max_{t ≥ t_s} |x − r_end|. NaN if the run failed."""
    if not traj.success or s.position is None:
        return math.nan
    _, sel = _since_last_setpoint(traj, s)
    x = traj.state(s.position)[sel]
    r_end = float(cart_reference(traj, s)[-1])
    d = np.sign(r_end - x[0])
    if d == 0:
        return float(np.max(np.abs(x - r_end)))
    return float(max(0.0, np.max(d * (x - r_end))))


def ss_error_x(traj: Trajectory, s: MetricSettings) -> float:
    """Steady-state position error |mean(x − r)| over the samples in the final
    ``final_window`` (10 % by default) of the run. NaN if the run failed."""
    if not traj.success or s.position is None:
        return math.nan
    t = np.asarray(traj.t, dtype=float)
    start = t[-1] - s.final_window * (t[-1] - t[0])
    sel = t >= start - 1e-12
    return float(abs(np.mean(position_error(traj, s)[sel])))


def bound_signal(traj: Trajectory, s: MetricSettings, bound: Bound) -> np.ndarray:
    """The samples a bound is checked on, shape (K,), absolute values: the *commanded* input
    for a bound on the control input, the true state for a state, the recorded output (as the
    plant reports it, measurement noise included when the scenario adds any) for an output."""
    if bound.variable == s.control_input:
        return force_commanded(traj, s)
    if bound.variable in s.states:
        return traj.state(bound.variable)
    return traj.output(bound.variable)


def _violations(traj: Trajectory, s: MetricSettings, c: str) -> tuple[float, float, float, float]:
    bound = s.problem.bound(c)
    if bound is None:
        return (math.nan,) * 4
    return violation_stats(traj.t, bound_signal(traj, s, bound), bound, rtol=s.violation_tolerance)


def viol_count(traj: Trajectory, s: MetricSettings, c: str) -> float:
    """Number of samples where the bounded signal is beyond its limit by more than the
    tolerance: |s − c| > (1 + tol) · h for min ≤ s ≤ max with c, h its centre and half-width
    (|s| > (1 + tol) · limit for the input's bound |u| ≤ limit, |s − op| > (1 + tol) · limit
    for the position's and the angle's |s − op| ≤ limit), s > (1 + tol) · max or
    s < min − tol · |min| for a one-sided bound; tol = ``violation_tolerance`` (1e-6 unless
    ``[constraints]`` sets it; a hard bound met to the solver's tolerance is no violation).
    The input: the *commanded* input; a state: the true state; an output: as recorded. NaN
    (not configured) when the bound is not set."""
    return _violations(traj, s, c)[0]


def viol_time(traj: Trajectory, s: MetricSettings, c: str) -> float:
    """Time spent beyond the limit, Σ Δt over intervals whose left sample violates it
    (beyond the tolerance, as in the count; tol = ``violation_tolerance``)."""
    return _violations(traj, s, c)[1]


def viol_max(traj: Trajectory, s: MetricSettings, c: str) -> float:
    """Largest excess over the violating samples: the distance past the violated limit
    (beyond the tolerance, as in the count; tol = ``violation_tolerance``), 0 if never violated."""
    return _violations(traj, s, c)[2]


def viol_integral(traj: Trajectory, s: MetricSettings, c: str) -> float:
    """∫ excess dt over the violating samples (beyond the tolerance, as in the count;
    tol = ``violation_tolerance``; rectangle rule)."""
    return _violations(traj, s, c)[3]


def _solve_ms(traj: Trajectory) -> np.ndarray:
    st = np.asarray(traj.solve_time, dtype=float)
    return st[np.isfinite(st)] * 1e3


def solve_ms_median(traj: Trajectory, s: MetricSettings) -> float:
    """Median wall time of the controller's ``step`` calls [ms]."""
    ms = _solve_ms(traj)
    return float(np.median(ms)) if ms.size else math.nan


def solve_ms_p95(traj: Trajectory, s: MetricSettings) -> float:
    """95th percentile (linear interpolation) of the ``step`` wall times [ms]."""
    ms = _solve_ms(traj)
    return float(np.percentile(ms, 95)) if ms.size else math.nan


def solve_ms_max(traj: Trajectory, s: MetricSettings) -> float:
    """Largest ``step`` wall time [ms]."""
    ms = _solve_ms(traj)
    return float(np.max(ms)) if ms.size else math.nan


def deadline_misses(traj: Trajectory, s: MetricSettings) -> float:
    """Number of controller samples whose ``step`` took longer than the control period
    (a real-time controller would have missed its deadline; in simulation nothing waits)."""
    return float(np.count_nonzero(np.asarray(traj.solve_time, dtype=float) > s.control_period))


def solver_failures(traj: Trajectory, s: MetricSettings) -> float:
    """Number of controller samples whose status reports a failure handled by a policy
    (``solver_failed``, ``hold_last``, ``fallback_lqr``, ``error``)."""
    return float(sum(1 for st in np.asarray(traj.status, dtype=str) if st in FAILURE_STATUSES))


def solver_retries(traj: Trajectory, s: MetricSettings) -> float:
    """Number of controller samples with status ``ok_retry``: the primary solver failed and
    the retry solver's solution was applied (OSQP → Clarabel for ``mpc-osqp``, the default
    SQP → ``sqp-osqp`` for ``nmpc-casadi``). Not failures (the optimal move was applied), so
    not in ``solver_failures``, but each costs a second solve."""
    return float(np.count_nonzero(np.asarray(traj.status, dtype=str) == STATUS_OK_RETRY))


def cost_J(traj: Trajectory, s: MetricSettings) -> float:
    """Common quadratic cost J = ∫ eᵀ Q e + R u² dt with e the state minus the operating point
    and the position minus r instead, and the applied input u, with the experiment's [cost] Q
    and R for every controller (rectangle rule). Unit: s. The weights are Bryson-scaled,
    Q_ii = 1/e_i,max² and R = 1/u_max² (each in 1/unit² of its variable), so the integrand is
    dimensionless and J is a time: the number of seconds spent at the reference deviations and
    input of the scaling. NaN if the run failed."""
    if not traj.success:
        return math.nan
    e = np.column_stack([traj.state(n) - s.op(n) for n in s.states])
    if s.position is not None:
        i = s.states.index(s.position)
        e[:, i] = position_error(traj, s)
    Q = np.asarray(s.Q, dtype=float)
    stage = np.einsum("ki,ij,kj->k", e, Q, e) + s.R * force_applied(traj, s) ** 2
    return rect_integral(traj.t, stage)


# --------------------------------------------------------------------------- the table

ID_COLUMNS = ("experiment", "controller", "scenario", "seed", "success", "failure_reason")

#: The plant roles, and the metrics that read each (besides ``viol_track_*``: the position,
#: ``viol_angle_*``: the angle).
ROLES = ("position", "angle")
#: (column, what its unit is made of, function): "u" the input's unit, "position"/"angle" the
#: role's unit, "u²·s" etc. composed with :func:`unit_of`.
_SIMPLE: tuple[tuple[str, tuple[str, str], Callable[[Trajectory, MetricSettings], float]], ...] = (
    ("effort_u2", ("u", "²·s"), effort_u2),
    ("effort_abs", ("u", "·s"), effort_abs),
    ("u_peak", ("u", ""), u_peak),
    ("saturation_frac", ("", "1"), saturation_frac),
    ("u_variation", ("u", ""), u_variation),
    ("settling_time_x", ("", "s"), settling_time_x),
    ("settling_time_theta", ("", "s"), settling_time_theta),
    ("overshoot_x", ("position", ""), overshoot_x),
    ("ss_error_x", ("position", ""), ss_error_x),
)
_VIOL = (("count", viol_count), ("time", viol_time), ("max", viol_max), ("integral", viol_integral))
_VIOL_STATS = tuple(stat for stat, _ in _VIOL)
_TIMING = (
    ("solve_ms_median", "ms", solve_ms_median),
    ("solve_ms_p95", "ms", solve_ms_p95),
    ("solve_ms_max", "ms", solve_ms_max),
    ("deadline_misses", "1", deadline_misses),
    ("solver_failures", "1", solver_failures),
    ("solver_retries", "1", solver_retries),
    ("cost_J", "s", cost_J),
)
#: The shorthand bounds whose violation columns every metrics.csv has (NaN when not set).
SHORTHAND_BOUNDS = tuple(SHORTHANDS)
_SHORTHAND_ROLE = {"force": "u", **{k: r for k, r in SHORTHANDS.items() if k != "force"}}


def bound_columns(name: str) -> tuple[str, ...]:
    """The four violation columns of the bound whose metric stem is ``name``."""
    return tuple(f"viol_{name}_{stat}" for stat in _VIOL_STATS)


def metric_columns(bound_names=()) -> tuple[str, ...]:
    """The metric columns of an experiment, in order: :data:`METRIC_COLUMNS` (the trajectory's,
    then the design's margins), then the columns of its other bounds (``bound_names``, e.g.
    ``["motor.i"]``) sorted, as ``metrics.csv`` holds them (:func:`experiments.results.layout.columns`)."""
    extra = sorted(c for n in bound_names if n not in SHORTHAND_BOUNDS for c in bound_columns(n))
    return METRIC_COLUMNS + tuple(extra)


#: The trajectory's metric columns every metrics.csv has, in order (after :data:`ID_COLUMNS`).
TRAJECTORY_COLUMNS: tuple[str, ...] = (tuple(name for name, _, _ in _SIMPLE)
                                       + tuple(c for n in SHORTHAND_BOUNDS for c in bound_columns(n))
                                       + tuple(name for name, _, _ in _TIMING))
#: The metric columns every metrics.csv has, in order: the trajectory's, then the design's
#: stability margins (:data:`experiments.margins.MARGIN_COLUMNS`); an experiment's other bounds
#: add theirs after them (:func:`metric_columns`).
METRIC_COLUMNS: tuple[str, ...] = TRAJECTORY_COLUMNS + MARGIN_COLUMNS


def _compose(unit: str, suffix: str) -> str:
    """``unit`` with ``suffix`` ("²·s", "·s", ""): "V²·s"; a unitless variable's "s" for
    "²·s", nothing for ""."""
    if unit:
        return unit + suffix
    return suffix.lstrip("²·") if suffix.endswith("s") else ""


def _role_unit(problem: Problem | None, role: str) -> str:
    if problem is None:
        return ""
    if role == "u":
        return problem.input_unit
    if role in ("position", "angle"):
        return problem.unit(getattr(problem.plant, role))
    return role


def _bound_unit(problem: Problem | None, name: str) -> str:
    """The unit of the variable the bound ``name`` limits ("" when unknown)."""
    if problem is None:
        return ""
    b = problem.bound(name)
    if b is not None:
        return problem.unit(b.variable)
    return _role_unit(problem, _SHORTHAND_ROLE.get(name, ""))


def _table(problem: Problem | None, bound_names=()) -> list[tuple[str, str, Callable]]:
    """(column, unit, function) of every metric column; units from the problem's plant."""
    table = [(name, _compose(_role_unit(problem, role), suffix) if role else suffix, fn)
             for name, (role, suffix), fn in _SIMPLE]
    def viol(c: str) -> list[tuple[str, str, Callable]]:
        unit = _bound_unit(problem, c)
        return [(f"viol_{c}_{stat}", {"count": "1", "time": "s", "max": unit, "integral": _compose(unit, "·s")}[stat],
                 _bind(fn, c)) for stat, fn in _VIOL]

    for c in SHORTHAND_BOUNDS:
        table += viol(c)
    table.extend(_TIMING)
    others = [row for n in bound_names if n not in SHORTHAND_BOUNDS for row in viol(n)]
    return table + sorted(others, key=lambda row: row[0])   # as metric_columns orders them


def _bind(fn: Callable[[Trajectory, MetricSettings, str], float], c: str):
    def metric(traj: Trajectory, s: MetricSettings) -> float:
        return fn(traj, s, c)
    return metric


def _other_bounds(problem: Problem | None) -> tuple[str, ...]:
    return () if problem is None else tuple(b.name for b in problem.bounds if b.name not in SHORTHAND_BOUNDS)


_DOC_FN = {name: fn for name, _, fn in _SIMPLE + _TIMING}


def _doc_fn(column: str):
    if column in _DOC_FN:
        return _DOC_FN[column]
    stat = column.rsplit("_", 1)[1]
    return dict(_VIOL)[stat]


def undefined_reasons(row: dict, limits: dict[str, float | None]) -> dict[str, str]:
    """{column: reason} of the undefined metric columns of one metrics.csv row (its bounds'
    columns included: ``limits`` names every bound of the experiment)."""
    out = {}
    for name in metric_columns(tuple(limits)):
        reason = undefined_reason(name, float(row.get(name, math.nan)), success=bool(row["success"]),
                                  limits=limits, roles=row_roles(row), kind=row.get("kind"),
                                  failure_reason=str(row.get("failure_reason", "")))
        if reason is not None:
            out[name] = reason
    return out


def row_roles(row: dict) -> dict[str, bool] | None:
    """{role: whether the plant has it} from a metrics row's ``position``/``angle`` columns
    (empty when the plant has no such role); None for a row without those columns."""
    if "position" not in row and "angle" not in row:
        return None
    return {role: bool(row.get(role, "")) for role in ROLES}


#: Metrics that a run may leave undefined, and why (besides ``run failed``).
_CAN_BE_UNSETTLED = ("settling_time_x", "settling_time_theta")
_ROLE_OF = {"settling_time_x": "position", "overshoot_x": "position", "ss_error_x": "position",
            "settling_time_theta": "angle"}


def role_of(column: str) -> str | None:
    """The plant role (``position``, ``angle``) a metric column reads, or None."""
    c = constraint_of(column)
    if c == "track":
        return "position"
    if c == "angle":
        return "angle"
    return _ROLE_OF.get(column)


def constraint_of(column: str) -> str | None:
    """The bound (its metric stem: ``force``, ``track``, ``angle``, ``motor.i``) of a
    ``viol_<name>_<count|time|max|integral>`` column, else None."""
    if not column.startswith("viol_"):
        return None
    head, _, stat = column[len("viol_"):].rpartition("_")
    return head if head and stat in _VIOL_STATS else None


def undefined_reason(column: str, value: float, *, success: bool,
                     limits: dict[str, float | None], roles: dict[str, bool] | None = None,
                     kind: str | None = None, failure_reason: str = "") -> str | None:
    """Why ``value`` of ``column`` is undefined, or None when it is a number.

    A margin column's reason is :func:`experiments.margins.margin_undefined_reason` of the
    run's controller ``kind`` and ``failure_reason``; for the others:

    ``no such role`` for a metric of a role (position, angle) that the plant does not have
    (``roles[role]`` false; ``roles`` None: every role present); ``not configured`` for a
    violation metric whose bound (``limits[name]``, by metric stem) is not set; ``run failed``
    for any other undefined value of a failed run; ``not settled`` for a settling time of a
    successful run whose error is still outside its band at the end.
    """
    if not (isinstance(value, float) and math.isnan(value)):
        return None
    if column in MARGIN_COLUMNS:
        return margin_undefined_reason(kind, failure_reason)
    role = role_of(column)
    if roles is not None and role is not None and not roles.get(role, True):
        return NO_SUCH_ROLE
    c = constraint_of(column)
    if c is not None and limits.get(c) is None:
        return NOT_CONFIGURED
    if not success:
        return RUN_FAILED
    if column in _CAN_BE_UNSETTLED:
        return NOT_SETTLED
    return "no samples"


def metric_definitions(problem: Problem | None = None) -> dict[str, dict[str, object]]:
    """{column: {"unit", "doc", "better", "undefined", "order"}} for every metric column of an
    experiment whose runs have ``problem`` (units from its plant, as the FMU declares them; ""
    where it declares none or without a problem; the columns of its bounds included): the docs
    are the functions' docstrings, ``better`` is ``"lower"`` (every metric is a cost),
    ``undefined`` lists the reasons the column can be NaN (see :func:`undefined_reason`) and
    ``order`` is the column's position in metrics.csv (JSON readers may sort the keys)."""
    out = {}
    rows = _table(problem, _other_bounds(problem))
    n_trajectory = len(TRAJECTORY_COLUMNS)
    for order, (name, unit, _) in enumerate(rows):
        if order == n_trajectory:      # the design's margins follow the trajectory's columns
            out.update(margin_definitions(len(out)))
        order = len(out)
        doc = " ".join(inspect.getdoc(_doc_fn(name)).split())
        c = constraint_of(name)
        if c is not None:
            doc = f"[{c}] {doc}"
        reasons = []
        if role_of(name):
            reasons.append(NO_SUCH_ROLE)
        if c is not None:
            reasons.append(NOT_CONFIGURED)
        if name in _CAN_BE_UNSETTLED:
            reasons.append(NOT_SETTLED)
        reasons.append(RUN_FAILED)
        out[name] = {"unit": unit, "doc": doc, "better": "lower", "undefined": reasons, "order": order}
    if len(rows) == n_trajectory:
        out.update(margin_definitions(len(out)))
    return out


def compute_metrics(traj: Trajectory, s: MetricSettings) -> dict[str, float]:
    """The trajectory's metric columns of one run, {column: value} in :data:`TRAJECTORY_COLUMNS`
    order, then the problem's other bounds' (the margin columns come from the design:
    :func:`experiments.margins.margin_metrics`)."""
    return {name: float(fn(traj, s)) for name, _, fn in _table(s.problem, _other_bounds(s.problem))}


def failed_metrics(bound_names=()) -> dict[str, float]:
    """Metric columns of a run that produced no trajectory at all (all NaN)."""
    return {name: math.nan for name in metric_columns(bound_names)}
