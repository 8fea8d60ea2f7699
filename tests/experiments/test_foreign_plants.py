"""Experiments on plants that are not our cart-pole: described by role in [plant], run by
``python -m experiments``, reported with the plant's own names.

* the DC-motor cart-pole shaped as a Modelica export (tests/fixtures/experiments/motor_cartpole.toml);
* a Van der Pol oscillator without inputs, run open loop and compared with fmpy.simulate_fmu;
* bad plant descriptions, rejected by ``python -m experiments validate``.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest

from cosim.trajectory import Trajectory
from experiments.cli import main

REPO = Path(__file__).resolve().parents[2]
MOTOR_FILE = REPO / "tests" / "fixtures" / "experiments" / "motor_cartpole.toml"
FEEDBACK = ("LQR", "pole placement", "LQI", "LQG on y[1], y[2]", "MPC (OSQP)", "MPC (active set)",
            "NMPC (CasADi, FMU import)")


@pytest.fixture(scope="module")
def motor_results(motor_fmu, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("motor")
    subprocess.run([sys.executable, "-m", "experiments", "run", str(MOTOR_FILE), "--jobs", "1", "--out", str(out)],
                   cwd=REPO, check=True, capture_output=True, text=True)
    return out / "motor_cartpole"


def test_every_kind_balances_the_motor_cartpole(motor_results):
    rows = {r["controller"]: r for r in csv.DictReader((motor_results / "metrics.csv").read_text().splitlines())}
    assert set(FEEDBACK) <= set(rows)
    for name in FEEDBACK:
        r = rows[name]
        assert r["success"] == "true", (name, r["failure_reason"])
        assert float(r["u_peak"]) <= 12.0 + 1e-9, name
        # settled: the angle about upright and the cart position both inside their bands
        assert math.isfinite(float(r["settling_time_theta"])) and float(r["settling_time_theta"]) < 4.0, name
        assert math.isfinite(float(r["settling_time_x"])) and float(r["settling_time_x"]) < 5.0, name
        assert float(r["viol_track_max"]) == 0.0, name
        traj = Trajectory.load(motor_results / "runs" / r["key"] / "trajectory")
        phi = traj.state("revolute.phi")
        assert abs(phi[0] - (np.pi - 0.1)) < 1e-12          # x0 is absolute: 0.1 rad from upright
        assert np.max(np.abs(phi[-50:] - np.pi)) < 2e-3, name
        assert np.max(np.abs(traj.u)) <= 12.0 + 1e-9
    # the LQG reads y[1], y[2], and the scenario's measurement noise (0.5 mm, 0.5 mrad) is on them
    lqg = Trajectory.load(motor_results / "runs" / rows["LQG on y[1], y[2]"]["key"] / "trajectory")
    assert lqg.names["output_names"] == ("y[1]", "y[2]")
    for out, state in (("y[1]", "prismatic.s"), ("y[2]", "revolute.phi")):
        noise = lqg.output(out) - lqg.state(state)
        assert 0.0004 < np.std(noise) < 0.0006, out
    # without feedback the pole falls: the safe set is centred on upright (pi ± pi/2)
    assert rows["open loop"]["success"] == "false"
    assert "revolute.phi" in rows["open loop"]["failure_reason"] and "[1.5708, 4.71239]" in rows["open loop"]["failure_reason"]


def test_metrics_and_report_name_the_roles_with_units(motor_results, tmp_path):
    rows = list(csv.DictReader((motor_results / "metrics.csv").read_text().splitlines()))
    assert {r["position"] for r in rows} == {"prismatic.s [m]"}
    assert {r["angle"] for r in rows} == {"revolute.phi − π [rad]"}
    traj = Trajectory.load(motor_results / "runs" / rows[0]["key"] / "trajectory")
    assert traj.meta["plant"]["states"] == ["prismatic.s", "prismatic.v", "revolute.phi", "revolute.w", "motor.i"]
    assert traj.meta["plant"]["units"]["u"] == "V" and traj.meta["plant"]["x_op"][2] == np.pi
    subprocess.run([sys.executable, "-m", "reports", "build", str(motor_results.parent), "--out", str(tmp_path)],
                   cwd=REPO, check=True, capture_output=True, text=True)
    html = (tmp_path / "motor_cartpole.html").read_text(encoding="utf-8")
    for label in ("prismatic.s [m]", "revolute.phi − π [rad]", "u [V]"):
        assert label in html or label.encode("ascii", "backslashreplace").decode() in html, label


def test_designs_record_the_five_state_gains(motor_results):
    import json

    manifest = json.loads((motor_results / "manifest.json").read_text())
    designs = manifest["designs"]
    K = np.asarray(designs["LQR"]["gains"]["K"])
    assert K.shape == (1, 5)
    # the unconstrained MPC move is the LQR move
    np.testing.assert_allclose(np.asarray(designs["MPC (OSQP)"]["gains"]["K_unconstrained"]), K, rtol=1e-9)
    assert len(designs["pole placement"]["poles"]) == 5
    # CasADi's FMU import cannot be generated as C: the CasADi SQP, not the condensed one
    assert designs["NMPC (CasADi, FMU import)"]["solver"] == "sqp-hpipm"


VDP = """
name = "vanderpol"
duration = 5.0
control_period = 0.01
comm_step = 0.01

