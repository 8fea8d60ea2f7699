"""The report opened in headless Chromium: scripts run without error and every plot renders.

Chromium is Debian's ``chromium`` package (``.ci/run`` installs it in CI). Under ``CI=true`` a
missing browser fails the test; elsewhere it skips. The screenshot lands in
``build/reports/screenshot.png`` for the closing note.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import lxml.html
import pytest

REPO = Path(__file__).resolve().parents[2]
SCREENSHOT = REPO / "build" / "reports" / "screenshot.png"
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
         "--disable-default-apps", "--disable-extensions", "--mute-audio")


def _chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail("chromium is not installed (Debian package `chromium`; .ci/run installs it)")
    pytest.skip("chromium is not installed; `apt-get install chromium` to run the browser test")


def _run(browser: str, profile: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([browser, *FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=10000", *args],
                          capture_output=True, text=True, timeout=120)


def test_report_renders_in_headless_chromium(built_reports, tmp_path):
    browser = _chromium()
    report = next(p for p in built_reports.reports if p.name == "tiny_report.html")
    url = report.resolve().as_uri()
    proc = _run(browser, tmp_path / "profile", "--dump-dom", url)
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = lxml.html.fromstring(proc.stdout)

    assert doc.xpath("//body/@data-ready") == ["true"], "the report's script did not finish"
    errors = doc.xpath('string(//pre[@id="script-errors"])').strip()
    assert errors == "", f"script errors: {errors}"
    figures = doc.xpath('//div[contains(concat(" ", @class, " "), " figure ")]')
    assert len(figures) >= 8  # trajectories, estimates, charts, solver time, poles
    for div in figures:
        assert div.get("data-rendered") == "true", div.get("id")
        assert div.xpath('.//svg[contains(@class, "main-svg")]'), f"{div.get('id')} holds no plot"
        assert div.xpath('.//g[contains(@class, "trace")] | .//g[contains(@class, "scatterlayer")]')

    # Sorting by clicking is wired up: every header of the metrics table is clickable.
    assert doc.xpath('//table[@id="metrics-table" and contains(@class, "sortable")]')

    SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
    shot = _run(browser, tmp_path / "profile2", f"--screenshot={SCREENSHOT}", "--window-size=1400,2400",
                "--hide-scrollbars", url)
    assert shot.returncode == 0, shot.stderr[-2000:]
    assert SCREENSHOT.is_file() and SCREENSHOT.stat().st_size > 50_000


def test_index_opens_without_script(built_reports, tmp_path):
    browser = _chromium()
    proc = _run(browser, tmp_path / "profile", "--dump-dom", built_reports.index.resolve().as_uri())
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = lxml.html.fromstring(proc.stdout)
    names = {tr.get("data-experiment") for tr in doc.xpath('//table[@id="index-table"]/tbody/tr')}
    assert names == {"tiny_report", "synthetic"}


SORT_PROBE = """
<script>
(function () {
  var table = document.getElementById("metrics-table");
  var heads = table.tHead.rows[0].cells, col = -1;
  for (var i = 0; i < heads.length; i++) { if (heads[i].getAttribute("data-metric") === "effort_u2") { col = i; } }
  var read = function () {
    return Array.prototype.map.call(table.tBodies[0].rows, function (r) {
      return r.cells[col].getAttribute("data-value"); }).join(" ");
  };
  heads[col].click();
  var up = read();
  heads[col].click();
  document.getElementById("sort-probe").textContent = up + "\\n" + read();
})();
</script>
"""


def test_metrics_table_sorts_by_click(built_reports, tmp_path):
    """A copy of the report with a probe script that clicks a header twice and records the order."""
    browser = _chromium()
    report = next(p for p in built_reports.reports if p.name == "synthetic.html")
    probe = tmp_path / "probe.html"
    probe.write_text(report.read_text(encoding="utf-8").replace(
        "</body>", '<pre id="sort-probe"></pre>' + SORT_PROBE + "</body>"), encoding="utf-8")
    proc = _run(browser, tmp_path / "profile", "--dump-dom", probe.resolve().as_uri())
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = lxml.html.fromstring(proc.stdout)
    assert doc.xpath('string(//pre[@id="script-errors"])').strip() == ""
    up, down = (line.split() for line in doc.xpath('string(//pre[@id="sort-probe"])').strip().split("\n"))
    up_f, down_f = [float(v) for v in up], [float(v) for v in down]
    finite_up = [v for v in up_f if v == v]
    finite_down = [v for v in down_f if v == v]
    assert len(finite_up) >= 6 and finite_up == sorted(finite_up)
    assert finite_down == sorted(finite_down, reverse=True)
    n_nan = len(up_f) - len(finite_up)
    assert n_nan > 0 and all(v != v for v in up_f[-n_nan:]) and all(v != v for v in down_f[-n_nan:])  # failures last
