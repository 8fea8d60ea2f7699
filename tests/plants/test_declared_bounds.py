"""modelDescription.xml declares exactly the parameter ranges that the FMU's setter enforces:
the declared min (and max) is accepted, the next double beyond it is refused."""

from __future__ import annotations

import math

import pytest
from fmpy import read_model_description

from cosim import FmuPlant, Schedule, run_closed_loop
from cosim.protocol import ControlStep, StatelessObserveMixin


class Zero(StatelessObserveMixin):
    def reset(self):
        pass

    def step(self, t, y):
        return ControlStep(u=[0.0], status="ok")


def refused(plant: FmuPlant, name: str, value: float) -> bool:
    traj = run_closed_loop(plant, Zero(), Schedule(0.01, 0.01, 0.01), x0=[0.0] * 4, parameters={name: value})
    return "is not allowed" in traj.failure_reason


@pytest.mark.parametrize("fixture", ["cartpole_fmu", "cartpole_fmi3_fmu"])
def test_declared_bounds_are_the_enforced_ones(request, fixture):
    path = request.getfixturevalue(fixture)
    params = [v for v in read_model_description(str(path)).modelVariables if v.causality == "parameter"]
    assert {v.name for v in params if v.min is not None} >= {"M", "m", "l", "h_int", "J", "g"}
    with FmuPlant(path) as plant:
        for v in params:
            if v.min is not None:
                low = float(v.min)
                assert not refused(plant, v.name, low), (v.name, low)
                assert refused(plant, v.name, math.nextafter(low, -math.inf)), (v.name, low)
            if v.max is not None:
                high = float(v.max)
                assert not refused(plant, v.name, high) and refused(plant, v.name, math.nextafter(high, math.inf))
