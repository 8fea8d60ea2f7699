"""The sampled model kind of the glue: its own clock whatever the communication step, outputs
held between samples, inputs latched when initialization ends, errors for misuse."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave

from experiments.export.compare import setup

STATES = ["x", "v", "theta", "omega"]


class Slave:
    """An exported controller FMU through fmpy's FMI 2 API, addressed by name."""

    def __init__(self, path, tmp_path):
        self.md = read_model_description(path)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=extract(path, str(tmp_path / "x")),
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="c")
        self.fmu.instantiate()

    def start(self, inputs: dict):
        self.fmu.reset()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.set(inputs)
        self.fmu.exitInitializationMode()

    def set(self, values: dict):
        self.fmu.setReal([self.vr[n] for n in values], list(values.values()))

    def get(self, name: str) -> float:
        return self.fmu.getReal([self.vr[name]])[0]


@pytest.fixture()
def lqi(exported, entries, tmp_path):
    config = exported["large_tilt"][0]
    s = setup(config, "LQI")
    return s.built.controller, Slave(entries("large_tilt")["LQI"]["fmu"], tmp_path), config.control_period


def _python_commands(ctrl, ys):
    ctrl.reset()
    out = []
    for j, y in enumerate(ys):
        u = ctrl.step(0.0, np.asarray(y)).u
        ctrl.observe_applied(0.0, u)
        out.append(u[0])
    return np.array(out)


def test_samples_at_its_own_period_whatever_the_communication_step(lqi):
    """The integrator (a discrete state) advances once per sample: comm steps of T/4, T and 2T
    give the Python controller's commands at the sample instants."""
    ctrl, fmu, T = lqi
    ys = 0.05 * np.random.default_rng(3).standard_normal((12, 4)) + [0.0, 0.0, 0.1, 0.0]
    expected = _python_commands(ctrl, ys)
    assert np.ptp(expected) > 1.0
    # h = T / 4: inputs change at the samples only; between samples the command holds
    fmu.start(dict(zip(STATES, ys[0])))
    got = []
    for j, y in enumerate(ys):
        fmu.set(dict(zip(STATES, y)))
        for i in range(4):
            fmu.fmu.doStep(j * T + i * T / 4, T / 4)
            if i == 0:
                got.append(fmu.get("F"))
            else:
                assert fmu.get("F") == got[-1]
            fmu.set({"theta": 9.0})  # ignored: no sample until the next instant
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    # h = 2T: both samples of a step see the inputs set before it
    fmu.start(dict(zip(STATES, ys[0])))
    fmu.fmu.doStep(0.0, 2 * T)
    twice = _python_commands(ctrl, [ys[0], ys[0]])
    assert fmu.get("F") == pytest.approx(twice[1], abs=1e-12)


def test_inputs_are_latched_when_initialization_ends(lqi):
    """Sample 0 uses the inputs set during initialization, not those set before the first
    doStep (an SSP runner sets 0 there); until then the output keeps its start value."""
    ctrl, fmu, T = lqi
    y0 = [0.0, 0.0, 0.2, 0.0]
    fmu.start(dict(zip(STATES, y0)))
    assert fmu.get("F") == 0.0
    fmu.set(dict.fromkeys(STATES, 0.0))
    fmu.fmu.doStep(0.0, T)
    assert fmu.get("F") == pytest.approx(_python_commands(ctrl, [y0])[0], abs=1e-12)
    assert fmu.get("F") != 0.0


def test_misuse_is_an_error(lqi):
    _, fmu, T = lqi
    fmu.start({})
    with pytest.raises(FMICallException):
        fmu.set({"F": 1.0})  # an output
    fmu.start({})
    with pytest.raises(FMICallException):
        fmu.fmu.doStep(0.5, T)  # not at the FMU's time
    fmu.fmu.reset()
    fmu.fmu.setupExperiment(startTime=0.0)
    fmu.fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        fmu.set({"dt": 0.0})  # the sample period must be > 0


def test_clamping_holds_the_integrator_at_either_limit(lqi):
    """The LQI FMU's clamping anti-windup on both sides: the cart held at x = −0.5 m drives the
    command to −15 N (a negative excess) with an increment −Ki·dt·e < 0 that would push it
    further, then at +0.5 m the same at +15 N; both must leave q as it was, so the commands
    after the cart returns (unsaturated, 37.4 N per unit of q) equal the Python twin's. Plain
    integration over both phases changes them by 0.75 N, over the negative one alone by 1.9 N."""
    from designs.controllers import LQIController

    ctrl, fmu, T = lqi
    assert ctrl.anti_windup == "clamping" and ctrl.design.Ki[0, 0] < 0
    small = 0.01 * np.random.default_rng(5).standard_normal((6, 4)) + [0.02, 0.0, 0.01, 0.0]
    ys = [[-0.5, 0.0, 0.0, 0.0]] * 5 + [[0.5, 0.0, 0.0, 0.0]] * 3 + list(small)
    expected = _python_commands(ctrl, ys)
    assert np.all(expected[:5] == -ctrl.u_max) and np.all(expected[5:8] == ctrl.u_max)
    assert np.all(np.abs(expected[8:]) < ctrl.u_max)
    plain = _python_commands(LQIController(ctrl.design, ctrl.u_max, anti_windup="none"), ys)
    assert np.abs(plain[8:] - expected[8:]).min() > 0.5          # the input tells clamping apart
    fmu.start(dict(zip(STATES, ys[0])))
    got = []
    for j, y in enumerate(ys):
        fmu.set(dict(zip(STATES, y)))
        fmu.fmu.doStep(j * T, T)
        got.append(fmu.get("F"))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
