"""The files of a results folder, their columns and their JSON and CSV forms.

Everything a results folder holds is named here (see the package docstring for the layout):
the file names, the columns of ``metrics.csv`` and their order, the strict-JSON spelling of
non-finite floats, and the CSV text of a value. Writers and readers both use these, so a
column or a spelling is changed in one place.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

from cosim.trajectory import atomic_write_bytes as _atomic_write_file, json_default
from experiments.metrics import ID_COLUMNS, METRIC_COLUMNS

# --------------------------------------------------------------------------- file names

EXPERIMENT_JSON = "experiment.json"
METRICS_CSV = "metrics.csv"
MANIFEST_JSON = "manifest.json"
VERDICTS_JSON = "verdicts.json"
DEFINITIONS_JSON = "definitions.json"
#: Digests of every file above and of each stored run's result.json; written last.
SEAL_JSON = "seal.json"
#: The experiment-level files the seal covers, in the order they are written.
EXPERIMENT_FILES = (EXPERIMENT_JSON, METRICS_CSV, DEFINITIONS_JSON, VERDICTS_JSON, MANIFEST_JSON)
RUNS = "runs"
RESULT_JSON = "result.json"
TRAJECTORY = "trajectory"          # runs/<key>/trajectory.npz + .json (Trajectory.save)
OUTPUT_LOG = "output.log"


def run_dir(experiment_dir: Path, key: str) -> Path:
    """``<experiment>/runs/<key>``."""
    return Path(experiment_dir) / RUNS / key


# --------------------------------------------------------------------------- columns

#: Columns after the metrics: the failure class (``permanent`` / ``environment``, empty for a
#: success), the controller kind, the sweep point, the run key, and the states the position
#: and angle metrics are about, as measured ("revolute.phi − π [rad]").
EXTRA_COLUMNS = ("failure_class", "kind", "sweep_index", "key", "position", "angle")
#: Prefix of the columns that hold a run's swept parameter values (``sweep.<path>``).
SWEEP_PREFIX = "sweep."
#: Columns that identify or describe a run rather than measure it.
NON_METRIC_COLUMNS = frozenset(ID_COLUMNS + EXTRA_COLUMNS)


def columns(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    """The header of ``metrics.csv`` for ``rows``: id columns, :data:`METRIC_COLUMNS`, other
    metric columns of the rows (sorted), extras, sorted sweep columns."""
    rows = list(rows)
    keys = {k for r in rows for k in r}
    sweep = sorted(k for k in keys if k.startswith(SWEEP_PREFIX))
    other = sorted(k for k in keys if k not in NON_METRIC_COLUMNS and k not in METRIC_COLUMNS
                   and not k.startswith(SWEEP_PREFIX))
    return list(ID_COLUMNS) + list(METRIC_COLUMNS) + other + list(EXTRA_COLUMNS) + sweep


def metric_columns(rows: Iterable[Mapping[str, Any]], definitions: Mapping[str, Any] | None = None) -> tuple[str, ...]:
    """The metric columns present in ``rows``: in the order of ``definitions`` (their
    ``order``), then any others in :data:`METRIC_COLUMNS` order, then alphabetically."""
    present: list[str] = []
    for r in rows:
        present += [k for k in r if k not in NON_METRIC_COLUMNS and not k.startswith(SWEEP_PREFIX)
                    and k not in present]
    defs = definitions or {}
    known = {c: i for i, c in enumerate(METRIC_COLUMNS)}

    def position(c: str) -> tuple:
        d = defs.get(c)
        order = d.get("order") if isinstance(d, dict) and isinstance(d.get("order"), int) else None
        return (order is None, order or 0, c not in known, known.get(c, 0), c)

    return tuple(sorted(present, key=position))


def row_order(row: Mapping[str, Any]) -> tuple:
    """The order of ``metrics.csv`` and of every list of runs: controller, scenario, sweep
    point, seed, key."""
    return (str(row["controller"]), str(row["scenario"]), int(row.get("sweep_index") or 0), row["seed"],
            str(row.get("key", "")))


# --------------------------------------------------------------------------- JSON

def encode_floats(obj: Any) -> Any:
    """``obj`` with every non-finite float written as ``{"float": "nan" | "inf" | "-inf"}``
    (strict JSON), recursively; tuples become lists."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return {"float": repr(obj)}
    if isinstance(obj, dict):
        return {k: encode_floats(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [encode_floats(v) for v in obj]
    return obj


def decode_floats(obj: Any) -> Any:
    """The inverse of :func:`encode_floats`: ``{"float": "inf"}`` back to ``inf``, recursively."""
    if isinstance(obj, dict):
        if set(obj) == {"float"} and isinstance(obj["float"], str):
            try:
                return float(obj["float"])
            except ValueError:
                return obj
        return {k: decode_floats(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [decode_floats(v) for v in obj]
    return obj


def as_stored(obj: Any) -> Any:
    """``obj`` exactly as it reads back from its file (numpy values, tuples and paths made
    plain JSON, non-finite floats encoded): what the digests are taken over."""
    return encode_floats(json.loads(json.dumps(obj, default=json_default)))


def json_bytes(obj: Any) -> bytes:
    """The stored form of a JSON file: :func:`as_stored`, indented, key-sorted, strict."""
    return (json.dumps(as_stored(obj), indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Create ``path``'s folder if needed, then write ``data`` atomically (a uniquely named
    temporary file in the same folder, fsynced, then ``os.replace``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write_file(path, data)


def atomic_write_json(path: Path, obj: Any) -> None:
    """:func:`json_bytes` of ``obj`` written atomically."""
    atomic_write_bytes(path, json_bytes(obj))


# --------------------------------------------------------------------------- CSV

#: First characters that make a spreadsheet read a cell as a formula (or strip it): a text
#: cell starting with one of them, or with the escape mark itself, is written after a "'".
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r", "'")


def format_value(v: Any) -> str:
    """The CSV text of a value: ``true``/``false``, floats as repr (exact round trip, ``nan``,
    ``inf``), integers as digits, text as is except that text starting with a formula
    character (:data:`FORMULA_STARTS`) is prefixed with ``'``, so a spreadsheet shows it as
    text (numbers are never prefixed: ``-0.5`` stays a number)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    text = "" if v is None else str(v)
    return "'" + text if text.startswith(FORMULA_STARTS) else text


def text_of_cell(cell: str) -> str:
    """The text a :func:`format_value` cell was written from (the ``'`` of an escaped text removed)."""
    return cell[1:] if cell.startswith("'") else cell


def metrics_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    """The text of ``metrics.csv``: :func:`columns`, rows in :func:`row_order`."""
    header = columns(rows)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in sorted(rows, key=row_order):
        w.writerow([format_value(r.get(c, "")) for c in header])
    return buf.getvalue()


def read_metrics_csv(path: Path) -> list[dict[str, str]]:
    """The rows of a ``metrics.csv`` as {column: text} (escaped text cells unescaped); numbers
    stay text (``float(cell)`` reads every metric cell, ``nan`` included)."""
    with Path(path).open(newline="", encoding="utf-8") as f:
        return [{k: text_of_cell(v) if isinstance(v, str) else v for k, v in row.items()}
                for row in csv.DictReader(f)]
