"""plants.interface: the one description of a plant (names, units, operating point, roles, safe set)."""

from __future__ import annotations

import math

import pytest

from plants.interface import PlantInterface, cartpole_interface, fmu_units
from plants.variables import load_table
from plants.build import CARTPOLE_DIR


def test_the_cartpole_description_comes_from_its_variable_table():
    iface = cartpole_interface()
    table = load_table(CARTPOLE_DIR / "model.toml")
    assert iface.states == tuple(s.name for s in table.states)
    assert iface.inputs == ("F",) and iface.disturbance_inputs == ("F_dist", "tau_dist")
    assert (iface.position, iface.angle, iface.measured) == ("x", "theta", ("x", "theta"))
    assert iface.units["theta"] == "rad" and iface.units["F"] == "N"
    assert iface.safe_bounds() == {"theta": (-math.pi / 2, math.pi / 2)}
    assert iface.has_cartpole_layout and iface.x_op == (0.0,) * 4 and iface.u_op == (0.0,)


def test_labels_bounds_and_round_trip():
    iface = PlantInterface(states=("prismatic.s", "revolute.phi", "T"), inputs=("u",),
                           units={"prismatic.s": "m", "revolute.phi": "rad"}, x_op=(0.0, math.pi, 300.0),
                           position="prismatic.s", angle="revolute.phi", safe_set={"revolute.phi": 1.5},
                           measured=("y[1]",), trim_residual=1e-15)
    assert iface.deviation_label("prismatic.s") == "prismatic.s [m]"
    assert iface.deviation_label("revolute.phi") == "revolute.phi − π [rad]"
    assert iface.deviation_label("T") == "T − 300"
    assert iface.safe_bounds() == {"revolute.phi": (math.pi - 1.5, math.pi + 1.5)}
    assert not iface.has_cartpole_layout
    assert PlantInterface.from_dict(iface.as_dict()) == iface
    two_pi = PlantInterface(states=("a",), x_op=(-2 * math.pi,))
    assert two_pi.deviation_label("a") == "a + 2π"


@pytest.mark.parametrize("kwargs, match", [
    (dict(states=()), "at least one state"),
    (dict(states=("a", "a")), "repeats a name"),
    (dict(states=("a",), x_op=(1.0, 2.0)), "x_op has 2 values for 1 states"),
    (dict(states=("a",), position="b"), "position = 'b' is not one of the states"),
    (dict(states=("a",), safe_set={"a": 0.0}), "safe_set"),
    (dict(states=("a",), x_op=(math.nan,)), "finite"),
])
def test_bad_descriptions_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PlantInterface(**kwargs)


def test_units_are_read_from_the_model_description(motor_fmu):
    units = fmu_units(motor_fmu)
    assert units["prismatic.s"] == "m" and units["revolute.phi"] == "rad" and units["u"] == "V"
    assert units["y[1]"] == "m" and units["motor.i"] == "A"
