"""The master loop against the real FMUs: open loop vs fmpy, LQR closed loop, FMI 3 vs FMI 2,
the rod FMU with its own names, the Trajectory record and its round trip."""

import math

import numpy as np
import pytest
from fmpy import simulate_fmu

from cosim import ControlStep, FmuPlant, Schedule, Signals, Sine, Trajectory, run_closed_loop
from cosim.protocol import StatelessObserveMixin
from designs import LQGController, StateFeedbackController, discretize, kalman, linearize, linearize_fmu, lqr
from plants import CartPoleParams, cartpole_model

# The seed article's weights: Q = diag(4, 0.25, 100, 1), R = 1/400.
SEED_Q = np.diag([4.0, 0.25, 100.0, 1.0])
SEED_R = np.array([[1.0 / 400.0]])
ROD = dict(states=("s", "s_dot", "phi", "phi_dot"), control_input="u", disturbance_inputs=("u_dist",))


class FeedForward(StatelessObserveMixin):
    """Plays a prescribed command sequence, one row per controller sample; ignores y."""

    def __init__(self, commands):
        self.commands = np.asarray(commands, dtype=float).reshape(len(commands), -1)
        self.reset()

    def reset(self):
        self.j = 0

    def step(self, t, y):
        u = self.commands[self.j]
        self.j += 1
        return ControlStep(u=u)


@pytest.fixture(scope="module")
def seed_lqr():
    model = linearize(cartpole_model())
    return model, lqr(model.A, model.B, SEED_Q, SEED_R)


