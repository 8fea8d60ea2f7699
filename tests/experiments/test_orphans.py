"""No orphans: a batch's processes and extracted FMUs end with its main process, however it ends."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from experiments.workers import clean_stale, process_alive

REPO = Path(__file__).resolve().parents[2]



def group_members(pgid: int) -> list[str]:
    """Live processes of process group ``pgid`` ("pid state command"), zombies excluded."""
    out = subprocess.run(["ps", "-eo", "pid=,pgid=,stat=,args="], capture_output=True, text=True).stdout
    rows = []
    for line in out.splitlines():
        pid, group, stat, *args = line.split(None, 3)
        if int(group) == pgid and not stat.startswith("Z"):
            rows.append(f"{pid} {stat} {' '.join(args)}")
    return rows


def extracted_dirs(out: Path) -> list[Path]:
    """Folders holding an extracted FMU (its modelDescription.xml) under ``out``."""
    return [p.parent for p in out.rglob("modelDescription.xml")]


def start_batch(f: Path, out: Path, code: str, jobs: int = 2) -> subprocess.Popen:
    script = ("import sys; from experiments.config import load_experiment; from experiments.runner import run_batch; "
              "run_batch([load_experiment(sys.argv[1])], sys.argv[2], jobs=int(sys.argv[4]), progress=False, code=sys.argv[3])")
    return subprocess.Popen([sys.executable, "-c", script, str(f), str(out), code, str(jobs)], cwd=REPO,
                            start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)



def test_sigkill_of_the_main_process_leaves_no_process_and_no_extracted_fmu(tmp_path, cartpole_fmu,
                                                                           experiment_file, code,
                                                                           short_mpc_body, wait_for):
    f = experiment_file(tmp_path, "orphans", cartpole_fmu, short_mpc_body, duration=4.0, seeds=range(400))   # see ctrl_c
    out = tmp_path / "out"
    proc = start_batch(f, out, code)
    try:
        # workers are busy: results are arriving and the workers have extracted the FMU
        busy = wait_for(lambda: proc.poll() is not None or (
            len(list((out / "orphans" / "runs").glob("*/result.json"))) >= 1 and len(extracted_dirs(out)) >= 1), 120)
        assert busy and proc.poll() is None, proc.stderr.read().decode() if proc.poll() is not None else "timeout"
        members = group_members(proc.pid)
        assert len(members) >= 3, members            # main + forkserver/workers
        assert all(str(d).startswith(str(out / ".tmp")) for d in extracted_dirs(out))
    finally:
        os.kill(proc.pid, signal.SIGKILL)           # the main process only, no cleanup of its own
        proc.wait()
    time.sleep(10)
    left = group_members(proc.pid)
    assert left == [], left
    assert extracted_dirs(out) == []
    # a later batch completes the results and removes what is left of the dead batch's folder
    clean_stale(out)
    assert not (out / ".tmp").exists() or list((out / ".tmp").iterdir()) == []


def test_ctrl_c_ends_with_one_line_and_code_130(tmp_path, cartpole_fmu, experiment_file, short_mpc_body, wait_for):
    # 400 runs: about 0.07 s each, so the batch is still far from its end when the first result
    # is seen (with 24, the whole batch could finish inside the window and exit with 0)
    f = experiment_file(tmp_path, "ctrlc", cartpole_fmu, short_mpc_body, duration=4.0, seeds=range(400))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "experiments", "run", str(f), "--out", str(out), "--jobs", "2",
                             "--no-progress"], cwd=REPO, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert wait_for(lambda: len(list((out / "ctrlc" / "runs").glob("*/result.json"))) >= 1, 90)
    finally:
        os.killpg(proc.pid, signal.SIGINT)          # what the terminal sends on Ctrl-C: the whole group
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130
    lines = [line for line in stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted"), stderr
    assert "Traceback" not in stderr
    assert wait_for(lambda: group_members(proc.pid) == [], 10), group_members(proc.pid)
    assert extracted_dirs(out) == []


def test_clean_stale_removes_only_dead_batches(tmp_path):
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    assert not process_alive(dead.pid)
    (tmp_path / ".tmp" / str(dead.pid) / "worker-1").mkdir(parents=True)
    (tmp_path / ".tmp" / "1").mkdir()            # pid 1 is alive: kept
    assert clean_stale(tmp_path) == [tmp_path / ".tmp" / str(dead.pid)]
    assert (tmp_path / ".tmp" / "1").is_dir()


def test_a_relative_out_folder_works_serially_and_in_parallel(tmp_path, cartpole_fmu, experiment_file,
                                                              monkeypatch, capsys, short_mpc_body):
    """The extraction folder under a relative --out is still an absolute path (fmpy loads the
    FMU's resources through a file URI)."""
    from experiments.cli import main

    f = experiment_file(tmp_path, "relative", cartpole_fmu, short_mpc_body, seeds=range(2))
    monkeypatch.chdir(tmp_path)
    for jobs, out in (("1", "serial"), ("2", "parallel")):
        assert main(["run", str(f), "--out", out, "--jobs", jobs, "--no-progress"]) == 0
        assert "2 runs: 0 cached, 2 run, 0 failed" in capsys.readouterr().err
        assert len(list((tmp_path / out / "relative" / "runs").glob("*/trajectory.npz"))) == 2
        assert not (tmp_path / out / ".tmp").exists()
