"""A cache that cannot serve garbage: every cached run is verified before it is reused, damaged
ones are run again (the batch says which and why), environmental failures are never cached."""

from __future__ import annotations

import csv
import io
import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from cosim.trajectory import Trajectory
from experiments.config import load_experiment
from experiments.results import seal as integrity
from experiments.cli import main
from experiments.failures import ENVIRONMENT, PERMANENT, classify_exception, classify_reason

REPO = Path(__file__).resolve().parents[2]

BODY = '''[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "LQI"
kind = "lqi"

[[scenarios]]
name = "tilt"
x0 = { theta = 0.05 }

[[scenarios]]
name = "push"
x0 = {}
disturbances = [{ input = "F_dist", kind = "pulse", start = 0.2, duration = 0.1, amplitude = 5.0 }]
'''


def rows_of(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


def stored(run_dir: Path) -> dict:
    return json.loads((run_dir / "result.json").read_text())


@pytest.fixture(scope="module")
def batch(tmp_path_factory, cartpole_fmu, experiment_file, run_files):
    """(experiment file, a finished results folder of 4 runs) to copy and damage."""
    folder = tmp_path_factory.mktemp("integrity")
    f = experiment_file(folder, "sealed", cartpole_fmu, BODY)
    report = run_files([f], folder / "out")
    assert report.executed == 4 and report.failed == 0
    return f, folder / "out"


@pytest.fixture()
def copy(batch, tmp_path):
    """A fresh copy of the finished batch: (experiment file, out, one of its run folders)."""
    f, out = batch
    dst = tmp_path / "out"
    shutil.copytree(out, dst)
    run_dir = sorted((dst / "sealed" / "runs").iterdir())[0]
    return f, dst, run_dir


def rerun(run_files, f, out):
    messages: list[str] = []
    report = run_files([f], out, log=messages.append)
    return report, messages


def assert_rerun_once(report, messages, run_dir: Path, reason: str):
    assert report.total == 4 and report.cached == 3 and report.executed == 1
    assert [str(d) for d, _ in report.damaged] == [str(run_dir)]
    said = [m for m in messages if m.startswith("rerun ")]
    assert len(said) == 1 and str(run_dir) in said[0] and reason in said[0], messages
    # the run is whole again, and metrics.csv agrees with every result.json
    assert integrity.check_record(stored(run_dir), run_dir, run_dir.name) is None
    Trajectory.load(run_dir / "trajectory")
    out = run_dir.parent.parent
    rows = {r["key"]: r for r in rows_of(out / "metrics.csv")}
    assert len(rows) == 4
    for d in (out / "runs").iterdir():
        assert rows[d.name]["cost_J"] == repr(stored(d)["row"]["cost_J"])


def test_an_intact_cache_is_all_hits(copy, run_files):
    f, out, _ = copy
    report, messages = rerun(run_files, f, out)
    assert report.cached == 4 and report.executed == 0 and report.damaged == []
    assert not [m for m in messages if m.startswith("rerun ")]


def test_a_truncated_npz_is_run_again(copy, run_files, capsys):
    f, out, run_dir = copy
    npz = run_dir / "trajectory.npz"
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    with pytest.raises(zipfile.BadZipFile):      # the damage is real: the file no longer loads
        Trajectory.load(run_dir / "trajectory")
    assert main(["verify", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"damaged: {run_dir / 'trajectory.npz'}: trajectory.npz has {len(data) // 2} bytes" in err
    report, messages = rerun(run_files, f, out)
    assert_rerun_once(report, messages, run_dir, f"trajectory.npz has {len(data) // 2} bytes, {len(data)} were written")
    assert main(["verify", str(out)]) == 0
    assert "4 runs checked" in capsys.readouterr().out


def test_a_same_size_change_is_found_by_the_hash(copy, run_files):
    f, out, run_dir = copy
    npz = run_dir / "trajectory.npz"
    data = bytearray(npz.read_bytes())
    data[len(data) // 2] ^= 0xFF
    npz.write_bytes(bytes(data))
    report, messages = rerun(run_files, f, out)
    assert_rerun_once(report, messages, run_dir, "trajectory.npz: its sha256 differs")


def test_a_deleted_trajectory_json_is_run_again(copy, run_files):
    f, out, run_dir = copy
    (run_dir / "trajectory.json").unlink()
    report, messages = rerun(run_files, f, out)
    assert_rerun_once(report, messages, run_dir, "trajectory.json is missing")


def test_an_edited_result_is_run_again(copy, run_files):
    f, out, run_dir = copy
    rec = stored(run_dir)
    true_cost = rec["row"]["cost_J"]
    rec["row"]["cost_J"] = -12345
    (run_dir / "result.json").write_text(json.dumps(rec))
    report, messages = rerun(run_files, f, out)
    assert_rerun_once(report, messages, run_dir, "the metrics row differs from the one written")
    assert stored(run_dir)["row"]["cost_J"] == true_cost    # deterministic run: the same number again


def test_a_result_without_row_is_run_again_and_metrics_are_rewritten(copy, run_files):
    f, out, run_dir = copy
    rec = stored(run_dir)
    del rec["row"]
    (run_dir / "result.json").write_text(json.dumps(rec))
    (out / "sealed" / "metrics.csv").write_text("stale\n")
    report, messages = rerun(run_files, f, out)
    assert_rerun_once(report, messages, run_dir, "result.json has no 'row'")


@pytest.mark.parametrize("text,reason", [('{"key": ', "result.json is not valid JSON"),
                                         ("[1, 2]", "result.json does not hold a JSON object")])
def test_an_unreadable_result_is_run_again(copy, run_files, text, reason):
    f, out, run_dir = copy
    (run_dir / "result.json").write_text(text)
    report, messages = rerun(run_files, f, out)
    assert_rerun_once(report, messages, run_dir, reason)


def test_a_record_moved_to_another_run_folder_is_run_again(copy, run_files):
    f, out, run_dir = copy
    other = sorted(run_dir.parent.iterdir())[1]
    shutil.copy(other / "result.json", run_dir / "result.json")
    report, messages = rerun(run_files, f, out)
    assert_rerun_once(report, messages, run_dir, f"result.json belongs to run {other.name!r}")


def test_failure_classes():
    assert classify_exception(MemoryError()) == ENVIRONMENT
    assert classify_exception(FileNotFoundError("x.so")) == ENVIRONMENT
    assert classify_exception(Exception("Cannot find shared library /tmp/x/binaries/linux64/CartPole.so.")) == ENVIRONMENT
    assert classify_exception(ValueError("poles must be stable")) == PERMANENT
    assert classify_reason(True, "") is None
    assert classify_reason(False, "controller_error at t=0.1 s: step() raised MemoryError: ") == ENVIRONMENT
    assert classify_reason(False, "safe_set: |theta| > 1.5708 at t=1.2 s") == PERMANENT


MEMORY_BODY = '''[[controllers]]
name = "MPC"
kind = "mpc-osqp"
horizon = 2000

[[scenarios]]
name = "tilt"
x0 = { theta = 0.05 }
'''

LIMITED = '''import resource, sys
import designs.mpc, designs.mpc_osqp, experiments.execute, osqp, scipy.sparse
from experiments.config import load_experiment
from experiments.runner import run_batch
config = load_experiment(sys.argv[1])
size = next(int(l.split()[1]) * 1024 for l in open("/proc/self/status") if l.startswith("VmSize"))
limit = size + 100 * 2**20          # 100 MiB more address space than the loaded modules take
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
print(run_batch([config], sys.argv[2], jobs=1, progress=False, code=sys.argv[3]).summary())
'''


def test_a_memory_error_is_not_cached(tmp_path, cartpole_fmu, experiment_file, code):
    """A horizon-2000 MPC needs a 153 MiB dense table: with 100 MiB of address space to spare
    it fails with a real MemoryError, recorded as an environmental failure. The next batch
    runs it again (here under the same limit, so it fails the same way, quickly) instead of
    serving the failure from the cache."""
    f = experiment_file(tmp_path, "memory", cartpole_fmu, MEMORY_BODY, duration=0.04)
    out = tmp_path / "out"
    for attempt in range(2):
        done = subprocess.run([sys.executable, "-c", LIMITED, str(f), str(out), code], cwd=REPO,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert done.stdout.startswith("1 runs: 0 cached, 1 run, 1 failed in "), (attempt, done.stdout)
        (run_dir,) = (out / "memory" / "runs").iterdir()
        rec = stored(run_dir)
        assert rec["row"]["success"] is False and "MemoryError" in rec["row"]["failure_reason"]
        assert rec["failure_class"] == ENVIRONMENT
        assert integrity.check_record(rec, run_dir, run_dir.name) is None    # whole, yet not a hit


def test_a_missing_fmu_binary_is_not_cached(tmp_path, cartpole_fmu, experiment_file, run_files, code):
    """A run whose worker finds no binary in the extracted FMU (loading checks the FMU, so the
    binary went missing afterwards: here the run is executed on a copy without binaries/) is
    an environmental failure; once the binary is back, the next batch runs it again."""
    from experiments.execute import execute_run
    from experiments.runner import _task_for, plan_experiment, store_result

    broken = tmp_path / "NoBinary.fmu"
    with zipfile.ZipFile(cartpole_fmu) as src, zipfile.ZipFile(broken, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    body = '[[controllers]]\nname = "LQR"\nkind = "lqr"\n[[scenarios]]\nname = "tilt"\nx0 = { theta = 0.05 }\n'
    f = experiment_file(tmp_path, "nobinary", cartpole_fmu, body)
    out = tmp_path / "out"
    (planned,) = plan_experiment(load_experiment(f), out, code, {}).runs
    task = _task_for(planned)
    task["fmu_path"] = str(broken)
    result = execute_run(task)
    assert not result["success"] and "Cannot find shared library" in result["failure_reason"]
    assert result["failure_class"] == ENVIRONMENT
    store_result(planned, result)
    assert stored(planned.run_dir)["failure_class"] == ENVIRONMENT
    again = run_files([f], out)
    assert again.cached == 0 and again.executed == 1 and again.failed == 0


def test_permanent_failures_are_cached_and_rerun_failed_reruns_them(tmp_path, cartpole_fmu, experiment_file,
                                                                    run_files):
    body = '''[[controllers]]
name = "LQR"
kind = "lqr"
[[scenarios]]
name = "small"
x0 = { theta = 0.01 }
[[scenarios]]
name = "too much for 1 N"
x0 = { theta = 0.4 }
'''
    f = experiment_file(tmp_path, "hopeless", cartpole_fmu, body, duration=2.0, constraints="force = 1.0")
    out = tmp_path / "out"
    first = run_files([f], out)
    assert first.executed == 2 and first.failed == 1
    failed = [d for d in (out / "hopeless" / "runs").iterdir() if not stored(d)["row"]["success"]]
    assert len(failed) == 1 and stored(failed[0])["failure_class"] == PERMANENT
    assert run_files([f], out).cached == 2
    again = run_files([f], out, rerun_failed=True)
    assert again.cached == 1 and again.executed == 1 and again.failed == 1


def test_reports_build_survives_a_truncated_npz(copy, batch, tmp_path, cartpole_fmu, experiment_file, run_files):
    """The damaged run is marked (file and reason) and left out, the other experiment's report
    and the index are written, and the exit code says something was damaged."""
    f, out, run_dir = copy
    other = experiment_file(tmp_path, "neighbour", cartpole_fmu, BODY)
    run_files([other], out)
    npz = run_dir / "trajectory.npz"
    npz.write_bytes(npz.read_bytes()[:100])
    rep = tmp_path / "reports"
    done = subprocess.run([sys.executable, "-m", "reports", "build", str(out), "--out", str(rep)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stderr
    assert "Traceback" not in done.stderr
    assert f"runs/{run_dir.name}/trajectory.npz" in done.stderr
    assert (rep / "index.html").is_file() and (rep / "neighbour.html").is_file()
    html = (rep / "sealed.html").read_text()
    assert 'id="damaged-table"' in html and "trajectory.npz has 100 bytes" in html
    assert "3 runs" in html
    assert "1 run(s) left out" in (rep / "index.html").read_text()
