"""The report opened in headless Chromium: scripts run without error and every plot renders.

Chromium is Debian's ``chromium`` package (``.ci/run`` installs it in CI). Under ``CI=true`` a
missing browser fails the test; elsewhere it skips. The screenshot lands in
``build/reports/screenshot.png`` for the closing note.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import unicodedata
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
    figures = doc.xpath('//div[contains(concat(" ", @class, " "), " figure ") and '
                        'not(contains(concat(" ", @class, " "), " lazy "))]')
    assert len(figures) >= 8  # trajectories, estimates, charts, trade-offs, solver time, poles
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


MATRIX_PROBE = """
<script>
(function () {
  var out = [];
  var cells = document.querySelectorAll("#verdict-matrix td[data-verdict]");
  for (var i = 0; i < cells.length; i++) {
    var c = cells[i];
    out.push([c.getAttribute("data-verdict"), getComputedStyle(c).backgroundColor,
              c.querySelector("a").href].join("|"));
  }
  document.getElementById("matrix-probe").textContent = out.join("\\n");
})();
</script>
"""


def test_index_verdict_matrix_colours_and_links(built_reports, tmp_path):
    """In the browser: one colour per verdict (and different ones for different verdicts),
    and every cell's link resolves to a row of a report next to the index."""
    browser = _chromium()
    index = built_reports.index
    probe = index.with_name("index-probe.html")
    probe.write_text(index.read_text(encoding="utf-8").replace(
        "</body>", '<pre id="matrix-probe"></pre>' + MATRIX_PROBE + "</body>"), encoding="utf-8")
    try:
        proc = _run(browser, tmp_path / "profile", "--dump-dom", probe.resolve().as_uri())
    finally:
        probe.unlink()
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = lxml.html.fromstring(proc.stdout)
    lines = doc.xpath('string(//pre[@id="matrix-probe"])').strip().split("\n")
    cells = [line.split("|") for line in lines]
    assert len(cells) >= 6
    colour = {}
    for verdict, background, href in cells:
        colour.setdefault(verdict, set()).add(background)
        page, frag = href.split("#")
        report = lxml.html.fromstring(Path(page.replace("file://", "")).read_text(encoding="utf-8"))
        assert report.xpath(f'//tr[@id="{frag}"]'), href
    assert all(len(v) == 1 for v in colour.values()), colour
    assert len({next(iter(v)) for v in colour.values()}) == len(colour) >= 2


RESIZE_PROBE = """
<script>
setTimeout(function () {
  document.querySelector("main").style.width = "620px";
  window.dispatchEvent(new Event("resize"));
  setTimeout(function () {
    var figs = Array.prototype.filter.call(document.querySelectorAll(".figure"),
      function (d) { return d.getAttribute("data-rendered") === "true"; });
    var rows = figs.map(function (d) {
      var r = d.getBoundingClientRect();
      var svg = d.querySelector("svg.main-svg");
      return [d.id, r.left, r.top, r.right, r.bottom, d.clientWidth, svg ? svg.getBoundingClientRect().width : -1,
              svg ? svg.getBoundingClientRect().height : -1].join(" ");
    });
    document.getElementById("resize-probe").textContent = rows.join("\\n");
  }, 1500);
}, 500);
</script>
"""


def test_figures_follow_a_resized_page_without_overlapping(built_reports, tmp_path):
    """After the page narrows to 620 px, every drawn plot fits its container (width and
    height) and no two figures overlap."""
    browser = _chromium()
    report = next(p for p in built_reports.reports if p.name == "tiny_report.html")
    probe = tmp_path / "resize.html"
    probe.write_text(report.read_text(encoding="utf-8").replace(
        "</body>", '<pre id="resize-probe"></pre>' + RESIZE_PROBE + "</body>"), encoding="utf-8")
    proc = _run(browser, tmp_path / "profile", "--window-size=1400,1000", "--dump-dom", probe.resolve().as_uri())
    assert proc.returncode == 0, proc.stderr[-2000:]
    doc = lxml.html.fromstring(proc.stdout)
    assert doc.xpath('string(//pre[@id="script-errors"])').strip() == ""
    rows = [line.split() for line in doc.xpath('string(//pre[@id="resize-probe"])').strip().split("\n")]
    assert len(rows) >= 8
    boxes = []
    for fid, left, top, right, bottom, _, svg_w, svg_h in rows:
        left, top, right, bottom, svg_w, svg_h = map(float, (left, top, right, bottom, svg_w, svg_h))
        assert right - left <= 620 + 1, fid
        assert 0 < svg_w <= right - left + 0.5, (fid, svg_w, right - left)  # within its box
        assert svg_h <= bottom - top + 1, (fid, svg_h, bottom - top)
        boxes.append((fid, left, top, right, bottom))
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            overlap_x = min(a[3], b[3]) - max(a[1], b[1])
            overlap_y = min(a[4], b[4]) - max(a[2], b[2])
            assert overlap_x <= 0.5 or overlap_y <= 0.5, (a, b)


#: Page sizes in PDF points (1/72 in): what @page { size } asks for and pypdf reads back.
PAPERS = {"A4": (595.28, 841.89), "letter": (612.0, 792.0)}


@pytest.mark.parametrize("paper", sorted(PAPERS))
def test_printed_pdf_keeps_every_metric_column(built_reports, tmp_path, paper):
    """Printed with headless Chromium on A4 and Letter: the page size is the paper's, the
    report spans several pages, and every metric of the wide metrics table (the last one
    included) is in the PDF's text, so no column was cut."""
    from pypdf import PdfReader

    browser = _chromium()
    report = next(p for p in built_reports.reports if p.name == "tiny_report.html")
    html = report.read_text(encoding="utf-8")
    page = lxml.html.fromstring(html)
    metrics = page.xpath('//table[@id="metrics-table"]/thead//th/@data-metric')
    assert len(metrics) > 20
    sized = tmp_path / f"print-{paper}.html"
    sized.write_text(html.replace("</head>", f"<style>@page {{ size: {paper}; }}</style></head>"), encoding="utf-8")
    pdf = tmp_path / f"report-{paper}.pdf"
    proc = _run(browser, tmp_path / "profile", "--no-pdf-header-footer", f"--print-to-pdf={pdf}",
                sized.resolve().as_uri())
    assert proc.returncode == 0 and pdf.is_file(), proc.stderr[-2000:]
    reader = PdfReader(str(pdf))
    width, height = PAPERS[paper]
    for p in reader.pages:
        assert float(p.mediabox.width) == pytest.approx(width, abs=1.5)
        assert float(p.mediabox.height) == pytest.approx(height, abs=1.5)
    assert 3 <= len(reader.pages) <= 40
    # NFKC folds the typographic ligatures of the PDF's fonts ("ﬀ" in effort) back into letters
    text = unicodedata.normalize("NFKC", " ".join(" ".join(p.extract_text().split()) for p in reader.pages))
    missing = [m for m in metrics if m not in text]
    assert not missing, f"metric columns cut from the printed table: {missing}"
    assert metrics[-1] in text
    # The answer is printed too, and the plot toolbars are not.
    assert "Answer" in text and "Download plot" not in text
