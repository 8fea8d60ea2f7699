"""Bounds on any variable ([constraints.bounds]): validated on load, constrained by the MPCs,
measured per bound (``viol_<variable>_*``) and usable in [requirements].

* the DC-motor cart-pole's armature current ``motor.i`` bounded to ±3 A
  (tests/fixtures/experiments/motor_current.toml): the clipped LQR exceeds it, both linear MPCs
  and the NMPC keep it (within the file's violation tolerance), each figure checked against
  the trajectory itself;
* a bound on an FMU output that no controller measures (``y[1]``) is recorded and measured;
* bad bounds are rejected with the file, the key path and what is allowed.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from cosim.trajectory import Trajectory
from experiments.checks import ConfigError
from experiments.config import expand_runs, experiment_problem, load_experiment
from experiments.metrics import metric_columns

REPO = Path(__file__).resolve().parents[2]
CURRENT_FILE = REPO / "tests" / "fixtures" / "experiments" / "motor_current.toml"
LIMIT = 3.0   # A


@pytest.fixture(scope="module")
def current_results(motor_fmu, run_files, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("current")
    run_files([CURRENT_FILE], out, jobs=2)
    return out / "motor_current"


def _rows(folder: Path) -> dict[str, dict]:
    return {r["controller"]: r for r in csv.DictReader((folder / "metrics.csv").read_text().splitlines())}


def test_the_current_bound_is_a_bound_of_the_problem(motor_fmu):
    config = load_experiment(CURRENT_FILE)
    problem = experiment_problem(config)
    b = problem.bound("motor.i")
    assert (b.variable, b.min, b.max, b.soft) == ("motor.i", -LIMIT, LIMIT, True)   # a state: soft by default
    assert problem.bound("force").soft is False and problem.u_max == 12.0
    assert problem.unit("motor.i") == "A" and problem.input_unit == "V"
    assert expand_runs(config)[0]["constraints"]["bounds"] == {"motor.i": {"min": -LIMIT, "max": LIMIT, "soft": True}}


def test_lqr_exceeds_the_current_bound_the_mpcs_and_the_nmpc_keep_it(current_results):
    rows = _rows(current_results)
    header = (current_results / "metrics.csv").read_text().splitlines()[0].split(",")
    assert [c for c in header if "motor.i" in c] == [f"viol_motor.i_{s}" for s in ("count", "integral", "max", "time")]
    assert header.index("viol_motor.i_count") > header.index("cost_J")          # after the fixed columns
    defs = json.loads((current_results / "definitions.json").read_text())
    assert defs["viol_motor.i_max"]["unit"] == "A" and defs["viol_motor.i_integral"]["unit"] == "A·s"
    assert defs["u_peak"]["unit"] == "V" and defs["effort_u2"]["unit"] == "V²·s"
    tol = 1e-3
    peaks = {}
    for name, r in rows.items():
        assert r["success"] == "true", (name, r["failure_reason"])
        traj = Trajectory.load(current_results / "runs" / r["key"] / "trajectory")
        i = traj.state("motor.i")
        peaks[name] = float(np.max(np.abs(i)))
        over = np.abs(i) > (1 + tol) * LIMIT
        # the metrics, recomputed from the trajectory: count and largest excess
        assert float(r["viol_motor.i_count"]) == float(np.count_nonzero(over)), name
        expected_max = float(np.max(np.abs(i) - LIMIT, where=over, initial=0.0))
        assert float(r["viol_motor.i_max"]) == pytest.approx(expected_max, abs=1e-12), name
    assert peaks["LQR"] > 3 * LIMIT                       # the clipped LQR draws over 9 A
    assert float(rows["LQR"]["viol_motor.i_max"]) > 2 * LIMIT
    for name in ("MPC (OSQP)", "MPC (active set)", "NMPC (CasADi, FMU import)"):
        assert float(rows[name]["viol_motor.i_max"]) == 0.0, name
        assert peaks[name] <= (1 + tol) * LIMIT, (name, peaks[name])
        assert peaks[name] >= 0.99 * LIMIT, name          # the bound is what limits them
        assert float(rows[name]["solver_failures"]) == 0.0, name
    verdicts = json.loads((current_results / "verdicts.json").read_text())
    by_name = {c["controller"]: c for c in verdicts["scenarios"][0]["controllers"]}
    assert by_name["LQR"]["verdict"] == "fail"
    assert all(by_name[n]["verdict"] == "pass" for n in ("MPC (OSQP)", "MPC (active set)", "NMPC (CasADi, FMU import)"))


def test_a_bound_on_an_unmeasured_output_is_recorded_and_measured(motor_fmu, run_files, tmp_path):
    """y[1] (the cart position, an FMU output) bounded from below at −6 cm (one-sided): the LQR
    reads the states and runs to −11 cm, the plant also records y[1] for the metric; the MPC
    constrains it through the linearized C."""
    text = CURRENT_FILE.read_text().replace('"motor.i" = { min = -3.0, max = 3.0 }', '"y[1]" = { min = -0.06 }')
    text = text.replace('"viol_motor.i_max"', '"viol_y[1]_max"').replace("name = \"motor_current\"", "name = \"y1\"")
    text = text.split('[[controllers]]\nname = "MPC (active set)"')[0] + text[text.index("[[scenarios]]"):]
    path = tmp_path / "y1.toml"
    path.write_text(text)
    run_files([path], tmp_path / "out", jobs=1)
    rows = _rows(tmp_path / "out" / "y1")
    for name, r in rows.items():
        traj = Trajectory.load(tmp_path / "out" / "y1" / "runs" / r["key"] / "trajectory")
        y1 = traj.output("y[1]")
        np.testing.assert_array_equal(y1, traj.state("prismatic.s"))   # y[1] = s, no noise in this file
        excess = np.where(y1 < -0.06 * (1 + 1e-3), -0.06 - y1, 0.0)
        assert float(r["viol_y[1]_max"]) == pytest.approx(float(excess.max()), abs=1e-12), name
    assert float(rows["LQR"]["viol_y[1]_max"]) > 0.04
    assert float(rows["MPC (OSQP)"]["viol_y[1]_max"]) == 0.0
    mpc = Trajectory.load(tmp_path / "out" / "y1" / "runs" / rows["MPC (OSQP)"]["key"] / "trajectory")
    assert mpc.names["output_names"][-1] == "y[1]" and np.min(mpc.output("y[1]")) < -0.059   # held at the bound


BASE = CURRENT_FILE.read_text()


@pytest.mark.parametrize("bounds, where, message", [
    ('"motor.x" = { max = 1.0 }', "constraints.bounds.'motor.x'",
     "'motor.x' is not a state, an output or the input of the plant; allowed: prismatic.s"),
    ('"motor.i" = { min = 3.0, max = -3.0 }', "constraints.bounds.'motor.i'", "min 3.0 is not below max -3.0"),
    ('"motor.i" = { soft = true }', "constraints.bounds.'motor.i'", "gives neither min nor max"),
    ('"motor.i" = { max = 1.0, hard = true }', "constraints.bounds.'motor.i'.hard", "unknown key; allowed: min, max, soft"),
    ('"motor.i" = { max = 1.0, soft = "yes" }', "constraints.bounds.'motor.i'.soft", "must be a boolean"),
    ('u = { min = -5.0, max = 5.0 }', "constraints.bounds.u", "bounds 'u', which constraints.force bounds already"),
])
def test_bad_bounds_are_rejected_with_the_key_and_what_is_allowed(motor_fmu, tmp_path, bounds, where, message):
    text = BASE.replace('"motor.i" = { min = -3.0, max = 3.0 }', bounds)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    assert f"{path}: {where}: {message}" in str(info.value)


def test_the_input_bound_is_hard_and_symmetric_like_the_saturation(motor_fmu, tmp_path):
    text = BASE.replace("force = 12.0\n", "").replace('"motor.i" = { min = -3.0, max = 3.0 }', "{}")
    text = text.replace('"viol_motor.i_max" = { max = 0.0 }', "")
    path = tmp_path / "in.toml"
    for spec, message in (("u = { min = -12.0, max = 10.0 }", "the input's bound must be symmetric about 0"),
                          ("u = { min = -12.0, max = 12.0, soft = true }", "a hard bound")):
        path.write_text(text.replace("{}", spec))
        with pytest.raises(ConfigError, match=message):
            load_experiment(path)
    path.write_text(text.replace("{}", "u = { min = -12.0, max = 12.0 }"))
    problem = experiment_problem(load_experiment(path))   # the MPCs' needed input bound, as a bound
    assert problem.u_max == 12.0 and problem.input_bound.name == "u" and problem.input_bound.soft is False


def test_requirements_on_a_bound_need_the_bound(motor_fmu, tmp_path):
    path = tmp_path / "req.toml"
    path.write_text(BASE.replace('"viol_motor.i_max"', '"viol_motor.j_max"'))
    with pytest.raises(ConfigError) as info:
        load_experiment(path)
    assert "requirements.viol_motor.j_max: unknown key (not a metric column)" in str(info.value)
    assert "viol_motor.i_max" in str(info.value)           # the allowed list names the file's bound columns
    assert "viol_motor.i_max" in metric_columns(("motor.i",))
