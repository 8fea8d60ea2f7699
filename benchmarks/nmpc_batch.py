"""Where the NMPC's step time goes in the batch: computing or waiting for a core.

Runs the ``nmpc-casadi`` runs of ``experiments/large_tilt.toml`` (3 seeds) through
:func:`experiments.execute.execute_run` — the function the batch's worker processes call — in
two settings, alternated for ``ROUNDS`` rounds so that both see the same machine load:

- ``one worker``: one worker process runs the three NMPC runs one after the other, nothing else
  of the batch runs meanwhile;
- ``two workers``: two worker processes run all 24 runs of the experiment in the batch's order
  (slowest kind first), as ``python -m experiments run`` does with its default of one process
  per core on this 2-core machine.

Both pools are started like the batch's (``forkserver``, BLAS/OpenMP single-threaded through
the inherited environment). Per step it records the wall time the trajectory stores (what
``solve_ms_p95`` / ``solve_ms_max`` of ``metrics.csv`` are computed from) and the CPU time of
the controller's thread during the same ``step`` call (``time.thread_time``). Wall minus CPU is
the time the step spent runnable but not running (preempted by the other worker or by other
processes of the machine).

Output ``<out_dir>/nmpc_batch.json``: one record per setting, round and seed with
``setting``, ``round``, ``seed``, ``steps``, ``wall_ms_median``, ``wall_ms_p95``,
``wall_ms_max``, ``cpu_ms_median``, ``cpu_ms_p95``, ``cpu_ms_max``, ``loadavg`` (1-min, when
the setting started) and ``u`` digest ``u_sha256`` (the moves, to show both settings computed
the same loop).
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import multiprocessing
import os
import time
from pathlib import Path

import numpy as np

ROUNDS = 2
EXPERIMENT = "experiments/large_tilt.toml"
KIND = "nmpc-casadi"
_BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_cpu: list[float] = []


def _timed_steps() -> None:
    """In a worker: record the thread CPU time of every NonlinearMPC.step call."""
    import designs.nmpc_casadi as nm

    if getattr(nm.NonlinearMPC.step, "_cpu_timed", False):
        return
    step = nm.NonlinearMPC.step

    def timed(self, t, y):
        c0 = time.thread_time()
        out = step(self, t, y)
        _cpu.append(time.thread_time() - c0)
        return out

    timed._cpu_timed = True
    nm.NonlinearMPC.step = timed


def _run(task: dict) -> dict | None:
    from experiments.execute import execute_run

    _timed_steps()
    _cpu.clear()
    result = execute_run(task)
    if task["run"]["controller"]["kind"] != KIND:
        return None
    tr = result["trajectory"]
    wall = np.asarray(tr.solve_time, float) * 1e3
    wall = wall[np.isfinite(wall)]
    cpu = np.asarray(_cpu, float) * 1e3
    return {"seed": task["run"].get("seed"), "steps": int(wall.size),
            "wall_ms_median": float(np.median(wall)), "wall_ms_p95": float(np.percentile(wall, 95)),
            "wall_ms_max": float(wall.max()), "cpu_ms_median": float(np.median(cpu)),
            "cpu_ms_p95": float(np.percentile(cpu, 95)), "cpu_ms_max": float(cpu.max()),
            "u_sha256": hashlib.sha256(np.ascontiguousarray(tr.u_cmd, float).tobytes()).hexdigest()}


def _tasks() -> list[dict]:
    from experiments.config import load_experiment
    from experiments.runner import _task_for, plan_experiment

    plan = plan_experiment(load_experiment(EXPERIMENT), Path("build/bench/nmpc_batch_runs"), "bench", {})
    return [_task_for(p) for p in sorted(plan.runs, key=lambda p: -p.cost())]


def run(rounds: int = ROUNDS) -> list[dict]:
    for var in _BLAS_VARS:
        os.environ.setdefault(var, "1")
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn")
    tasks = _tasks()
    nmpc = [t for t in tasks if t["run"]["controller"]["kind"] == KIND]
    records = []
    for r in range(rounds):
        for setting, workers, batch in (("one worker", 1, nmpc), ("two workers", 2, tasks)):
            load = os.getloadavg()[0]
            with cf.ProcessPoolExecutor(workers, mp_context=ctx) as pool:
                for rec in pool.map(_run, batch):
                    if rec is not None:
                        records.append({"setting": setting, "round": r, **rec, "loadavg": load})
    return records


def main(out_dir: str | os.PathLike = "build/bench") -> list[dict]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    records = run()
    (out / "nmpc_batch.json").write_text(json.dumps(records, indent=2) + "\n")
    print(f"nmpc-casadi on {EXPERIMENT}: per-step wall (as in metrics.csv) and controller-thread CPU [ms]")
    print(f"{'setting':12s} {'round':>5s} {'seed':>4s} {'load':>5s} {'wall p95':>8s} {'wall max':>8s} "
          f"{'cpu p95':>8s} {'cpu max':>8s}  moves")
    for rec in records:
        print(f"{rec['setting']:12s} {rec['round']:5d} {rec['seed']:4d} {rec['loadavg']:5.1f} "
              f"{rec['wall_ms_p95']:8.2f} {rec['wall_ms_max']:8.2f} {rec['cpu_ms_p95']:8.2f} "
              f"{rec['cpu_ms_max']:8.2f}  {rec['u_sha256'][:12]}")
    return records


if __name__ == "__main__":
    main()
