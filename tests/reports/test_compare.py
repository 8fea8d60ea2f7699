"""``python -m reports compare``: two results folders written by the real experiments runner.

The base is a small copy of ``large_tilt`` (an LQR that leaves the track on both sides and an
MPC with a 40-step horizon that keeps the cart within 1 mm of it); the candidates are copies
of that file with one change each: the MPC horizon cut to 10 (it leaves the track: a verdict
flip), or the MPC's force weight R raised to 0.01 (it still passes with less effort: a change of
the objective only). The base is run twice, so that one comparison meets two executions of
the same code (their wall-clock columns differ, nothing else may).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import lxml.html
import pytest

from reports.__main__ import main
from reports.compare import compare, judge

REPO = Path(__file__).resolve().parents[2]

BASE_TOML = """\
name = "review_tilt"
question = "From a large tilt with |F| <= 15 N and a track of +-0.3 m, does the MPC keep the cart on the track?"
duration = 2.0
control_period = 0.02
comm_step = 0.01
seeds = [0, 1]

[plant]
fmu = "{fmu}"
states = ["x", "v", "theta", "omega"]
input = "F"

[plant.parameters]
M = 1.0
m = 0.1
l = 0.5

[constraints]
force = 15.0
track = 0.3
angle = 0.5

[cost]
Q = [4.0, 0.25, 100.0, 1.0]
R = 0.0025

[requirements]
success = true
viol_track_max = {{ max = 0.001 }}
objective = "effort_u2"

