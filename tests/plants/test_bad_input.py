"""Bad input gives an FMI error status and a logged message: never a crash, never a silent NaN."""

from __future__ import annotations

import math

import pytest
from fmpy.fmi1 import FMICallException

ERROR = 3


def expect_error(fmu, call, *fragments):
    """``call()`` must fail with status Error and log a message containing every fragment."""
    fmu.messages.clear()
    with pytest.raises(FMICallException) as info:
        call()
    assert info.value.status == ERROR
    text = " | ".join(fmu.messages)
    for fragment in fragments:
        assert fragment in text, text


@pytest.mark.parametrize("name, value, why", [
    ("M", -1.0, "M = -1 is not allowed: must be > 0"),
    ("m", 0.0, "m = 0 is not allowed: must be > 0"),
    ("l", -0.5, "l = -0.5 is not allowed: must be > 0"),
    ("J", -1e-3, "J = -0.001 is not allowed: must be >= 0"),
    ("h_int", 0.0, "h_int = 0 is not allowed: must be > 0"),
    ("h_int", -1e-3, "h_int = -0.001 is not allowed: must be > 0"),
    ("g", math.nan, "g = nan is not finite"),
])
@pytest.mark.parametrize("which", ["cs2", "me2", "cs3"])
def test_bad_parameter_is_rejected(request, which, name, value, why):
    fmu = request.getfixturevalue(which)
    fmu.fmu.reset()
    expect_error(fmu, lambda: fmu.set({name: value}), why)
    fmu.fmu.reset()  # the instance stays usable after reset
    fmu.configure({})


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("which", ["cs2", "cs3", "me2"])
def test_non_finite_input_is_rejected_during_the_run(request, which, value):
    fmu = request.getfixturevalue(which)
    fmu.configure({})
    expect_error(fmu, lambda: fmu.set({"F": value}), "F =", "is not finite")
    assert math.isfinite(fmu.get(["F"])[0])  # the rejected value was not stored


def test_non_finite_start_state_is_rejected(cs2):
    cs2.fmu.reset()
    expect_error(cs2, lambda: cs2.set({"theta": math.nan}), "theta = nan is not finite")


def test_overflowing_state_fails_the_step_instead_of_returning_nan(cs2):
    cs2.configure({}, [0.0, 0.0, 0.1, 1e155])
    expect_error(cs2, lambda: cs2.do_step(0.0, 0.01), "DoStep", "non-finite")


def test_overflowing_derivatives_fail_in_model_exchange(me2):
    me2.fmu.reset()
    me2.set({"theta": 0.1, "omega": 1e200})
    me2.fmu.setupExperiment(startTime=0.0)
    me2.fmu.enterInitializationMode()
    expect_error(me2, me2.fmu.exitInitializationMode, "derivatives are not finite")


def test_bad_step_size_and_communication_point(cs2):
    cs2.configure({})
    expect_error(cs2, lambda: cs2.do_step(0.0, -0.01), "step size")
    cs2.configure({})
    expect_error(cs2, lambda: cs2.do_step(0.5, 0.01), "differs from the FMU time")
    cs2.configure({})
    expect_error(cs2, lambda: cs2.do_step(0.0, math.nan), "step size")


def test_fixed_parameter_cannot_change_after_initialization(cs2):
    cs2.configure({})
    expect_error(cs2, lambda: cs2.set({"M": 2.0}), "M can only be set before ExitInitializationMode")


def test_calls_in_the_wrong_mode_are_errors(cs2, me2):
    cs2.fmu.reset()
    expect_error(cs2, lambda: cs2.do_step(0.0, 0.01), "DoStep: not allowed in Instantiated")
    me2.fmu.reset()
    expect_error(me2, me2.fmu.enterContinuousTimeMode, "not allowed in Instantiated")
