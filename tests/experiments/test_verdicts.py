"""Requirements and verdicts: violation tolerance, reasons of undefined metrics, pass/fail
counts, rankings with ties, and verdicts.json of a real batch recomputed from metrics.csv."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.capture import record_text
from experiments.config import expand_runs, experiment_problem, load_experiment
from experiments.execute import metric_settings
from experiments.metrics import (
    NO_SUCH_ROLE, NOT_CONFIGURED, NOT_SETTLED, RUN_FAILED, METRIC_COLUMNS, metric_definitions, row_roles,
    undefined_reason, violation_stats,
)
from experiments.requirements import Bound, Requirements
from experiments.results import rank, tied
from experiments.verdicts import compute_verdicts

REPO = Path(__file__).resolve().parents[2]
LIMITS = {"force": 20.0, "track": 0.3, "angle": None}


# --------------------------------------------------------------------------- tolerance

def test_violation_needs_more_than_the_relative_tolerance():
    """A bound met to 1e-7 relative (a solver's tolerance) is no violation; 1e-5 is one."""
    limit = 15.0
    t = np.arange(5) * 0.01
    s = np.array([0.0, limit * (1 + 1e-7), limit * (1 + 1e-5), -limit * (1 + 1e-5), 0.0])
    count, time, peak, integral = violation_stats(t, s, limit)
    assert count == 2 and time == pytest.approx(0.02)
    assert peak == pytest.approx(limit * 1e-5, rel=1e-9)  # measured from the bound itself
    assert integral == pytest.approx(2 * 0.01 * limit * 1e-5, rel=1e-9)
    count0, _, peak0, _ = violation_stats(t, s, limit, rtol=0.0)  # no tolerance: 1e-7 counts too
    assert count0 == 3 and peak0 == pytest.approx(limit * 1e-5, rel=1e-9)
    assert violation_stats(t, s, limit, rtol=1e-4)[0] == 0
    assert all(math.isnan(v) for v in violation_stats(t, s, None))


def test_tolerance_is_set_in_constraints(tmp_path, cartpole_fmu, experiment_file):
    path = experiment_file(tmp_path, "tol", cartpole_fmu, BODY,
                           constraints="force = 20.0\nviolation_tolerance = 1e-3")
    cfg = load_experiment(path)
    assert cfg.constraints.violation_tolerance == 1e-3
    assert metric_settings(expand_runs(cfg)[0]).violation_tolerance == 1e-3
    default = load_experiment(experiment_file(tmp_path, "tol0", cartpole_fmu, BODY))
    assert metric_settings(expand_runs(default)[0]).violation_tolerance == 1e-6
    assert "1e-6" in metric_definitions()["viol_force_count"]["doc"]


def test_undefined_metrics_say_why():
    nan = math.nan
    assert undefined_reason("viol_angle_max", nan, success=True, limits=LIMITS) == NOT_CONFIGURED
    assert undefined_reason("viol_angle_max", nan, success=False, limits=LIMITS) == NOT_CONFIGURED
    assert undefined_reason("settling_time_x", nan, success=True, limits=LIMITS) == NOT_SETTLED
    assert undefined_reason("settling_time_x", nan, success=False, limits=LIMITS) == RUN_FAILED
    assert undefined_reason("cost_J", nan, success=False, limits=LIMITS) == RUN_FAILED
    assert undefined_reason("settling_time_x", 1.2, success=True, limits=LIMITS) is None
    no_angle = {"position": True, "angle": False}
    assert undefined_reason("settling_time_theta", nan, success=True, limits=LIMITS, roles=no_angle) == NO_SUCH_ROLE
    assert undefined_reason("viol_angle_max", nan, success=True, limits=LIMITS, roles=no_angle) == NO_SUCH_ROLE
    assert undefined_reason("settling_time_x", nan, success=True, limits=LIMITS, roles=no_angle) == NOT_SETTLED
    assert undefined_reason("settling_time_theta", 0.5, success=True, limits=LIMITS, roles=no_angle) is None
    assert row_roles({"position": "x [m]", "angle": ""}) == no_angle and row_roles({}) is None
    assert {NOT_SETTLED, NOT_CONFIGURED, RUN_FAILED} <= {r for d in metric_definitions().values()
                                                          for r in d["undefined"]}


# --------------------------------------------------------------------------- verdicts

def _row(controller, seed, *, success=True, settle=1.0, track=0.0, effort=10.0, sweep_index=0):
    row = {m: 0.0 for m in METRIC_COLUMNS}
    row.update({"controller": controller, "scenario": "s", "seed": seed, "success": success,
                "failure_reason": "" if success else "safe_set: theta left", "sweep_index": sweep_index,
                "settling_time_theta": settle, "viol_track_max": track, "effort_u2": effort})
    return row


REQ = Requirements(bounds=(Bound("settling_time_theta", high=3.0), Bound("viol_track_max", high=0.0)),
                   success=True, objective="effort_u2")


def _verdicts(rows, req=REQ):
    names = list(dict.fromkeys(r["controller"] for r in rows))
    v = compute_verdicts("e", req, names, ["s"], rows, LIMITS)
    return v, {e["controller"]: e for e in v["scenarios"][0]["controllers"]}


def test_counts_and_verdicts():
    rows = [
        *[_row("A", k) for k in range(3)],                                   # every run passes
        _row("B", 0), _row("B", 1), _row("B", 2, settle=math.nan),           # one run never settles
        _row("C", 0), _row("C", 1), _row("C", 2, success=False, settle=math.nan, effort=math.nan),
        *[_row("D", k, track=0.04 + 0.01 * k) for k in range(3)],           # off the track every run
    ]
    v, by = _verdicts(rows)
    assert v["requirements"] == {"settling_time_theta": {"max": 3.0}, "viol_track_max": {"max": 0.0},
                                 "success": {"equals": True}}
    assert [by[c]["verdict"] for c in "ABCD"] == ["pass", "partial", "partial", "fail"]
    b = by["B"]["requirements"]["settling_time_theta"]
    assert (b["pass"], b["fail"], b["undefined"], b["worst"], b["settled"]) == (2, 1, 0, math.inf, 2)
    c = by["C"]["requirements"]
    assert (c["settling_time_theta"]["pass"], c["settling_time_theta"]["undefined"]) == (2, 1)
    assert c["settling_time_theta"]["undefined_reasons"] == {RUN_FAILED: 1}
    assert (c["success"]["pass"], c["success"]["fail"]) == (2, 1)
    d = by["D"]["requirements"]["viol_track_max"]
    assert (d["pass"], d["fail"], d["worst"]) == (0, 3, pytest.approx(0.06))
    assert by["D"]["decisive"] == {"kind": "requirement", "name": "viol_track_max", "value": pytest.approx(0.06),
                                   "missed": 3}
    assert v["scenarios"][0]["ranking"] == [["A"]]  # only passing controllers are ranked
    assert v["scenarios"][0]["by_pass_rate"][-1] == "D"


def test_never_settled_is_infinite_in_the_median():
    """A controller that rarely settles cannot look fast: its median is +∞ from half its runs."""
    req = Requirements(bounds=(), success=True, objective="settling_time_theta")
    rows = [_row("fast-but-rare", 0, settle=0.5), _row("fast-but-rare", 1, settle=math.nan),
            _row("fast-but-rare", 2, settle=math.nan), *[_row("steady", k, settle=2.0) for k in range(3)]]
    v, by = _verdicts(rows, req)
    assert by["fast-but-rare"]["objective"]["median"] == math.inf
    assert by["steady"]["objective"]["median"] == 2.0
    assert v["scenarios"][0]["ranking"] == [["steady"], ["fast-but-rare"]]


def test_ties_within_one_percent_or_the_seeds_spread():
    def summary(median, spread=0.0):
        return {"median": median, "spread": spread}

    assert tied(summary(100.0), summary(100.9))           # < 1 %
    assert not tied(summary(100.0), summary(101.5))       # > 1 %, no spread
    assert tied(summary(100.0, 3.0), summary(102.5))      # within the seeds' spread
    assert tied(summary(math.inf), summary(math.inf)) and not tied(summary(1.0), summary(math.inf))
    groups = rank({"a": summary(10.0), "b": summary(10.05), "c": summary(12.0), "d": summary(10.09)})
    assert groups == [["a", "b", "d"], ["c"]]
    # the spread is the seeds' standard deviation, pooled over sweep points
    rows = [_row("X", k, effort=e) for k, e in enumerate((10.0, 11.0, 12.0))]
    rows += [_row("Y", k, effort=e) for k, e in enumerate((11.5, 11.6, 11.7))]
    v, by = _verdicts(rows, Requirements(objective="effort_u2"))
    assert by["X"]["objective"]["spread"] == pytest.approx(1.0)
    assert v["scenarios"][0]["ranking"] == [["X", "Y"]]


def test_three_tied_controllers_tie_with_the_leader_not_with_the_last_member():
    """Efforts 100, 100.9 and 101.8 with no spread: the second ties with the first (0.9 % of
    the larger), the third ties with the second (0.88 %) but not with the first (1.77 %): the
    group is the leader's, so the third starts a group of its own."""
    rows = [_row(c, k, effort=e) for c, e in (("A", 100.0), ("B", 100.9), ("C", 101.8)) for k in range(3)]
    v, by = _verdicts(rows, Requirements(objective="effort_u2"))
    assert [by[c]["objective"]["spread"] for c in "ABC"] == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert v["scenarios"][0]["ranking"] == [["A", "B"], ["C"]]
    assert [by[c]["rank"] for c in "ABC"] == [1, 1, 2]


def test_the_relative_tie_is_taken_of_the_larger_magnitude():
    """100 and 101.005 differ by 1.005: under 1 % of the larger (1.01005), over 1 % of the
    smaller (1.0): tied."""
    assert tied({"median": 100.0, "spread": 0.0}, {"median": 101.005, "spread": 0.0})
    assert tied({"median": -101.005, "spread": 0.0}, {"median": -100.0, "spread": 0.0})
    rows = [_row(c, k, effort=e) for c, e in (("A", 100.0), ("B", 101.005)) for k in range(3)]
    v, _ = _verdicts(rows, Requirements(objective="effort_u2"))
    assert v["scenarios"][0]["ranking"] == [["A", "B"]]


def test_runs_that_never_executed_are_no_controller_failures():
    """Environment failures (a worker lost, a run not run) are counted apart: they neither
    fail a requirement nor count as passing; a controller whose executed runs all pass is
    'incomplete', one without an executed run is 'not run', and neither is ranked."""
    def lost(c, k):
        r = _row(c, k, success=False, settle=math.nan, effort=math.nan)
        r.update(failure_reason="worker_error: BrokenProcessPool: a worker died", failure_class="environment")
        return r

    rows = [*[_row("A", k) for k in range(3)],
            _row("B", 0), _row("B", 1), lost("B", 2),
            lost("C", 0), lost("C", 1), lost("C", 2),
            _row("D", 0, success=False, settle=math.nan), _row("D", 1), lost("D", 2)]
    rows[9]["failure_class"] = "permanent"
    v, by = _verdicts(rows)
    assert [by[c]["verdict"] for c in "ABCD"] == ["pass", "incomplete", "not run", "partial"]
    assert [by[c].get("not_executed", 0) for c in "ABCD"] == [0, 1, 3, 1]
    assert by["B"]["runs"] == 3 and by["B"]["runs_passing"] == 2
    assert by["B"]["requirements"]["success"] == {"pass": 2, "fail": 0, "undefined": 0, "worst": True}
    assert by["B"]["requirements"]["settling_time_theta"]["fail"] == 0
    assert by["D"]["requirements"]["success"]["fail"] == 1          # its own failure counts
    assert by["C"]["decisive"] == {"kind": "not_executed", "name": "not executed", "value": 3}
    assert by["B"]["not_executed_reasons"] == ["worker_error: BrokenProcessPool: a worker died"]
    assert v["scenarios"][0]["ranking"] == [["A"]]


BODY = '''
[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "PID"
kind = "pid"

[[scenarios]]
name = "tilt"
x0 = { theta = 0.2 }
noise = { x = 0.0005, theta = 0.0005 }
'''

REQUIREMENTS = '''
[requirements]
success = true
viol_track_max = { max = 0.0 }
settling_time_theta = { max = 1.2 }
objective = "effort_u2"
'''


def test_verdicts_json_of_a_batch_equals_a_count_from_metrics_csv(tmp_path, cartpole_fmu, experiment_file,
                                                                   run_files):
    path = experiment_file(tmp_path, "req", cartpole_fmu, REQUIREMENTS + BODY, duration=2.0, seeds=(0, 1),
                           constraints="force = 20.0\ntrack = 0.05")
    run_files([path], tmp_path / "out")
    exp = tmp_path / "out" / "req"
    verdicts = json.loads((exp / "verdicts.json").read_text())
    problem = experiment_problem(load_experiment(path))
    assert json.loads((exp / "definitions.json").read_text()) == metric_definitions(problem)
    assert problem.input_unit == "N" and json.loads((exp / "definitions.json").read_text())["u_peak"]["unit"] == "N"
    with (exp / "metrics.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    sc = verdicts["scenarios"][0]
    assert verdicts["objective"] == "effort_u2" and sc["scenario"] == "tilt"
    for e in sc["controllers"]:
        mine = [r for r in rows if r["controller"] == e["controller"]]
        track = [float(r["viol_track_max"]) for r in mine]
        settle = [float(r["settling_time_theta"]) for r in mine]  # nan = never settled: fails
        ok_track = [v <= 0.0 for v in track]
        ok_settle = [v <= 1.2 for v in settle]
        ok = [a and b and r["success"] == "true" for a, b, r in zip(ok_track, ok_settle, mine)]
        assert e["runs"] == len(mine) == 2
        assert e["requirements"]["viol_track_max"]["pass"] == sum(ok_track)
        assert e["requirements"]["viol_track_max"]["worst"] == max(track)
        assert e["requirements"]["settling_time_theta"]["pass"] == sum(ok_settle)
        assert e["runs_passing"] == sum(ok)
        assert e["verdict"] == ("pass" if all(ok) else "fail" if not any(ok) else "partial")
    manifest = json.loads((exp / "manifest.json").read_text())
    for run in manifest["runs"]:  # every undefined metric of a run has its reason in the manifest
        row = next(r for r in rows if r["key"] == run["key"])
        undefined = {m for m in METRIC_COLUMNS if math.isnan(float(row[m]))}
        assert set(run["undefined"]) == undefined
        assert run["undefined"].get("viol_angle_max") == NOT_CONFIGURED


# --------------------------------------------------------------------------- quiet logs

CAPTURE_SCRIPT = r'''
import ctypes, os, sys
from experiments.capture import captured_output
libc = ctypes.CDLL(None)
with captured_output() as out:
    libc.printf(b"from C stdout\n")
    os.write(2, b"from fd 2\n")
    print("from python")
    print("python stderr", file=sys.stderr)
sys.stdout.write("visible " + repr(sorted(line for line in out.text.splitlines())) + "\n")
'''


def test_what_a_run_prints_is_captured_not_shown():
    """C-level printf, raw writes to fd 2 and Python prints inside the block reach neither
    terminal stream, and all of them are in the captured text."""
    proc = subprocess.run([sys.executable, "-c", CAPTURE_SCRIPT], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    assert proc.stdout.startswith("visible ") and proc.stdout.count("\n") == 1
    captured = eval(proc.stdout[len("visible "):])  # noqa: S307 -- our own repr of a list of str
    assert captured == sorted(["from C stdout", "from fd 2", "from python", "python stderr"])


THREADS_SCRIPT = r'''
import os, sys, threading
from experiments.capture import captured_output
inside, done = threading.Event(), threading.Event()
texts = {}
def holder():
    with captured_output() as out:
        os.write(1, b"held\n")
        inside.set()
        done.wait(10)
    texts["holder"] = out.text
t = threading.Thread(target=holder)
t.start()
inside.wait(10)
with captured_output() as second:
    pass
done.set()
t.join()
os.write(1, ("after " + repr((texts["holder"], second.text)) + "\n").encode())
'''


def test_a_second_thread_never_steals_the_descriptors():
    """Two captures at once in one process (threads of a Dask worker): the second runs without
    its own capture and says so, and the descriptors come back to the terminal afterwards."""
    proc = subprocess.run([sys.executable, "-c", THREADS_SCRIPT], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, proc.stderr
    holder, second = eval(proc.stdout.strip()[len("after "):])  # noqa: S307 -- our own repr
    assert holder == "held\n" and "not captured" in second


def test_record_keeps_head_and_tail():
    text = "a" * 30 + "b" * 30
    short = record_text(text, limit=20)
    assert short.startswith("a" * 10) and short.endswith("b" * 10) and "40 characters cut" in short
    assert record_text("ok", limit=20) == "ok"


def test_batch_prints_only_its_summary(tmp_path, cartpole_fmu, experiment_file):
    """The command line of a batch: the summary on stderr, the result folders on stdout."""
    path = experiment_file(tmp_path, "quiet", cartpole_fmu, BODY)
    proc = subprocess.run([sys.executable, "-m", "experiments", "run", str(path), "--out", str(tmp_path / "out"),
                           "--jobs", "1", "--no-progress"], capture_output=True, text=True, timeout=300,
                          cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines() == [str(tmp_path / "out" / "quiet")]
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("2 runs: 0 cached, 2 run, 0 failed in "), proc.stderr
