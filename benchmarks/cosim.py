"""Overhead of the co-simulation master loop per communication step.

Both loops drive the same FMU file in the same process, with the same communication step,
the same initial state and a zero input, for the same number of steps:

* ``bare``   — the loop a user writes with fmpy's public API:
  ``fmu.setReal([vr_F], [u]); fmu.doStep(t, h); fmu.getReal(vr_states)``, results appended to
  a list; timed from ``reset()`` through initialization to the end of the loop.
* ``master`` — :func:`cosim.run_closed_loop` with a controller that returns a prebuilt
  command (so the controller's own arithmetic is not counted), default safe set active, no
  noise and no disturbances; timed around the whole call (reset, loop, building the
  Trajectory).

Each timing is the best of ``REPEATS`` runs, the loops interleaved so that a change of machine
load hits all of them alike; reported per communication step [µs].
``ratio = master_us / bare_us`` (target <= 1.3). Extra keys give the same with a controller
sample at every step, a run with measurement noise and a (zero-amplitude) disturbance profile
set on every step, and a floor: the FMU's raw ctypes entry points with preallocated buffers
and no recording or checks (``raw_us``, ``ratio_vs_raw = master_us / raw_us``).

Usage: ``python -m benchmarks.cosim [--fmu PATH] [--out DIR]`` (writes ``DIR/cosim.json``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path

import fmpy
import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from cosim import ControlStep, FmuPlant, Pulse, Schedule, Signals, run_closed_loop
from cosim.protocol import StatelessObserveMixin

REPO = Path(__file__).resolve().parents[1]
DEFAULT_FMU = REPO / "build" / "fmus" / "CartPole.fmu"
COMM_STEP = 1e-3        # [s]
CONTROL_PERIOD = 1e-2   # [s], 10 communication steps per controller sample
N_STEPS = 20000
REPEATS = 7


class _ConstantController(StatelessObserveMixin):
    """Returns the same prebuilt ControlStep every sample (no arithmetic to measure)."""

    def __init__(self, n_u: int) -> None:
        self._out = ControlStep(u=np.zeros(n_u))

    def reset(self) -> None:
        return None

    def step(self, t, y):
        return self._out


class _BareLoop:
    """The loop a user writes with fmpy's public API, on its own FMU2Slave instance."""

    def __init__(self, unzipdir: str, md, states, control) -> None:
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier)
        self.fmu.instantiate()
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self.vr_u = [vr[control]]
        self.vr_x = [vr[n] for n in states]

    def run(self, n_steps: int, h: float) -> float:
        """Seconds for reset + init + n_steps of setReal/doStep/getReal."""
        fmu, vr_u, vr_x = self.fmu, self.vr_u, self.vr_x
        t0 = time.perf_counter()
        fmu.reset()
        fmu.setupExperiment(startTime=0.0)
        fmu.setReal(vr_x, [0.0] * len(vr_x))
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        rows = [fmu.getReal(vr_x)]
        u = [0.0]
        for k in range(n_steps):
            fmu.setReal(vr_u, u)
            fmu.doStep(k * h, h)
            rows.append(fmu.getReal(vr_x))
        return time.perf_counter() - t0

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


def _raw_floor(plant: FmuPlant, n_steps: int, h: float) -> float:
    """Seconds for n_steps of the raw ctypes setReal/doStep/getReal with preallocated buffers."""
    t0 = time.perf_counter()
    plant.reset(x0=[0.0] * plant.n_x)
    hot = plant.hot_path()
    rows = [hot.read()]
    for k in range(n_steps):
        hot.set_inputs()
        hot.do_step(k * h, h)
        rows.append(hot.read())
    return time.perf_counter() - t0


def _master(plant: FmuPlant, n_steps: int, h: float, period: float, signals: Signals) -> float:
    """Seconds for one run_closed_loop call of n_steps."""
    schedule = Schedule(duration=n_steps * h, control_period=period, comm_step=h)
    t0 = time.perf_counter()
    traj = run_closed_loop(plant, _ConstantController(plant.n_u), schedule, signals, x0=[0.0] * plant.n_x)
    elapsed = time.perf_counter() - t0
    if not traj.success or traj.t.size != n_steps + 1:
        raise RuntimeError(f"benchmark run failed: {traj.failure_reason}")
    return elapsed


