"""Cost of driving the plant FMU from Python: one fmpy ``setReal`` + ``doStep`` + ``getReal`` round trip.

``python -m plants measure --out build/bench`` writes ``build/bench/fmu_roundtrip.json``. This is a
measurement, not a test: nothing asserts on the numbers.
"""

from __future__ import annotations

import json
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np


def roundtrip_cost(fmu_path: str | Path, calls: int = 20000, step_s: float = 0.01) -> dict:
    """Median and spread [µs] of ``setReal(F)`` + ``doStep(step_s)`` + ``getReal(4 states)`` via fmpy.

    The FMU is extracted and instantiated once (FMI 2 Co-Simulation); the pendulum swings freely
    from theta = 0.1 rad with F = 0, so the states stay bounded for any number of calls.

    Returns
    -------
    dict with ``median_us``, ``p10_us``, ``p90_us`` of the whole round trip and ``median_us`` of
    each part (``set_us``, ``step_us``, ``get_us``), plus the settings.
    """
    import fmpy
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave

    unzipdir = Path(tempfile.mkdtemp(prefix="fmu-roundtrip-"))
    try:
        fmpy.extract(str(fmu_path), unzipdir=str(unzipdir))
        md = read_model_description(unzipdir)
        vr = {v.name: v.valueReference for v in md.modelVariables}
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=str(unzipdir),
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="roundtrip")
        fmu.instantiate()
        fmu.setReal([vr["theta"]], [0.1])
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        u_ref = [vr["F"]]
        y_ref = [vr[n] for n in ("x", "v", "theta", "omega")]
        parts = np.empty((calls, 3))
        clock = time.perf_counter_ns
        for k in range(calls):
            t0 = clock()
            fmu.setReal(u_ref, [0.0])
            t1 = clock()
            fmu.doStep(currentCommunicationPoint=k * step_s, communicationStepSize=step_s)
            t2 = clock()
            fmu.getReal(y_ref)
            t3 = clock()
            parts[k] = (t1 - t0, t2 - t1, t3 - t2)
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(unzipdir, ignore_errors=True)
    total = parts.sum(axis=1) / 1e3
    h_int = float(next(v.start for v in md.modelVariables if v.name == "h_int"))
    return {
        "what": "fmpy FMU2Slave setReal([F]) + doStep(step) + getReal([x, v, theta, omega])",
        "fmu": str(fmu_path), "calls": calls, "step_s": step_s, "h_int_s": h_int,
        "rk4_substeps_per_step": int(np.ceil(step_s / h_int - 1e-9)),
        "median_us": float(np.median(total)), "p10_us": float(np.percentile(total, 10)),
        "p90_us": float(np.percentile(total, 90)),
        "set_us": float(np.median(parts[:, 0]) / 1e3), "step_us": float(np.median(parts[:, 1]) / 1e3),
        "get_us": float(np.median(parts[:, 2]) / 1e3),
        "machine": platform.machine(), "python": platform.python_version(), "fmpy": fmpy.__version__,
    }


def main(fmu_path: Path, out_dir: Path) -> dict:
    """Measure and write ``out_dir/fmu_roundtrip.json``; returns the result."""
    result = roundtrip_cost(fmu_path)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "fmu_roundtrip.json").write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    return result
