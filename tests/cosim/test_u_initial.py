"""The initial input and the actuator limits: |applied| <= u_max at every sample, from the first."""

import numpy as np
import pytest

from cosim import FmuPlant, Schedule, Signals, run_closed_loop
from cosim.protocol import ControlStep, StatelessObserveMixin

U_MAX = 10.0       # [N]
RATE = 100.0       # [N/s]
T = 0.02           # controller period [s] -> 2 N per period


class Constant(StatelessObserveMixin):
    """Commands the same force at every sample, whatever it measures."""

    def __init__(self, force: float):
        self.force = force

    def reset(self) -> None:
        pass

    def step(self, t, y):
        return ControlStep(u=np.array([self.force]), status="ok")


@pytest.mark.parametrize("u_initial", [20.0, -10.5, [11.0]])
def test_u_initial_beyond_the_saturation_is_rejected(u_initial):
    with pytest.raises(ValueError, match=r"u_initial .* outside the saturation \|u\| <= u_max"):
        Signals(u_max=U_MAX, rate_limit=RATE, u_initial=u_initial)


@pytest.mark.parametrize("u_initial,command,delay", [(-U_MAX, 50.0, 2), (U_MAX, -50.0, 0), (3.0, 18.0, 1)])
def test_applied_input_never_leaves_the_bound_with_a_rate_limit(cartpole_fmu, u_initial, command, delay):
    """Hand sequence: u_initial while the command is delayed, then a ramp of RATE * T per
    period from u_initial toward sat(command) = ±U_MAX, held there."""
    schedule = Schedule(duration=0.6, control_period=T, comm_step=T / 2)
    signals = Signals(u_max=U_MAX, rate_limit=RATE, u_initial=u_initial, delay_periods=delay, safe_set={})
    with FmuPlant(cartpole_fmu) as plant:
        traj = run_closed_loop(plant, Constant(command), schedule, signals, x0=[0.0, 0.0, 0.0, 0.0])
    assert traj.success, traj.failure_reason
    applied = traj.u[:-1:schedule.steps_per_control, 0]      # one value per controller period
    target = float(np.clip(command, -U_MAX, U_MAX))
    expected, u = [], u_initial
    for j in range(applied.size):
        if j >= delay:
            u = u + float(np.clip(target - u, -RATE * T, RATE * T))
        expected.append(u)
    np.testing.assert_allclose(applied, expected, rtol=0, atol=1e-12)
    assert np.all(np.abs(traj.u) <= U_MAX)
    assert applied[-1] == target
