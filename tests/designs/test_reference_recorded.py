"""Every tracking controller reports its cart setpoint, so the trajectory carries the reference."""

from __future__ import annotations

import numpy as np
import pytest

from cosim import FmuPlant, Schedule, run_closed_loop
from designs import (ActiveSetMPC, LQGController, LQIController, NonlinearMPC, OsqpMPC, PIDController, StateFeedbackController,
                     default_cascade_tuning, discretize, dlqr, kalman, lqi, mpc_design)
from plants import cartpole_model
from plants.problem import symmetric_bounds

DT = 0.02
Q = np.diag([4.0, 0.25, 100.0, 1.0])
R = np.array([[1 / 400]])


def setpoint(t: float) -> float:
    """Cart setpoint [m]: 0 until 0.1 s, then 0.2 m."""
    return 0.2 if t >= 0.1 - 1e-12 else 0.0


def _controllers(lin, reference):
    md = discretize(lin, DT)
    reg = dlqr(md.A, md.B, Q, R, dt=DT)
    kf = kalman(md, [1e-6, 1e-6], force_noise_var=1.0, measured=("x", "theta"))
    return {
        "state-feedback": (StateFeedbackController(reg, md, u_max=20.0, reference=reference), None),
        "lqi": (LQIController(lqi(lin, Q, R, 10.0, dt=DT), u_max=20.0, reference=reference), None),
        "lqg": (LQGController(reg, kf, u_max=20.0, reference=reference), ("x", "theta")),
        "pid": (PIDController(default_cascade_tuning(), DT, u_max=20.0, reference=reference,
                              y_names=("x", "theta")), ("x", "theta")),
        "mpc-osqp": (OsqpMPC(mpc_design(md, 20, Q, R, u_max=20.0, bounds=symmetric_bounds({"x": 1.0})), reference=reference), None),
        "mpc-active-set": (ActiveSetMPC(mpc_design(md, 20, Q, R, u_max=20.0, bounds=symmetric_bounds({"x": 1.0})), reference=reference), None),
        "nmpc-casadi": (NonlinearMPC(cartpole_model(), DT, 10, Q, R, u_max=20.0, bounds=symmetric_bounds({"x": 1.0}),
                                     reference=reference), None),
    }


@pytest.fixture(scope="module")
def plants(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as full, FmuPlant(cartpole_fmu, outputs=("x", "theta")) as partial:
        yield {None: full, ("x", "theta"): partial}


@pytest.mark.parametrize("name", ["state-feedback", "lqi", "lqg", "pid", "mpc-osqp", "mpc-active-set", "nmpc-casadi"])
def test_setpoint_step_is_recorded(plants, lin, name):
    ctrl, outputs = _controllers(lin, setpoint)[name]
    traj = run_closed_loop(plants[outputs], ctrl, Schedule(duration=1.0, control_period=DT, comm_step=0.01),
                           reference_names=("x",))
    assert traj.success, traj.failure_reason
    assert traj.names["reference_names"] == ("x",)
    assert traj.reference.shape == (traj.t.size, 1)
    # held from the controller samples: the step shows at the first sample at or after 0.1 s
    expected = np.array([setpoint(DT * np.floor(t / DT + 1e-9)) for t in traj.t])
    assert np.array_equal(traj.reference[:, 0], expected)
    assert traj.x[-1, 0] > 0.05, traj.x[-1, 0]  # the cart is on its way (after the non-minimum-phase dip)


def test_regulators_record_no_reference(plants, lin):
    ctrl, _ = _controllers(lin, None)["state-feedback"]
    traj = run_closed_loop(plants[None], ctrl, Schedule(duration=0.1, control_period=DT, comm_step=0.01),
                           x0=[0.0, 0.0, 0.05, 0.0])
    assert traj.success and traj.reference.shape == (traj.t.size, 0)
