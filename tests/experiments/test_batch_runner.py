"""The batch runner on small real runs: determinism, cache, SIGKILL + resume, Dask, failures."""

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

import numpy as np
import pytest

from cosim.trajectory import Trajectory
from experiments import execute
from experiments.config import expand_runs, load_experiment
from experiments.runner import run_key

REPO = Path(__file__).resolve().parents[2]
#: Wall-clock measurements: the only columns allowed to differ between two executions (the
#: README names the same four).
TIMING = ("solve_ms_median", "solve_ms_p95", "solve_ms_max", "deadline_misses")

SMALL_LIMITS = "force = 20.0\ntrack = 0.5"
SMALL = '''[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "LQI"
kind = "lqi"

[[controllers]]
name = "MPC"
kind = "mpc-osqp"
horizon = 10

[[scenarios]]
name = "tilt"
x0 = { theta = 0.05 }
noise = { x = 0.001, theta = 0.001 }

[[scenarios]]
name = "push"
x0 = {}
noise = { x = 0.001, theta = 0.001 }
disturbances = [{ input = "F_dist", kind = "pulse", start = 0.2, duration = 0.1, amplitude = 5.0 }]
'''


def csv_bytes(rows: list[list[str]]) -> bytes:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(rows)   # the runner's dialect
    return buf.getvalue().encode()


def without_wall_clock(path: Path) -> bytes:
    """metrics.csv byte for byte, except that every field of a :data:`TIMING` column reads
    "<wall-clock>". The file is split into fields and written back; the round trip of the
    unmasked fields is checked to give the file's exact bytes, so equal results mean the
    header, the row order and every other field are identical bytes."""
    data = path.read_bytes()
    rows = list(csv.reader(io.StringIO(data.decode())))
    assert csv_bytes(rows) == data
    timing = [rows[0].index(c) for c in TIMING]     # the wall-clock columns are kept in the file
    assert all(r[i] not in ("", "nan") for r in rows[1:] for i in timing)   # and measured
    return csv_bytes([rows[0]] + [["<wall-clock>" if i in timing else v for i, v in enumerate(r)]
                                  for r in rows[1:]])


def read_rows(path: Path) -> list[dict]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


@pytest.fixture(scope="module")
def small_file(tmp_path_factory, cartpole_fmu, experiment_file) -> Path:
    return experiment_file(tmp_path_factory.mktemp("exp"), "small", cartpole_fmu, SMALL, seeds=(0, 1),
                           constraints=SMALL_LIMITS)


@pytest.fixture(scope="module")
def serial_out(small_file, tmp_path_factory, run_files) -> Path:
    out = tmp_path_factory.mktemp("serial")
    report = run_files([small_file], out, jobs=1)
    assert report.total == 12 and report.executed == 12 and report.cached == 0
    assert execute._PLANTS == {}     # the serial batch freed the FMU instances it opened
    return out / "small"


def test_results_layout(serial_out, small_file):
    exp = json.loads((serial_out / "experiment.json").read_text())
    assert exp["name"] == "small" and exp["source"] == str(small_file) and exp["question"]
    manifest = json.loads((serial_out / "manifest.json").read_text())
    assert manifest["experiment"] == "small" and manifest["question"] == exp["question"]
    assert len(manifest["runs"]) == 12
    keys = {r["key"] for r in manifest["runs"]}
    assert len(keys) == 12
    run = manifest["runs"][0]
    traj = Trajectory.load(serial_out / run["trajectory"])
    assert traj.meta["run_key"] == run["key"] and traj.t.size == 101
    lqr = manifest["designs"]["LQR"]
    assert lqr["kind"] == "lqr" and np.asarray(lqr["gains"]["K"]).shape == (1, 4)
    assert len(lqr["poles"]) == 4 and all(abs(complex(*p)) < 1 for p in lqr["poles"])  # z-plane
    assert lqr["margins"]["sampled"]["gm_high"] > 1
    prov = manifest["provenance"]
    for k in ("git_commit", "git_dirty", "date", "machine", "python", "packages", "fmu", "command", "wall_time_s"):
        assert k in prov, k
    assert len(prov["fmu"]["sha256"]) == 64 and prov["packages"]["numpy"]
    rows = read_rows(serial_out / "metrics.csv")
    assert [r["success"] for r in rows] == ["true"] * 12
    assert sorted(rows, key=lambda r: (r["controller"], r["scenario"], int(r["sweep_index"]), int(r["seed"]))) == rows
    # noise makes the seeds differ; the same seed is the same run
    a, b = (r for r in rows if r["controller"] == "LQR" and r["scenario"] == "tilt")
    assert a["effort_u2"] != b["effort_u2"]


