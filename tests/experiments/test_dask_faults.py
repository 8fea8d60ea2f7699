"""Distributed engine faults, on a real scheduler and real worker processes (all on 127.0.0.1):
a lost worker's runs are retried; with the last worker gone the batch stops after
--worker-timeout with a message, keeping every finished result."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from experiments.results import seal as integrity

REPO = Path(__file__).resolve().parents[2]




def _scheduler_address(path: Path) -> str | None:
    """The address in a Dask scheduler file, or None while it is missing or half written."""
    try:
        return json.loads(path.read_text())["address"]
    except (OSError, ValueError, KeyError):
        return None


def results(out: Path, name: str) -> list[Path]:
    return sorted((out / name / "runs").glob("*/result.json"))


#: The scheduler drops a worker whose connection closed at once, and one that stopped
#: answering after distributed.scheduler.worker-ttl (5 min by default): short here, so that a
#: killed worker is gone within seconds however its connection ended.
SCHEDULER_ENV = {**os.environ, "DASK_DISTRIBUTED__SCHEDULER__WORKER_TTL": "3s"}


def start(args: list[str], env: dict | None = None) -> subprocess.Popen:
    return subprocess.Popen(args, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env=env)


def batch(f: Path, out: Path, address: str, timeout_s: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "experiments", "run", str(f), "--out", str(out), "--no-progress",
                             "--scheduler", address, "--worker-timeout", str(timeout_s)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_lost_worker_is_retried_and_no_worker_stops_the_batch(tmp_path, cartpole_fmu, experiment_file,
                                                             short_mpc_body, wait_for):
    body = short_mpc_body + 'noise = { x = 0.001, theta = 0.001 }\n'
    sched_file = tmp_path / "scheduler.json"
    procs = [start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                    "--no-dashboard", "--scheduler-file", str(sched_file)], env=SCHEDULER_ENV)]
    try:
        # the scheduler creates its file before it has written it: wait until it parses
        assert wait_for(lambda: _scheduler_address(sched_file) is not None, 60)
        address = _scheduler_address(sched_file)
        worker_cmd = [sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file", str(sched_file),
                      "--nthreads", "1", "--no-nanny", "--no-dashboard", "--death-timeout", "60"]
        a, b = start(worker_cmd), start(worker_cmd)
        procs += [a, b]

        # 1. worker a dies mid-batch: its runs are retried on b, every run completes
        f1 = experiment_file(tmp_path, "retried", cartpole_fmu, body, duration=3.0, seeds=range(12))
        out = tmp_path / "out"
        first = batch(f1, out, address, 5.0)
        assert wait_for(lambda: len(results(out, "retried")) >= 2 or first.poll() is not None, 120)
        os.kill(a.pid, signal.SIGKILL)
        a.wait()
        _, err = first.communicate(timeout=180)
        assert first.returncode == 0, err
        rows = list(csv.DictReader(io.StringIO((out / "retried" / "metrics.csv").read_text())))
        assert len(rows) == 12 and all(r["success"] == "true" for r in rows), err
        assert "12 runs: 0 cached, 12 run, 0 failed" in err

        # 2. the last worker dies: the batch stops after --worker-timeout, finished results kept
        f2 = experiment_file(tmp_path, "stranded", cartpole_fmu, body, duration=3.0, seeds=range(40))
        second = batch(f2, out, address, 2.0)
        assert wait_for(lambda: len(results(out, "stranded")) >= 1 or second.poll() is not None, 120)
        os.kill(b.pid, signal.SIGKILL)
        b.wait()
        killed_at = time.monotonic()
        try:
            _, err = second.communicate(timeout=120)
        except subprocess.TimeoutExpired:     # show where it waits (faulthandler), then fail
            os.kill(second.pid, signal.SIGABRT)
            raise AssertionError(second.communicate(timeout=30)[1][-8000:]) from None
        assert second.returncode == 1, err
        assert time.monotonic() - killed_at < 60
        assert "Traceback" not in err
        assert f"stopped: no Dask worker connected to {address} for 2 s (--worker-timeout)" in err
        kept = results(out, "stranded")
        assert 1 <= len(kept) < 40
        for path in kept:       # every finished run is stored whole
            assert integrity.check_record(json.loads(path.read_text()), path.parent, path.parent.name) is None
        rows = list(csv.DictReader(io.StringIO((out / "stranded" / "metrics.csv").read_text())))
        done = {p.parent.name for p in kept}
        assert len(rows) == 40
        assert all((r["success"] == "true") == (r["key"] in done) for r in rows)
        assert all(r["failure_reason"].startswith("not_run: no Dask worker") for r in rows if r["key"] not in done)
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
