"""Controllers on the nonlinear CasADi twin at 50 Hz: LQR, pole placement, cascade PID, LQI, LQG."""

import numpy as np
import pytest

from cosim.protocol import STATUS_OK, Controller, ControlStep
from designs import (
    LQGController, LQIController, PIDController, StateFeedbackController, bryson, default_cascade_tuning,
    discretize, dlqr, kalman, lqi, lqr, place,
)
from designs.pid import CascadePIDTuning, PIDGains, cascade_from_state_feedback
from designs.pole_placement import DEFAULT_POLES

from design_helpers import simulate_nonlinear

DT = 0.02
X0 = [0.0, 0.0, 0.1, 0.0]  # 0.1 rad tilt


def _q_r():
    return bryson([0.5, 2.0, 0.1, 1.0], [20.0])


def test_all_controllers_implement_the_protocol(lin):
    ld = discretize(lin, DT)
    lq = dlqr(ld.A, ld.B, *_q_r(), dt=DT)
    kd = kalman(ld, V=[1e-4, 1e-4], force_noise_var=0.25, measured=("x", "theta"))
    ctrls = [
        StateFeedbackController(lq, ld),
        LQIController(lqi(lin, *_q_r(), Q_int=[4.0], dt=DT)),
        LQGController(lq, kd),
        PIDController(default_cascade_tuning(), DT),
    ]
    for c in ctrls:
        assert isinstance(c, Controller)
        c.reset()
        n_y = 2 if isinstance(c, LQGController) else 4
        step = c.step(0.0, np.zeros(n_y))
        assert isinstance(step, ControlStep) and step.status == STATUS_OK and step.u.shape == (1,)
        assert step.solve_time >= 0
        c.observe_applied(0.0, step.u)


@pytest.mark.parametrize("kind", ["lqr", "dlqr", "place", "pid"])
def test_stabilizes_the_nonlinear_twin_at_50_hz(twin, lin, kind):
    ld = discretize(lin, DT)
    if kind == "lqr":
        ctrl = StateFeedbackController(lqr(lin.A, lin.B, *_q_r()), lin, u_max=20.0)
    elif kind == "dlqr":
        ctrl = StateFeedbackController(dlqr(ld.A, ld.B, *_q_r(), dt=DT), ld, u_max=20.0)
    elif kind == "place":
        ctrl = StateFeedbackController(place(lin.A, lin.B, DEFAULT_POLES), lin, u_max=20.0)
    else:
        ctrl = PIDController(default_cascade_tuning(), DT, u_max=20.0)
    t, X, U, _ = simulate_nonlinear(twin, ctrl, X0, 12.0, DT)
    assert np.abs(U).max() <= 20.0
    assert np.abs(X[-1, 2]) < 1e-3 and np.abs(X[-1, 3]) < 1e-2, kind
    assert np.abs(X[-1, 0]) < 0.02, kind  # back near the origin
    assert np.abs(X[:, 2]).max() < 0.3


def test_tracks_a_cart_setpoint(twin, lin):
    ref = lambda t: 0.5 if t >= 1.0 else 0.0  # noqa: E731
    ctrl = StateFeedbackController(lqr(lin.A, lin.B, *_q_r()), lin, u_max=20.0, reference=ref)
    _, X, _, _ = simulate_nonlinear(twin, ctrl, [0, 0, 0, 0], 10.0, DT)
    assert X[-1, 0] == pytest.approx(0.5, abs=1e-3)
    ctrl = PIDController(default_cascade_tuning(), DT, u_max=20.0, reference=ref)
    _, X, _, steps = simulate_nonlinear(twin, ctrl, [0, 0, 0, 0], 25.0, DT)
    assert X[-1, 0] == pytest.approx(0.5, abs=5e-3)
    assert "theta_ref" in steps[-1].extras


def test_pid_cascade_equals_state_feedback_without_filters_and_integrators(lin):
    """With tf = 0, ki = 0 and exact derivatives the cascade is the state feedback it was mapped from."""
    K = place(lin.A, lin.B, DEFAULT_POLES).K
    tuning = cascade_from_state_feedback(K, position_ti=np.inf, tf=0.0, theta_ref_max=10.0)
    assert tuning.position.ki == 0.0
    # Feed a linear motion so the backward differences are exact derivatives of x and θ.
    pid = PIDController(tuning, DT)
    v, omega = 0.3, -0.2
    for k in range(3):
        t = k * DT
        x = np.array([0.1 + v * t, v, 0.02 + omega * t, omega])
        u = pid.step(t, x).u
    np.testing.assert_allclose(u, -K @ x, rtol=1e-10)


