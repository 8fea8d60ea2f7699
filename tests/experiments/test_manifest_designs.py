"""The manifest's "designs" entry of a small real batch: margins of the loops really closed
(LQI with its integrators, PID with its filters and integrator) and continuous poles."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from designs import (default_cascade_tuning, discretize, integral_margins, linearize, lqi, lqr, margins, pid_loop,
                     pid_margins)
from designs.lqi import augmented_system
from plants import cartpole_model

PERIOD = 0.02
Q = np.diag([4.0, 0.25, 100.0, 1.0])
R = np.array([[1 / 400]])
BODY = '''[[controllers]]
name = "LQR"
kind = "lqr"
[[controllers]]
name = "LQI"
kind = "lqi"
q_int = 10.0
[[controllers]]
name = "PID"
kind = "pid"
[[scenarios]]
name = "step"
x0 = {}
setpoints = [{ time = 0.1, value = 0.2 }]
'''


@pytest.fixture(scope="module")
def out(tmp_path_factory, cartpole_fmu, experiment_file, run_files):
    d = tmp_path_factory.mktemp("designs")
    run_files([experiment_file(d, "designs", cartpole_fmu, BODY, duration=0.5)], d / "out")
    return d / "out" / "designs"


@pytest.fixture(scope="module")
def manifest(out) -> dict:
    return json.loads((out / "manifest.json").read_text())


def _close(recorded: dict, expected: dict) -> None:
    assert recorded.keys() == expected.keys()
    for k, v in expected.items():
        assert recorded[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k


def _stable(A, B, K, k: float) -> bool:
    return bool(np.all(np.abs(np.linalg.eigvals(A - k * B @ K)) < 1))


def test_lqi_margins_include_the_integrator(manifest):
    lin = linearize(cartpole_model())
    d = lqi(lin, Q, R, 10.0, dt=PERIOD)
    entry = manifest["designs"]["LQI"]
    assert np.allclose(entry["gains"]["K"], d.K, rtol=1e-9)
    sampled = entry["margins"]["sampled"]
    _close(sampled, integral_margins(d).as_dict())
    assert all(math.isfinite(sampled[k]) for k in ("gm_low", "gm_high", "pm_deg", "sm"))
    # the interval ends are where the augmented (plant + integrator) loop loses stability
    A, B = augmented_system(d.model_d, d.C_track)
    lo, hi = sampled["gm_low"], sampled["gm_high"]
    assert _stable(A, B, d.K, lo * 1.01) and not _stable(A, B, d.K, lo * 0.99)
    assert _stable(A, B, d.K, hi * 0.99) and not _stable(A, B, d.K, hi * 1.01)
    # the state gain alone (integrator removed) describes another loop: the real one is still
    # stable below the lower end that Kx alone would give
    kx_low = margins(lin, d.Kx, dt=PERIOD).gm_low
    assert kx_low > lo * 1.02 and _stable(A, B, d.K, kx_low * 0.99)


def test_pid_margins_and_poles_are_recorded(manifest):
    model_d = discretize(linearize(cartpole_model()), PERIOD)
    tuning = default_cascade_tuning()
    entry = manifest["designs"]["PID"]
    _close(entry["margins"]["sampled"], pid_margins(tuning, model_d).as_dict())
    lo, hi = entry["margins"]["sampled"]["gm_low"], entry["margins"]["sampled"]["gm_high"]
    assert 0 < lo < 1 < hi < math.inf and entry["margins"]["sampled"]["pm_deg"] > 30
    A, B, K = pid_loop(tuning, model_d)
    assert _stable(A, B, K, lo * 1.01) and not _stable(A, B, K, lo * 0.99)
    assert _stable(A, B, K, hi * 0.99) and not _stable(A, B, K, hi * 1.01)
    poles = np.array([complex(*p) for p in entry["poles"]])
    assert poles.size == A.shape[0] and np.all(np.abs(poles) < 1)


def test_continuous_poles_next_to_sampled(manifest):
    lin = linearize(cartpole_model())
    entry = manifest["designs"]["LQR"]
    s = np.array([complex(*p) for p in entry["poles_continuous"]])
    assert np.allclose(np.sort_complex(s), np.sort_complex(lqr(lin.A, lin.B, Q, R).poles), rtol=1e-9)
    # the sampled poles are close to exp(s T) of the continuous design (slow poles, T = 20 ms)
    z = np.array([complex(*p) for p in entry["poles"]])
    slow = np.sort_complex(np.exp(s[np.abs(s) < 5] * PERIOD))
    assert np.allclose(slow, np.sort_complex(z[np.abs(z) > 0.9]), atol=2e-3)
    assert len(manifest["designs"]["LQI"]["poles_continuous"]) == 5
    assert "poles_continuous" not in manifest["designs"]["PID"]


def test_trajectories_carry_the_setpoint(out, manifest):
    from cosim.trajectory import Trajectory

    for run in manifest["runs"]:
        traj = Trajectory.load(out / run["trajectory"])
        r = traj.reference[:, 0]
        assert r[traj.t < 0.1 - 1e-9].max() == 0.0 and np.all(r[traj.t >= 0.1 - 1e-9] == 0.2), run["controller"]
