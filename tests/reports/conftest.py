"""Fixtures of the report tests: results folders (one written by the real experiments runner
against the CartPole FMU, one synthetic with failures and MPC predictions) and their reports."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from synthetic_results import make_results

REPO = Path(__file__).resolve().parents[2]

TINY_TOML = """\
name = "tiny_report"
question = "Which controller balances a small and a hopeless tilt with the least effort?"
duration = 2.0
control_period = 0.02
comm_step = 0.01
seeds = [0, 1]

[plant]
fmu = "{fmu}"
states = ["x", "v", "theta", "omega"]
input = "F"

[constraints]
force = 20.0
track = 0.05
angle = 0.3

[cost]
Q = [4.0, 0.25, 100.0, 1.0]
R = 0.0025

[requirements]
success = true
settling_time_theta = {{ max = 1.5 }}
objective = "effort_u2"

[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "LQG"
kind = "lqg"

[[controllers]]
name = "MPC"
kind = "mpc-osqp"
horizon = 10

[[scenarios]]
name = "small tilt"
x0 = {{ theta = 0.05 }}
setpoints = [{{ time = 1.0, value = 0.02 }}]

[[scenarios]]
name = "hopeless tilt"
x0 = {{ theta = 1.2 }}
"""


@pytest.fixture(scope="session")
def real_results(tmp_path_factory, cartpole_fmu) -> Path:
    """``<tmp>/results/tiny_report`` written by ``python -m experiments run``."""
    root = tmp_path_factory.mktemp("real")
    fmu = root / "CartPole.fmu"  # a private copy: other tests may rebuild build/fmus meanwhile
    shutil.copyfile(cartpole_fmu, fmu)
    toml = root / "tiny_report.toml"
    toml.write_text(TINY_TOML.format(fmu=fmu))
    out = root / "results"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-m", "experiments", "run", str(toml), "--out", str(out), "--jobs", "1", "--no-progress"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    exp = out / "tiny_report"
    assert (exp / "metrics.csv").is_file() and (exp / "manifest.json").is_file()
    return exp


@pytest.fixture(scope="session")
def synthetic_results(tmp_path_factory) -> Path:
    """A synthetic folder with failed (truncated) runs, estimates, MPC predictions and designs."""
    return make_results(tmp_path_factory.mktemp("synthetic"), seeds=(0, 1), duration=2.0)


@pytest.fixture(scope="session")
def built_reports(tmp_path_factory, real_results, synthetic_results):
    """Both experiments rendered into one output folder by the library call."""
    from reports import build_reports

    out = tmp_path_factory.mktemp("reports")
    return build_reports([real_results, synthetic_results], out)
