"""Metrics against hand-computed values on synthetic trajectories."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.trajectory import Trajectory
from experiments.metrics import (
    ID_COLUMNS, METRIC_COLUMNS, MetricSettings, compute_metrics, metric_definitions, settling_time,
)
from plants.interface import cartpole_interface
from plants.problem import Problem, bounds_from_constraints

CARTPOLE_Q = ((4.0, 0, 0, 0), (0, 0.25, 0, 0), (0, 0, 100.0, 0), (0, 0, 0, 1.0))


def cartpole_settings(force_limit=None, track_limit=None, angle_limit=None, Q=CARTPOLE_Q, R=1 / 400,
                      control_period=0.02, **settling) -> MetricSettings:
    """The metric settings of a cart-pole run with the given limits (|F|, |x|, |theta|)."""
    bounds = bounds_from_constraints({"force": force_limit, "track": track_limit, "angle": angle_limit},
                                     control_input="F", position="x", angle="theta", op={})
    problem = Problem(plant=cartpole_interface(), Q=Q, R=[[R]], bounds=bounds)
    return MetricSettings(problem=problem, control_period=control_period, **settling)

STATES = ("x", "v", "theta", "omega")

REQUIRED = [
    "effort_u2", "effort_abs", "u_peak", "saturation_frac", "u_variation", "settling_time_x",
    "settling_time_theta", "overshoot_x", "ss_error_x",
    *[f"viol_{c}_{s}" for c in ("force", "track", "angle") for s in ("count", "time", "max", "integral")],
    "solve_ms_median", "solve_ms_p95", "solve_ms_max", "deadline_misses", "solver_failures", "solver_retries",
    "cost_J",
    # of the design, not the trajectory (experiments.margins)
    "gain_margin_low", "gain_margin_high", "phase_margin_deg", "disk_margin", "delay_margin_s",
]


def make_traj(t, x=None, theta=None, u=None, u_cmd=None, solve_ms=None, status=None, success=True,
              v=None, omega=None):
    t = np.asarray(t, dtype=float)
    K = t.size
    cols = [np.zeros(K) if c is None else np.asarray(c, dtype=float) for c in (x, v, theta, omega)]
    X = np.column_stack(cols)
    U = np.zeros((K, 1)) if u is None else np.asarray(u, dtype=float).reshape(K, 1)
    Uc = U.copy() if u_cmd is None else np.asarray(u_cmd, dtype=float).reshape(K, 1)
    st = np.asarray([] if solve_ms is None else solve_ms, dtype=float) * 1e-3
    J = st.size
    return Trajectory(
        t=t, x=X, y=X.copy(), u_cmd=Uc, u=U, d=np.zeros((K, 2)), x_hat=np.full_like(X, np.nan),
        reference=np.zeros((K, 0)), t_ctrl=np.arange(J) * 0.02,
        status=np.asarray(status if status is not None else ["ok"] * J, dtype=str), solve_time=st,
        names={"state_names": STATES, "output_names": STATES, "input_names": ("F",),
               "disturbance_names": ("F_dist", "tau_dist"), "reference_names": ()},
        success=success, failure_reason="" if success else "fell",
    )


def test_columns_and_definitions():
    assert list(METRIC_COLUMNS) == REQUIRED
    assert ID_COLUMNS == ("experiment", "controller", "scenario", "seed", "success", "failure_reason")
    defs = metric_definitions(cartpole_settings().problem)
    assert list(defs) == REQUIRED
    for name, d in defs.items():
        assert d["unit"] and len(d["doc"]) > 20, name
    assert "MATLAB" in defs["settling_time_x"]["doc"] and "python-control" in defs["settling_time_x"]["doc"]
    assert defs["cost_J"]["unit"] == "s"     # Bryson weights: a dimensionless integrand over time
    assert defs["delay_margin_s"]["unit"] == "s" and defs["delay_margin_s"]["better"] == "higher"
    assert defs["gain_margin_low"]["better"] == "lower"
    assert [d["order"] for d in defs.values()] == list(range(len(REQUIRED)))


def test_constant_force():
    t = np.linspace(0.0, 1.0, 11)
    m = compute_metrics(make_traj(t, u=np.full(11, -2.0)), cartpole_settings(force_limit=2.0))
    assert m["effort_u2"] == pytest.approx(4.0)        # 4 N² × 1 s
    assert m["effort_abs"] == pytest.approx(2.0)
    assert m["u_peak"] == 2.0
    assert m["u_variation"] == 0.0
    assert m["saturation_frac"] == pytest.approx(1.0)  # at the bound the whole time
    assert m["viol_force_count"] == 0.0                # the command never exceeded it
    m5 = compute_metrics(make_traj(t, u=np.full(11, 2.0)), cartpole_settings(force_limit=5.0))
    assert m5["saturation_frac"] == 0.0


def test_force_step_and_commanded_violation():
    t = np.linspace(0.0, 1.0, 11)
    u = np.where(np.arange(11) >= 5, 3.0, 0.0)         # 3 N from t = 0.5 s
    cmd = np.where(np.arange(11) >= 5, 4.0, 0.0)       # the controller asked for 4 N
    m = compute_metrics(make_traj(t, u=u, u_cmd=cmd), cartpole_settings(force_limit=3.0))
    assert m["effort_u2"] == pytest.approx(9 * 0.5)    # held on [0.5, 1.0)
    assert m["effort_abs"] == pytest.approx(3 * 0.5)
    assert m["u_variation"] == pytest.approx(3.0)
    assert m["saturation_frac"] == pytest.approx(0.5)
    assert m["viol_force_count"] == 6.0                # samples 5..10
    assert m["viol_force_time"] == pytest.approx(0.5)  # intervals starting at samples 5..9
    assert m["viol_force_max"] == pytest.approx(1.0)
    assert m["viol_force_integral"] == pytest.approx(0.5)


def test_ramp_track_violation():
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0])
    m = compute_metrics(make_traj(t, x=t), cartpole_settings(track_limit=0.3))
    # excess = [0, 0, 0.2, 0.45, 0.7]
    assert m["viol_track_count"] == 3.0
    assert m["viol_track_time"] == pytest.approx(0.5)
    assert m["viol_track_max"] == pytest.approx(0.7)
    assert m["viol_track_integral"] == pytest.approx((0.2 + 0.45) * 0.25)
    # no angle limit configured: NaN, not 0
    assert all(math.isnan(m[f"viol_angle_{s}"]) for s in ("count", "time", "max", "integral"))


def test_settling_time_hand_values():
    t = np.arange(6.0)
    e = np.array([1.0, 0.5, 0.1, 0.03, 0.01, 0.0])
    assert settling_time(t, e, 0.02, 0.0) == 4.0        # 0.03 > 2 % of 1 at t = 3
    assert settling_time(t, e, 0.02, 0.05) == 3.0       # absolute floor 0.05 wins
    assert settling_time(t, -e, 0.02, 0.0) == 4.0       # sign does not matter
    assert settling_time(t, np.zeros(6), 0.02, 0.0) == 0.0
    assert math.isnan(settling_time(t, np.full(6, 0.5), 0.02, 0.0))       # constant error
    assert math.isnan(settling_time(t, np.sin(t) * np.exp(0.3 * t), 0.02, 0.01))  # growing
    assert settling_time(t + 10.0, e, 0.02, 0.0) == 4.0  # measured from the first sample


def test_settling_metrics_of_a_run():
    t = np.arange(6.0)
    theta = np.array([0.05, 0.02, 0.004, 0.0015, 0.001, 0.0])
    s = cartpole_settings(theta_abs=0.002, x_abs=0.005)
    m = compute_metrics(make_traj(t, theta=theta), s)
    assert m["settling_time_theta"] == 3.0              # band max(0.001, 0.002): last out at t = 2
    assert m["settling_time_x"] == 0.0                  # x ≡ 0 never leaves its band
    failed = compute_metrics(make_traj(t, theta=theta, success=False), s)
    for k in ("settling_time_theta", "settling_time_x", "overshoot_x", "ss_error_x", "cost_J"):
        assert math.isnan(failed[k]), k
    assert failed["effort_u2"] == 0.0                   # recorded effort is still reported


def test_overshoot_and_steady_state_error_with_setpoint():
    t = np.arange(5.0)
    x = np.array([0.0, 0.8, 1.2, 1.05, 1.0])
    s = cartpole_settings(setpoints=((0.0, 1.0),), final_window=0.25)
    m = compute_metrics(make_traj(t, x=x), s)
    assert m["overshoot_x"] == pytest.approx(0.2)
    assert m["ss_error_x"] == pytest.approx(abs((0.05 + 0.0) / 2))   # samples t >= 3
    # regulation (no net travel): the peak deviation
    m0 = compute_metrics(make_traj(t, x=[0.0, 0.3, -0.1, 0.0, 0.0]), cartpole_settings())
    assert m0["overshoot_x"] == pytest.approx(0.3)
    # a step later in the run: the error is measured against the step, not against 0
    s2 = cartpole_settings(setpoints=((2.0, 0.5),), final_window=0.5)
    m2 = compute_metrics(make_traj(t, x=[0.0, 0.0, 0.1, 0.4, 0.45]), s2)
    assert m2["ss_error_x"] == pytest.approx(abs(np.mean([0.1 - 0.5, 0.4 - 0.5, 0.45 - 0.5])))
    assert m2["overshoot_x"] == 0.0                     # never passed 0.5


def test_settling_and_overshoot_of_x_count_from_the_last_setpoint_step():
    """Step 0 → 1 m at t = 3 s (a second step after the end of the run does not count); a
    1.5 m excursion before the step is not part of the step response."""
    t = np.arange(11.0)
    x = np.array([0.0, 1.5, 0.0, 0.0, 0.5, 0.9, 1.1, 1.01, 1.0, 1.0, 1.0])
    s = cartpole_settings(setpoints=((3.0, 1.0), (20.0, 2.0)), x_abs=0.005)
    m = compute_metrics(make_traj(t, x=x), s)
    # e from t = 3: [-1, -0.5, -0.1, 0.1, 0.01, 0, 0, 0]; band max(2 % of 1, 0.005) = 0.02;
    # last sample outside at t = 6, so settled at t = 7, i.e. 4 s after the step
    assert m["settling_time_x"] == 4.0
    assert m["overshoot_x"] == pytest.approx(0.1)      # 1.1 − 1, not the 1.5 before the step
    # two steps: measured from the last one (t = 6, 1 → 0.5 m)
    s2 = cartpole_settings(setpoints=((1.0, 1.0), (6.0, 0.5)), x_abs=0.005)
    x2 = np.array([0.0, 0.0, 0.6, 1.0, 1.0, 1.0, 1.0, 0.7, 0.45, 0.5, 0.5])
    m2 = compute_metrics(make_traj(t, x=x2), s2)
    # e from t = 6: [0.5, 0.2, -0.05, 0, 0]; band 0.01; last outside at t = 8 -> 9 − 6 = 3 s
    assert m2["settling_time_x"] == 3.0
    assert m2["overshoot_x"] == pytest.approx(0.05)    # d = sign(0.5 − 1) = −1: 0.45 is 0.05 past


def test_never_settling_offset():
    t = np.linspace(0.0, 10.0, 101)
    x = 0.1 * (1 - np.exp(-t))                          # converges to a 0.1 m offset
    m = compute_metrics(make_traj(t, x=x), cartpole_settings(x_abs=0.005))
    assert math.isnan(m["settling_time_x"])             # reference 0: the error stays 0.1
    assert m["ss_error_x"] == pytest.approx(np.mean(x[t >= 9.0 - 1e-12]))


def test_solver_timing_and_failures():
    t = np.linspace(0.0, 0.08, 5)
    m = compute_metrics(make_traj(t, solve_ms=[1.0, 2.0, 3.0, 4.0, 1.5],
                                  status=["ok", "fallback_lqr", "hold_last", "ok_retry", "ok"]),
                        cartpole_settings(control_period=0.0025))
    assert m["solve_ms_median"] == pytest.approx(2.0)
    assert m["solve_ms_p95"] == pytest.approx(3.8)      # linear interpolation at 0.95·4 = 3.8: 3 + 0.8·1
    assert m["solve_ms_max"] == pytest.approx(4.0)
    assert m["deadline_misses"] == 2.0                  # 3 ms and 4 ms > 2.5 ms
    assert m["solver_failures"] == 2.0                  # fallback_lqr, hold_last; not ok_retry
    assert m["solver_retries"] == 1.0                   # ok_retry


def test_cost_J():
    t = np.linspace(0.0, 1.0, 11)
    Q = tuple(tuple(r) for r in np.diag([4.0, 0.25, 100.0, 1.0]))
    s = cartpole_settings(Q=Q, R=0.25)
    m = compute_metrics(make_traj(t, x=np.full(11, 0.1), u=np.full(11, 2.0), theta=np.full(11, 0.01)), s)
    assert m["cost_J"] == pytest.approx(4 * 0.01 + 100 * 1e-4 + 0.25 * 4.0)
    # with a setpoint the position enters as x − r
    s_ref = cartpole_settings(Q=Q, R=0.25, setpoints=((0.0, 0.1),))
    assert compute_metrics(make_traj(t, x=np.full(11, 0.1)), s_ref)["cost_J"] == pytest.approx(0.0)


def test_controllers_and_metrics_share_one_setpoint():
    """The reference a controller tracks equals the r(t) the metrics judge it against, also at
    the step times on the k·h grid (where rounding could move a step by one sample)."""
    from experiments.execute import reference_function
    from experiments.metrics import cart_reference

    steps = ((0.3, 0.5), (0.7, -0.25))
    t = np.arange(101) * 0.01
    r = cart_reference(make_traj(t), cartpole_settings(setpoints=steps))
    assert [reference_function(steps)(float(tk)) for tk in t] == list(r)
    assert r[29] == 0.0 and r[30] == 0.5 and r[69] == 0.5 and r[70] == -0.25
    assert reference_function(()) is None
