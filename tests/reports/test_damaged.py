"""Reports never stop at one bad run: damaged runs are listed with the file and the reason, left
out of every count and mean, and the other runs, reports and the index are written."""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
from pathlib import Path

import pytest

from reports.aggregate import summarize
from reports.build import build_reports
from reports.results import load_experiment


def csv_rows(exp: Path) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader(io.StringIO((exp / "metrics.csv").read_text())))
    return rows[0], rows[1:]


def write_rows(exp: Path, header, rows) -> None:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows([header, *rows])
    (exp / "metrics.csv").write_text(buf.getvalue())


@pytest.fixture()
def exp(tmp_path, real_results) -> Path:
    dst = tmp_path / "tiny_report"
    shutil.copytree(real_results, dst)
    return dst


def mean_of(exp: Path, key_out: str | None, controller: str, scenario: str) -> float:
    """Independent mean of cost_J over the csv rows of (controller, scenario), minus one key."""
    header, rows = csv_rows(exp)
    i = {c: header.index(c) for c in ("controller", "scenario", "key", "cost_J")}
    values = [float(r[i["cost_J"]]) for r in rows
              if r[i["controller"]] == controller and r[i["scenario"]] == scenario and r[i["key"]] != key_out]
    return sum(values) / len(values)


def _edit_json(path: Path, edit) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


def _first_success(data: dict) -> None:
    next(r for r in data["runs"] if r["success"])["success"] = False


@pytest.mark.parametrize("edit", ["duplicated row", "malformed row", "changed value"])
def test_a_damaged_metrics_csv_is_named_and_the_runs_come_from_their_records(exp, tmp_path, edit):
    """metrics.csv is sealed: any change to it is found and named; the report does not read
    it (the rows come from the sealed result.json records), so every run is still shown
    with its true numbers."""
    clean = load_experiment(exp)
    header, rows = csv_rows(exp)
    ok = next(i for i, r in enumerate(rows) if r[header.index("success")] == "true")
    c = header.index("cost_J")
    if edit == "duplicated row":
        dup = list(rows[ok])
        dup[c] = "1e9"          # a duplicate that would drag the mean
        rows.append(dup)
    elif edit == "malformed row":
        rows[ok] = rows[ok][:5]
    else:
        rows[ok][c] = repr(float(rows[ok][c]) * 2)
    write_rows(exp, header, rows)
    results = load_experiment(exp)
    (d,) = results.damaged
    assert d.path == "metrics.csv" and not d.key and "metrics.csv" in d.reason
    assert [json.dumps(r.row) for r in results.runs] == [json.dumps(r.row) for r in clean.runs]
    cell = summarize(results, "cost_J", "LQR", "small tilt")
    assert cell.mean == summarize(clean, "cost_J", "LQR", "small tilt").mean
    built = build_reports([exp], tmp_path / "out")
    assert len(built.reports) == 1 and len(built.damaged) == 1 and "metrics.csv" in built.damaged[0]


def test_an_edited_result_json_is_damaged(exp):
    header, rows = csv_rows(exp)
    key = rows[0][header.index("key")]
    path = exp / "runs" / key / "result.json"
    rec = json.loads(path.read_text())
    rec["row"]["cost_J"] = -12345
    path.write_text(json.dumps(rec))
    (d,) = load_experiment(exp).damaged
    assert d.path == f"runs/{key}/result.json" and d.key == key
    assert d.reason.startswith("result.json has ") and "truncated or replaced" in d.reason
    assert d.controller == rows[0][header.index("controller")]


def test_a_run_without_its_result_json_is_damaged_not_shown(exp, tmp_path):
    """Deleting a run's result.json and copying another run's trajectory into its folder
    (the seed 2 drawn as seed 3 of the issue) leaves that run out, named."""
    results = load_experiment(exp)
    a, b = [r for r in results.runs if r.controller == "LQR" and r.scenario == "small tilt"][:2]
    (exp / "runs" / a.key / "result.json").unlink()
    for name in ("trajectory.npz", "trajectory.json"):
        shutil.copy(exp / "runs" / b.key / name, exp / "runs" / a.key / name)
    after = load_experiment(exp)
    assert a.key not in {r.key for r in after.runs} and len(after.runs) == len(results.runs) - 1
    (d,) = after.damaged
    assert d.key == a.key and d.path == f"runs/{a.key}/result.json" and "missing" in d.reason
    built = build_reports([exp], tmp_path / "out")
    assert any(f"runs/{a.key}/result.json" in line for line in built.damaged)


def test_an_edited_output_log_is_damaged(exp):
    """output.log is sealed with the run, whether the run printed something or not."""
    results = load_experiment(exp)
    run = results.runs[0]
    log = exp / "runs" / run.key / "output.log"
    assert log.is_file()
    log.write_text(log.read_text() + "an edit\n")
    (d,) = load_experiment(exp).damaged
    assert d.path == f"runs/{run.key}/output.log" and d.key == run.key


