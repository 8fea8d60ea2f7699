"""Schedule validation and the signal profiles, without an FMU."""

import math

import numpy as np
import pytest

from cosim.signals import DEFAULT_SAFE_SET, Pulse, SampledNoise, Schedule, Signals, Sine, Step


# ------------------------------------------------------------------ schedule
def test_schedule_counts_and_grid():
    s = Schedule(duration=1.0, control_period=0.02, comm_step=0.001, start=0.5)
    assert s.steps_per_control == 20
    assert s.n_steps == 1000
    assert s.n_control == 50
    t = s.times()
    assert t.shape == (1001,)
    # integer counter: t_k = start + k h exactly, never accumulated
    k = 777
    assert t[k] == 0.5 + k * 0.001
    assert t[-1] == s.stop


def test_schedule_partial_last_period():
    s = Schedule(duration=0.05, control_period=0.02, comm_step=0.01)
    assert s.n_steps == 5 and s.steps_per_control == 2
    assert s.n_control == 3  # samples at k = 0, 2, 4


@pytest.mark.parametrize("period", [0.015, 0.0025, 0.0101])
def test_schedule_rejects_non_integer_ratio(period):
    with pytest.raises(ValueError, match="control_period .* integer multiple .*comm_step"):
        Schedule(duration=1.0, control_period=period, comm_step=0.01)


def test_schedule_rejects_duration_off_grid_and_bad_numbers():
    with pytest.raises(ValueError, match="duration"):
        Schedule(duration=1.005, control_period=0.02, comm_step=0.01)
    for bad in (0.0, -1.0, math.inf, math.nan, "1"):
        with pytest.raises(ValueError, match="comm_step"):
            Schedule(duration=1.0, control_period=0.02, comm_step=bad)
    with pytest.raises(ValueError, match="start"):
        Schedule(duration=1.0, control_period=0.02, comm_step=0.01, start=math.nan)


def test_schedule_accepts_float_rounding_of_multiples():
    # 0.1 / 0.01 = 10.000000000000002 in floating point
    assert Schedule(duration=0.3, control_period=0.1, comm_step=0.01).steps_per_control == 10


# ------------------------------------------------------------------ profiles
T = np.arange(0, 2.0001, 0.01)


def test_step_and_pulse():
    step = Step(time=0.5, amplitude=2.0, initial=-1.0).sample(T)
    assert np.all(step[T < 0.5 - 1e-12] == -1.0) and np.all(step[T >= 0.5] == 1.0)
    pulse = Pulse(start=0.5, duration=0.25, amplitude=3.0).sample(T)
    on = (T >= 0.5) & (T < 0.75)
    assert np.all(pulse[on] == 3.0) and np.all(pulse[~on] == 0.0)
    # area of the pulse = amplitude * duration on a fine grid
    assert pulse.sum() * 0.01 == pytest.approx(0.75, abs=0.031)


def test_sine_matches_formula_and_starts_at_start():
    s = Sine(amplitude=2.0, frequency=1.5, phase=0.3, offset=0.1, start=0.5).sample(T)
    expected = np.where(T >= 0.5, 0.1 + 2.0 * np.sin(2 * np.pi * 1.5 * (T - 0.5) + 0.3), 0.0)
    np.testing.assert_allclose(s, expected, rtol=0, atol=1e-15)


def test_sampled_noise_is_held_and_has_its_std():
    rng = np.random.default_rng(3)
    t = np.arange(0, 200.0, 0.01)
    noise = SampledNoise(std=0.5, period=0.1).sample(t, rng)
    # held: constant within each period of 10 communication steps
    blocks = noise.reshape(-1, 10)
    assert np.all(blocks == blocks[:, :1])
    assert blocks[:, 0].std() == pytest.approx(0.5, rel=0.05)
    assert abs(blocks[:, 0].mean()) < 0.05
    with pytest.raises(ValueError, match="Generator"):
        SampledNoise(std=0.5, period=0.1).sample(t)


def test_profile_validation_names_the_field():
    with pytest.raises(ValueError, match="Pulse.duration"):
        Pulse(start=0.0, duration=0.0, amplitude=1.0)
    with pytest.raises(ValueError, match="Sine.frequency"):
        Sine(amplitude=1.0, frequency=-2.0)
    with pytest.raises(ValueError, match="SampledNoise.std"):
        SampledNoise(std=-1.0, period=0.1)