[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "MPC"
kind = "mpc-active-set"
{mpc}

[[scenarios]]
name = "tilt 0.3 rad"
x0 = {{ theta = 0.3 }}
noise = {{ x = 0.0005, theta = 0.0005 }}
"""

VARIANTS = {"base": "horizon = 40", "base_again": "horizon = 40", "horizon10": "horizon = 10",
            "heavier_R": "horizon = 40\nR = 0.01"}


@pytest.fixture(scope="session")
def sides(tmp_path_factory, cartpole_fmu) -> dict[str, Path]:
    """Results folder of each variant (``<tmp>/<variant>/review_tilt``), the batches run at once."""
    root = tmp_path_factory.mktemp("compare")
    fmu = root / "CartPole.fmu"
    shutil.copyfile(cartpole_fmu, fmu)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    procs = {}
    for name, mpc in VARIANTS.items():
        toml = root / f"{name}.toml"
        toml.write_text(BASE_TOML.format(fmu=fmu, mpc=mpc))
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", "experiments", "run", str(toml), "--out", str(root / name), "--jobs", "1",
             "--no-progress"], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for name, proc in procs.items():
        _, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err[-3000:]
    return {name: root / name for name in VARIANTS}


def worst_in_csv(folder: Path, controller: str, metric: str) -> float:
    """The largest value of ``metric`` over the controller's rows of metrics.csv."""
    with (folder / "review_tilt" / "metrics.csv").open(newline="") as f:
        return max(float(r[metric]) for r in csv.DictReader(f) if r["controller"] == controller)


def run_cli(*args: str) -> int:
    return main(["compare", *map(str, args)])


def test_the_same_results_compared_with_themselves_change_nothing(sides, tmp_path, capsys):
    for other in ("base", "base_again"):    # the same folder, and a second execution of the same runs
        out = tmp_path / other
        assert run_cli(sides["base"], sides[other], "--out", out) == 0
        data = json.loads((out / "compare.json").read_text())
        assert data["regressions"] == [] and data["improvements"] == [] and data["changed"] == []
        assert data["only_in_base"] == [] and data["only_in_candidate"] == []
        assert data["differences"]["experiment_files"] == [] and data["differences"]["designs"] == []
        assert len(data["cells"]) == 2 and all(c["verdict_before"] == c["verdict_after"] for c in data["cells"])
        assert all(t["metric"].startswith("solve_ms_") or t["metric"] == "deadline_misses" for t in data["timing"])
        html = (out / "compare.html").read_text()
        assert 'id="no-flips"' in html and 'data-regressions="0"' in html
    assert "0 regression(s)" in capsys.readouterr().out


def test_a_horizon_cut_to_10_is_a_regression_on_the_first_screen(sides, tmp_path, capsys):
    out = tmp_path / "cut"
    assert run_cli(sides["base"], sides["horizon10"], "--out", out) == 1
    printed = capsys.readouterr().out
    assert "regressed: review_tilt / tilt 0.3 rad / MPC: pass → fail, viol_track_max" in printed
    data = json.loads((out / "compare.json").read_text())
    (reg,) = data["regressions"]
    assert {k: reg[k] for k in ("experiment", "controller", "scenario", "requirement")} == \
        {"experiment": "review_tilt", "controller": "MPC", "scenario": "tilt 0.3 rad", "requirement": "viol_track_max"}
    assert (reg["verdict_before"], reg["verdict_after"]) == ("pass", "fail")
    # worst values as the runs recorded them, read from each side's metrics.csv
    assert reg["before"] == worst_in_csv(sides["base"], "MPC", "viol_track_max") <= 0.001
    assert reg["after"] == worst_in_csv(sides["horizon10"], "MPC", "viol_track_max") > 0.1
    assert data["improvements"] == []
    changed = {(c["controller"], c["metric"]) for c in data["changed"]}
    assert ("MPC", "effort_u2") in changed and ("MPC", "viol_track_max") in changed
    assert not any(c == "LQR" for c, _ in changed)   # the LQR did not change
    assert {"key": 'controllers["MPC"].params.horizon', "before": 40, "after": 10,
            "experiments": ["review_tilt"]} in data["differences"]["experiment_files"]
    assert data["differences"]["provenance"] == []     # same code, same FMU, same packages

    html = (out / "compare.html").read_text()
    first_screen = html[html.index('<section id="flips">'):html.index('<section id="differences">')]
    assert 'data-regressions="1"' in first_screen
    row = first_screen[first_screen.index('<tr class="regression"'):]
    assert 'data-kind="pass → fail"' in row[:200] and "MPC" in row[:300] and "viol_track_max" in row
    # offline: nothing fetched, plotly.js inside the file once
    doc = lxml.html.fromstring(html)
    assert not doc.xpath("//script[@src] | //link[@href] | //img[@src] | //iframe")
    assert all("://" not in (a.get("href") or "") for a in doc.xpath("//a"))
    assert html.count("* plotly.js v") == 1


def test_the_reverse_comparison_is_an_improvement(sides, tmp_path):
    out = tmp_path / "reverse"
    assert run_cli(sides["horizon10"], sides["base"], "--out", out) == 0
    data = json.loads((out / "compare.json").read_text())
    assert data["regressions"] == []
    (imp,) = data["improvements"]
    assert (imp["controller"], imp["requirement"], imp["verdict_before"], imp["verdict_after"]) == \
        ("MPC", "viol_track_max", "fail", "pass")
    assert imp["before"] > 0.1 >= 0.001 >= imp["after"]


def test_an_objective_that_gets_worse_for_a_passing_controller_is_a_regression(sides, tmp_path):
    comp = compare(sides["heavier_R"], sides["base"])
    (reg,) = comp.regressions
    assert (reg.controller, reg.requirement, reg.verdict_before, reg.verdict_after) == ("MPC", "objective", "pass", "pass")
    # the medians the verdicts recorded, checked against metrics.csv: the median of two seeds is their mean
    for folder, value in ((sides["heavier_R"], reg.before), (sides["base"], reg.after)):
        with (folder / "review_tilt" / "metrics.csv").open(newline="") as f:
            efforts = [float(r["effort_u2"]) for r in csv.DictReader(f) if r["controller"] == "MPC"]
        assert value == pytest.approx(sum(efforts) / 2, rel=1e-12)
    assert reg.after > reg.before * 1.01
    assert compare(sides["base"], sides["heavier_R"]).improvements[0].requirement == "objective"
    # a tolerance wider than the change makes it no change at all
    rel = reg.after / reg.before - 1
    assert compare(sides["heavier_R"], sides["base"], tolerance=rel * 1.1).regressions == ()
    design_keys = {d.key for e in comp.experiments for d in e.design_changes}
    assert '"MPC".gains.K_unconstrained' in design_keys


def test_one_side_only_is_listed_not_an_error(sides, tmp_path):
    two = tmp_path / "two"
    shutil.copytree(sides["base"] / "review_tilt", two / "review_tilt")
    other = json.loads((two / "review_tilt" / "experiment.json").read_text())
    shutil.copytree(sides["base"] / "review_tilt", two / "another")
    manifest = json.loads((two / "another" / "manifest.json").read_text())
    manifest["experiment"] = "another"
    (two / "another" / "manifest.json").write_text(json.dumps(manifest))
    # the renamed copy is sealed anew through the results' owner (an edit without it is damage)
    from experiments.results.seal import seal_experiment

    seal_experiment(two / "another", list(json.loads((two / "another" / "seal.json").read_text())["runs"]))
    assert other["name"] == "review_tilt"
    out = tmp_path / "cmp"
    assert run_cli(sides["base"], two, "--out", out) == 0
    data = json.loads((out / "compare.json").read_text())
    assert data["only_in_candidate"] == [{"experiment": "another"}] and data["only_in_base"] == []
    assert run_cli(two, sides["base"], "--out", out) == 0
    assert json.loads((out / "compare.json").read_text())["only_in_base"] == [{"experiment": "another"}]


def test_usage_errors_exit_2_and_name_the_folder_or_the_damaged_file(sides, tmp_path, capsys):
    out = tmp_path / "out"
    assert run_cli(sides["base"], sides["base"], "--out", out) == 0
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_cli(sides["base"], empty, "--out", out) == 2
    err = capsys.readouterr().err
    assert str(empty) in err and "holds no results" in err
    assert not (out / "compare.html").exists() and not (out / "compare.json").exists()  # no stale verdict left

    damaged = tmp_path / "damaged"
    shutil.copytree(sides["base"], damaged)
    npz = next((damaged / "review_tilt" / "runs").glob("*/trajectory.npz"))
    npz.write_bytes(npz.read_bytes()[:100])
    assert run_cli(damaged, sides["base"], "--out", out) == 2
    err = capsys.readouterr().err
    assert f"damaged: {npz}:" in err and "bytes" in err

    with pytest.raises(SystemExit) as exc:
        run_cli(sides["base"], sides["base"], "--tolerance", "2")
    assert exc.value.code == 2


def test_the_rule_of_change_against_hand_computed_cases():
    # beyond 1 % but within the seeds' spread: unchanged; beyond both: changed
    assert not judge(100.0, 103.0, 4.0, 1.0, 0.01).changed
    c = judge(100.0, 103.0, 2.0, 1.0, 0.01)
    assert c.changed and c.direction == "worse" and c.relative == pytest.approx(0.03)
    # beyond the spread but within the tolerance: unchanged
    assert not judge(100.0, 100.5, 0.0, 0.0, 0.01).changed
    assert judge(100.0, 100.5, 0.0, 0.0, 0.001).direction == "worse"
    # never settled (+inf) against a finite value, a value appearing, equal infinities
    assert judge(2.0, math.inf, 0.0, 0.0, 0.01).direction == "worse"
    assert judge(math.inf, 2.0, 0.0, 0.0, 0.01).direction == "better"
    assert not judge(math.inf, math.inf, 0.0, 0.0, 0.01).changed
    assert judge(math.nan, 1.0, 0.0, 0.0, 0.01).changed and judge(math.nan, 1.0, 0.0, 0.0, 0.01).direction is None
    # signed errors by magnitude; higher-is-better metrics
    assert judge(-0.5, 0.1, 0.0, 0.0, 0.01, magnitude=True).direction == "better"
    assert judge(1.0, 2.0, 0.0, 0.0, 0.01, lower_is_better=False).direction == "better"


def test_compare_page_opens_offline_without_script_errors(sides, tmp_path):
    """The horizon-10 page in headless Chromium: every eager figure drawn, no script error;
    its first screen is kept as build/reports/compare-screenshot.png."""
    browser = next((shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome") if shutil.which(n)),
                   None)
    if browser is None:
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("chromium is not installed (Debian package `chromium`; .ci/run installs it)")
        pytest.skip("chromium is not installed")

    out = tmp_path / "page"
    assert run_cli(sides["base"], sides["horizon10"], "--out", out) == 1
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
             "--disable-default-apps", "--disable-extensions", "--mute-audio", "--virtual-time-budget=10000"]
    url = (out / "compare.html").resolve().as_uri()
    proc = subprocess.run([browser, *flags, f"--user-data-dir={tmp_path / 'p1'}", "--dump-dom", url],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = lxml.html.fromstring(proc.stdout)
    assert doc.xpath("//body/@data-ready") == ["true"]
    assert doc.xpath('string(//pre[@id="script-errors"])').strip() == ""
    eager = doc.xpath('//div[contains(concat(" ", @class, " "), " figure ") and '
                      'not(contains(concat(" ", @class, " "), " lazy "))]')
    assert len(eager) == 1 and eager[0].get("data-rendered") == "true"   # the MPC's cell
    assert eager[0].xpath('.//g[contains(@class, "trace")]')
    first = doc.xpath('//table[@id="flips-table"]/tbody/tr')[0]
    assert first.get("class") == "regression" and first.get("data-controller") == "MPC"
    shot = REPO / "build" / "reports" / "compare-screenshot.png"
    shot.parent.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([browser, *flags, f"--user-data-dir={tmp_path / 'p2'}", f"--screenshot={shot}",
                           "--window-size=1400,1000", "--hide-scrollbars", url],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and shot.stat().st_size > 20_000


def test_the_fmus_generation_tool_is_read_only_from_the_file_that_ran(cartpole_fmu, tmp_path):
    import hashlib

    from fmpy import read_model_description

    from reports.compare_diff import generation_tool

    sha = hashlib.sha256(cartpole_fmu.read_bytes()).hexdigest()
    assert generation_tool(cartpole_fmu, sha) == read_model_description(str(cartpole_fmu)).generationTool
    assert generation_tool(cartpole_fmu, "0" * 64) is None          # another file than the one that ran
    assert generation_tool(tmp_path / "gone.fmu", sha) is None


def test_differences_key_by_key():
    from reports.compare_diff import MISSING, diff_tree, provenance_changes

    before = {"duration": 5.0, "controllers": [{"name": "LQR", "kind": "lqr"}, {"name": "MPC", "horizon": 40}],
              "cost": {"Q": [4.0, 0.25, 100.0, 1.0]}, "seeds": [0, 1]}
    after = {"duration": 5.0 * (1 + 1e-12), "controllers": [{"name": "MPC", "horizon": 10}, {"name": "PID"}],
             "cost": {"Q": [4.0, 0.25, 50.0, 1.0]}, "seeds": [0, 1], "delay_periods": 1}
    assert diff_tree(before, after) == [
        ('controllers["LQR"]', {"name": "LQR", "kind": "lqr"}, MISSING),
        ('controllers["MPC"].horizon', 40, 10),
        ('controllers["PID"]', MISSING, {"name": "PID"}),
        ("cost.Q", [4.0, 0.25, 100.0, 1.0], [4.0, 0.25, 50.0, 1.0]),     # a gain or weight is one value
        ("delay_periods", MISSING, 1),
    ]                                                                    # 1e-12 relative is no change
    facts = {"packages": {"osqp": "1.1.3"}, "fmu": {"name": "P.fmu", "sha256": "a", "generation_tool": "T 1"},
             "git_commit": "c1"}
    moved = {"packages": {"osqp": "1.2.0"}, "fmu": {"name": "P.fmu", "sha256": "b", "generation_tool": "T 2"},
             "git_commit": "c1"}
    rows = provenance_changes({"e1": facts, "e2": facts}, {"e1": moved, "e2": facts})
    assert [(d.key, d.before, d.after, d.experiments) for d in rows] == [
        ("P.fmu sha256", "a", "b", ("e1",)), ("P.fmu generation tool", "T 1", "T 2", ("e1",)),
        ("package osqp", "1.1.3", "1.2.0", ("e1",))]
