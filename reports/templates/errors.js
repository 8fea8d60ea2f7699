/* Record every script error in <pre id="script-errors"> so that it shows on the page. */
window.onerror = function (message, source, line, column, error) {
  var box = document.getElementById("script-errors");
  if (box) { box.textContent += message + (line ? " (line " + line + ")" : "") + "\n"; }
  return false;
};
window.addEventListener("unhandledrejection", function (event) {
  var box = document.getElementById("script-errors");
  if (box) { box.textContent += "unhandled rejection: " + event.reason + "\n"; }
});
(function () {
  var original = console.error;
  console.error = function () {
    var box = document.getElementById("script-errors");
    if (box) { box.textContent += "console.error: " + Array.prototype.join.call(arguments, " ") + "\n"; }
    return original.apply(console, arguments);
  };
})();
