"""The [plant] schema by role and the [cost] weights by name, read by experiments.config."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from experiments.config import ConfigError, expand_runs, load_experiment

REPO = Path(__file__).resolve().parents[2]

BASE = """
name = "schema"
duration = 1.0
control_period = 0.02

[plant]
fmu = "{fmu}"
states = ["prismatic.s", "prismatic.v", "revolute.phi", "revolute.w", "motor.i"]
input = "u"
{plant}

[plant.operating_point]
"revolute.phi" = 3.141592653589793
{op}

[constraints]
force = 12.0

{cost}

[[controllers]]
name = "LQR"
kind = "lqr"

[[scenarios]]
name = "tilt"
x0 = {{ "revolute.phi" = 3.0 }}
"""


def load(tmp_path, fmu, plant="", op="", cost="") -> object:
    path = tmp_path / "schema.toml"
    path.write_text(BASE.format(fmu=fmu, plant=plant, op=op, cost=cost), encoding="utf-8")
    return load_experiment(path, root=REPO)


def test_roles_default_to_states_0_and_2_and_x0_is_absolute(motor_fmu, tmp_path):
    cfg = load(tmp_path, motor_fmu)
    p = cfg.plant
    assert (p.position, p.angle) == ("prismatic.s", "revolute.phi")
    assert p.measured == ("prismatic.s", "revolute.phi")
    assert p.u_op == (0.0,) and p.trim_residual < 1e-12
    assert p.safe_set == {"revolute.phi": math.pi / 2}
    run = expand_runs(cfg)[0]
    # named states absolute, the others at the operating point
    assert run["scenario"]["x0"] == {"prismatic.s": 0.0, "prismatic.v": 0.0, "revolute.phi": 3.0,
                                     "revolute.w": 0.0, "motor.i": 0.0}
    assert run["plant"]["operating_point"]["revolute.phi"] == math.pi


def test_cost_max_is_brysons_rule(motor_fmu, tmp_path):
    maxima = {"prismatic.s": 0.5, "revolute.phi": 0.1, "motor.i": 12.0}
    table = "\n".join(f'"{k}" = {v}' for k, v in maxima.items())
    cfg = load(tmp_path, motor_fmu, cost=f"[cost.max]\n{table}\nu = 12.0\n")
    expected = np.diag([1 / 0.5 ** 2, 0.0, 1 / 0.1 ** 2, 0.0, 1 / 12.0 ** 2])
    np.testing.assert_allclose(np.array(cfg.cost.Q), expected, rtol=1e-15)
    assert cfg.cost.R == ((1 / 144,),)


def test_q_by_state_name_or_n_entries(motor_fmu, tmp_path):
    by_name = load(tmp_path, motor_fmu, cost='[cost]\nQ = { "revolute.phi" = 100.0, "prismatic.s" = 4.0 }\nR = 0.01')
    listed = load(tmp_path, motor_fmu, cost="[cost]\nQ = [4.0, 0.0, 100.0, 0.0, 0.0]\nR = 0.01")
    assert by_name.cost.Q == listed.cost.Q
    with pytest.raises(ConfigError, match=r"cost.Q: has shape \(4,\), expected \(5, 5\); allowed: a number, a list "
                                          r"of 5 diagonal entries or a 5x5 matrix"):
        load(tmp_path, motor_fmu, cost="[cost]\nQ = [4.0, 0.0, 100.0, 0.0]")
    with pytest.raises(ConfigError, match=r"cost.Q.cart.s: 'cart.s' is not one of plant.states"):
        load(tmp_path, motor_fmu, cost='[cost]\nQ = { "cart.s" = 1.0 }')
    with pytest.raises(ConfigError, match=r"cost.Q: given together with \[cost.max\]"):
        load(tmp_path, motor_fmu, cost='[cost]\nQ = 1.0\n[cost.max]\n"motor.i" = 1.0')


def test_an_input_given_at_the_operating_point_is_checked_not_solved(motor_fmu, tmp_path):
    with pytest.raises(ConfigError) as info:
        load(tmp_path, motor_fmu, op="u = 1.0")
    # L di/dt = u at rest: 1 V leaves di/dt = 1 / L = 100 A/s
    assert "plant.operating_point: is not an equilibrium: max |der| = 100 (der(motor.i))" in str(info.value)


def test_roles_and_measured_by_name(motor_fmu, tmp_path):
    cfg = load(tmp_path, motor_fmu, plant='position = "prismatic.s"\nangle = "revolute.phi"\nmeasured = ["y[1]", "y[2]"]')
    assert cfg.plant.measured == ("y[1]", "y[2]")
    with pytest.raises(ConfigError, match="plant.input: missing required key"):
        path = tmp_path / "no_input.toml"
        path.write_text(BASE.format(fmu=motor_fmu, plant="", op="", cost="").replace('input = "u"\n', ""))
        load_experiment(path, root=REPO)