def test_serial_and_parallel_identical_and_rerun_cached(serial_out, small_file, tmp_path, run_files):
    report = run_files([small_file], tmp_path, jobs=2)
    assert report.executed == 12
    par = tmp_path / "small"
    # every column but the wall-clock ones is bit-identical (floats are written with repr)
    assert without_wall_clock(par / "metrics.csv") == without_wall_clock(serial_out / "metrics.csv")
    for r in json.loads((par / "manifest.json").read_text())["runs"]:
        t1 = Trajectory.load(par / r["trajectory"])
        t2 = Trajectory.load(serial_out / r["trajectory"])
        assert np.array_equal(t1.x, t2.x) and np.array_equal(t1.u, t2.u) and np.array_equal(t1.y, t2.y)
    before = (par / "metrics.csv").read_bytes()
    again = run_files([small_file], tmp_path, jobs=2)
    assert (again.cached, again.executed) == (12, 0)
    assert (par / "metrics.csv").read_bytes() == before   # cached timings too: byte for byte


def test_close_plants_frees_the_cached_instances(small_file):
    """A worker reuses one FmuPlant per FMU across runs; close_plants() frees them all."""
    cfg = load_experiment(small_file)
    tasks = [{"key": f"k{i}", "run": run, "fmu_path": str(cfg.plant.fmu), "fmu_sha256": ""}
             for i, run in enumerate(expand_runs(cfg)[:2])]
    for task in tasks:
        assert execute.execute_run(task)["success"]
    plants = list(execute._PLANTS.values())
    assert len(plants) == 1                        # opened once, reset for the second run
    execute.close_plants()
    assert execute._PLANTS == {} and plants[0]._fmu is None
    execute.close_plants()                         # idempotent


def test_readme_names_the_wall_clock_columns():
    from experiments.metrics import METRIC_COLUMNS

    assert set(TIMING) <= set(METRIC_COLUMNS)
    readme = " ".join((REPO / "experiments" / "README.md").read_text().split())
    assert "wall-clock columns `solve_ms_median`, `solve_ms_p95`, `solve_ms_max` and `deadline_misses`" in readme


def test_cache_key_covers_run_fmu_and_code(small_file, code):
    run = expand_runs(load_experiment(small_file))[0]
    k = run_key(run, "a" * 64, code)
    assert k == run_key(json.loads(json.dumps(run)), "a" * 64, code)
    assert k != run_key(run, "b" * 64, code)
    assert k != run_key(run, "a" * 64, "0" * 64)
    changed = json.loads(json.dumps(run))
    changed["scenario"]["x0"]["theta"] = 0.06
    assert k != run_key(changed, "a" * 64, code)


def test_sigkill_mid_batch_then_resume(tmp_path, cartpole_fmu, experiment_file, run_files, code):
    f = experiment_file(tmp_path, "killme", cartpole_fmu, SMALL, duration=2.0, seeds=range(6),
                        constraints=SMALL_LIMITS)
    out = tmp_path / "out"
    script = ("import sys; from experiments.config import load_experiment; from experiments.runner import run_batch; "
              "run_batch([load_experiment(sys.argv[1])], sys.argv[2], jobs=2, progress=False, code=sys.argv[3])")
    cmd = [sys.executable, "-c", script, str(f), str(out), code]
    proc = subprocess.Popen(cmd, cwd=REPO, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    runs_dir = out / "killme" / "runs"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if len(list(runs_dir.glob("*/result.json"))) >= 3:
                break
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)   # the runner and its workers, no cleanup
        proc.wait()
    done_before = len(list(runs_dir.glob("*/result.json")))
    assert 3 <= done_before < 36, "the batch was not interrupted mid-way"
    assert not (out / "killme" / "metrics.csv").exists()
    report = run_files([f], out, jobs=2)
    assert report.total == 36 and report.cached == done_before and report.executed == 36 - done_before
    rows = read_rows(out / "killme" / "metrics.csv")
    assert len(rows) == 36 and len({r["key"] for r in rows}) == 36
    assert all(r["success"] == "true" for r in rows)
    for r in rows:
        assert Trajectory.load(runs_dir / r["key"] / "trajectory").t.size == 201


def test_dask_local_cluster(serial_out, small_file, tmp_path, run_files):
    import distributed  # a declared dependency (pyproject.toml): missing it is a failure, not a skip

    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        report = run_files([small_file], tmp_path, jobs=None, scheduler=cluster.scheduler_address)
    assert report.executed == 12 and report.failed == 0
    assert without_wall_clock(tmp_path / "small" / "metrics.csv") == without_wall_clock(serial_out / "metrics.csv")


