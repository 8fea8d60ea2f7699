"""coupling = "jacobi": every command reaches the plant one communication step after its sample."""

import numpy as np
import pytest
from fmpy import simulate_fmu

from cosim import COUPLINGS, ControlStep, FmuPlant, Schedule, Signals, run_closed_loop
from cosim.protocol import StatelessObserveMixin


class FeedForward(StatelessObserveMixin):
    def __init__(self, commands):
        self.commands = np.asarray(commands, dtype=float).reshape(len(commands), -1)

    def reset(self):
        self.j = 0

    def step(self, t, y):
        self.j += 1
        return ControlStep(u=self.commands[self.j - 1])


@pytest.fixture()
def plant(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as p:
        yield p


@pytest.mark.parametrize("m", [1, 3])
def test_jacobi_delays_each_command_by_one_communication_step(cartpole_fmu, plant, m):
    """Against fmpy.simulate_fmu with the command table shifted by one step by hand (u_initial
    = 0 on the first step), and against controller-first, which applies it at its sample."""
    schedule = Schedule(duration=1.2, control_period=0.01 * m, comm_step=0.01)
    commands = 2.0 * np.random.default_rng(1).standard_normal(schedule.n_control)
    x0 = [0.0, 0.1, 0.05, -0.2]
    runs = {c: run_closed_loop(plant, FeedForward(commands), schedule, Signals(safe_set={}), x0=x0, coupling=c)
            for c in COUPLINGS}
    t = schedule.times()
    k = np.arange(t.size)
    held = commands[np.minimum(k // m, commands.size - 1)]
    delayed = np.where(k % m == 0, commands[np.clip(k // m - 1, 0, commands.size - 1)], held)
    delayed[0] = 0.0
    for coupling, table_u in (("controller-first", held), ("jacobi", delayed)):
        traj = runs[coupling]
        assert traj.success and traj.meta["coupling"] == coupling
        np.testing.assert_array_equal(traj.u[:, 0], table_u)
        table = np.zeros(t.size, dtype=[("time", float), ("F", float)])
        table["time"], table["F"] = t, table_u
        ref = simulate_fmu(str(cartpole_fmu), fmi_type="CoSimulation", stop_time=schedule.stop,
                           output_interval=schedule.comm_step, input=table,
                           start_values=dict(zip(("x", "v", "theta", "omega"), x0)),
                           output=["x", "v", "theta", "omega"])
        for i, name in enumerate(("x", "v", "theta", "omega")):
            np.testing.assert_allclose(traj.x[:, i], ref[name], rtol=0, atol=1e-10, err_msg=f"{coupling} {name}")
    assert np.abs(runs["jacobi"].x - runs["controller-first"].x).max() > 1e-4


def _applied(commands, u_max: float, slew: float, period: float) -> np.ndarray:
    """The inputs the actuator passes, written out: saturation |u| ≤ u_max, then a slew of at
    most ``slew`` [N/s] per period from the previous applied input (0 before the first)."""
    out, prev = [], 0.0
    for c in commands:
        v = min(max(c, -u_max), u_max)
        prev = prev + min(max(v - prev, -slew * period), slew * period)
        out.append(prev)
    return np.array(out)


@pytest.mark.parametrize("m", [1, 3])
def test_jacobi_feeds_the_plant_the_applied_input_not_the_command(cartpole_fmu, plant, m):
    """A saturated and rate-limited Jacobi loop: the plant receives the limited input (one
    communication step late), never the raw command. The commands (±2 N std.) exceed
    |u| ≤ 1.5 N or the slew of 20 N/s at most samples (> 0.1 N apart), so a plant fed the command on
    any communication step leaves fmpy.simulate_fmu's trajectory on the limited table."""
    schedule = Schedule(duration=1.2, control_period=0.01 * m, comm_step=0.01)
    commands = 2.0 * np.random.default_rng(2).standard_normal(schedule.n_control)
    applied = _applied(commands, 1.5, 20.0, schedule.control_period)
    assert np.mean(np.abs(applied - commands) > 0.1) > 0.5
    x0 = [0.0, 0.1, 0.05, -0.2]
    traj = run_closed_loop(plant, FeedForward(commands), schedule,
                           Signals(u_max=1.5, rate_limit=20.0, safe_set={}), x0=x0, coupling="jacobi")
    assert traj.success
    t = schedule.times()
    k = np.arange(t.size)
    table_u = np.where(k % m == 0, applied[np.clip(k // m - 1, 0, applied.size - 1)],
                       applied[np.minimum(k // m, applied.size - 1)])
    table_u[0] = 0.0
    np.testing.assert_allclose(traj.u[:, 0], table_u, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(traj.u_cmd[:, 0], commands[np.minimum(k // m, commands.size - 1)])
    table = np.zeros(t.size, dtype=[("time", float), ("F", float)])
    table["time"], table["F"] = t, table_u
    ref = simulate_fmu(str(cartpole_fmu), fmi_type="CoSimulation", stop_time=schedule.stop,
                       output_interval=schedule.comm_step, input=table,
                       start_values=dict(zip(("x", "v", "theta", "omega"), x0)),
                       output=["x", "v", "theta", "omega"])
    for i, name in enumerate(("x", "v", "theta", "omega")):
        np.testing.assert_allclose(traj.x[:, i], ref[name], rtol=0, atol=1e-10, err_msg=name)


def test_unknown_coupling_is_rejected(plant):
    with pytest.raises(ValueError, match="coupling must be one of"):
        run_closed_loop(plant, FeedForward([0.0]), Schedule(duration=0.01, control_period=0.01, comm_step=0.01),
                        coupling="gauss")
