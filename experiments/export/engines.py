"""The exported closed loops in co-simulation engines we did not write.

* :func:`libcosim_pair` — OSP libcosim (``libcosimpy``) with the plant and controller FMUs
  added as local slaves, connected by ``connect_real_variables`` name to name, initial values
  set with ``real_initial_value``;
* :func:`libcosim_ssp` — libcosim loading the exported ``.ssp`` (its SSP loader applies the
  SSD's parameter bindings to parameters and inputs; connections need ``endElement``);
* :func:`fmpy_ssp` — fmpy's SSP runner, given the SSD's bindings as a parameter set.

All couple Jacobi-style (every FMU steps on the values of the previous communication point).
Each returns the plant states (x, v, theta, omega order of the names given) at t = h, 2h, ...,
the end. libcosimpy 0.0.6 crashes (segmentation fault) on loading any FMI 3 FMU, ours and
the Modelica Reference FMUs alike, so only FMI 2 FMUs go to it; it also logs to stdout. Both
are reasons to run it in a subprocess: ``python -m experiments.export.engines SPEC.json OUT.npz``
(see :func:`main`).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def _steps(duration: float, step: float) -> int:
    return int(round(duration / step))


def libcosim_pair(plant_fmu: str, controller_fmu: str, states: list[str], control_input: str, output: str,
                  measured: list[str], plant_values: dict, controller_values: dict, step: float,
                  duration: float) -> np.ndarray:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimSlave import CosimLocalSlave

    ex = CosimExecution.from_step_size(int(round(step * 1e9)))
    p = ex.add_local_slave(CosimLocalSlave(fmu_path=plant_fmu, instance_name="plant"))
    c = ex.add_local_slave(CosimLocalSlave(fmu_path=controller_fmu, instance_name="controller"))
    pv = {v.name.decode(): v.reference for v in ex.slave_variables(p)}
    cv = {v.name.decode(): v.reference for v in ex.slave_variables(c)}
    for name, value in plant_values.items():
        ex.real_initial_value(p, pv[name], float(value))
    for name, value in controller_values.items():
        ex.real_initial_value(c, cv[name], float(value))
    ex.connect_real_variables(c, cv[output], p, pv[control_input])
    for name in measured:
        ex.connect_real_variables(p, pv[name], c, cv[name])
    return _observe(ex, p, [pv[s] for s in states], _steps(duration, step))


def libcosim_ssp(ssp: str, states: list[str], step: float, duration: float) -> np.ndarray:
    from libcosimpy.CosimExecution import CosimExecution

    ex = CosimExecution.from_ssp_file(ssp, step_size=int(round(step * 1e9)))
    p = {i.name.decode(): i.index for i in ex.slave_infos()}["plant"]
    pv = {v.name.decode(): v.reference for v in ex.slave_variables(p)}
    return _observe(ex, p, [pv[s] for s in states], _steps(duration, step))


def _observe(ex, slave: int, refs: list[int], n: int) -> np.ndarray:
    from libcosimpy.CosimObserver import CosimObserver

    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    rows = []
    for _ in range(n):
        ex.step(1)
        rows.append(obs.last_real_values(slave, refs))
    return np.array(rows, dtype=float)


def fmpy_ssp(ssp: str, states: list[str], step: float, duration: float) -> np.ndarray:
    from fmpy.ssp.simulation import simulate_ssp

    from experiments.export.ssp import parameter_set

    res = simulate_ssp(ssp, stop_time=duration, step_size=step, parameter_set=parameter_set(ssp))
    # a row holds the values after the step that starts at its time; fmpy adds time steps up
    # (time += step), so it may take one step past the end
    n = _steps(duration, step)
    return np.column_stack([res[f"plant.{s}"] for s in states])[:n]


def main(argv: list[str] | None = None) -> int:
    """``python -m experiments.export.engines SPEC.json OUT.npz``: SPEC is a list of
    ``{"engine": "pair" | "libcosim-ssp" | "fmpy-ssp", "args": {...}}`` (the keyword arguments
    of :func:`libcosim_pair`, :func:`libcosim_ssp` or :func:`fmpy_ssp`); OUT.npz receives the
    plant states of each as ``arr_0``, ``arr_1``, ..."""
    ap = argparse.ArgumentParser(prog="python -m experiments.export.engines")
    ap.add_argument("spec", help="JSON file: a list of {engine, args}")
    ap.add_argument("out", help=".npz file for the plant states")
    args = ap.parse_args(argv)
    with open(args.spec, encoding="utf-8") as f:
        specs = json.load(f)
    engines = {"pair": libcosim_pair, "libcosim-ssp": libcosim_ssp, "fmpy-ssp": fmpy_ssp}
    np.savez(args.out, *[engines[s["engine"]](**s["args"]) for s in specs])
    return 0


if __name__ == "__main__":
    sys.exit(main())