def test_failed_runs_are_recorded_and_others_kept(tmp_path, cartpole_fmu, experiment_file, run_files):
    body = '''[[controllers]]
name = "LQR"
kind = "lqr"
[[controllers]]
name = "bad poles"
kind = "pole-placement"
poles = [-2.0, -2.0, -3.0, -4.0]
[[scenarios]]
name = "small"
x0 = { theta = 0.01 }
[[scenarios]]
name = "too much for 1 N"
x0 = { theta = 0.4 }
'''
    f = experiment_file(tmp_path, "failing", cartpole_fmu, body, duration=2.0, constraints="force = 1.0")
    report = run_files([f], tmp_path, jobs=1)
    assert report.total == 4 and report.failed == 3
    rows = {(r["controller"], r["scenario"]): r for r in read_rows(tmp_path / "failing" / "metrics.csv")}
    assert rows[("LQR", "small")]["success"] == "true"
    fell = rows[("LQR", "too much for 1 N")]
    assert fell["success"] == "false" and "safe_set" in fell["failure_reason"] and fell["cost_J"] == "nan"
    bad = rows[("bad poles", "small")]
    assert bad["success"] == "false" and bad["failure_reason"].startswith("setup_error: ValueError: poles")
    manifest = json.loads((tmp_path / "failing" / "manifest.json").read_text())
    assert {r["key"]: r["trajectory"] for r in manifest["runs"]}[bad["key"]] is None
    assert Trajectory.load(tmp_path / "failing" / "runs" / fell["key"] / "trajectory").success is False


def test_csv_is_deterministic_text():
    from experiments.metrics import METRIC_COLUMNS
    from experiments.results import format_value, metrics_csv

    assert [format_value(v) for v in (0.1, 1 / 3, float("nan"), True, 3, "a")] == [
        "0.1", "0.3333333333333333", "nan", "true", "3", "a"]
    assert float(format_value(1 / 3)) == 1 / 3          # repr round-trips exactly
    base = {c: 0.5 for c in METRIC_COLUMNS}
    rows = [dict(base, experiment="e", controller=c, scenario=s, seed=k, success=True,
                 failure_reason="", kind="lqr", sweep_index=0, key=f"{c}{s}{k}")
            for c in ("b", "a") for s in ("y", "x") for k in (1, 0)]
    text = metrics_csv(rows)
    assert text == metrics_csv(list(reversed(rows)))
    lines = text.splitlines()
    assert lines[0].startswith("experiment,controller,scenario,seed,success,failure_reason,effort_u2,")
    assert [ln.split(",")[1:4] for ln in lines[1:3]] == [["a", "x", "0"], ["a", "x", "1"]]


def test_foreign_fmu_end_to_end(tmp_path, rod_fmu, experiment_file, run_files):
    """The rod-on-cart FMU (other names, no CasADi twin): designs come from linearize_fmu."""
    body = '''[[controllers]]
name = "LQR"
kind = "lqr"
[[controllers]]
name = "LQG"
kind = "lqg"
measured = ["s", "phi"]
[[scenarios]]
name = "tilt"
x0 = { phi = 0.1 }
noise = { s = 0.001, phi = 0.001 }
disturbances = [{ input = "u_dist", kind = "pulse", start = 0.5, duration = 0.1, amplitude = 3.0 }]
'''
    f = experiment_file(tmp_path, "rod", rod_fmu, body, duration=1.5, states=("s", "s_dot", "phi", "phi_dot"),
                        control_input="u")
    cfg = load_experiment(f)
    assert cfg.design.model == "fmu"
    run_files([f], tmp_path / "out", jobs=1)
    rows = {r["controller"]: r for r in read_rows(tmp_path / "out" / "rod" / "metrics.csv")}
    assert all(r["success"] == "true" for r in rows.values()), rows
    manifest = json.loads((tmp_path / "out" / "rod" / "manifest.json").read_text())
    run = next(r for r in manifest["runs"] if r["controller"] == "LQG")
    traj = Trajectory.load(tmp_path / "out" / "rod" / run["trajectory"])
    assert traj.names["state_names"] == ("s", "s_dot", "phi", "phi_dot")
    assert traj.names["output_names"] == ("s", "phi")          # LQG measures two of four states
    assert abs(traj.state("phi")[-1]) < 0.05                    # from 0.1 rad back towards upright
    assert len(manifest["designs"]["LQR"]["poles"]) == 4
