"""Exported controller FMUs against their Python twins: per-sample cost and agreement.

For the seed case and the large tilt: export every controller (timed), then run each one in
the master loop as the Python controller and as its FMI 2 FMU (:class:`cosim.FmuController`:
setReal of the inputs, doStep over one sample period, getReal of the command), each warmed up
once and then run ``REPEATS`` times; a sample's cost is its fastest run (the shared machine's
interruptions removed). Recorded per kind: the median cost of one controller step as the
master loop measures it (``Trajectory.solve_time``), the mean, the 99th percentile and the
largest (for the MPC, samples with active bounds), the first sample apart (the FMU's includes
its initialization, e.g. the MPC's condensing) with the largest after it, the ratio
Python / FMU of the medians, and the largest state and force differences of the two runs;
then the largest state differences of libcosim and fmpy's SSP runner against our master in
Jacobi coupling.

Usage: ``python -m benchmarks.export [OUT_DIR]`` (writes ``OUT_DIR/export.json``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
EXPERIMENTS = ("seed_case", "large_tilt")
#: Timed runs per controller and side; a sample's cost is its fastest of them.
REPEATS = 3


def measure(out_dir: Path) -> dict:
    from experiments.config import load_experiment
    from experiments.export import export_experiment
    from experiments.export.compare import closed_loop, fmu_controller, setup

    result: dict = {"experiments": {}, "export_wall_time_s": {}}
    for name in EXPERIMENTS:
        config = load_experiment(REPO / "experiments" / f"{name}.toml", root=REPO)
        t0 = time.perf_counter()
        manifest = export_experiment(config, out_dir / "fmus")
        result["export_wall_time_s"][name] = time.perf_counter() - t0
        kinds = {}
        for e in manifest["controllers"]:
            s = setup(config, e["name"])
            closed_loop(s)  # warm up both (first calls load libraries, build caches)
            runs_py = [closed_loop(s) for _ in range(REPEATS)]
            fmu_ctrl = fmu_controller(s, e)
            closed_loop(s, fmu_ctrl)
            runs_fmu = [closed_loop(s, fmu_ctrl) for _ in range(REPEATS)]
            python, fmu = runs_py[-1], runs_fmu[-1]
            # per sample, the fastest of the runs: the shared machine's interruptions removed
            py_t = np.min([r.solve_time for r in runs_py], axis=0)
            fmu_t = np.min([r.solve_time for r in runs_fmu], axis=0)
            t_py, t_fmu = float(np.median(py_t)), float(np.median(fmu_t))
            kinds[e["kind"]] = {
                "controller": e["name"], "samples": int(py_t.size),
                "python_step_us": 1e6 * t_py, "fmu_step_us": 1e6 * t_fmu, "ratio_python_over_fmu": t_py / t_fmu,
                "python_step_mean_us": 1e6 * float(np.mean(py_t)),
                "fmu_step_mean_us": 1e6 * float(np.mean(fmu_t)),
                "python_step_max_us": 1e6 * float(np.max(py_t)),
                "fmu_step_max_us": 1e6 * float(np.max(fmu_t)),
                "python_first_step_us": 1e6 * float(py_t[0]),
                "fmu_first_step_us": 1e6 * float(fmu_t[0]),
                "python_step_max_after_first_us": 1e6 * float(np.max(py_t[1:])),
                "fmu_step_max_after_first_us": 1e6 * float(np.max(fmu_t[1:])),
                "python_step_p99_us": 1e6 * float(np.percentile(py_t, 99)),
                "fmu_step_p99_us": 1e6 * float(np.percentile(fmu_t, 99)),
                "max_state_difference": float(np.abs(python.x - fmu.x).max()),
                "max_force_difference_N": float(np.abs(python.u - fmu.u).max()),
            }
        result["experiments"][name] = kinds
        result.setdefault("engines", {})[name] = _engines(config, manifest, out_dir)
    return result


def _engines(config, manifest, out_dir: Path) -> dict:
    """Largest state difference [state units] of libcosim (the two FMUs connected by
    connect_real_variables; the exported .ssp) and fmpy's SSP runner against our master in
    coupling = "jacobi", per controller (no noise: the engines have no signal sources)."""
    import subprocess

    from experiments.export.compare import closed_loop, fmu_controller, setup

    states = ["x", "v", "theta", "omega"]
    specs, ours = [], []
    for e in manifest["controllers"]:
        s = setup(config, e["name"])
        x = closed_loop(s, fmu_controller(s, e), coupling="jacobi", noise=False).x[1:]
        x0 = dict(zip(states, s.x0))
        common = {"states": states, "step": config.comm_step, "duration": config.duration}
        ssp = e["ssp"][config.scenarios[0].name]
        specs += [
            {"engine": "pair", "args": {**common, "plant_fmu": manifest["plant_fmu"], "controller_fmu": e["fmu"],
                                        "control_input": config.plant.input, "output": e["outputs"][0],
                                        "measured": e["inputs"][:-1],
                                        "plant_values": {**s.run["plant"]["parameters"],
                                                         **{f"{k}0": v for k, v in x0.items()}},
                                        "controller_values": {n: x0[n] for n in e["inputs"][:-1]}}},
            {"engine": "libcosim-ssp", "args": {**common, "ssp": ssp}},
            {"engine": "fmpy-ssp", "args": {**common, "ssp": ssp}},
        ]
        ours += [(e["kind"], x)] * 3
    spec_file, out_file = out_dir / "engines.json", out_dir / "engines.npz"
    spec_file.write_text(json.dumps(specs))
    subprocess.run([sys.executable, "-m", "experiments.export.engines", str(spec_file), str(out_file)],
                   check=True, capture_output=True)
    data = np.load(out_file)
    figures: dict = {}
    for i, ((kind, x), spec) in enumerate(zip(ours, specs)):
        figures.setdefault(kind, {})[spec["engine"]] = float(np.abs(data[f"arr_{i}"] - x).max())
    return figures


def main(out_dir: str | Path = REPO / "build" / "bench") -> dict:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    result = measure(out)
    (out / "export.json").write_text(json.dumps(result, indent=1, sort_keys=True))
    for name, kinds in result["experiments"].items():
        for kind, r in kinds.items():
            print(f"{name:10s} {kind:15s} median: python {r['python_step_us']:6.1f} us, fmu {r['fmu_step_us']:6.1f} us, "
                  f"ratio {r['ratio_python_over_fmu']:5.2f}; mean {r['python_step_mean_us']:7.1f} / "
                  f"{r['fmu_step_mean_us']:6.1f} us; max after the first sample {r['python_step_max_after_first_us']:7.0f} / "
                  f"{r['fmu_step_max_after_first_us']:6.0f} us; first {r['python_first_step_us']:6.0f} / "
                  f"{r['fmu_first_step_us']:6.0f} us")
    for name, kinds in result["engines"].items():
        for kind, r in kinds.items():
            print(f"{name:10s} {kind:15s} vs our master (jacobi): " + ", ".join(f"{k} {v:.1e}" for k, v in r.items()))
    print(f"export: {result['export_wall_time_s']} s -> {out / 'export.json'}")
    return result


if __name__ == "__main__":
    main(*sys.argv[1:2])
