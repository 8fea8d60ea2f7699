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


def test_a_duplicated_row_is_one_damaged_run_not_two(exp, tmp_path):
    clean = load_experiment(exp)
    header, rows = csv_rows(exp)
    k = header.index("key")
    ok = next(r for r in rows if r[header.index("success")] == "true")
    dup = list(ok)
    dup[header.index("cost_J")] = "1e9"          # a duplicate that would drag the mean
    write_rows(exp, header, rows + [dup])
    results = load_experiment(exp)
    assert len(results.runs) == len(clean.runs) - 1
    assert ok[k] not in {r.key for r in results.runs}
    (d,) = results.damaged
    assert d.key == ok[k] and d.file == "metrics.csv" and "2 rows for the same run" in d.reason
    cell = summarize(results, "cost_J", ok[header.index("controller")], ok[header.index("scenario")])
    expected = mean_of(exp, ok[k], ok[header.index("controller")], ok[header.index("scenario")])
    assert math.isclose(cell.mean, expected, rel_tol=1e-12)
    built = build_reports([exp], tmp_path / "out")
    html = built.reports[0].read_text()
    assert f"{len(clean.runs) - 1} runs" in html and 'id="damaged-table"' in html
    assert len(built.damaged) == 1 and "metrics.csv" in built.damaged[0]


def test_a_malformed_row_is_damaged_and_the_rest_is_read(exp):
    header, rows = csv_rows(exp)
    rows[0] = rows[0][:5]
    write_rows(exp, header, rows)
    results = load_experiment(exp)
    assert len(results.runs) == len(rows) - 1
    reasons = [d.reason for d in results.damaged if d.file == "metrics.csv"]
    assert f"line 2: 5 fields, the header has {len(header)}" in reasons      # the row
    assert "no usable row for this run of manifest.json" in reasons           # and its run


def test_a_metrics_row_that_disagrees_with_its_result_is_damaged(exp):
    header, rows = csv_rows(exp)
    c = header.index("overshoot_x")
    rows[2][c] = repr(float(rows[2][c]) + 1.0) if rows[2][c] != "nan" else "1.0"
    write_rows(exp, header, rows)
    results = load_experiment(exp)
    (d,) = results.damaged
    assert d.key == rows[2][header.index("key")] and "overshoot_x" in d.reason and "differs from" in d.reason


def test_an_edited_result_json_is_damaged(exp):
    header, rows = csv_rows(exp)
    key = rows[0][header.index("key")]
    path = exp / "runs" / key / "result.json"
    rec = json.loads(path.read_text())
    rec["row"]["cost_J"] = -12345
    path.write_text(json.dumps(rec))
    (d,) = load_experiment(exp).damaged
    assert d.file == f"runs/{key}/result.json" and "edited" in d.reason


def test_one_unreadable_experiment_keeps_the_others_and_the_index(exp, real_results, tmp_path):
    root = tmp_path / "results"
    shutil.copytree(real_results, root / "good")
    broken = root / "broken"
    shutil.copytree(exp, broken)
    (broken / "manifest.json").write_text("{ not json")
    built = build_reports([root], tmp_path / "out")
    assert [p.name for p in built.reports] == ["tiny_report.html"]
    assert any(line.startswith(str(broken)) and "not valid JSON" in line for line in built.damaged)
    index = (tmp_path / "out" / "index.html").read_text()
    assert "no report" in index and "broken" in index


@pytest.mark.parametrize("damage", ["intact", "truncate", "flip", "edit_row", "edit_design", "delete_json"])
def test_the_report_and_the_runner_read_the_seal_alike(exp, damage):
    """reports.results checks the runner's integrity block on its own (it imports nothing from
    experiments); both checkers give the same verdict on the same folder."""
    from experiments.integrity import check_record
    from reports.results import _verify_run

    header, rows = csv_rows(exp)
    key = rows[0][header.index("key")]
    run_dir = exp / "runs" / key
    rec = json.loads((run_dir / "result.json").read_text())
    npz = run_dir / "trajectory.npz"
    if damage == "truncate":
        npz.write_bytes(npz.read_bytes()[:-10])
    elif damage == "flip":
        data = bytearray(npz.read_bytes())
        data[100] ^= 1
        npz.write_bytes(bytes(data))
    elif damage in ("edit_row", "edit_design"):
        if damage == "edit_row":
            rec["row"]["cost_J"] = 0.0
        else:
            rec["design"]["edited"] = True
        (run_dir / "result.json").write_text(json.dumps(rec))
    elif damage == "delete_json":
        (run_dir / "trajectory.json").unlink()
    rec = json.loads((run_dir / "result.json").read_text())
    runner = check_record(rec, run_dir, key)
    report = _verify_run(exp, key, {}, ())
    assert (runner is None) == (report is None) == (damage == "intact"), (runner, report)
