"""Shared by the experiments tests: small experiment files on the test FMUs, and batches of them.

``experiment_file(folder, name, fmu, body, ...)`` writes ``folder/<name>.toml``: the common
header (timing 0.02 s / 0.01 s, ``[plant]``, ``[constraints]``) followed by ``body`` (the
controllers and scenarios). ``run_files(files, out, jobs=1, ...)`` validates and runs them as
one batch into ``out`` with the code version pinned for the session.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, Sequence

import pytest

from experiments.config import load_experiment
from experiments.runner import BatchReport, code_version, run_batch

CARTPOLE_STATES = ("x", "v", "theta", "omega")

HEADER = '''name = "{name}"
duration = {duration}
control_period = 0.02
comm_step = 0.01
seeds = {seeds}

[plant]
fmu = "{fmu}"
states = {states}
input = "{control_input}"

[constraints]
{constraints}
'''


def experiment_text(name: str, fmu: Path, body: str, *, duration: float = 1.0, seeds: Sequence[int] = (0,),
                    states: Sequence[str] = CARTPOLE_STATES, control_input: str = "F",
                    constraints: str = "force = 20.0") -> str:
    """The TOML text of a small experiment: the common header, then ``body``."""
    return HEADER.format(name=name, duration=duration, seeds=json.dumps(list(seeds)), fmu=fmu,
                         states=json.dumps(list(states)), control_input=control_input,
                         constraints=constraints) + body


#: The experiment body of the batch-process tests (Ctrl-C, kill, locks, Dask faults): one short
#: MPC on a small tilt, about 0.07 s of work per run.
SHORT_MPC_BODY = '''[[controllers]]
name = "MPC"
kind = "mpc-osqp"
horizon = 10

[[scenarios]]
name = "tilt"
x0 = { theta = 0.05 }
'''


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return False


@pytest.fixture(scope="session")
def short_mpc_body() -> str:
    """:data:`SHORT_MPC_BODY`."""
    return SHORT_MPC_BODY


@pytest.fixture(scope="session")
def wait_for() -> Callable[[Callable[[], bool], float], bool]:
    """``wait_for(predicate, timeout)``: poll every 20 ms; True once it holds, False at the timeout [s]."""
    return _wait_for


@pytest.fixture(scope="session")
def code() -> str:
    """The code version, pinned once: other sources may be edited while the suite runs."""
    return code_version()


@pytest.fixture(scope="session")
def experiment_file() -> Callable[..., Path]:
    """write(folder, name, fmu, body, **header keywords of :func:`experiment_text`) -> Path."""
    def write(folder: Path, name: str, fmu: Path, body: str, **header) -> Path:
        path = Path(folder) / f"{name}.toml"
        path.write_text(experiment_text(name, fmu, body, **header))
        return path
    return write


@pytest.fixture(scope="session")
def run_files(code) -> Callable[..., BatchReport]:
    """run(files, out, jobs=1, **run_batch keywords) -> the batch report; results in out/<name>/."""
    def run(files: Sequence[Path], out: Path, jobs: int | None = 1, **kwargs) -> BatchReport:
        configs = [load_experiment(f) for f in files]
        return run_batch(configs, out, jobs=jobs, progress=False, code=code, **kwargs)
    return run
