"""The batch runner: expand experiments into runs, run what is not cached, write the results.

Results of an experiment ``E`` under ``OUT`` are written through :mod:`experiments.results`
(the layout, the seal and the readers are there)::

    OUT/E/experiment.json, metrics.csv, definitions.json, verdicts.json, manifest.json, seal.json
    OUT/E/runs/<key>/trajectory.npz + trajectory.json, output.log
    OUT/E/runs/<key>/result.json   metrics and design of the run; written last (the commit mark)

Cache. A run's key is the sha256 of its resolved description, the FMU's sha256 and the code
version (sha256 of the sources of plants/, designs/, cosim/, experiments/). A run whose
``result.json`` exists, verifies (:mod:`experiments.results.seal`: sizes and sha256 of its files
and of its own row) and is a success or a ``permanent`` failure (:mod:`experiments.failures`)
is not run again; a damaged one is run again, and the batch says which and why; an
``environment`` failure (memory, files, a missing binary) is always retried, and
``rerun_failed`` retries every failure. Every file is written to a temporary file in the same
folder and moved into place with ``os.replace``, and ``result.json`` only after the
trajectory, so a batch killed at any moment leaves complete runs or nothing; the next batch
reruns exactly the missing ones, and ``metrics.csv`` is rebuilt from the result files of the
expanded runs, so no run is lost or counted twice.

Parallelism. Local runs go to a ``ProcessPoolExecutor`` (``forkserver`` start method; each
worker extracts an FMU once and resets it per run); ``scheduler="tcp://host:port"`` sends them
to a Dask distributed cluster instead. Only the parent process writes files, and it holds the
lock of each experiment folder (:mod:`experiments.lock`) for the whole batch. Local workers
end with the main process however it ends, and extract FMUs under ``OUT/.tmp/<pid>/``
(:mod:`experiments.workers`); with Dask, a batch with no worker for ``worker_timeout``
seconds stops with :class:`NoWorkers`, keeping every finished result.
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime as _dt
import hashlib
import json
import logging
import multiprocessing
import os
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from cosim.fmu_plant import file_sha256
from experiments import results, workers
from experiments.config import ExperimentConfig, expand_runs, experiment_problem, load_experiment
from experiments.execute import close_plants, execute_run
from experiments.failures import ENVIRONMENT, PERMANENT
from experiments.lock import FolderLock
from experiments.metrics import metric_definitions
from experiments.verdicts import verdicts_of

REPO_ROOT = Path(__file__).resolve().parent.parent
#: Packages whose sources define the code version of a result.
CODE_PACKAGES = ("plants", "designs", "cosim", "experiments")
PACKAGES = ("numpy", "scipy", "casadi", "osqp", "cvxpy", "clarabel", "control", "fmpy", "dask",
            "distributed", "tqdm")
#: Relative cost of one simulated second per kind (to start the slow runs first).
_KIND_COST = {"nmpc-casadi": 20.0, "mpc-osqp": 3.0}


# --------------------------------------------------------------------------- hashing

def code_version(root: Path = REPO_ROOT) -> str:
    """sha256 over the relative paths and contents of the result-defining sources.

    Python and C sources (and the plants' TOML variable tables) of :data:`CODE_PACKAGES`; the
    experiment files are not code: each run's description already holds its configuration,
    so editing one experiment keeps the cache of the others.
    """
    h = hashlib.sha256()
    for pkg in CODE_PACKAGES:
        base = root / pkg
        suffixes = (".py", ".c", ".h") + ((".toml",) if pkg == "plants" else ())
        files = sorted(p for p in base.rglob("*") if p.is_file() and p.suffix in suffixes
                       and "__pycache__" not in p.parts)
        for p in files:
            h.update(str(p.relative_to(root)).encode())
            h.update(b"\0")
            h.update(p.read_bytes())
            h.update(b"\0")
    return h.hexdigest()


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def run_key(run: dict, fmu_sha256: str, code: str) -> str:
    """The cache key of one run: 24 hex digits of sha256(run, FMU sha256, code version)."""
    blob = canonical_json({"run": run, "fmu_sha256": fmu_sha256, "code_version": code})
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


# --------------------------------------------------------------------------- planning

@dataclass
class Planned:
    """One expanded run of one experiment."""

    experiment: str
    key: str
    run: dict
    run_dir: Path
    fmu: Path
    fmu_sha256: str

    @property
    def result_path(self) -> Path:
        return self.run_dir / "result.json"

    def cost(self) -> float:
        return self.run["duration"] * _KIND_COST.get(self.run["controller"]["kind"], 1.0)


@dataclass
class Plan:
    config: ExperimentConfig
    out_dir: Path
    fmu_sha256: str
    runs: list[Planned] = field(default_factory=list)


def plan_experiment(config: ExperimentConfig, out: Path, code: str, fmu_shas: dict[Path, str]) -> Plan:
    """Expand ``config`` into keyed runs under ``out/<name>/runs/<key>``."""
    if config.plant.fmu not in fmu_shas:
        fmu_shas[config.plant.fmu] = file_sha256(config.plant.fmu)
    sha = fmu_shas[config.plant.fmu]
    out_dir = out / config.name
    plan = Plan(config=config, out_dir=out_dir, fmu_sha256=sha)
    seen = set()
    for run in expand_runs(config):
        key = run_key(run, sha, code)
        if key in seen:  # identical runs (e.g. a sweep listing a value twice) run once
            continue
        seen.add(key)
        plan.runs.append(Planned(config.name, key, run, out_dir / "runs" / key, config.plant.fmu, sha))
    return plan


# --------------------------------------------------------------------------- storing results

def store_result(p: Planned, result: dict) -> dict:
    """Write a finished run (:func:`experiments.results.store_run`). Returns the record."""
    return results.store_run(p.run_dir, p.key, p.run, result)


def load_result(p: Planned) -> tuple[dict | None, str | None]:
    """(record, None) for a completed run whose files verify, (None, None) for a run not
    stored yet, (None, reason) for a damaged one (:func:`experiments.results.load_run`)."""
    return results.load_run(p.run_dir, p.key)


# --------------------------------------------------------------------------- provenance

def _git(*args: str) -> str | None:
    try:
        return subprocess.run(["git", *args], cwd=REPO_ROOT, capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(fmu: Path, fmu_sha: str, command: str, wall_time_s: float) -> dict:
    packages = {}
    for name in PACKAGES:
        try:
            packages[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            packages[name] = None
    status = _git("status", "--porcelain")
    return {
        "git_commit": _git("rev-parse", "HEAD"),
        "git_dirty": None if status is None else bool(status),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": {"node": platform.node(), "platform": platform.platform(),
                    "processor": platform.machine(), "cpu_count": os.cpu_count()},
        "python": sys.version.split()[0],
        "packages": packages,
        "fmu": {"path": str(fmu), "sha256": fmu_sha},
        "code_version": code_version(),
        "command": command,
        "wall_time_s": wall_time_s,
    }


def write_experiment(plan: Plan, records: dict[str, dict], command: str, wall_time_s: float) -> None:
    """The experiment-level files of one experiment from its run records, sealed
    (:func:`experiments.results.write_experiment`)."""
    cfg = plan.config
    recs = [records[p.key] for p in plan.runs]
    results.write_experiment(
        plan.out_dir, config=cfg.to_dict(), records=recs, limits=cfg.constraints.limits(),
        definitions=metric_definitions(experiment_problem(cfg)),
        verdicts=verdicts_of(cfg, [r["row"] for r in recs]),
        provenance=provenance(cfg.plant.fmu, plan.fmu_sha256, command, wall_time_s))


# --------------------------------------------------------------------------- execution

@dataclass
class BatchReport:
    """What a batch did: totals and per-experiment output folders.

    ``damaged`` lists (run folder, reason) of cached runs that did not verify and were run
    again; ``stopped`` is the reason the batch stopped before its end ("" when it did not)."""

    total: int
    cached: int
    executed: int
    failed: int
    lost: int
    wall_time_s: float
    out_dirs: list[Path]
    damaged: list[tuple[Path, str]] = field(default_factory=list)
    stopped: str = ""

    def summary(self) -> str:
        return (f"{self.total} runs: {self.cached} cached, {self.executed} run, {self.failed} failed"
                + (f", {len(self.damaged)} damaged in the cache and run again" if self.damaged else "")
                + (f", {self.lost} lost (rerun to retry)" if self.lost else "")
                + f" in {self.wall_time_s:.1f} s")


class NoWorkers(RuntimeError):
    """The Dask scheduler had no worker for longer than the batch's ``worker_timeout``."""


def _lost(p: Planned, reason: str) -> dict:
    return results.lost_record(p.key, p.run, reason)


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    tqdm.monitor_interval = 0  # no refresh thread: nothing writes to the terminal during a run
    return tqdm(total=total, unit="run", desc="runs", disable=not enabled or total == 0,
                dynamic_ncols=True, smoothing=0.1)


def duplicate_names(configs: Sequence[ExperimentConfig]) -> str | None:
    """A message naming the files of experiments that share a name, or None."""
    by_name: dict[str, list[str]] = {}
    for c in configs:
        by_name.setdefault(c.name, []).append(c.source)
    dups = {n: fs for n, fs in by_name.items() if len(fs) > 1}
    if not dups:
        return None
    name, files = sorted(dups.items())[0]
    return (f"{', '.join(files)}: name: {name!r} is used by {len(files)} experiment files of this batch "
            "(they would overwrite each other's results); allowed: a name unique in the batch")


def run_batch(configs: Sequence[ExperimentConfig], out: str | os.PathLike, *, jobs: int | None = None,
              scheduler: str | None = None, progress: bool = True, command: str | None = None,
              log: Callable[[str], None] | None = None, code: str | None = None,
              rerun_failed: bool = False, worker_timeout: float = 60.0) -> BatchReport:
    """Run every run of ``configs`` that is not cached under ``out`` and write the results.

    Parameters
    ----------
    configs : validated experiments (all were checked before anything runs)
    out : results folder (``build/results``)
    jobs : local worker processes (default: all cores; 1 = in this process, serially)
    scheduler : address of a Dask distributed scheduler; when given, runs go there
    progress : show a tqdm progress bar with ETA on stderr
    command : the command line recorded in the provenance
    log : called with each damaged run found in the cache and with the one-line summary
    code : code version for the cache keys (default :func:`code_version` of the sources now);
        pin it to keep keys stable while the sources are being edited
    rerun_failed : run every failed run again, permanent failures included
    worker_timeout : with a scheduler, stop after this many seconds without any worker

    Raises
    ------
    ValueError : two experiments share a name
    experiments.lock.FolderLocked : another process is writing one of the experiment folders
    """
    t0 = time.perf_counter()
    out = Path(out)
    say = log or (lambda _msg: None)
    dup = duplicate_names(configs)
    if dup:
        raise ValueError(dup)
    locks: list[FolderLock] = []
    try:
        for c in configs:
            locks.append(FolderLock(out / c.name).acquire())
        workers.clean_stale(out)
        return _run_locked(configs, out, jobs, scheduler, progress, command, say, code, rerun_failed,
                           worker_timeout, t0)
    finally:
        for lock in locks:
            lock.release()


def _run_locked(configs, out: Path, jobs, scheduler, progress, command, say, code, rerun_failed,
                worker_timeout, t0) -> BatchReport:
    code = code_version() if code is None else code
    shas: dict[Path, str] = {}
    plans = [plan_experiment(c, out, code, shas) for c in configs]
    records: dict[str, dict] = {}
    pending: list[Planned] = []
    damaged: list[tuple[Path, str]] = []
    total = 0
    for plan in plans:
        for p in plan.runs:
            total += 1
            rec, problem = load_result(p)
            if problem is not None:
                damaged.append((p.run_dir, problem))
                say(f"rerun {p.run_dir}: {problem}")
                pending.append(p)
            elif rec is None:
                pending.append(p)
            elif results.failure_class(rec) == ENVIRONMENT or (
                    rerun_failed and results.failure_class(rec) == PERMANENT):
                pending.append(p)
            else:
                records[p.key] = rec
    cached = total - len(pending)
    pending.sort(key=lambda p: -p.cost())
    failed = lost = 0
    stopped = ""
    bar = _progress(len(pending), progress)
    tmp = workers.batch_tmp(out)
    try:
        for p, result in _execute(pending, jobs, scheduler, tmp, worker_timeout):
            if not result.get("lost") and _fmu_changed(p, result):
                result = {"lost": True, "failure_reason": "fmu_changed: the FMU file was replaced or "
                          f"removed during the batch ({result['failure_reason']})"}
            if result.get("lost"):
                records[p.key] = _lost(p, result["failure_reason"])
                lost += 1
            else:
                records[p.key] = store_result(p, result)
                failed += not result["success"]
            bar.update(1)
    except NoWorkers as exc:
        stopped = str(exc)
        for p in pending:
            if p.key not in records:
                records[p.key] = _lost(p, f"not_run: {stopped}")
                lost += 1
    finally:
        bar.close()
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            tmp.parent.rmdir()      # only when empty: another batch may use its own folder there
        except OSError:
            pass
    wall = time.perf_counter() - t0
    command = command or " ".join([Path(sys.executable).name, "-m", "experiments", *sys.argv[1:]])
    for plan in plans:
        write_experiment(plan, records, command, wall)
    report = BatchReport(total=total, cached=cached, executed=len(pending) - lost, failed=failed,
                         lost=lost, wall_time_s=wall, out_dirs=[p.out_dir for p in plans],
                         damaged=damaged, stopped=stopped)
    say(report.summary())
    return report


def _fmu_changed(p: Planned, result: dict) -> bool:
    """A set-up failure while the FMU is not the planned one is environmental: not cached."""
    if result["success"] or result.get("trajectory") is not None:
        return False
    try:
        return file_sha256(p.fmu) != p.fmu_sha256
    except FileNotFoundError:
        return True


def _task_for(p: Planned) -> dict:
    return {"key": p.key, "run": p.run, "fmu_path": str(p.fmu), "fmu_sha256": p.fmu_sha256}


def _execute(pending, jobs: int | None, scheduler: str | None, tmp: Path, worker_timeout: float):
    """Yield (Planned, result) as runs finish, locally or on a Dask cluster."""
    if not pending:
        return
    tasks = [(p, _task_for(p)) for p in pending]
    if scheduler is not None:
        yield from _execute_dask(tasks, scheduler, worker_timeout)
        return
    if jobs is None:
        jobs = os.cpu_count() or 1
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    tmp.mkdir(parents=True, exist_ok=True)
    if jobs == 1:
        import tempfile

        saved, tempfile.tempdir = tempfile.tempdir, str(tmp)   # FMUs extracted here extract under out/
        try:
            for p, task in tasks:
                yield p, execute_run(task)
        finally:
            tempfile.tempdir = saved
            close_plants()   # the plants were opened in this process: free them with the batch
        return
    # One process per core: keep BLAS/OpenMP in the workers single-threaded (they inherit the
    # environment; an explicit setting by the user wins).
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    ctx = multiprocessing.get_context("forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn")
    pool = cf.ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=ctx,
                                  initializer=workers.init_worker, initargs=(os.getpid(), str(tmp)))
    finished = False
    try:
        futures = {pool.submit(execute_run, task): p for p, task in tasks}
        for fut in cf.as_completed(futures):
            p = futures[fut]
            try:
                result = fut.result()
            except Exception as exc:  # the worker died (BrokenProcessPool) or could not pickle
                result = {"lost": True, "failure_reason": f"worker_error: {type(exc).__name__}: {exc}"}
            yield p, result
        finished = True
    finally:
        if finished:
            pool.shutdown(wait=True)
        else:   # interrupted (Ctrl-C, an error in the caller): end the workers now
            procs = list((getattr(pool, "_processes", None) or {}).values())
            manager = getattr(pool, "_executor_manager_thread", None)
            pool.shutdown(wait=False, cancel_futures=True)
            for proc in procs:
                if proc.is_alive():
                    proc.terminate()
            for proc in procs:
                proc.join(timeout=5)
            # The pool's manager thread notices the ended workers and releases the pool's queues
            # (their semaphores); let it finish, so that the process does not exit in the middle
            # of that (the resource tracker then reports a half-released semaphore). It never
            # finishes when a worker was ended while sending a result: hence the bound.
            if manager is not None:
                manager.join(timeout=MANAGER_JOIN_S)


