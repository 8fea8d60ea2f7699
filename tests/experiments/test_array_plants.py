"""An experiment on an FMI 3 plant whose state and input are arrays, run by ``python -m experiments``.

tests/fixtures/experiments/array_state_space.toml describes ArrayStateSpace (der(x) = A x + B u,
x a local array of 3, u an input array of 2) by elements: ``states = ["x"]`` (x[1], x[2], x[3]),
``input = "u[1]"``, ``disturbance_inputs = ["u[2]"]``, ``measured = ["y", "x[2]"]``. The runs are
checked against fmpy.simulate_fmu and against the exact sampled closed loop computed here from
the A and B that modelDescription.xml declares.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import fmpy
import numpy as np
import pytest
import scipy.linalg

from cosim.trajectory import Trajectory
from experiments.cli import main
from experiments.config import expand_runs, load_experiment

REPO = Path(__file__).resolve().parents[2]
ARRAY_FILE = REPO / "tests" / "fixtures" / "experiments" / "array_state_space.toml"
X0 = np.array([0.5, 0.2, -0.1])
PERIOD, COMM, DURATION = 0.05, 0.01, 3.0
#: the FMU's RK4 on 1 ms sub-steps against the exact solution over the run
RK4_TOL = 1e-10




def zoh(A, b, T: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, bd) of der(x) = A x + b u with u held over T: the exponential of [[A, b], [0, 0]]."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, b
    E = scipy.linalg.expm(M * T)
    return E[:n, :n], E[:n, n]


@pytest.fixture(scope="module")
def results(array_fmu, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("arrays")
    subprocess.run([sys.executable, "-m", "experiments", "run", str(ARRAY_FILE), "--jobs", "1", "--out", str(out)],
                   cwd=REPO, check=True, capture_output=True, text=True)
    return out / "array_state_space"


def _rows(results: Path) -> dict[str, dict]:
    return {r["controller"]: r for r in csv.DictReader((results / "metrics.csv").read_text().splitlines())}


def _trajectory(results: Path, row: dict) -> Trajectory:
    return Trajectory.load(results / "runs" / row["key"] / "trajectory")


def test_open_loop_equals_fmpy_and_the_exact_solution(results, array_fmu, declared):
    rows = _rows(results)
    assert set(rows) == {"open loop", "LQR", "LQG on y, x[2]", "MPC (OSQP)"}
    assert all(r["success"] == "true" for r in rows.values()), {k: r["failure_reason"] for k, r in rows.items()}
    traj = _trajectory(results, rows["open loop"])
    assert traj.names["state_names"] == ("x[1]", "x[2]", "x[3]")
    ref = fmpy.simulate_fmu(str(array_fmu), fmi_type="CoSimulation", stop_time=DURATION, output_interval=COMM,
                            start_values={"x": list(X0)}, output=["x", "y"])
    assert traj.x.shape == (301, 3) and len(ref) == 301
    np.testing.assert_allclose(traj.t, ref["time"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(traj.x, ref["x"], rtol=0, atol=1e-13)
    # independent of the FMU: x(t) = expm(A t) x0 with u = 0
    A = declared(array_fmu, "A")
    exact = np.array([scipy.linalg.expm(A * t) @ X0 for t in traj.t])
    np.testing.assert_allclose(traj.x, exact, rtol=0, atol=RK4_TOL)


def test_lqr_equals_the_sampled_closed_loop(results, array_fmu, declared):
    """K from the DARE of the exact ZOH model; the run's u = −K x at every period, x between
    samples from the matrix exponential."""
    A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
    rows = _rows(results)
    manifest = json.loads((results / "manifest.json").read_text())
    K_run = np.asarray(manifest["designs"]["LQR"]["gains"]["K"]).reshape(-1)
    Ad, bd = zoh(A, B[:, 0], PERIOD)
    Q, R = np.diag([10.0, 1.0, 1.0]), np.array([[0.1]])
    P = scipy.linalg.solve_discrete_are(Ad, bd[:, None], Q, R)
    K = np.linalg.solve(R + bd[None, :] @ P @ bd[:, None], bd[None, :] @ P @ Ad).reshape(-1)
    np.testing.assert_allclose(K_run, K, rtol=1e-6)   # the FMU linearized by finite differences

    traj = _trajectory(results, rows["LQR"])
    Ah, bh = zoh(A, B[:, 0], COMM)
    x, xs, us = X0.copy(), [X0.copy()], []
    for k in range(traj.t.size - 1):
        if k % round(PERIOD / COMM) == 0:
            u = -K_run @ x
        x = Ah @ x + bh * u
        xs.append(x)
        us.append(u)
    np.testing.assert_allclose(traj.x, xs, rtol=0, atol=RK4_TOL)
    np.testing.assert_allclose(traj.u[:-1, 0], us, rtol=0, atol=RK4_TOL * 10)
    assert np.max(np.abs(traj.x[-1])) < 0.03 < np.max(np.abs(_trajectory(results, rows["open loop"]).x[-1]))
    # the unconstrained MPC move is the LQR's, and with |u| far below its limit so is its run
    np.testing.assert_allclose(np.asarray(manifest["designs"]["MPC (OSQP)"]["gains"]["K_unconstrained"]).reshape(-1),
                               K_run, rtol=1e-9)
    mpc = _trajectory(results, rows["MPC (OSQP)"])
    np.testing.assert_allclose(mpc.x, traj.x, rtol=0, atol=1e-6)


def test_element_names_in_metrics_trajectories_and_report(results, tmp_path):
    rows = _rows(results)
    assert {r["position"] for r in rows.values()} == {"x[1]"}
    assert {r["angle"] for r in rows.values()} == {"x[3]"}
    lqg = _trajectory(results, rows["LQG on y, x[2]"])
    assert lqg.names["output_names"] == ("y", "x[2]") and lqg.names["input_names"] == ("u[1]",)
    assert lqg.names["disturbance_names"] == ("u[2]",)
    # the measured outputs are the FMU's y = x[1] + 2 x[3] and the element x[2]
    np.testing.assert_allclose(lqg.output("y"), lqg.state("x[1]") + 2 * lqg.state("x[3]"), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(lqg.output("x[2]"), lqg.state("x[2]"))
    assert lqg.meta["plant"]["states"] == ["x[1]", "x[2]", "x[3]"]
    subprocess.run([sys.executable, "-m", "reports", "build", str(results.parent), "--out", str(tmp_path)],
                   cwd=REPO, check=True, capture_output=True, text=True)
    html = (tmp_path / "array_state_space.html").read_text(encoding="utf-8")
    for label in ("x[1]", "x[3]", "u[1]"):
        assert label in html, label


def test_a_whole_array_and_its_elements_give_the_same_runs(array_fmu, tmp_path, monkeypatch):
    monkeypatch.chdir(REPO)
    text = ARRAY_FILE.read_text(encoding="utf-8")
    by_element = text.replace('states = ["x"]', 'states = ["x[1]", "x[2]", "x[3]"]').replace(
        "x0 = { x = [0.5, 0.2, -0.1] }", 'x0 = { "x[1]" = 0.5, "x[2]" = 0.2, "x[3]" = -0.1 }')
    assert by_element != text
    path = tmp_path / "array_state_space.toml"
    path.write_text(by_element, encoding="utf-8")
    whole, elements = load_experiment(ARRAY_FILE), load_experiment(path)
    assert whole.plant.states == elements.plant.states == ("x[1]", "x[2]", "x[3]")
    assert whole.plant.fmu_continuous_states == ("x[1]", "x[2]", "x[3]")
    assert expand_runs(whole) == expand_runs(elements)


ELEMENTS = "x[1], x[2], x[3]"
BAD = {
    "element_past_the_end": (('states = ["x"]', 'states = ["x[1]", "x[2]", "x[4]"]'),
                             "plant.states[2]: 'x[4]' is not an element of the array 'x' of 3 values "
                             f"(x[1] … x[3], 1-based); allowed: {ELEMENTS}, der(x)[1], der(x)[2], der(x)[3], y"),
    "element_zero": (('states = ["x"]', 'states = ["x[0]", "x[1]", "x[2]"]'),
                     "plant.states[0]: 'x[0]' is not an element of the array 'x' of 3 values"),
    "input_element": (('input = "u[1]"', 'input = "u[3]"'),
                      "plant.input: 'u[3]' is not an element of the array 'u' of 2 values (u[1] … u[2], 1-based); "
                      "allowed: u[1], u[2]"),
    "input_whole_array": (('input = "u[1]"', 'input = "u"'),
                          "plant.input: 'u' is an array of 2 inputs; plant.input names one control input; "
                          "allowed: u[1], u[2]"),
    "disturbance_is_the_input": (('disturbance_inputs = ["u[2]"]', 'disturbance_inputs = ["u"]'),
                                 "plant.disturbance_inputs[0]: 'u[1]' is not a disturbance input of "
                                 "ArrayStateSpace; allowed: u[2]"),
    "measured_element": (('measured = ["y", "x[2]"]', 'measured = ["y", "x[5]"]'),
                         "plant.measured[1]: 'x[5]' is not an element of the array 'x' of 3 values"),
    "position_element": (('position = "x[1]"', 'position = "x[4]"'),
                         f"plant.position: 'x[4]' is not an element of the array 'x' of 3 values "
                         f"(x[1] … x[3], 1-based); allowed: {ELEMENTS}"),
    "safe_set_element": (('"x[1]" = 5.0', '"x[7]" = 5.0'),
                         "plant.safe_set.x[7]: 'x[7]' is not an element of the array 'x' of 3 values"),
    "operating_point_element": (("[constraints]", '[plant.operating_point]\n"x[0]" = 0.0\n\n[constraints]'),
                                "plant.operating_point.x[0]: 'x[0]' is not an element of the array 'x'"),
    "x0_element": (("x0 = { x = [0.5, 0.2, -0.1] }", 'x0 = { "x[4]" = 0.5 }'),
                   f"scenarios[0].x0.x[4]: 'x[4]' is not an element of the array 'x' of 3 values "
                   f"(x[1] … x[3], 1-based); allowed: {ELEMENTS}"),
    "x0_array_too_short": (("x0 = { x = [0.5, 0.2, -0.1] }", "x0 = { x = [0.5, 0.2] }"),
                           "scenarios[0].x0.x: 'x' is an array of 3 states, got [0.5, 0.2]; allowed: a list of 3 "
                           "numbers (x[1], x[2], x[3]), or the elements one by one"),
    "cost_element": (('Q = { "x[1]" = 10.0, "x[2]" = 1.0, "x[3]" = 1.0 }', 'Q = { "x[1]" = 10.0, "x[9]" = 1.0 }'),
                     f"cost.Q.x[9]: 'x[9]' is not one of plant.states; allowed: {ELEMENTS}"),
    "lqr_on_states_and_an_output": (('states = ["x"]', 'states = ["x", "y"]'),
                                   "controllers[1].kind: designs on the linearization in plant.states "
                                   "['x[1]', 'x[2]', 'x[3]', 'y'], which are not the FMU's continuous states; allowed: "
                                   f"plant.states = the names {ELEMENTS} in design order"),
}


@pytest.mark.parametrize("name", BAD)
def test_bad_array_elements_are_rejected_by_validate(name, array_fmu, tmp_path, capsys, monkeypatch):
    (old, new), message = BAD[name]
    text = ARRAY_FILE.read_text(encoding="utf-8")
    assert old in text
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace(old, new), encoding="utf-8")
    monkeypatch.chdir(REPO)
    assert main(["validate", str(path)]) != 0
    err = capsys.readouterr().err
    assert f"{path}: {message}" in err, err
    assert "; allowed: " in err


SWEEP = """
name = "array_sweep"
duration = 1.0
control_period = 0.05
comm_step = 0.01