@pytest.fixture()
def plant(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as p:
        yield p


# ------------------------------------------------------------------ open loop vs fmpy
def test_open_loop_matches_fmpy_simulate_fmu(cartpole_fmu, plant):
    """Prescribed force (held over each 2-step controller period) and a sine disturbance:
    the master loop and fmpy.simulate_fmu give the same trajectory to 1e-10."""
    schedule = Schedule(duration=2.0, control_period=0.01, comm_step=0.005)
    rng = np.random.default_rng(0)
    commands = 3.0 * rng.standard_normal(schedule.n_control)
    disturbance = Sine(amplitude=0.7, frequency=1.3, phase=0.2)
    x0 = [0.1, -0.2, 0.05, 0.3]
    signals = Signals(disturbances={"F_dist": disturbance}, safe_set={})  # the pole may fall
    traj = run_closed_loop(plant, FeedForward(commands), schedule, signals, x0=x0)
    assert traj.success, traj.failure_reason
    assert np.abs(traj.x[:, 2]).max() > 1.0  # a strongly nonlinear run

    t = schedule.times()
    held = commands[np.minimum(np.arange(t.size) // schedule.steps_per_control, commands.size - 1)]
    table = np.zeros(t.size, dtype=[("time", float), ("F", float), ("F_dist", float), ("tau_dist", float)])
    table["time"], table["F"], table["F_dist"] = t, held, disturbance.sample(t)
    ref = simulate_fmu(
        str(cartpole_fmu), fmi_type="CoSimulation", start_time=0.0, stop_time=schedule.stop,
        output_interval=schedule.comm_step, input=table,
        start_values=dict(zip(("x", "v", "theta", "omega"), x0)),
        output=["x", "v", "theta", "omega", "F", "F_dist"],
    )
    assert ref.shape[0] == traj.t.size
    np.testing.assert_allclose(traj.t, ref["time"], rtol=0, atol=1e-12)
    for i, name in enumerate(("x", "v", "theta", "omega")):
        np.testing.assert_allclose(traj.x[:, i], ref[name], rtol=0, atol=1e-10, err_msg=name)
    # what was applied is what fmpy applied (the last sample only holds the value)
    np.testing.assert_allclose(traj.u[:-1, 0], ref["F"][1:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.d[:, 0], table["F_dist"], rtol=0, atol=0)


# ------------------------------------------------------------------ closed loop
def test_lqr_stabilizes_the_cartpole_from_the_seed_tilt(plant, seed_lqr):
    model, design = seed_lqr
    controller = StateFeedbackController(design, model, u_max=20.0)
    schedule = Schedule(duration=6.0, control_period=0.01, comm_step=0.005)
    traj = run_closed_loop(plant, controller, schedule, Signals(u_max=20.0), x0=[0.0, 0.0, 0.05, 0.0],
                           design_parameters=CartPoleParams())
    assert traj.success, traj.failure_reason
    assert np.abs(traj.u_cmd).max() <= 20.0 and np.abs(traj.u).max() <= 20.0
    assert np.abs(traj.u).max() > 5.0  # the controller did work
    late = traj.t >= 5.0
    assert np.abs(traj.state("theta")[late]).max() < 1e-3
    assert np.abs(traj.state("x")[late]).max() < 1e-3
    assert set(traj.status) == {"ok"}
    assert traj.t_ctrl.size == schedule.n_control and traj.solve_time.size == schedule.n_control


def test_lqr_through_the_rod_fmu_designed_from_that_fmu(rod_fmu):
    """Other names, another pole model: linearize the rod FMU itself, design, stabilize."""
    model = linearize_fmu(rod_fmu, states=ROD["states"], inputs=("u",))
    design = lqr(model.A, model.B, SEED_Q, SEED_R)
    assert np.all(design.poles.real < 0)
    controller = StateFeedbackController(design, model, u_max=20.0, reference_state="s")
    with FmuPlant(rod_fmu, **ROD) as plant:
        traj = run_closed_loop(plant, controller, Schedule(6.0, 0.01, 0.005),
                               Signals(u_max=20.0, safe_set={"phi": math.pi / 2}), x0=[0.0, 0.0, 0.05, 0.0])
        # the same controller with no control lets the rod fall: the safe set on phi works
        falls = run_closed_loop(plant, FeedForward(np.zeros((600, 1))), Schedule(6.0, 0.01, 0.005),
                                Signals(safe_set={"phi": math.pi / 2}), x0=[0.0, 0.0, 0.05, 0.0])
    assert traj.success, traj.failure_reason
    assert traj.names["state_names"] == ROD["states"] and traj.names["input_names"] == ("u",)
    late = traj.t >= 5.0
    assert np.abs(traj.state("phi")[late]).max() < 1e-3
    assert np.abs(traj.state("s")[late]).max() < 1e-3
    assert np.abs(traj.u).max() <= 20.0
    assert not falls.success and falls.failure_reason.startswith("safe_set: phi")


def test_fmi3_fmu_gives_the_fmi2_trajectory(cartpole_fmu, cartpole_fmi3_fmu, seed_lqr):
    model, design = seed_lqr
    schedule = Schedule(duration=3.0, control_period=0.01, comm_step=0.005)
    signals = Signals(u_max=20.0, disturbances={"F_dist": Sine(1.0, 0.5)}, noise_std={"theta": 1e-3}, seed=4)
    runs = []
    for path in (cartpole_fmu, cartpole_fmi3_fmu):
        with FmuPlant(path) as plant:
            runs.append(run_closed_loop(plant, StateFeedbackController(design, model, u_max=20.0), schedule,
                                        signals, x0=[0.0, 0.0, 0.05, 0.0]))
    fmi2, fmi3 = runs
    assert fmi2.success and fmi3.success
    assert fmi3.meta["fmu"]["fmi_version"].startswith("3.")
    np.testing.assert_allclose(fmi3.x, fmi2.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fmi3.u, fmi2.u, rtol=0, atol=1e-9)


def test_model_mismatch_is_applied_to_the_plant_and_recorded(plant, seed_lqr):
    model, design = seed_lqr
    schedule = Schedule(duration=2.0, control_period=0.01, comm_step=0.005)
    ctrl = StateFeedbackController(design, model, u_max=20.0)
    nominal = run_closed_loop(plant, ctrl, schedule, x0=[0.0, 0.0, 0.05, 0.0], design_parameters=CartPoleParams())
    heavy = run_closed_loop(plant, ctrl, schedule, x0=[0.0, 0.0, 0.05, 0.0], parameters={"m": 0.3, "l": 0.6},
                            design_parameters=CartPoleParams())
    assert heavy.meta["plant_parameters"]["m"] == 0.3 and heavy.meta["plant_parameters"]["l"] == 0.6
    assert heavy.meta["design_parameters"]["m"] == 0.1 and heavy.meta["design_parameters"]["l"] == 0.5
    assert nominal.meta["plant_parameters"]["m"] == 0.1
    assert np.abs(heavy.x - nominal.x).max() > 1e-3
    # the next run on the same plant is back to the constructor's parameters
    again = run_closed_loop(plant, ctrl, schedule, x0=[0.0, 0.0, 0.05, 0.0])
    np.testing.assert_array_equal(again.x, nominal.x)


def test_estimate_from_extras_is_recorded(plant, seed_lqr):
    """LQG measuring x and theta: x_hat comes from ControlStep.extras and tracks the state."""
    model, _ = seed_lqr
    dt = 0.01
    gain = lqr(model.A, model.B, SEED_Q, SEED_R)
    kd = kalman(model, V=[1e-6, 1e-6], force_noise_var=1e-2, measured=("x", "theta"), dt=dt)
    controller = LQGController(gain, kd, u_max=20.0)
    with FmuPlant(plant.fmu_path, outputs=("x", "theta")) as p2:
        traj = run_closed_loop(p2, controller, Schedule(3.0, dt, 0.005), Signals(noise_std={"x": 1e-3, "theta": 1e-3}),
                               x0=[0.0, 0.0, 0.05, 0.0])
    assert traj.success, traj.failure_reason
    assert traj.y.shape == (traj.t.size, 2) and traj.names["output_names"] == ("x", "theta")
    assert np.all(np.isfinite(traj.x_hat))
    late = traj.t > 1.0
    assert np.abs(traj.x_hat[late] - traj.x[late]).max() < 0.05


class PredictingLQR(StatelessObserveMixin):
    """Sampled LQR that also reports its linear prediction of the next N periods."""

    def __init__(self, design, model, dt, horizon=20):
        self.inner = StateFeedbackController(design, model)
        md = discretize(model, dt)
        self.Acl = md.A - md.B @ design.K
        self.horizon = horizon

    def reset(self):
        pass

    def step(self, t, y):
        cs = self.inner.step(t, y)
        rows = [np.asarray(y, dtype=float)]
        for _ in range(self.horizon):
            rows.append(self.Acl @ rows[-1])
        return ControlStep(u=cs.u, extras={"x_pred": np.array(rows)})


def test_predicted_horizons_are_recorded(plant, seed_lqr):
    model, design = seed_lqr
    schedule = Schedule(duration=2.0, control_period=0.01, comm_step=0.005)
    traj = run_closed_loop(plant, PredictingLQR(design, model, 0.01), schedule, x0=[0.0, 0.0, 1e-3, 0.0])
    preds = traj.meta["predictions"]
    assert len(preds) == 8 and preds[0]["t"] == 0.0 and preds[-1]["t"] == pytest.approx(1.99)
    m = schedule.steps_per_control
    for p in preds[:-1]:
        xp = np.array(p["x"])
        assert xp.shape == (21, 4) and p["dt"] == 0.01
        k0 = int(round(p["t"] / schedule.comm_step))
        actual = traj.x[k0: k0 + 21 * m: m]
        n = min(len(actual), 21)
        np.testing.assert_allclose(xp[:n], actual[:n], atol=1e-6)  # small signal: linear prediction holds
    none = run_closed_loop(plant, PredictingLQR(design, model, 0.01), schedule, x0=[0.0, 0.0, 1e-3, 0.0],
                           record_predictions=0)
    assert "predictions" not in none.meta


# ------------------------------------------------------------------ the record
def test_trajectory_meta_and_save_load_roundtrip(plant, seed_lqr, tmp_path):
    model, design = seed_lqr
    signals = Signals(u_max=20.0, noise_std={"x": 1e-3}, seed=11, disturbances={"tau_dist": Sine(0.1, 2.0)})
    traj = run_closed_loop(plant, StateFeedbackController(design, model, u_max=20.0), Schedule(1.0, 0.01, 0.005),
                           signals, x0=[0.0, 0.0, 0.05, 0.0], design_parameters=CartPoleParams(),
                           meta={"scenario": "roundtrip"})
    meta = traj.meta
    assert meta["fmu"]["path"] == str(plant.fmu_path) and meta["fmu"]["sha256"] == plant.sha256
    assert meta["seeds"]["signals"] == 11 and meta["signals"]["noise_std"] == {"x": 1e-3}
    assert set(meta["versions"]) >= {"python", "numpy", "fmpy"}
    assert meta["scenario"] == "roundtrip" and meta["x0"] == [0.0, 0.0, 0.05, 0.0]
    assert meta["schedule"]["control_period"] == 0.01

    path = traj.save(tmp_path / "run" / "trajectory")
    back = Trajectory.load(path)
    for name in ("t", "x", "y", "u_cmd", "u", "d", "x_hat", "reference", "t_ctrl", "status", "solve_time"):
        a, b = getattr(traj, name), getattr(back, name)
        assert a.shape == b.shape and a.dtype.kind == b.dtype.kind, name
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert back.names == traj.names and back.success == traj.success
    assert back.failure_reason == traj.failure_reason
    import json
    assert back.meta == json.loads(json.dumps(traj.meta))


def test_outputs_that_are_not_states(cartpole_fmu):
    """Measured outputs may be any real variable: der(theta) equals omega, time equals t."""
    with FmuPlant(cartpole_fmu, outputs=("theta", "der(theta)", "time")) as plant:
        traj = run_closed_loop(plant, FeedForward(np.ones((100, 1))), Schedule(1.0, 0.01, 0.005),
                               Signals(safe_set={}), x0=[0.0, 0.0, 0.05, 0.0])
    assert traj.success and traj.x.shape == (201, 4) and traj.y.shape == (201, 3)
    np.testing.assert_array_equal(traj.output("theta"), traj.state("theta"))
    np.testing.assert_array_equal(traj.output("der(theta)"), traj.state("omega"))
    np.testing.assert_allclose(traj.output("time"), traj.t, rtol=0, atol=1e-12)


def test_start_time_shifts_the_grid_only(plant):
    """The cart-pole is time-invariant: starting at t0 = 1.5 s gives the same states on the
    shifted grid t0 + k h; a disturbance profile is sampled in absolute time."""
    commands = np.linspace(-2.0, 2.0, 50)
    base = run_closed_loop(plant, FeedForward(commands), Schedule(0.5, 0.01, 0.005), x0=[0.0, 0.0, 0.02, 0.0])
    late = run_closed_loop(plant, FeedForward(commands), Schedule(0.5, 0.01, 0.005, start=1.5),
                           x0=[0.0, 0.0, 0.02, 0.0])
    assert late.t[0] == 1.5 and late.t[-1] == pytest.approx(2.0) and late.t_ctrl[0] == 1.5
    np.testing.assert_allclose(late.x, base.x, rtol=0, atol=1e-13)
    step = Signals(disturbances={"F_dist": Sine(1.0, 1.0, start=1.7)})
    dist = run_closed_loop(plant, FeedForward(commands), Schedule(0.5, 0.01, 0.005, start=1.5), step,
                           x0=[0.0, 0.0, 0.02, 0.0])
    assert np.all(dist.d[dist.t < 1.7 - 1e-12, 0] == 0.0) and np.abs(dist.d[:, 0]).max() > 0.5


def test_state_order_is_the_callers(cartpole_fmu):
    order = ("theta", "omega", "x", "v")
    with FmuPlant(cartpole_fmu) as a, FmuPlant(cartpole_fmu, states=order) as b:
        ta = run_closed_loop(a, FeedForward(np.ones((50, 1))), Schedule(0.5, 0.01, 0.005), x0=[0.1, 0.0, 0.02, 0.0])
        tb = run_closed_loop(b, FeedForward(np.ones((50, 1))), Schedule(0.5, 0.01, 0.005), x0=[0.02, 0.0, 0.1, 0.0])
    np.testing.assert_array_equal(tb.x, ta.x[:, [2, 3, 0, 1]])
    assert tb.names["state_names"] == order
    np.testing.assert_array_equal(tb.state("theta"), ta.state("theta"))


def test_finite_values_whose_sum_overflows_are_not_a_failure(plant):
    """x and v near the largest double: each value is finite, their sum is not; the run goes on."""
    schedule = Schedule(duration=0.05, control_period=0.01, comm_step=0.001)
    traj = run_closed_loop(plant, FeedForward(np.zeros((5, 1))), schedule, x0=[1.79e308, 1e306, 0.0, 0.0])
    assert traj.success, traj.failure_reason
    assert traj.t.size == schedule.n_steps + 1
    assert np.all(np.isfinite(traj.x)) and traj.state("x")[-1] > 1.79e308
