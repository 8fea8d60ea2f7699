"""The physics is visible in metrics.csv of small real batches (short versions of the defaults)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from experiments.registry import FEEDBACK_KINDS

ALL_KINDS = '''
[[controllers]]
name = "lqr"
kind = "lqr"
[[controllers]]
name = "pole-placement"
kind = "pole-placement"
poles = [[-1.4, 1.4], [-1.4, -1.4], -5.0, -8.0]
[[controllers]]
name = "lqi"
kind = "lqi"
[[controllers]]
name = "lqg"
kind = "lqg"
[[controllers]]
name = "pid"
kind = "pid"
[[controllers]]
name = "mpc-osqp"
kind = "mpc-osqp"
horizon = 20
[[controllers]]
name = "mpc-active-set"
kind = "mpc-active-set"
horizon = 20
[[controllers]]
name = "nmpc-casadi"
kind = "nmpc-casadi"
horizon = 15
'''


@pytest.fixture(scope="module")
def batch(tmp_path_factory, cartpole_fmu, experiment_file, run_files) -> Path:
    """The folder holding <experiment>/metrics.csv and manifest.json of the three small batches."""
    d = tmp_path_factory.mktemp("physics")
    files = [
        experiment_file(d, "seed", cartpole_fmu, ALL_KINDS + '[[scenarios]]\nname = "tilt"\nx0 = { theta = 0.05 }\n',
                        duration=2.0),
        experiment_file(d, "disturbance", cartpole_fmu,
                        '[[controllers]]\nname = "lqr"\nkind = "lqr"\n[[controllers]]\nname = "lqi"\nkind = "lqi"\n'
                        '[[scenarios]]\nname = "push"\nx0 = {}\n'
                        'disturbances = [{ input = "F_dist", kind = "step", time = 0.2, amplitude = 2.0 }]\n',
                        duration=6.0),
        experiment_file(d, "tilt", cartpole_fmu,
                        '[[controllers]]\nname = "lqr"\nkind = "lqr"\n'
                        '[[controllers]]\nname = "mpc-osqp"\nkind = "mpc-osqp"\nhorizon = 40\n'
                        '[[controllers]]\nname = "mpc-active-set"\nkind = "mpc-active-set"\nhorizon = 40\n'
                        '[[controllers]]\nname = "nmpc-casadi"\nkind = "nmpc-casadi"\nhorizon = 25\n'
                        '[[scenarios]]\nname = "tilt 0.3"\nx0 = { theta = 0.3 }\n',
                        duration=3.0, constraints="force = 15.0\ntrack = 0.3\nangle = 0.5"),
    ]
    run_files(files, d / "out", jobs=2)
    return d / "out"


@pytest.fixture(scope="module")
def results(batch) -> dict[str, dict[str, dict]]:
    out = {}
    for name in ("seed", "disturbance", "tilt"):
        rows = csv.DictReader((batch / name / "metrics.csv").open())
        out[name] = {r["controller"]: r for r in rows}
    return out


def test_seed_case_every_kind_succeeds(results):
    rows = results["seed"]
    assert set(rows) == set(FEEDBACK_KINDS)
    for name, r in rows.items():
        assert r["success"] == "true", (name, r["failure_reason"])
        assert float(r["u_peak"]) <= 20.0 + 1e-9
        assert abs(float(r["ss_error_x"])) < 0.05, name


def test_lqi_removes_the_offset_of_a_constant_push(results, batch):
    lqr, lqi = results["disturbance"]["lqr"], results["disturbance"]["lqi"]
    assert lqr["success"] == lqi["success"] == "true"
    # LQR: at rest upright F = −K_x x must cancel the 2 N push, so |x| settles at 2 N / |K_x|
    # (hand equilibrium of the nonlinear plant, K_x read from the recorded design).
    K = json.loads((batch / "disturbance" / "manifest.json").read_text())["designs"]["lqr"]["gains"]["K"]
    assert float(lqr["ss_error_x"]) == pytest.approx(2.0 / abs(K[0][0]), rel=0.02)
    assert float(lqi["ss_error_x"]) < 0.05 * float(lqr["ss_error_x"])


def test_clipped_lqr_leaves_the_track(results):
    lqr = results["tilt"]["lqr"]
    assert lqr["success"] == "true" and float(lqr["viol_track_integral"]) > 0
    assert float(lqr["saturation_frac"]) > 0               # the clipped LQR hits the 15 N bound


@pytest.mark.parametrize("mpc", ["mpc-osqp", "mpc-active-set", "nmpc-casadi"])
def test_mpc_violates_the_track_less_than_clipped_lqr(results, mpc):
    lqr, r = results["tilt"]["lqr"], results["tilt"][mpc]
    assert r["success"] == "true", (mpc, r["failure_reason"])
    assert float(r["viol_force_max"]) == 0.0               # hard force bound in the MPC itself
    better = float(r["viol_track_integral"]) < float(lqr["viol_track_integral"])
    assert better, (mpc, r["viol_track_integral"], lqr["viol_track_integral"])