[plant]
fmu = "{fmu}"
states = ["x"]
position = "x[1]"
angle = "x[3]"
input = "u[1]"

[plant.parameters]
"B[1,1]" = 2.0

[[controllers]]
name = "open loop"
kind = "open-loop"

[[scenarios]]
name = "u[2] step"
x0 = {{ "x[1]" = 0.3 }}
disturbances = [{{ input = "u[2]", kind = "step", amplitude = 0.5, time = 0.2 }}]
plant_parameters = {{ "A[2,2]" = -2.5 }}

[sweep]
kind = "grid"
parameters = {{ "plant.parameters.A[1,2]" = [1.0, 3.0], "scenario.x0.x[2]" = [0.1, 0.2] }}
"""


def test_parameters_disturbances_and_sweeps_by_element(array_fmu, tmp_path, declared):
    """Array parameters set by element (file, scenario, sweep), a disturbance step on the input
    element u[2] and a swept initial element: each run equals the exact solution with them."""
    path = tmp_path / "array_sweep.toml"
    path.write_text(SWEEP.format(fmu=array_fmu), encoding="utf-8")
    assert main(["run", str(path), "--jobs", "1", "--out", str(tmp_path / "out")]) == 0
    out = tmp_path / "out" / "array_sweep"
    rows = list(csv.DictReader((out / "metrics.csv").read_text().splitlines()))
    assert len(rows) == 4 and all(r["success"] == "true" for r in rows)
    seen = set()
    for r in rows:
        traj = Trajectory.load(out / "runs" / r["key"] / "trajectory")
        a12, x2 = traj.meta["sweep"]["values"]["plant.parameters.A[1,2]"], traj.meta["sweep"]["values"]["scenario.x0.x[2]"]
        seen.add((a12, x2))
        assert traj.meta["plant_parameters"]["A[1,2]"] == a12 and traj.meta["plant_parameters"]["A[2,2]"] == -2.5
        A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
        A[0, 1], A[1, 1], B[0, 0] = a12, -2.5, 2.0
        x = np.array([0.3, x2, 0.0])   # x[3] not named: it starts at the operating point, 0
        expected = [x]
        for k in range(traj.t.size - 1):
            u = np.array([0.0, 0.5 if k * COMM >= 0.2 - 1e-12 else 0.0])
            M = np.zeros((5, 5))
            M[:3, :3], M[:3, 3:] = A, B
            x = (scipy.linalg.expm(M * COMM) @ np.concatenate([x, u]))[:3]
            expected.append(x)
        np.testing.assert_allclose(traj.x, expected, rtol=0, atol=RK4_TOL)
    assert seen == {(1.0, 0.1), (1.0, 0.2), (3.0, 0.1), (3.0, 0.2)}
