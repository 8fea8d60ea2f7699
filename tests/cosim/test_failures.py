"""Failure detection: the loop never raises for plant or controller faults, it marks the run."""

import math

import numpy as np
import pytest

from cosim import ControlStep, FmuPlant, Schedule, Signals, Trajectory, run_closed_loop
from cosim.protocol import STATUS_ERROR, StatelessObserveMixin
from designs import StateFeedbackController, linearize, lqr
from plants import cartpole_model

SCHEDULE = Schedule(duration=3.0, control_period=0.01, comm_step=0.005)
X0 = [0.0, 0.0, 0.05, 0.0]


class Zero(StatelessObserveMixin):
    def reset(self):
        pass

    def step(self, t, y):
        return ControlStep(u=np.zeros(1))


class Faulty(StatelessObserveMixin):
    """LQR that misbehaves from ``t_fault`` on: raises, or returns ``bad`` as its command."""

    def __init__(self, t_fault, bad=None, times=None):
        model = linearize(cartpole_model())
        self.inner = StateFeedbackController(lqr(model.A, model.B, np.diag([4.0, 0.25, 100.0, 1.0]),
                                                 np.array([[0.0025]])), model, u_max=20.0)
        self.t_fault, self.bad, self.times = t_fault, bad, times

    def reset(self):
        self.faults = 0

    def step(self, t, y):
        if t >= self.t_fault - 1e-12 and (self.times is None or self.faults < self.times):
            self.faults += 1
            if self.bad is None:
                raise RuntimeError("solver exploded")
            return ControlStep(u=self.bad)
        return self.inner.step(t, y)


