"""Delay, noise, saturation and rate limit each change the closed loop as theory says."""

import numpy as np
import pytest

from cosim import FmuPlant, Schedule, Signals, run_closed_loop
from designs import StateFeedbackController, bryson, discretize, linearize, lqr
from designs.analysis import loop_margins
from plants import cartpole_model

T = 0.01  # controller period [s]
SEED_Q = np.diag([4.0, 0.25, 100.0, 1.0])
SEED_R = np.array([[1.0 / 400.0]])


@pytest.fixture(scope="module")
def model():
    return linearize(cartpole_model())


@pytest.fixture(scope="module")
def fast_gain(model):
    """An aggressive LQR (closed-loop poles down to -40 rad/s) whose margins a one-period
    delay at T = 10 ms visibly eats."""
    Q, R = bryson([0.1, 1.0, 0.05, 1.0], [20.0])
    return lqr(model.A, model.B, Q, R).K


@pytest.fixture()
def plant(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as p:
        yield p


def _delayed_loop(model, K, dt):
    """ZOH plant with a one-sample input delay: z = [x; u_prev], u_prev[k+1] = u[k]."""
    md = discretize(model, dt)
    n = md.n_x
    Aa = np.block([[md.A, md.B], [np.zeros((1, n)), np.zeros((1, 1))]])
    Ba = np.vstack([np.zeros((n, 1)), np.ones((1, 1))])
    Ka = np.hstack([K, np.zeros((1, 1))])
    return md, Aa, Ba, Ka


def test_one_period_delay_is_exactly_one_period(plant, model, fast_gain):
    """Small signal: the simulated delayed loop follows x[j+1] = Ad x[j] + Bd u[j-1],
    u[j] = -K x[j]; the undelayed one x[j+1] = (Ad - Bd K) x[j]. Each simulation matches its
    own prediction far better than the other one."""
    md, Aa, Ba, Ka = _delayed_loop(model, fast_gain, T)
    x0 = np.array([0.0, 0.0, 1e-4, 0.0])
    schedule = Schedule(duration=1.0, control_period=T, comm_step=T / 2)
    m, J = schedule.steps_per_control, schedule.n_control
    Acl = {0: np.block([[md.A - md.B @ fast_gain, np.zeros((4, 1))], [np.zeros((1, 5))]]), 1: Aa - Ba @ Ka}
    pred = {}
    for delay, A in Acl.items():
        z, rows = np.concatenate([x0, [0.0]]), []
        for _ in range(J):
            rows.append(z[:4])
            z = A @ z
        pred[delay] = np.array(rows)
    for delay in (0, 1):
        traj = run_closed_loop(plant, StateFeedbackController(fast_gain, model), schedule,
                               Signals(delay_periods=delay), x0=x0)
        assert traj.success, traj.failure_reason
        x_sim = traj.x[::m][:J]
        scale = np.abs(pred[delay]).max(axis=0)
        own = np.abs(x_sim - pred[delay]).max(axis=0) / scale
        other = np.abs(x_sim - pred[1 - delay]).max(axis=0) / scale
        assert own.max() < 1e-6, own
        assert other.max() > 0.05, other
        if delay:
            assert np.all(traj.u[:m] == 0.0)  # u_initial until the first command arrives
            np.testing.assert_array_equal(traj.u[m::m, 0][: J - 1], traj.u_cmd[: -m : m, 0][: J - 1])


def test_delay_lowers_the_measured_gain_and_phase_margin(plant, model, fast_gain):
    """Theory: a one-period delay turns L(z) into z^-1 L(z), lowering the phase margin by
    wgc T and the upper gain margin. Measured in closed loop: an input gain k between the
    delayed and the undelayed gain margin keeps the undelayed loop stable and makes the
    delayed one unstable (the pole falls); at 0.8 x the delayed margin both are stable."""
    md, Aa, Ba, Ka = _delayed_loop(model, fast_gain, T)
    m0 = loop_margins(md.A, md.B, fast_gain, T)
    m1 = loop_margins(Aa, Ba, Ka, T)
    assert m1.pm_deg < m0.pm_deg - 20.0
    assert m1.pm_deg == pytest.approx(m0.pm_deg - np.degrees(m0.wgc * T), abs=1.0)
    assert m1.gm_high < m0.gm_high

    schedule = Schedule(duration=3.0, control_period=T, comm_step=T / 2)
    x0 = [0.0, 0.0, 0.01, 0.0]

    def run(k, delay):
        return run_closed_loop(plant, StateFeedbackController(k * fast_gain, model), schedule,
                               Signals(delay_periods=delay), x0=x0)

    k_between = 0.5 * (m1.gm_high + m0.gm_high)
    assert run(k_between, 0).success
    unstable = run(k_between, 1)
    assert not unstable.success and unstable.failure_reason.startswith("safe_set: theta")
    for delay in (0, 1):
        stable = run(0.8 * m1.gm_high, delay)
        assert stable.success
        assert np.abs(stable.state("theta")[-50:]).max() < 1e-3


def test_saturation_bounds_the_applied_force_only(plant, model):
    """From a large tilt the LQR asks for far more than 15 N; the applied force never exceeds
    the bound, the commanded one is recorded unclipped, and the trajectory differs."""
    design = lqr(model.A, model.B, SEED_Q, SEED_R)
    ctrl = StateFeedbackController(design, model)  # no limit inside the controller
    schedule = Schedule(duration=4.0, control_period=T, comm_step=T / 2)
    free = run_closed_loop(plant, ctrl, schedule, Signals(), x0=[0.0, 0.0, 0.15, 0.0])
    sat = run_closed_loop(plant, ctrl, schedule, Signals(u_max=15.0), x0=[0.0, 0.0, 0.15, 0.0])
    assert free.success and sat.success
    assert np.abs(free.u).max() > 30.0
    assert np.abs(sat.u).max() <= 15.0
    assert np.abs(sat.u_cmd).max() > 15.0
    np.testing.assert_array_equal(sat.u, np.clip(sat.u_cmd, -15.0, 15.0))
    assert np.abs(sat.x - free.x).max() > 1e-2


def test_rate_limit_bounds_the_slew(plant, model):
    design = lqr(model.A, model.B, SEED_Q, SEED_R)
    ctrl = StateFeedbackController(design, model)
    schedule = Schedule(duration=3.0, control_period=T, comm_step=T / 2)
    rate = 200.0  # [N/s] -> 2 N per controller period
    traj = run_closed_loop(plant, ctrl, schedule, Signals(u_max=20.0, rate_limit=rate), x0=[0.0, 0.0, 0.05, 0.0])
    assert traj.success, traj.failure_reason
    u_ctrl = traj.u[:: schedule.steps_per_control, 0]
    steps = np.abs(np.diff(np.concatenate([[0.0], u_ctrl])))
    assert steps.max() <= rate * T * (1 + 1e-12)
    assert steps.max() == pytest.approx(rate * T)  # the limiter was active
    assert np.abs(traj.u).max() <= 20.0


def test_noise_is_seeded_zero_noise_is_noiseless(plant, model):
    design = lqr(model.A, model.B, SEED_Q, SEED_R)
    ctrl = StateFeedbackController(design, model, u_max=20.0)
    schedule = Schedule(duration=3.0, control_period=T, comm_step=T / 2)
    x0 = [0.0, 0.0, 0.05, 0.0]
    std = {"x": 2e-3, "theta": 2e-3}

    def run(**kw):
        return run_closed_loop(plant, ctrl, schedule, Signals(u_max=20.0, **kw), x0=x0)

    clean = run()
    zero = run(noise_std={"x": 0.0, "theta": 0.0}, seed=5)
    a, b, c = run(noise_std=std, seed=1), run(noise_std=std, seed=1), run(noise_std=std, seed=2)
    np.testing.assert_array_equal(zero.x, clean.x)
    np.testing.assert_array_equal(zero.y, clean.y)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.y, b.y)
    assert np.abs(a.x - c.x).max() > 1e-4
    assert np.abs(a.x - clean.x).max() > 1e-4
    # y - x is the added noise: the set standard deviations on x and theta, zero elsewhere
    err = a.y - a.x
    assert err[:, 0].std() == pytest.approx(2e-3, rel=0.1)
    assert err[:, 2].std() == pytest.approx(2e-3, rel=0.1)
    assert np.all(err[:, [1, 3]] == 0.0)
    # the noise reaches the plant through the controller: the late force fluctuates
    late = a.t > 2.0
    assert a.u[late, 0].std() > 10 * clean.u[late, 0].std()
