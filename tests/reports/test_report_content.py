"""The rendered reports hold what the results hold: every controller and scenario, the numbers of
metrics.csv, the failures with their reasons, the provenance; and nothing points off the file."""

from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import lxml.html
import numpy as np
import pytest

from reports import build_reports
from reports.__main__ import main as cli_main
from reports.results import load_experiment
from synthetic_results import make_results, write_rows


def _page(built, name: str):
    path = next(p for p in built.reports if p.name == f"{name}.html")
    return path, lxml.html.fromstring(path.read_text(encoding="utf-8"))


def _csv_rows(exp: Path) -> list[dict]:
    with (exp / "metrics.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.parametrize("which", ["real", "synthetic"])
def test_every_controller_and_scenario_present(built_reports, real_results, synthetic_results, which):
    exp = real_results if which == "real" else synthetic_results
    rows = _csv_rows(exp)
    _, doc = _page(built_reports, rows[0]["experiment"])
    table_pairs = {(tr.get("data-scenario"), tr.get("data-controller"))
                   for tr in doc.xpath('//table[@id="metrics-table"]/tbody/tr')}
    csv_pairs = {(r["scenario"], r["controller"]) for r in rows}
    assert table_pairs == csv_pairs
    for scenario in {r["scenario"] for r in rows}:
        assert doc.xpath(f'//section[@id="trajectories"]//h3[starts-with(normalize-space(.), "{scenario}")]')
    json_blobs = " ".join(s.text for s in doc.xpath("//script[@data-figure]"))
    for controller in {r["controller"] for r in rows}:
        assert f'"name":"{controller}"' in json_blobs, f"{controller} missing from the figures"


@pytest.mark.parametrize("which", ["real", "synthetic"])
def test_table_numbers_equal_metrics_csv(built_reports, real_results, synthetic_results, which):
    exp = real_results if which == "real" else synthetic_results
    rows = _csv_rows(exp)
    _, doc = _page(built_reports, rows[0]["experiment"])
    metrics = [th.get("data-metric") for th in doc.xpath('//table[@id="metrics-table"]/thead//th[@data-metric]')]
    assert "effort_u2" in metrics and "cost_J" in metrics
    first_metric_col = 3
    checked = 0
    for tr in doc.xpath('//table[@id="metrics-table"]/tbody/tr'):
        s, c = tr.get("data-scenario"), tr.get("data-controller")
        cell_rows = [r for r in rows if r["scenario"] == s and r["controller"] == c]
        ok = [r for r in cell_rows if r["success"].lower() == "true"]
        tds = tr.xpath("./td")
        for j, m in enumerate(metrics):
            td = tds[first_metric_col + j]
            vals = [float(r[m]) for r in ok if r[m] not in ("", "nan", "NaN") and math.isfinite(float(r[m]))]
            if not ok:
                assert td.text_content().strip() == "✕ failed"
                continue
            if not vals:  # the mark of the reason: never settled, else n/a (every limit is set here)
                mark = "∞" if m.startswith("settling_time") else "n/a"
                assert td.text_content().strip().split()[0] == mark, (m, td.text_content())
                continue
            expected = sum(vals) / len(vals)  # independent of numpy's mean
            shown = float(td.get("data-value"))
            assert shown == pytest.approx(expected, rel=1e-12, abs=1e-300)
            assert td.text_content().strip().startswith(f"{expected:.4g}")
            checked += 1
    assert checked > 10
    # The unaggregated table carries every run's value exactly as in metrics.csv.
    runs = doc.xpath('//table[@id="runs-table"]/tbody/tr')
    assert len(runs) == len(rows)
    by_id = {(r["scenario"], r["controller"], r["seed"]): r for r in rows}
    for tr in runs:
        r = by_id[(tr.get("data-scenario"), tr.get("data-controller"), tr.get("data-seed"))]
        cells = [td for td in tr.xpath("./td[@data-value]")]
        for m, td in zip(metrics, cells):
            want = float(r[m]) if r[m] not in ("",) else math.nan
            got = float(td.get("data-value"))
            assert (math.isnan(want) and math.isnan(got)) or got == want


def test_best_highlight_is_the_minimum(built_reports, synthetic_results):
    _, doc = _page(built_reports, "synthetic")
    rows = doc.xpath('//table[@id="metrics-table"]/tbody/tr')
    col = 3 + [th.get("data-metric") for th in doc.xpath('//table[@id="metrics-table"]//th[@data-metric]')].index("effort_u2")
    for scenario in {tr.get("data-scenario") for tr in rows}:
        cells = [(tr.get("data-controller"), tr.xpath("./td")[col]) for tr in rows if tr.get("data-scenario") == scenario]
        finite = [(c, float(td.get("data-value"))) for c, td in cells
                  if "failed" not in td.get("class", "") and math.isfinite(float(td.get("data-value")))]
        best = [c for c, td in cells if "best" in td.get("class", "").split()]
        if len(finite) >= 2:
            assert best == [min(finite, key=lambda cv: cv[1])[0]]


def test_failures_shown_with_reasons(built_reports, real_results):
    rows = _csv_rows(real_results)
    failed = [r for r in rows if r["success"].lower() != "true"]
    assert failed, "the tiny experiment's hopeless tilt must fail"
    _, doc = _page(built_reports, "tiny_report")
    listed = doc.xpath('//table[@id="failures-table"]/tbody/tr')
    assert len(listed) == len(failed)
    reasons = {tr.xpath("string(./td[4])") for tr in listed}
    assert reasons == {r["failure_reason"] for r in failed}
    failed_cells = doc.xpath('//table[@id="metrics-table"]//tr[@data-scenario="hopeless tilt"]/td[contains(@class, "failed")]')
    assert failed_cells and all(td.text_content().strip() == "✕ failed" for td in failed_cells)


def test_no_external_urls_and_plotly_embedded_once(built_reports):
    for path in (*built_reports.reports, built_reports.index):
        text = path.read_text(encoding="utf-8")
        doc = lxml.html.fromstring(text)
        for el in doc.iter():
            if not isinstance(el.tag, str):
                continue
            for attr in ("src", "href", "action", "data", "poster"):
                value = (el.get(attr) or "").strip()
                if not value:
                    continue
                assert "://" not in value and not value.startswith("//"), f"{path.name}: {el.tag} {attr}={value}"
        assert not doc.xpath("//script[@src] | //link[@href] | //img[@src] | //iframe")
        if path != built_reports.index:
            assert text.count("* plotly.js v") == 1
            assert len(text) > 1_000_000  # the library is inside the file
    index = lxml.html.fromstring(built_reports.index.read_text(encoding="utf-8"))
    hrefs = sorted(a.get("href") for a in index.xpath('//table[@id="index-table"]//a'))
    assert hrefs == sorted(p.name for p in built_reports.reports)


def test_provenance_present(built_reports, real_results):
    manifest = json.loads((real_results / "manifest.json").read_text())
    prov = manifest["provenance"]
    _, doc = _page(built_reports, "tiny_report")
    table = doc.xpath('//table[@id="provenance-table"]')[0].text_content()
    assert prov["fmu"]["sha256"] in table and "CartPole.fmu" in table
    assert prov["git_commit"] in table
    assert prov["command"] in table and "python -m experiments run" in table
    assert prov["date"] in table
    assert ("yes" if prov["git_dirty"] else "no") in table
    packages = doc.xpath('//div[@id="packages-table"]')[0].text_content()
    for name, version in prov["packages"].items():
        assert f"{name} {version}" in " ".join(packages.split())
    config = json.loads(doc.xpath('string(//pre[@id="resolved-config"])'))
    assert config == json.loads((real_results / "experiment.json").read_text())


def test_designs_and_definitions_shown(built_reports, real_results):
    manifest = json.loads((real_results / "manifest.json").read_text())
    _, doc = _page(built_reports, "tiny_report")
    cards = {d.get("data-design"): d for d in doc.xpath('//div[@data-design]')}
    assert set(cards) == set(manifest["designs"])
    k = np.asarray(manifest["designs"]["LQR"]["gains"]["K"], dtype=float).ravel()
    assert f"{k[2]:.4g}" in cards["LQR"].text_content()
    assert "sampled" in cards["LQR"].text_content() and "pm_deg" in cards["LQR"].text_content()
    defs = doc.xpath('//dl[@id="metric-definitions"]')[0].text_content()
    for name, d in json.loads((real_results / "definitions.json").read_text()).items():
        assert name in defs and " ".join(d["doc"].replace("``", "").split())[:40] in " ".join(defs.split())


def test_headline_names_question_and_a_winner(built_reports, real_results):
    question = json.loads((real_results / "experiment.json").read_text())["question"]
    _, doc = _page(built_reports, "tiny_report")
    assert question in doc.xpath("string(//header)")
    assert question in doc.xpath('string(//section[@id="headline"])')
    blocks = doc.xpath('//section[@id="headline"]//div[@class="answer-block"]')
    assert [b.get("data-scenario") for b in blocks] == ["small tilt", "hopeless tilt"]
    hopeless = blocks[1]
    assert "No controller meets every requirement" in hopeless.xpath('string(.//p[@class="answer"])')
    assert all(tr.get("data-verdict") == "fail" for tr in hopeless.xpath(".//table/tbody/tr"))


def _verdicts_by_hand(exp: Path) -> dict[tuple[str, str], str]:
    """pass / partial / fail of every (scenario, controller) of the synthetic results, from
    metrics.csv and its requirements (success, viol_track_max <= 0), without the experiments."""
    groups: dict[tuple[str, str], list[bool]] = {}
    for r in _csv_rows(exp):
        ok = r["success"].lower() == "true" and float(r["viol_track_max"]) <= 0.0
        groups.setdefault((r["scenario"], r["controller"]), []).append(ok)
    return {k: "pass" if all(v) else ("fail" if not any(v) else "partial") for k, v in groups.items()}


def test_headline_shows_the_verdicts_of_the_results(built_reports, synthetic_results):
    """Each verdict row shows verdicts.json, and the verdicts agree with a hand count from
    metrics.csv; the ranking line lists exactly the passing controllers."""
    verdicts = json.loads((synthetic_results / "verdicts.json").read_text())
    by_hand = _verdicts_by_hand(synthetic_results)
    _, doc = _page(built_reports, "synthetic")
    assert len(set(by_hand.values())) >= 2  # the synthetic set has passing and failing cells
    for sc in verdicts["scenarios"]:
        block = doc.xpath(f'//div[@class="answer-block"][@data-scenario="{sc["scenario"]}"]')[0]
        shown = {tr.get("data-controller"): tr.get("data-verdict") for tr in block.xpath(".//table/tbody/tr")}
        assert shown == {e["controller"]: e["verdict"] for e in sc["controllers"]}
        assert shown == {c: v for (s, c), v in by_hand.items() if s == sc["scenario"]}
        ranked = [c for group in sc["ranking"] for c in group]
        assert sorted(ranked) == sorted(c for c, v in shown.items() if v == "pass")
        ranking_text = block.xpath('string(.//p[@class="ranking"])')
        assert all(c in ranking_text for c in ranked)
        for c, v in shown.items():
            if v != "pass":  # every miss is put into words with its count of runs
                assert any(li.xpath('string(./strong)') == c for li in block.xpath('.//ul[@class="misses"]/li'))


def test_index_matrix_links_to_report_rows_and_reports_link_back(built_reports):
    index = lxml.html.fromstring(built_reports.index.read_text(encoding="utf-8"))
    cells = index.xpath('//table[@id="verdict-matrix"]//td[@data-verdict]')
    assert cells
    pages = {p.name: lxml.html.fromstring(p.read_text(encoding="utf-8")) for p in built_reports.reports}
    for td in cells:
        href = td.xpath("./a/@href")[0]
        page, frag = href.split("#")
        row = pages[page].xpath(f'//tr[@id="{frag}"]')
        assert row, href
        controller = td.getparent().get("data-controller")
        assert row[0].get("data-controller") == controller
        assert td.get("data-verdict") in ("pass", "partial", "fail")
        # pass (fail) when every scenario's row says so, else partial; the link goes to the worst row
        order = ["fail", "partial", "pass"]
        rows = pages[page].xpath(f'//table[contains(@class, "verdicts")]//tr[@data-controller="{controller}"]')
        verdicts = {r.get("data-verdict") for r in rows}
        assert td.get("data-verdict") == (verdicts.pop() if len(verdicts) == 1 else "partial")
        assert row[0].get("data-verdict") == min((r.get("data-verdict") for r in rows), key=order.index)
    for doc in pages.values():
        assert doc.xpath('//a[@id="back-to-index"]/@href') == ["index.html"]


def test_undefined_metrics_are_marked_by_their_reason(built_reports, real_results):
    """The results record why a metric is undefined; the unaggregated table shows that reason."""
    manifest = json.loads((real_results / "manifest.json").read_text())
    _, doc = _page(built_reports, "tiny_report")
    metrics = [th.get("data-metric") for th in doc.xpath('//table[@id="metrics-table"]/thead//th[@data-metric]')]
    checked = 0
    for entry in manifest["runs"]:
        tr = doc.xpath(f'//table[@id="runs-table"]/tbody/tr[@data-scenario="{entry["scenario"]}"]'
                       f'[@data-controller="{entry["controller"]}"][@data-seed="{entry["seed"]}"]')[0]
        cells = tr.xpath("./td[@data-value]")
        for metric, why in entry["undefined"].items():
            text = cells[metrics.index(metric)].text_content()
            assert why in text
            checked += 1
    assert checked > 0
    reasons = {why for e in manifest["runs"] for why in e["undefined"].values()}
    assert "run failed" in reasons


def test_missing_optional_pieces_render_as_na(tmp_path):
    exp = make_results(tmp_path, name="broken", seeds=(0,), duration=1.0, with_designs=False,
                       with_provenance=False, with_config=False, undefined=(("lqg", "cost_J"),))
    for npz in sorted(exp.glob("runs/lqr-*/trajectory.npz")):
        npz.unlink()  # trajectories of one controller lost
    built = build_reports([exp], tmp_path / "out")
    doc = lxml.html.fromstring(built.reports[0].read_text(encoding="utf-8"))
    assert "n/a: the manifest records no designs." in doc.text_content()
    # a sealed trajectory that is gone is damage: those runs are listed, left out
    damaged = doc.xpath('//table[@id="damaged-table"]/tbody/tr')
    assert damaged and len(damaged) == len(built.damaged)
    assert all(tr.xpath("string(td[1])") in ("lqr", "lqr-soft") and "trajectory.npz" in tr.xpath("string(td[4])") for tr in damaged)
    assert not doc.xpath('//table[@id="metrics-table"]/tbody/tr[@data-controller="lqr"]')
    assert doc.xpath('string(//table[@id="provenance-table"])').count("n/a") >= 5
    lqg_cost = doc.xpath('//table[@id="metrics-table"]/tbody/tr[@data-controller="lqg"]/td')
    assert any(td.text_content().strip().startswith("n/a") for td in lqg_cost)


def test_loader_counts_runs(real_results):
    results = load_experiment(real_results)
    assert len(results.runs) == len(_csv_rows(real_results)) == 12
    assert results.controllers == ("LQR", "LQG", "MPC")
    assert results.scenarios == ("small tilt", "hopeless tilt")
    assert all(r.trajectory_path is not None for r in results.runs)
    failed = [r for r in results.runs if not r.success]
    assert len(failed) == 6 and all(r.scenario == "hopeless tilt" and r.failure_reason for r in failed)


def test_cli_builds_from_results_root_and_rejects_bad_dir(tmp_path, synthetic_results, capsys):
    out = tmp_path / "out"
    assert cli_main(["build", str(synthetic_results.parent), "--out", str(out)]) == 0
    assert (out / "synthetic.html").is_file() and (out / "index.html").is_file()
    with pytest.raises(SystemExit) as exc:
        cli_main(["build", str(tmp_path / "nowhere"), "--out", str(out)])
    assert exc.value.code == 2
    assert "nowhere" in capsys.readouterr().err


def test_mpc_predicted_horizons_drawn(built_reports, real_results):
    """The runner records MPC horizons in the trajectory meta; the report overlays them."""
    results = load_experiment(real_results)
    mpc = next(r for r in results.runs if r.controller == "MPC" and r.scenario == "small tilt")
    n_pred = len(mpc.load_trajectory().meta["predictions"])
    assert n_pred > 0
    _, doc = _page(built_reports, "tiny_report")
    traj_fig = next(s.text for s in doc.xpath("//script[@data-figure]")
                    if "Trajectories — every seed, small tilt" in s.text)
    assert traj_fig.count('"name":"MPC predicted at t=') == 2 * min(n_pred, 8)  # position and angle rows


def test_truncated_failed_runs_are_drawn_to_where_they_stopped(built_reports, synthetic_results):
    results = load_experiment(synthetic_results)
    failed = [r for r in results.runs if not r.success and r.scenario == "extreme-tilt"]
    assert failed
    _, doc = _page(built_reports, "synthetic")
    fig_text = next(s.text for s in doc.xpath("//script[@data-figure]")
                    if "Trajectories — every seed, extreme-tilt" in s.text)
    figure = json.loads(fig_text)
    for c in {r.controller for r in failed}:
        ends = [t for t in figure["data"] if t.get("hovertemplate", "").startswith(f"{c} (failed) stopped:")]
        n_failed = sum(r.controller == c for r in failed)
        assert len(ends) == 2 * n_failed  # position and angle rows of every failed seed
        reason = next(r.failure_reason for r in failed if r.controller == c and r.seed == 0)
        assert reason in ends[0]["hovertemplate"]


def test_folders_with_almost_nothing_still_render(tmp_path):
    """A sealed experiment with no run, and one with only a failed run and an undefined value
    (no config, no definitions, no verdicts), each get a report; an unsealed folder gets an
    index row saying why it has none."""
    write_rows(tmp_path / "results" / "empty", [])
    write_rows(tmp_path / "results" / "bare", [
        {"controller": "A", "scenario": "s1", "seed": 0, "success": False, "failure_reason": "solver diverged",
         "metrics": {"effort_u2": math.nan}},
        {"controller": "B", "scenario": "s1", "seed": 0, "success": True, "failure_reason": "",
         "metrics": {"effort_u2": math.nan}}])
    unsealed = tmp_path / "results" / "unsealed"
    unsealed.mkdir()
    (unsealed / "manifest.json").write_text("{}")
    built = build_reports([tmp_path / "results"], tmp_path / "out")
    assert sorted(p.name for p in built.reports) == ["bare.html", "empty.html"]
    (line,) = built.damaged
    assert line.startswith(str(unsealed / "seal.json")) and "never sealed" in line
    doc = lxml.html.fromstring((tmp_path / "out" / "bare.html").read_text(encoding="utf-8"))
    assert "solver diverged" in doc.xpath('string(//table[@id="failures-table"])')
    cells = doc.xpath('//table[@id="metrics-table"]/tbody/tr/td[4]')
    assert [c.text_content().strip() for c in cells] == ["✕ failed", "n/a no samples"]
    index = (tmp_path / "out" / "index.html").read_text(encoding="utf-8")
    assert "unsealed" in index and "never sealed" in index


def test_setpoint_drawn_from_the_scenario(built_reports, real_results):
    config = json.loads((real_results / "experiment.json").read_text())
    steps = next(s["setpoints"] for s in config["scenarios"] if s["name"] == "small tilt")
    assert steps == [[1.0, 0.02]]
    _, doc = _page(built_reports, "tiny_report")
    figure = json.loads(next(s.text for s in doc.xpath("//script[@data-figure]")
                             if "Trajectories — small tilt" in s.text))
    ref = [t for t in figure["data"] if t["name"] in ("setpoint x", "reference x")]
    assert len(ref) == 1
    import base64

    y = np.frombuffer(base64.b64decode(ref[0]["y"]["bdata"]), dtype="<f4")
    assert y[0] == 0.0 and y[-1] == np.float32(0.02)


def test_units_in_headers_and_no_dimensionless_one(built_reports, synthetic_results):
    """Units come from the metric definitions; a dimensionless metric ("1") shows no unit rather
    than a stray "1" after its value or as an axis title."""
    rows = _csv_rows(synthetic_results)
    _, doc = _page(built_reports, rows[0]["experiment"])
    heads = {th.get("data-metric"): th.xpath('string(./span[@class="unit"])')
             for th in doc.xpath('//table[@id="metrics-table"]/thead//th[@data-metric]')}
    assert heads["effort_u2"] == "[N²·s]"
    assert heads["cost_J"] == "[s]" and heads["saturation_frac"] == ""
    blobs = " ".join(s.text for s in doc.xpath("//script[@data-figure]"))
    assert '"text":"cost_J [1]"' not in blobs and '"text":"1"' not in blobs


def test_failed_sweep_runs_name_their_draw(tmp_path):
    """In a Monte Carlo experiment the seed alone does not say which plant failed: the failed-runs
    table shows the draw and its values."""
    write_rows(tmp_path / "results" / "mc", [
        {"controller": "A", "scenario": "s1", "seed": 0, "success": False, "failure_reason": "pole fell",
         "metrics": {"effort_u2": math.nan}, "sweep_index": 3, "sweep": {"plant.parameters.m": 0.25}},
        {"controller": "A", "scenario": "s1", "seed": 0, "success": True, "failure_reason": "",
         "metrics": {"effort_u2": 1.0}, "sweep_index": 4, "sweep": {"plant.parameters.m": 0.125}}])
    build_reports([tmp_path / "results"], tmp_path / "out")
    doc = lxml.html.fromstring((tmp_path / "out" / "mc.html").read_text(encoding="utf-8"))
    heads = [th.text_content() for th in doc.xpath('//table[@id="failures-table"]/thead//th')]
    assert heads == ["scenario", "controller", "seed", "sweep", "reason"]
    (row,) = doc.xpath('//table[@id="failures-table"]/tbody/tr')
    assert [td.text_content() for td in row.xpath("./td")] == [
        "s1", "A", "0", "draw 3: plant.parameters.m = 0.25", "pole fell"]