# ------------------------------------------------------------------ Signals
def test_signals_disturbance_table_sums_profiles_and_checks_names():
    sig = Signals(disturbances={"F_dist": [Step(0.5, 1.0), Pulse(1.0, 0.5, 2.0)]})
    table = sig.disturbance_table(("F_dist", "tau_dist"), T)
    assert table.shape == (T.size, 2)
    np.testing.assert_array_equal(table[:, 1], 0.0)
    np.testing.assert_array_equal(table[:, 0], Step(0.5, 1.0).sample(T) + Pulse(1.0, 0.5, 2.0).sample(T))
    with pytest.raises(ValueError, match="not disturbance inputs"):
        sig.disturbance_table(("u_dist",), T)
    with pytest.raises(ValueError, match="disturbances\\['F_dist'\\]"):
        Signals(disturbances={"F_dist": 3.0})


def test_signals_noise_is_seeded_and_zero_std_gives_exact_zeros():
    names = ("x", "v", "theta", "omega")
    a = Signals(noise_std={"x": 0.01, "theta": 0.002}, seed=7).measurement_noise(names, 5000)
    b = Signals(noise_std={"x": 0.01, "theta": 0.002}, seed=7).measurement_noise(names, 5000)
    c = Signals(noise_std={"x": 0.01, "theta": 0.002}, seed=8).measurement_noise(names, 5000)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.all(a[:, [1, 3]] == 0.0)
    assert a[:, 0].std() == pytest.approx(0.01, rel=0.05)
    assert a[:, 2].std() == pytest.approx(0.002, rel=0.05)
    assert np.all(Signals(noise_std={"x": 0.0}).measurement_noise(names, 10) == 0.0)
    with pytest.raises(ValueError, match="not measured outputs"):
        Signals(noise_std={"phi": 0.1}).measurement_noise(names, 10)


def test_noise_and_disturbance_streams_are_independent():
    """Adding a noisy disturbance must not change the measurement noise of the same seed."""
    names = ("x",)
    quiet = Signals(noise_std={"x": 0.1}, seed=1)
    loud = Signals(noise_std={"x": 0.1}, seed=1, disturbances={"F_dist": SampledNoise(1.0, 0.1)})
    np.testing.assert_array_equal(quiet.measurement_noise(names, 100), loud.measurement_noise(names, 100))


def test_signals_limits_and_safe_set():
    sig = Signals(u_max=20.0, rate_limit=(100.0,), delay_periods=1)
    np.testing.assert_array_equal(sig.per_input("u_max", 1), [20.0])
    np.testing.assert_array_equal(sig.per_input("rate_limit", 1), [100.0])
    assert sig.per_input("u_max", 2).tolist() == [20.0, 20.0]
    assert Signals(u_max=(1.0, 2.0)).per_input("u_max", 2).tolist() == [1.0, 2.0]
    with pytest.raises(ValueError, match="u_max has 2 values"):
        Signals(u_max=(1.0, 2.0)).per_input("u_max", 3)
    assert sig.resolved_safe_set(("x", "v", "theta", "omega")) == DEFAULT_SAFE_SET
    assert sig.resolved_safe_set(("s", "s_dot", "phi", "phi_dot")) == {}
    custom = Signals(safe_set={"phi": 1.0, "s": (-2.0, 3.0)})
    assert custom.resolved_safe_set(("s", "phi")) == {"phi": (-1.0, 1.0), "s": (-2.0, 3.0)}
    with pytest.raises(ValueError, match="not plant states"):
        custom.resolved_safe_set(("x", "theta"))
    assert Signals(safe_set={}).resolved_safe_set(("theta",)) == {}


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"u_max": 0.0}, "u_max"),
        ({"u_max": -1.0}, "u_max"),
        ({"rate_limit": math.inf}, "rate_limit"),
        ({"delay_periods": -1}, "delay_periods"),
        ({"delay_periods": 0.5}, "delay_periods"),
        ({"seed": -3}, "seed"),
        ({"noise_std": {"x": -0.1}}, "noise_std"),
        ({"safe_set": {"theta": (1.0, -1.0)}}, "safe_set"),
        ({"u_initial": math.nan}, "u_initial"),
    ],
)
def test_signals_validation_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Signals(**kwargs)


def test_signals_as_dict_is_json_serializable():
    import json

    sig = Signals(noise_std={"x": 0.01}, disturbances={"F_dist": Sine(1.0, 2.0)}, u_max=20.0,
                  safe_set={"theta": 1.0})
    data = json.loads(json.dumps(sig.as_dict()))
    assert data["disturbances"]["F_dist"][0]["kind"] == "sine"
    assert data["safe_set"] == {"theta": [-1.0, 1.0]}