@pytest.mark.parametrize("name,edit,what", [
    ("manifest.json", _first_success, "a success flag"),
    ("verdicts.json", lambda v: v["scenarios"][0]["controllers"][0]["objective"].update(q95=0.0), "a quantile"),
    ("manifest.json", lambda m: next(iter(m["designs"].values()))["gains"].update(K=[[1.0, 2.0, 3.0, 4.0]]),
     "a gain"),
    ("definitions.json", lambda d: d["cost_J"].update(unit="kg"), "a unit"),
    ("experiment.json", lambda c: c.update(question="Edited?"), "the question"),
])
def test_an_edited_experiment_file_leaves_no_report(exp, real_results, tmp_path, name, edit, what):
    """A well-formed edit of an experiment-level file is found by the seal: that experiment
    has no report (its answer cannot be trusted), the index says why, the others are written."""
    root = tmp_path / "results"
    shutil.copytree(real_results, root / "good")
    shutil.copytree(exp, root / "edited")
    _edit_json(root / "edited" / name, edit)
    with pytest.raises(ValueError, match=f"{name}: ({name}: its sha256 differs from the one sealed|{name} has)"):
        load_experiment(root / "edited")
    built = build_reports([root], tmp_path / "out")
    assert [p.name for p in built.reports] == ["tiny_report.html"], what
    (line,) = built.damaged
    assert line.startswith(str(root / "edited" / name)) and line.endswith("; no report")
    index = (tmp_path / "out" / "index.html").read_text()
    assert "no report" in index and name in index


def test_results_without_a_seal_have_no_report(exp):
    (exp / "seal.json").unlink()
    with pytest.raises(ValueError, match="seal.json is missing: these results were never sealed"):
        load_experiment(exp)


def test_one_unreadable_experiment_keeps_the_others_and_the_index(exp, real_results, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(real_results, root / "good")
    broken = root / "broken"
    shutil.copytree(exp, broken)
    (broken / "manifest.json").write_text("{ not json")
    built = build_reports([root], tmp_path / "out")
    assert [p.name for p in built.reports] == ["tiny_report.html"]
    assert any(line.startswith(str(broken / "manifest.json")) and "manifest.json has 10 bytes" in line
               for line in built.damaged)
    index = (tmp_path / "out" / "index.html").read_text()
    assert "no report" in index and "broken" in index


@pytest.mark.parametrize("damage", ["intact", "truncate", "flip", "edit_row", "edit_design", "delete_json",
                                    "edit_log", "delete_log", "edit_verdicts", "delete_result"])
def test_verify_and_the_report_find_the_same_damage(exp, tmp_path, capsys, damage):
    """`python -m experiments verify` on the experiment folder and `reports build` name the
    same file, and agree with the run's own seal check."""
    from experiments.cli import main
    from experiments.results import check_record

    header, rows = csv_rows(exp)
    key = rows[0][header.index("key")]
    run_dir = exp / "runs" / key
    npz = run_dir / "trajectory.npz"
    target = {"truncate": "runs/{k}/trajectory.npz", "flip": "runs/{k}/trajectory.npz",
              "edit_row": "runs/{k}/result.json", "edit_design": "runs/{k}/result.json",
              "delete_json": "runs/{k}/trajectory.json", "edit_log": "runs/{k}/output.log",
              "delete_log": "runs/{k}/output.log",
              "edit_verdicts": "verdicts.json", "delete_result": "runs/{k}/result.json"}.get(damage, "")
    if damage == "truncate":
        npz.write_bytes(npz.read_bytes()[:-10])
    elif damage == "flip":
        data = bytearray(npz.read_bytes())
        data[100] ^= 1
        npz.write_bytes(bytes(data))
    elif damage in ("edit_row", "edit_design"):
        _edit_json(run_dir / "result.json", (lambda r: r["row"].update(cost_J=0.0)) if damage == "edit_row"
                   else (lambda r: r["design"].update(edited=True)))
    elif damage == "delete_json":
        (run_dir / "trajectory.json").unlink()
    elif damage == "edit_log":
        (run_dir / "output.log").write_text("edited\n")
    elif damage == "delete_log":
        (run_dir / "output.log").unlink()
    elif damage == "edit_verdicts":
        _edit_json(exp / "verdicts.json", lambda v: v.update(tie_rtol=0.5))
    elif damage == "delete_result":
        (run_dir / "result.json").unlink()
    rc = main(["verify", str(exp)])
    err = capsys.readouterr().err
    built = build_reports([exp], tmp_path / "out")
    if damage == "intact":
        assert rc == 0 and not err and not built.damaged
        return
    target = target.format(k=key)
    assert rc == 1 and f"damaged: {exp / target}: " in err, err
    assert len(built.damaged) == 1 and built.damaged[0].startswith(f"{exp / target}: "), built.damaged
    if damage not in ("edit_verdicts", "delete_result"):
        assert check_record(json.loads((run_dir / "result.json").read_text()), run_dir, key) is not None


def test_verify_of_a_folder_without_results_is_a_usage_error(tmp_path, capsys):
    from experiments.cli import main

    (tmp_path / "empty").mkdir()
    (tmp_path / "other" / "sub").mkdir(parents=True)
    for folder in (tmp_path / "empty", tmp_path / "other", tmp_path / "missing"):
        assert main(["verify", str(folder)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith(f"invalid: '{folder}'"), err
