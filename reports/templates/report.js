/* Inline behaviour of a report: draw the figures, sort tables by clicking their headers. */
(function () {
  "use strict";
  function recordError(message) {
    var box = document.getElementById("script-errors");
    if (box) { box.textContent += message + "\n"; }
  }

  var config = { responsive: true, displaylogo: false, scrollZoom: false,
                 modeBarButtonsToRemove: ["lasso2d", "select2d"] };

  /* The container takes the figure's height; the plot fills the container's width, so a
     resized window (or a printed page) resizes every plot instead of overlapping them. */
  function draw(spec) {
    var target = document.getElementById(spec.getAttribute("data-figure"));
    if (!target) { recordError("no element for figure " + spec.getAttribute("data-figure")); return; }
    if (target.getAttribute("data-rendered") === "true") { return; }
    try {
      var figure = JSON.parse(spec.textContent);
      var height = figure.layout.height || 400;
      target.style.height = height + "px";
      delete figure.layout.width;
      figure.layout.autosize = true;
      Plotly.newPlot(target, figure.data, figure.layout, config);
      target.setAttribute("data-rendered", "true");
    } catch (err) {
      recordError("figure " + target.id + ": " + (err && err.stack ? err.stack : err));
    }
  }

  function drawFigures() {
    var specs = document.querySelectorAll("script[data-figure]");
    for (var i = 0; i < specs.length; i++) {
      if (specs[i].getAttribute("data-lazy") === "true") { continue; }
      draw(specs[i]);
    }
    /* Figures in a closed <details> are drawn when it opens (at its real width). */
    Array.prototype.forEach.call(document.querySelectorAll("details.lazy-figure"), function (d) {
      d.addEventListener("toggle", function () {
        if (!d.open) { return; }
        Array.prototype.forEach.call(d.querySelectorAll(".figure"), function (div) {
          var spec = document.querySelector('script[data-figure="' + div.id + '"]');
          if (spec) { draw(spec); }
        });
      });
    });
  }

  function resizeAll() {
    Array.prototype.forEach.call(document.querySelectorAll('.figure[data-rendered="true"]'), function (div) {
      try { Plotly.Plots.resize(div); } catch (err) { recordError("resize " + div.id + ": " + err); }
    });
  }

  function sortKey(cell) {
    var v = cell.getAttribute("data-value");
    if (v === null) { return { num: false, text: cell.textContent.trim().toLowerCase() }; }
    var x = parseFloat(v);
    return { num: true, value: isFinite(x) ? x : null };
  }

  function compare(a, b, dir) {
    if (a.num && b.num) {
      if (a.value === null && b.value === null) { return 0; }
      if (a.value === null) { return 1; }   /* n/a and failures always last */
      if (b.value === null) { return -1; }
      return dir * (a.value - b.value);
    }
    var ta = a.num ? String(a.value) : a.text, tb = b.num ? String(b.value) : b.text;
    return dir * ta.localeCompare(tb, undefined, { numeric: true });
  }

  function makeSortable(table) {
    var heads = table.tHead ? table.tHead.rows[table.tHead.rows.length - 1].cells : [];
    Array.prototype.forEach.call(heads, function (th, col) {
      th.addEventListener("click", function () {
        var dir = th.getAttribute("aria-sort") === "ascending" ? -1 : 1;
        Array.prototype.forEach.call(heads, function (h) { h.removeAttribute("aria-sort"); });
        th.setAttribute("aria-sort", dir === 1 ? "ascending" : "descending");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (r1, r2) { return compare(sortKey(r1.cells[col]), sortKey(r2.cells[col]), dir); });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
  }

  try {
    Array.prototype.forEach.call(document.querySelectorAll("table.sortable"), makeSortable);
  } catch (err) { recordError("sortable tables: " + err); }
  var started = performance.now();
  if (typeof Plotly === "undefined") { recordError("plotly.js did not load"); } else {
    drawFigures();
    window.addEventListener("resize", resizeAll);
    window.addEventListener("beforeprint", resizeAll);
    window.addEventListener("afterprint", resizeAll);
    if (window.matchMedia) {
      var mq = window.matchMedia("print");
      /* Entering print: redraw every plot at the printed page's width, synchronously (the
         page is laid out for print by now); leaving it: back to the window's width. */
      var onPrint = function (e) {
        Array.prototype.forEach.call(document.querySelectorAll('.figure[data-rendered="true"]'), function (div) {
          try {
            if (e.matches) { Plotly.relayout(div, { width: div.clientWidth }); }
            else { Plotly.relayout(div, { width: null, autosize: true }); }
          } catch (err) { recordError("print layout " + div.id + ": " + err); }
        });
      };
      if (mq.addEventListener) { mq.addEventListener("change", onPrint); } else if (mq.addListener) { mq.addListener(onPrint); }
    }
  }
  document.body.setAttribute("data-draw-ms", String(Math.round(performance.now() - started)));
  document.body.setAttribute("data-ready", "true");
})();