@pytest.fixture()
def plant(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as p:
        yield p


def test_pole_falls_with_zero_control(plant):
    traj = run_closed_loop(plant, Zero(), SCHEDULE, x0=X0)
    assert not traj.success
    assert traj.failure_reason.startswith("safe_set: theta")
    # truncated at the first sample outside |theta| <= pi/2, which is recorded
    assert abs(traj.x[-1, 2]) > math.pi / 2
    assert np.all(np.abs(traj.x[:-1, 2]) <= math.pi / 2)
    assert 0.5 < traj.t[-1] < SCHEDULE.duration
    n = traj.t.size
    for name in ("x", "y", "u_cmd", "u", "d", "x_hat"):
        assert getattr(traj, name).shape[0] == n, name
    assert traj.meta["steps_completed"] == n - 1 < traj.meta["steps_planned"]


def test_safe_set_is_configurable_by_state_name(plant):
    tight = run_closed_loop(plant, Zero(), SCHEDULE, Signals(safe_set={"theta": 0.2, "x": 5.0}), x0=X0)
    assert tight.failure_reason.startswith("safe_set: theta") and abs(tight.x[-1, 2]) > 0.2
    off = run_closed_loop(plant, Zero(), SCHEDULE, Signals(safe_set={}), x0=X0)
    assert off.success and np.abs(off.x[:, 2]).max() > math.pi / 2
    cart = run_closed_loop(plant, Zero(), SCHEDULE, Signals(safe_set={"x": (-1.0, 0.05)}), x0=[0.0, 0.2, 0.0, 0.0])
    assert cart.failure_reason.startswith("safe_set: x") and cart.x[-1, 0] > 0.05


def test_controller_raising_fails_the_run_without_exception(plant):
    traj = run_closed_loop(plant, Faulty(t_fault=1.0), SCHEDULE, x0=X0)
    assert not traj.success
    assert "controller_error at t=1 s" in traj.failure_reason and "RuntimeError: solver exploded" in traj.failure_reason
    assert traj.t[-1] == pytest.approx(1.0)
    assert traj.status[-1] == STATUS_ERROR and np.all(traj.status[:-1] == "ok")
    assert traj.meta["controller_errors"]


def test_hold_last_policy_keeps_running(plant):
    traj = run_closed_loop(plant, Faulty(t_fault=1.0, times=3), SCHEDULE, x0=X0, on_controller_error="hold_last")
    assert traj.success, traj.failure_reason
    errors = np.flatnonzero(traj.status == STATUS_ERROR)
    assert errors.tolist() == [100, 101, 102]
    m = SCHEDULE.steps_per_control
    held = traj.u_cmd[99 * m, 0]
    assert np.all(traj.u_cmd[100 * m: 103 * m, 0] == held)
    assert len(traj.meta["controller_errors"]) == 3
    with pytest.raises(ValueError, match="on_controller_error"):
        run_closed_loop(plant, Zero(), SCHEDULE, x0=X0, on_controller_error="ignore")


@pytest.mark.parametrize("bad, what", [(np.array([np.nan]), "non-finite"), (np.zeros(3), "shape")])
def test_unusable_command_is_a_controller_fault(plant, bad, what):
    traj = run_closed_loop(plant, Faulty(t_fault=0.5, bad=bad), SCHEDULE, x0=X0)
    assert not traj.success and traj.failure_reason.startswith("controller_error") and what in traj.failure_reason
    assert np.all(np.isfinite(traj.u))


def test_fmu_error_during_the_run_is_reported(plant):
    """A huge g makes the FMU's state non-finite inside doStep; the FMU refuses the step."""
    traj = run_closed_loop(plant, Zero(), SCHEDULE, x0=X0, parameters={"g": 1e300})
    assert not traj.success
    assert traj.failure_reason.startswith("fmu_error") and "doStep" in traj.failure_reason
    assert "non-finite" in traj.failure_reason  # the FMU's own log message is quoted
    assert np.all(np.isfinite(traj.x))


def test_fmu_refusing_to_start_is_reported(plant, tmp_path):
    traj = run_closed_loop(plant, Zero(), SCHEDULE, x0=X0, parameters={"M": -1.0})
    assert not traj.success and traj.failure_reason.startswith("fmu_error") and "M = -1" in traj.failure_reason
    assert traj.t.size == 0 and traj.x.shape == (0, 4) and traj.u.shape == (0, 1)
    assert traj.meta["plant_parameters"]["M"] == -1.0  # what was asked for is on record
    back = Trajectory.load(traj.save(tmp_path / "refused"))
    assert back.x.shape == (0, 4) and back.failure_reason == traj.failure_reason
    # the same plant runs normally afterwards
    assert run_closed_loop(plant, Zero(), Schedule(0.1, 0.01, 0.005), x0=[0.0] * 4).success


def test_bad_arguments_raise_value_error(plant):
    with pytest.raises(ValueError, match="x0 has 3 values"):
        run_closed_loop(plant, Zero(), SCHEDULE, x0=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="noise_std names"):
        run_closed_loop(plant, Zero(), SCHEDULE, Signals(noise_std={"phi": 0.1}), x0=X0)
    with pytest.raises(ValueError, match="disturbances names"):
        from cosim import Step
        run_closed_loop(plant, Zero(), SCHEDULE, Signals(disturbances={"u_dist": Step(0.1, 1.0)}), x0=X0)
    with pytest.raises(ValueError, match="safe_set names"):
        run_closed_loop(plant, Zero(), SCHEDULE, Signals(safe_set={"phi": 1.0}), x0=X0)


def test_non_finite_sample_is_named(plant):
    """Our FMUs refuse to produce a non-finite state themselves (see the doStep test above);
    the loop's own check names the variable and time for FMUs that do not."""
    from cosim.master import _check_sample

    safe = ((2, -1.0, 1.0, "theta"),)
    assert _check_sample([0.0, 0.0, 0.5, 0.0], safe, 0.1, plant) == ""
    assert _check_sample([0.0, math.inf, 0.5, 0.0], safe, 0.1, plant).startswith("non_finite: v = inf at t=0.1 s")
    assert _check_sample([0.0, 0.0, math.nan, 0.0], safe, 0.1, plant).startswith("non_finite: theta = nan")
    assert _check_sample([0.0, 0.0, 1.5, 0.0], safe, 0.1, plant).startswith("safe_set: theta = 1.5 left [-1, 1]")