[plant]
fmu = "{fmu}"
states = ["x1", "x2"]

[plant.parameters]
mu = 0.8

[[controllers]]
name = "open loop"
kind = "open-loop"

[[scenarios]]
name = "from (2, 0)"
x0 = {{ x1 = 2.0 }}
"""


def test_an_fmu_without_inputs_runs_open_loop_and_equals_fmpy(vanderpol_fmu, tmp_path):
    path = tmp_path / "vanderpol.toml"
    path.write_text(VDP.format(fmu=vanderpol_fmu), encoding="utf-8")
    assert main(["run", str(path), "--jobs", "1", "--out", str(tmp_path / "out")]) == 0
    rows = list(csv.DictReader((tmp_path / "out" / "vanderpol" / "metrics.csv").read_text().splitlines()))
    assert len(rows) == 1 and rows[0]["success"] == "true"
    traj = Trajectory.load(tmp_path / "out" / "vanderpol" / "runs" / rows[0]["key"] / "trajectory")
    ref = fmpy.simulate_fmu(str(vanderpol_fmu), stop_time=5.0, output_interval=0.01, fmi_type="CoSimulation",
                            start_values={"mu": 0.8, "x1": 2.0}, output=["x1", "x2"])
    assert traj.x.shape == (501, 2) and len(ref) == 501
    np.testing.assert_allclose(traj.t, ref["time"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.x[:, 0], ref["x1"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.x[:, 1], ref["x2"], rtol=0, atol=1e-12)
    # a limit cycle, not a decay: it is still far from the origin at the end
    assert np.max(np.abs(traj.x[-100:, 0])) > 1.5
    assert traj.u.shape == (501, 0)
    # the oscillator has a position role (its first state) but no angle: the angle's metrics say so
    assert rows[0]["position"] and not rows[0]["angle"]
    manifest = json.loads((tmp_path / "out" / "vanderpol" / "manifest.json").read_text())
    undefined = manifest["runs"][0]["undefined"]
    assert undefined["settling_time_theta"] == "no such role"
    assert "settling_time_x" not in undefined or undefined["settling_time_x"] != "no such role"


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


BAD = {
    "unknown_role": (('position = "prismatic.s"', 'position = "cart.s"'),
                     "plant.position: 'cart.s' is not one of plant.states; allowed: prismatic.s, prismatic.v, "
                     "revolute.phi, revolute.w, motor.i"),
    "not_an_equilibrium": (('"revolute.phi" = 3.141592653589793', '"revolute.phi" = 3.0'),
                           "plant.operating_point: is not an equilibrium: max |der| = "),
    "measured_not_an_output": (('measured = ["y[1]", "y[2]"]', 'measured = ["y[1]", "der(motor.i)"]'),
                               "plant.measured[1]: 'der(motor.i)' is not an output or a state of MotorCartPole; "
                               "allowed: prismatic.s, prismatic.v, revolute.phi, revolute.w, motor.i, y[1], y[2]"),
    "four_poles_for_five_states": (("poles = [[-3.0, 2.0], [-3.0, -2.0], -5.0, -8.0, -120.0]",
                                    "poles = [[-3.0, 2.0], [-3.0, -2.0], -5.0, -8.0]"),
                                   "controllers[2].poles: must list 5 poles (plant.states has 5), got "),
    "pid_on_five_states": (('name = "open loop"\nkind = "open-loop"', 'name = "PID"\nkind = "pid"'),
                           "controllers[0].kind: is written for the cart-pole's layout only"),
    "x0_outside_the_safe_set": (('x0 = { "revolute.phi" = 3.041592653589793 }', 'x0 = { "revolute.phi" = 1.5 }'),
                                "scenarios[0].x0.revolute.phi: |1.5 - 3.141592653589793| is outside the safe set"),
}


@pytest.mark.parametrize("name", BAD)
def test_bad_plant_descriptions_are_rejected_by_validate(name, motor_fmu, tmp_path, capsys, monkeypatch):
    (old, new), message = BAD[name]
    text = MOTOR_FILE.read_text(encoding="utf-8")
    assert old in text
    path = _write(tmp_path, name, text.replace(old, new))
    monkeypatch.chdir(REPO)
    assert main(["validate", str(path)]) != 0
    err = capsys.readouterr().err
    assert f"{path}: {message}" in err, err
    assert "; allowed: " in err


def test_lqr_on_a_plant_without_inputs_is_rejected(vanderpol_fmu, tmp_path, capsys):
    path = _write(tmp_path, "vdp_lqr", VDP.format(fmu=vanderpol_fmu).replace('kind = "open-loop"', 'kind = "lqr"'))
    assert main(["validate", str(path)]) != 0
    assert (f"{path}: controllers[0].kind: needs a control input; the plant has none; allowed: kind = 'open-loop' "
            "for a plant without inputs") in capsys.readouterr().err


SUBSET = """
name = "subset"
duration = 0.5
control_period = 0.02