def measure(fmu_path: str | os.PathLike = DEFAULT_FMU, n_steps: int = N_STEPS) -> dict:
    """Run all loops on ``fmu_path`` and return the timings [µs per communication step]."""
    fmu_path = Path(fmu_path)
    if not fmu_path.is_file():
        raise ValueError(f"fmu_path: no FMU at {str(fmu_path)!r}; build it with `make fmu`")
    md = read_model_description(str(fmu_path))
    if not md.fmiVersion.startswith("2."):
        raise ValueError(f"{fmu_path}: the bare-loop baseline uses FMI 2.0, this FMU is FMI {md.fmiVersion}")
    h = COMM_STEP
    per_step = 1e6 / n_steps
    with FmuPlant(fmu_path) as plant:
        noisy = Signals(noise_std={n: 1e-3 for n in plant.output_names}, seed=1,
                        disturbances={plant.disturbance_names[0]: Pulse(1.0, 0.1, 0.0)} if plant.n_d else {})
        unzipdir = extract(str(fmu_path))
        bare_loop = None
        try:
            bare_loop = _BareLoop(unzipdir, md, plant.state_names, plant.input_names[0])
            loops = {
                "bare": lambda: bare_loop.run(n_steps, h),
                "raw": lambda: _raw_floor(plant, n_steps, h),
                "master": lambda: _master(plant, n_steps, h, CONTROL_PERIOD, Signals()),
                "master_every": lambda: _master(plant, n_steps, h, h, Signals()),
                "master_noisy": lambda: _master(plant, n_steps, h, CONTROL_PERIOD, noisy),
            }
            best = {name: float("inf") for name in loops}
            for _ in range(REPEATS):  # interleaved, so that load changes hit every loop alike
                for name, loop in loops.items():
                    best[name] = min(best[name], loop())
        finally:
            if bare_loop is not None:
                bare_loop.close()
            shutil.rmtree(unzipdir, ignore_errors=True)
        sha = plant.sha256
    bare, raw, master, master_every, master_noisy = (best[n] * per_step for n in loops)
    return {
        "bare_us": bare,
        "master_us": master,
        "ratio": master / bare,
        "target_ratio": 1.3,
        "raw_us": raw,
        "ratio_vs_raw": master / raw,
        "master_every_step_us": master_every,
        "ratio_every_step": master_every / bare,
        "master_noise_disturbance_us": master_noisy,
        "ratio_noise_disturbance": master_noisy / bare,
        "setup": {
            "fmu": str(fmu_path), "sha256": sha, "comm_step_s": h, "control_period_s": CONTROL_PERIOD,
            "n_steps": n_steps, "repeats": REPEATS, "statistic": "best of interleaved repeats",
            "bare_loop": "fmpy FMU2Slave.setReal([F]) / doStep / getReal(states), results in a list",
            "master_loop": "cosim.run_closed_loop, constant controller, default safe set",
        },
        "versions": {"python": platform.python_version(), "numpy": np.__version__, "fmpy": fmpy.__version__},
        "machine": platform.machine(),
    }


def main(out_dir: str | os.PathLike = REPO / "build" / "bench", fmu_path: str | os.PathLike = DEFAULT_FMU) -> dict:
    """Measure, write ``<out_dir>/cosim.json`` and return its content."""
    result = measure(fmu_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "cosim.json").write_text(json.dumps(result, indent=1, sort_keys=True))
    print(f"cosim: bare fmpy loop {result['bare_us']:.2f} us/step, master loop {result['master_us']:.2f} us/step, "
          f"ratio {result['ratio']:.3f} (target <= {result['target_ratio']}); raw ctypes floor "
          f"{result['raw_us']:.2f} us/step -> {out / 'cosim.json'}")
    return result


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fmu", default=str(DEFAULT_FMU))
    parser.add_argument("--out", default=str(REPO / "build" / "bench"))
    args = parser.parse_args()
    main(args.out, args.fmu)