def test_pid_anti_windup_clamps_the_position_integrator(twin):
    """Clamping: i_pos holds on exactly the steps where F (at ±u_max) or θ_ref (at its limit) is
    saturated and the increment T (r − x) would push it further; otherwise i_pos += T (r − x)."""
    tuning = default_cascade_tuning()
    kp_ang, ki_pos, th_max = tuning.angle.kp, tuning.position.ki, tuning.theta_ref_max
    runs = {}
    for aw in ("clamping", "none"):
        ctrl = PIDController(tuning, DT, u_max=3.0, reference=lambda t: 1.0, anti_windup=aw)
        _, X, U, steps = simulate_nonlinear(twin, ctrl, [0, 0, 0, 0], 6.0, DT)
        i_pos = np.array([s.extras["i_pos"] for s in steps])
        inc = DT * (1.0 - X[:-1, 0])
        frozen = 0
        for k in range(len(steps) - 1):
            excess_f = steps[k].extras["u_unsat"][0] - U[k, 0]
            th_ref = steps[k].extras["theta_ref"]
            pushes_f = excess_f != 0 and np.sign(-kp_ang * ki_pos * inc[k]) == np.sign(excess_f)
            pushes_th = abs(th_ref) == th_max and np.sign(ki_pos * inc[k]) == np.sign(th_ref)
            if aw == "clamping" and (pushes_f or pushes_th):
                assert i_pos[k + 1] == i_pos[k], k
                frozen += 1
            else:
                assert i_pos[k + 1] == pytest.approx(i_pos[k] + inc[k], abs=1e-15), (aw, k)
        runs[aw] = (i_pos, frozen, np.mean(np.abs(U[:, 0]) == 3.0))
    assert runs["clamping"][1] > 0 and runs["none"][1] == 0   # the holding branch is exercised
    assert runs["none"][2] > 0.05                 # the 3 N limit is really active
    assert np.abs(runs["clamping"][0]).max() < np.abs(runs["none"][0]).max()


def test_lqi_and_lqg_on_the_nonlinear_twin(twin, lin):
    ld = discretize(lin, DT)
    d = lqi(lin, *_q_r(), Q_int=[4.0], dt=DT)
    ctrl = LQIController(d, u_max=20.0, reference=lambda t: 0.2)
    _, X, _, _ = simulate_nonlinear(twin, ctrl, X0, 20.0, DT, f_dist=0.5)
    assert X[-1, 0] == pytest.approx(0.2, abs=1e-4)  # integral action on the nonlinear plant
    kd = kalman(ld, V=[1e-4, 1e-4], force_noise_var=0.25, measured=("x", "theta"))
    lq = dlqr(ld.A, ld.B, *_q_r(), dt=DT)

    class Measured(LQGController):  # the simulator hands over the full state; measure x, θ
        def step(self, t, y):
            return super().step(t, np.asarray(y)[[0, 2]])

    _, X, _, steps = simulate_nonlinear(twin, Measured(lq, kd, u_max=20.0), X0, 10.0, DT)
    assert np.abs(X[-1]).max() < 1e-3
    # The filter starts at x̂ = 0 while θ = 0.1 rad; its error must die out far faster than the
    # state itself (X near the end is ~1e-5, so an absolute 1e-3 check alone would be vacuous).
    err = np.abs(np.array([s.extras["x_hat"] for s in steps]) - X[:-1]).max(axis=1)  # x̂ₖ estimates Xₖ
    assert err[0] > 0.05                              # a real initial error to converge from
    assert err[int(4.0 / DT):].max() < 1e-4 * err.max()
    assert err[-1] < 1e-6 * np.abs(X[-2]).max()


def test_state_feedback_is_the_control_law(lin):
    K = lqr(lin.A, lin.B, *_q_r()).K
    c = StateFeedbackController(K, lin, u_max=5.0, reference=lambda t: 0.3)
    x = np.array([0.1, 0.0, 0.01, 0.0])
    step = c.step(0.0, x)
    x_ref = np.array([0.3, 0, 0, 0])
    np.testing.assert_allclose(step.extras["u_unsat"], -K @ (x - x_ref))
    np.testing.assert_allclose(step.u, np.clip(-K @ (x - x_ref), -5, 5))


def test_bad_arguments(lin):
    K = lqr(lin.A, lin.B, *_q_r()).K
    with pytest.raises(ValueError, match=r"K has shape \(1, 3\)"):
        StateFeedbackController(np.ones((1, 3)), lin)
    with pytest.raises(ValueError, match="u_max must be None or a positive"):
        StateFeedbackController(K, lin, u_max=0.0)
    with pytest.raises(ValueError, match="reference must be a callable"):
        StateFeedbackController(K, lin, reference=0.5)
    with pytest.raises(ValueError, match="reference_state 'p'"):
        StateFeedbackController(K, lin, reference=lambda t: 0.0, reference_state="p")
    with pytest.raises(ValueError, match="y must have 4 entries"):
        StateFeedbackController(K, lin).step(0.0, [0.0])
    with pytest.raises(ValueError, match="PIDGains.kp must be a finite number >= 0"):
        PIDGains(kp=-1.0)
    with pytest.raises(ValueError, match="theta_ref_max"):
        CascadePIDTuning(PIDGains(1.0), PIDGains(1.0), theta_ref_max=0.0)
    with pytest.raises(ValueError, match="dt must be a positive"):
        PIDController(default_cascade_tuning(), 0.0)
    with pytest.raises(ValueError, match="angle 'phi' is not in y_names"):
        PIDController(default_cascade_tuning(), DT, angle="phi")
    with pytest.raises(ValueError, match="−K > 0"):
        cascade_from_state_feedback(-K)
    ld = discretize(lin, DT)
    kd = kalman(ld, V=[1e-4, 1e-4], force_noise_var=0.25, measured=("x", "theta"))
    with pytest.raises(ValueError, match="differs from the filter's dt"):
        LQGController(dlqr(ld.A, ld.B, *_q_r(), dt=0.01), kd)
    LQGController(dlqr(ld.A, ld.B, *_q_r()), kd)  # a gain of unknown sample time is not checked
