"""Exported controller FMUs against their Python twins: per-sample cost and agreement.

For the seed case and the large tilt: export every controller (timed), then run each one in
the master loop twice, once as the Python controller and once as its FMI 2 FMU
(:class:`cosim.FmuController`: setReal of the inputs, doStep over one sample period, getReal of
the command), and record per kind the median time of one controller step as the master loop
measures it (``Trajectory.solve_time``; also the mean and the largest, which for the MPC are
the samples with active bounds) and the ratio Python / FMU, plus the largest state and
force differences of the two runs; then the largest state differences of libcosim and
fmpy's SSP runner against our master in Jacobi coupling.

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
            python = closed_loop(s)
            fmu_ctrl = fmu_controller(s, e)
            closed_loop(s, fmu_ctrl)
            fmu = closed_loop(s, fmu_ctrl)
            t_py, t_fmu = float(np.median(python.solve_time)), float(np.median(fmu.solve_time))
            kinds[e["kind"]] = {
                "controller": e["name"], "samples": int(python.solve_time.size),
                "python_step_us": 1e6 * t_py, "fmu_step_us": 1e6 * t_fmu, "ratio_python_over_fmu": t_py / t_fmu,
                "python_step_mean_us": 1e6 * float(np.mean(python.solve_time)),
                "fmu_step_mean_us": 1e6 * float(np.mean(fmu.solve_time)),
                "python_step_max_us": 1e6 * float(np.max(python.solve_time)),
                "fmu_step_max_us": 1e6 * float(np.max(fmu.solve_time)),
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
                  f"{r['fmu_step_mean_us']:6.1f} us; max {r['python_step_max_us']:7.0f} / {r['fmu_step_max_us']:6.0f} us")
    for name, kinds in result["engines"].items():
        for kind, r in kinds.items():
            print(f"{name:10s} {kind:15s} vs our master (jacobi): " + ", ".join(f"{k} {v:.1e}" for k, v in r.items()))
    print(f"export: {result['export_wall_time_s']} s -> {out / 'export.json'}")
    return result


if __name__ == "__main__":
    main(*sys.argv[1:2])