#: How long an interrupted batch waits for the process pool's manager thread to finish [s].
MANAGER_JOIN_S = 2.0


class _DropAbandonedGathers(logging.Filter):
    """Drops asyncio's "Task exception was never retrieved" for a gather that the batch stopped
    waiting for (``AllExit``: its data was lost with a worker and Dask recomputes it)."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return type(exc).__name__ != "AllExit"


_ABANDONED_GATHERS = _DropAbandonedGathers()


def _execute_dask(tasks, scheduler: str, worker_timeout: float):
    import asyncio

    from distributed import Client, wait

    logging.getLogger("asyncio").addFilter(_ABANDONED_GATHERS)   # idempotent
    client = Client(scheduler, timeout="20s")
    try:
        futures = {}
        for p, task in tasks:
            fut = client.submit(execute_run, task, key=f"run-{p.key}", pure=False)
            futures[fut] = p
        remaining = set(futures)
        no_worker_since = None
        while remaining:
            try:
                done, _ = wait(list(remaining), timeout=0.5, return_when="FIRST_COMPLETED")
            except (asyncio.TimeoutError, TimeoutError):
                done = set()
            gathered = False
            for fut in done:
                p = futures[fut]
                try:
                    # bounded: a result held by a worker that just died is recomputed by Dask, and
                    # an unbounded wait for it would never see that no worker is left
                    result = fut.result(timeout=1.0)
                except (asyncio.TimeoutError, TimeoutError):
                    continue
                except Exception as exc:   # KilledWorker after Dask's own retries, ...
                    result = {"lost": True, "failure_reason": f"worker_error: {type(exc).__name__}: {exc}"}
                remaining.discard(fut)
                gathered = True
                yield p, result
            if gathered:
                no_worker_since = None
                continue
            if client.nthreads():
                no_worker_since = None
            elif no_worker_since is None:
                no_worker_since = time.monotonic()
            elif time.monotonic() - no_worker_since > worker_timeout:
                raise NoWorkers(
                    f"no Dask worker connected to {scheduler} for {worker_timeout:g} s "
                    f"(--worker-timeout); {len(remaining)} runs not run, finished results kept")
    finally:
        try:   # closing the client releases its unfinished runs on the scheduler
            client.close(timeout=10)
        except Exception:  # noqa: BLE001 -- a scheduler that does not answer must not hang the batch
            pass


def load_all(files: Iterable[str | os.PathLike], root: str | os.PathLike | None = None) -> list[ExperimentConfig]:
    """Validate every file first (so nothing runs when one is bad)."""
    return [load_experiment(f, root=root) for f in files]
