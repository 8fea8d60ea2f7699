"""One writer per experiment folder: a second batch on the same folder refuses, naming the
holder's pid; the lock dies with its holder."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.lock import FolderLock, FolderLocked

REPO = Path(__file__).resolve().parents[2]



def cli(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "experiments", "run", "--no-progress", *map(str, args)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)



def test_two_concurrent_runs_on_one_folder(tmp_path, cartpole_fmu, experiment_file, short_mpc_body):
    """Two batches started together on one folder: the one that takes the lock computes, the
    other is refused at once naming the holder's pid, and the results are consistent."""
    f = experiment_file(tmp_path, "shared", cartpole_fmu, short_mpc_body, duration=3.0, seeds=range(30))
    out = tmp_path / "out"
    batches = [cli(f, "--out", out, "--jobs", "1"), cli(f, "--out", out, "--jobs", "1")]
    errs = [b.communicate(timeout=600)[1] for b in batches]
    codes = [b.returncode for b in batches]
    assert sorted(codes) == [0, 3], (codes, errs)
    winner, loser = (0, 1) if codes[0] == 0 else (1, 0)
    lines = [line for line in errs[loser].splitlines() if line.strip()]
    assert len(lines) == 1, errs[loser]
    assert f"another run (pid {batches[winner].pid}) is writing these results" in lines[0]
    assert str(out / "shared" / ".lock") in lines[0]
    assert "30 runs: 0 cached, 30 run, 0 failed" in errs[winner]
    rows = list(csv.DictReader(io.StringIO((out / "shared" / "metrics.csv").read_text())))
    assert len(rows) == 30
    for r in rows:       # every row is the one its result.json holds
        rec = json.loads((out / "shared" / "runs" / r["key"] / "result.json").read_text())
        assert r["cost_J"] == repr(rec["row"]["cost_J"]) and r["seed"] == str(rec["row"]["seed"])
    # the lock was released: a third batch finds everything cached
    third = cli(f, "--out", out, "--jobs", "1")
    _, err = third.communicate(timeout=120)
    assert third.returncode == 0 and "30 cached" in err, err


def test_the_lock_dies_with_its_holder(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c",
                               "import sys, time; from experiments.lock import FolderLock; "
                               "FolderLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(60)",
                               str(tmp_path)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(FolderLocked, match=f"pid {holder.pid}"):
            FolderLock(tmp_path).acquire()
    finally:
        os.kill(holder.pid, signal.SIGKILL)
        holder.wait()
    with FolderLock(tmp_path) as lock:        # released by the kernel with the dead holder
        assert lock.path.read_text().strip() == str(os.getpid())