[plant]
fmu = "{fmu}"
states = ["prismatic.s", "prismatic.v", "revolute.phi", "revolute.w"]
input = "u"

[plant.operating_point]
"revolute.phi" = 3.141592653589793

[[controllers]]
name = "open loop"
kind = "open-loop"

[[controllers]]
name = "LQR"
kind = "lqr"

[[scenarios]]
name = "at rest"
x0 = {{}}
"""


def test_states_that_are_not_the_fmus_run_open_loop_but_cannot_be_designed_on(motor_fmu, tmp_path, capsys):
    """Four of the five states: Co-Simulation can read them, a linearization cannot be made."""
    text = SUBSET.format(fmu=motor_fmu)
    path = _write(tmp_path, "subset", text)
    assert main(["validate", str(path)]) != 0
    assert (f"{path}: controllers[1].kind: designs on the linearization in plant.states ['prismatic.s', "
            "'prismatic.v', 'revolute.phi', 'revolute.w'], which are not the FMU's continuous states; allowed: "
            "plant.states = the names prismatic.s, prismatic.v, revolute.phi, revolute.w, motor.i in design "
            "order, or kind = 'open-loop'") in capsys.readouterr().err
    path = _write(tmp_path, "subset_open", text.split("[[controllers]]\nname = \"LQR\"")[0]
                  + '[[scenarios]]\nname = "at rest"\nx0 = {}\n')
    assert main(["run", str(path), "--jobs", "1", "--out", str(tmp_path / "out")]) == 0
    row, = csv.DictReader((tmp_path / "out" / "subset" / "metrics.csv").read_text().splitlines())
    assert row["success"] == "true"   # at rest upright with u = 0: it stays there
    traj = Trajectory.load(tmp_path / "out" / "subset" / "runs" / row["key"] / "trajectory")
    np.testing.assert_allclose(traj.state("revolute.phi"), np.pi, atol=1e-12)
