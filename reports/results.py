"""Reading one experiment's results folder as the experiments runner wrote it.

Layout (see the experiments README)::

    <experiment>/
      experiment.json   resolved config + "question" + "source"
      metrics.csv       one row per run
      manifest.json     runs (with the reason of each undefined metric), designs, provenance
      definitions.json  metric definitions {column: {unit, doc, better, undefined}}
      verdicts.json     requirements checked per scenario and controller, ranking
      runs/<key>/trajectory.npz + trajectory.json

Everything optional is read leniently: a missing manifest or design leaves an empty value that
the report shows as "n/a"; only a folder with neither ``metrics.csv`` nor ``manifest.json`` is
rejected.

A run is *damaged* when what is on disk is not what the runner wrote: a metrics.csv row with
the wrong number of fields, two rows for the same run, a trajectory listed but missing, or a
run folder whose ``result.json`` does not verify (its ``integrity`` block, the runner's seal:
truncated or changed files, an edited record) or disagrees with its metrics.csv row. A damaged
run is kept out of :attr:`ExperimentResults.runs` (so out of every aggregate) and listed in
:attr:`ExperimentResults.damaged` with the file and the reason.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cosim.trajectory import Trajectory

#: metrics.csv columns that identify a run rather than measure it.
ID_COLUMNS: tuple[str, ...] = (
    "experiment", "controller", "kind", "scenario", "seed", "key", "success", "failure_reason",
    "sweep_index", "position", "angle",
)
#: Prefix of metrics.csv columns that hold a run's swept parameter values (not metrics).
SWEEP_PREFIX = "sweep."


@dataclass(frozen=True)
class Run:
    """One run of the matrix: who, where, whether it succeeded, its metrics and trajectory path.

    ``metrics`` maps metric name -> float (NaN where missing or not a number);
    ``trajectory_path`` is the base path given to :meth:`Trajectory.load` (None if absent);
    ``sweep_index`` / ``sweep`` identify the draw of a sweep (0 / {} without a sweep).
    """

    key: str
    controller: str
    kind: str
    scenario: str
    seed: str
    success: bool
    failure_reason: str
    metrics: dict[str, float]
    trajectory_path: Path | None
    sweep_index: int = 0
    sweep: dict[str, Any] = field(default_factory=dict)
    undefined: dict[str, str] = field(default_factory=dict)

    @property
    def order(self) -> tuple:
        """Sort key: sweep draw, then seed (numeric seeds numerically)."""
        try:
            seed = (0, float(self.seed), self.seed)
        except ValueError:
            seed = (1, 0.0, self.seed)
        return (self.sweep_index, seed)

    def load_trajectory(self) -> Trajectory | None:
        """The run's :class:`Trajectory`, or None when it was not saved or cannot be read."""
        if self.trajectory_path is None:
            return None
        try:
            return Trajectory.load(self.trajectory_path)
        except Exception:  # noqa: BLE001 -- a truncated npz (BadZipFile), bad JSON, ...: not drawn
            return None


@dataclass(frozen=True)
class DamagedRun:
    """A run left out of the report because its stored results are damaged.

    ``file`` is the path (relative to the experiment folder) where the damage was found."""

    key: str
    controller: str
    scenario: str
    seed: str
    file: str
    reason: str


@dataclass(frozen=True)
class ExperimentResults:
    """Everything the report of one experiment shows, as read from its folder."""

    name: str
    path: Path
    question: str
    config: dict[str, Any]
    runs: tuple[Run, ...]
    metric_columns: tuple[str, ...]
    designs: dict[str, Any] = field(default_factory=dict)
    provenance: dict[str, Any] = field(default_factory=dict)
    manifest: dict[str, Any] = field(default_factory=dict)
    definitions: dict[str, Any] = field(default_factory=dict)
    verdicts: dict[str, Any] = field(default_factory=dict)
    damaged: tuple[DamagedRun, ...] = ()

    @property
    def controllers(self) -> tuple[str, ...]:
        """Controller names in the order of the config (else of first appearance)."""
        declared = [c.get("name") for c in self.config.get("controllers", []) if isinstance(c, dict)]
        seen = [r.controller for r in self.runs]
        return _ordered(declared, seen)

    @property
    def scenarios(self) -> tuple[str, ...]:
        """Scenario names in the order of the config (else of first appearance)."""
        declared = [s.get("name") for s in self.config.get("scenarios", []) if isinstance(s, dict)]
        seen = [r.scenario for r in self.runs]
        return _ordered(declared, seen)

    def kind_of(self, controller: str) -> str:
        for run in self.runs:
            if run.controller == controller and run.kind:
                return run.kind
        for c in self.config.get("controllers", []):
            if isinstance(c, dict) and c.get("name") == controller:
                return str(c.get("kind", ""))
        return ""

    def runs_of(self, controller: str | None = None, scenario: str | None = None) -> list[Run]:
        return [r for r in self.runs
                if (controller is None or r.controller == controller)
                and (scenario is None or r.scenario == scenario)]


def _ordered(declared, seen) -> tuple[str, ...]:
    present = set(seen)
    out = [d for d in declared if d in present]
    for s in seen:
        if s not in out:
            out.append(s)
    return tuple(out)


def is_experiment_dir(path: Path) -> bool:
    return (path / "metrics.csv").is_file() or (path / "manifest.json").is_file()


def find_experiment_dirs(paths) -> list[Path]:
    """Experiment folders named by ``paths``: each is one, or a folder holding several.

    Raises ``ValueError`` naming the path when it does not exist or holds no experiment.
    """
    found: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            raise ValueError(f"RESULTS_DIR {str(p)!r} is not a directory")
        if is_experiment_dir(p):
            found.append(p)
            continue
        children = sorted(c for c in p.iterdir() if c.is_dir() and is_experiment_dir(c))
        if not children:
            raise ValueError(
                f"RESULTS_DIR {str(p)!r} holds no experiment: expected metrics.csv or manifest.json "
                "in it or in its subfolders")
        found.extend(children)
    return found


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a JSON object at the top level")
    return data


def _to_float(text: Any) -> float:
    if text is None:
        return math.nan
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        return float(text)
    s = str(text).strip()
    if s == "":
        return math.nan
    try:
        return float(s)
    except ValueError:
        return math.nan


def _to_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    return str(value).strip().lower() in ("true", "1", "yes")


def read_metrics_csv(path: Path) -> tuple[list[dict[str, str]], tuple[str, ...]]:
    """Rows of ``metrics.csv`` as dicts of strings, and its metric columns (non-id, in order)."""
    if not path.is_file():
        return [], ()
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        reader = csv.DictReader(f)
        rows = []
        for row in reader:
            row["_line"] = str(reader.line_num)
            rows.append(row)
        columns = tuple(reader.fieldnames or ())
    return rows, tuple(c for c in columns if c not in ID_COLUMNS and not c.startswith(SWEEP_PREFIX))


def _row_problem(row: dict, n_columns: int) -> str | None:
    """Why a metrics.csv row cannot be used, or None (csv.DictReader puts missing fields as
    None and extra fields under the key None)."""
    if None in row:
        return f"line {row['_line']}: {n_columns + len(row[None])} fields, the header has {n_columns}"
    missing = [k for k, v in row.items() if v is None]
    if missing:
        return f"line {row['_line']}: {n_columns - len(missing)} fields, the header has {n_columns}"
    return None


def _same(a: Any, b: Any) -> bool:
    """Equal as numbers (NaN equals NaN: a failed run's metric)."""
    x, y = _to_float(a), _to_float(b)
    return (math.isnan(x) and math.isnan(y)) or x == y


def _digest(data: bytes) -> dict[str, Any]:
    return {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}


def _canonical(obj: Any) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True).encode()


def _check_sealed(run_dir: Path, record: dict) -> tuple[str, str] | None:
    """(file name, reason) where ``record``'s integrity block (the runner's seal: sha256 and
    size of each file of the run, of its row and of the rest of the record; see the
    experiments README) does not match what is on disk, else None. Records without a block
    (written before runs were sealed) are not checked."""
    block = record.get("integrity")
    if not isinstance(block, dict):
        return None
    files, row, rest = block.get("files"), block.get("row"), block.get("record")
    if not (isinstance(files, dict) and isinstance(row, dict) and isinstance(rest, dict)):
        return "result.json", "its integrity record is malformed"
    if _digest(_canonical(record.get("row"))) != row:
        return "result.json", "the metrics row differs from the one written (edited?)"
    body = {k: v for k, v in record.items() if k not in ("integrity", "row")}
    if _digest(_canonical(body)) != rest:
        return "result.json", "the record differs from the one written (edited?)"
    for name, want in sorted(files.items()):
        path = run_dir / name
        if not path.is_file():
            return name, f"{name} is missing"
        size = path.stat().st_size
        if not isinstance(want, dict) or size != want.get("size"):
            return name, f"{name} has {size} bytes, {want.get('size') if isinstance(want, dict) else '?'} were written"
        h = hashlib.sha256()
        with path.open("rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
        if h.hexdigest() != want.get("sha256"):
            return name, f"{name}: its sha256 differs from the one written (the file was changed)"
    return None


def _verify_run(root: Path, key: str, row: dict, metric_columns) -> tuple[str, str] | None:
    """(file, reason) when run ``key``'s folder does not verify against its result.json or
    its metrics.csv row, else None (folders without result.json are not checked)."""
    run_dir = root / "runs" / key
    rel = f"runs/{key}"
    path = run_dir / "result.json"
    if not path.is_file():
        return None
    try:
        stored = json.loads(path.read_bytes())
    except (OSError, ValueError) as exc:
        return f"{rel}/result.json", f"result.json cannot be read as JSON ({exc})"
    if not isinstance(stored, dict) or not isinstance(stored.get("row"), dict):
        return f"{rel}/result.json", "result.json holds no metrics row"
    if stored.get("key") not in (None, key):
        return f"{rel}/result.json", f"result.json belongs to run {stored.get('key')!r}"
    problem = _check_sealed(run_dir, stored)
    if problem is not None:
        return f"{rel}/{problem[0]}", problem[1]
    if row:
        written = stored["row"]
        for c in metric_columns:
            if c in written and not _same(row.get(c), _metric_value(written[c])):
                return "metrics.csv", (f"line {row.get('_line')}: {c} = {row.get(c)!r} differs from "
                                       f"{rel}/result.json ({_metric_value(written[c])!r})")
    return None


def _metric_value(v: Any) -> Any:
    if isinstance(v, dict) and set(v) == {"float"}:
        return v["float"]
    return v


def load_experiment(path) -> ExperimentResults:
    """Read one experiment folder into :class:`ExperimentResults`.

    Runs come from ``manifest.json`` joined with ``metrics.csv`` on the run ``key`` (or, for
    files without keys, on controller, scenario, seed and sweep index); a run present in only
    one of them is kept with what is known.
    """
    path = Path(path)
    if not is_experiment_dir(path):
        raise ValueError(f"{path}: not an experiment folder (no metrics.csv or manifest.json)")
    config = _read_json(path / "experiment.json")
    manifest = _read_json(path / "manifest.json")
    rows, metric_columns = read_metrics_csv(path / "metrics.csv")
    n_columns = _header_width(path / "metrics.csv")
    has_csv = (path / "metrics.csv").is_file()
    damaged: list[DamagedRun] = []
    good_rows: list[dict] = []
    for r in rows:
        problem = _row_problem(r, n_columns)
        if problem:
            damaged.append(DamagedRun(str(r.get("key") or ""), str(r.get("controller") or ""),
                                      str(r.get("scenario") or ""), str(r.get("seed") or ""),
                                      "metrics.csv", problem))
        else:
            good_rows.append(r)
    rows = good_rows
    lines_of: dict[Any, list[str]] = {}
    rows_of: dict[Any, list[int]] = {}
    for i, r in enumerate(rows):
        lines_of.setdefault(_row_id(r), []).append(r["_line"])
        rows_of.setdefault(_row_id(r), []).append(i)
    duplicated = {k: v for k, v in lines_of.items() if len(v) > 1}
    by_key = {str(r["key"]): i for i, r in enumerate(rows) if r.get("key")}
    by_id = {_identity(r): i for i, r in enumerate(rows)}

    runs: list[Run] = []
    ids: list[Any] = []
    used: set[int] = set()
    for entry in manifest.get("runs", []) or []:
        if not isinstance(entry, dict):
            continue
        i = by_key.get(str(entry.get("key") or ""), by_id.get(_identity(entry)))
        row = rows[i] if i is not None and i not in used else {}
        if row:   # a duplicated row is one run, not two
            used.update(rows_of[_row_id(row)])
        runs.append(_make_run(path, entry, row, metric_columns))
        ids.append(_row_id(row) if row else None)
    for i, row in enumerate(rows):
        if i not in used:
            used.update(rows_of[_row_id(row)])
            runs.append(_make_run(path, {}, row, metric_columns))
            ids.append(_row_id(row))

    kept: list[Run] = []
    for run, row_id in zip(runs, ids):
        row = rows[by_key[run.key]] if run.key in by_key else {}
        problem: tuple[str, str] | None = None
        if row_id in duplicated:
            problem = ("metrics.csv", f"lines {', '.join(duplicated[row_id])}: {len(duplicated[row_id])} "
                                      "rows for the same run")
        elif row_id is None and has_csv:
            problem = ("metrics.csv", "no usable row for this run of manifest.json")
        elif run.trajectory_path is None and _listed_trajectory(manifest, run.key):
            traj = _listed_trajectory(manifest, run.key)
            problem = (f"{traj}.npz", "the trajectory listed in manifest.json is missing")
        elif run.key:
            problem = _verify_run(path, run.key, row, metric_columns)
        if problem is None:
            kept.append(run)
        else:
            damaged.append(DamagedRun(run.key, run.controller, run.scenario, run.seed, *problem))
    runs = kept

    name = str(manifest.get("experiment") or config.get("name") or path.name)
    question = str(manifest.get("question") or config.get("question") or "")
    return ExperimentResults(
        name=name,
        path=path,
        question=question,
        config=config,
        runs=tuple(runs),
        metric_columns=metric_columns,
        designs=manifest.get("designs") or {},
        provenance=manifest.get("provenance") or {},
        manifest=manifest,
        definitions=_read_json(path / "definitions.json"),
        verdicts=_read_json(path / "verdicts.json"),
        damaged=tuple(damaged),
    )


def _header_width(path: Path) -> int:
    if not path.is_file():
        return 0
    with path.open(newline="", encoding="utf-8", errors="replace") as f:
        return len(next(csv.reader(f), []))


def _listed_trajectory(manifest: dict, key: str) -> str | None:
    for entry in manifest.get("runs", []) or []:
        if isinstance(entry, dict) and str(entry.get("key") or "") == key and entry.get("trajectory"):
            return str(entry["trajectory"])
    return None


def _row_id(row: dict) -> Any:
    """What names a metrics.csv row's run: its key, else its identity."""
    return ("key", str(row["key"])) if row.get("key") else _identity(row)


def _identity(record: dict) -> tuple[str, ...]:
    """(controller, scenario, seed, sweep index) as strings, the join key without run keys."""
    return (str(record.get("controller", "")), str(record.get("scenario", "")),
            str(record.get("seed", "")), str(record.get("sweep_index") or 0))


def _make_run(root: Path, entry: dict, row: dict, metric_columns) -> Run:
    def pick(name, default=""):
        value = entry.get(name, row.get(name, default))
        return default if value is None else value

    traj = entry.get("trajectory")
    traj_path = None
    if traj:
        candidate = root / str(traj)
        if candidate.with_suffix(".npz").is_file() or Path(str(candidate) + ".npz").is_file():
            traj_path = candidate
    if "success" in entry:
        success = _to_bool(entry["success"])
    else:
        success = _to_bool(row.get("success", False))
    sweep = entry.get("sweep") if isinstance(entry.get("sweep"), dict) else {
        k[len(SWEEP_PREFIX):]: v for k, v in row.items() if k.startswith(SWEEP_PREFIX)}
    try:
        sweep_index = int(float(pick("sweep_index", 0) or 0))
    except ValueError:
        sweep_index = 0
    return Run(
        key=str(pick("key")),
        controller=str(pick("controller")),
        kind=str(pick("kind")),
        scenario=str(pick("scenario")),
        seed=str(pick("seed")),
        success=success,
        failure_reason=str(pick("failure_reason")),
        metrics={c: _to_float(row.get(c)) for c in metric_columns},
        trajectory_path=traj_path,
        sweep_index=sweep_index,
        sweep=dict(sweep),
        undefined={str(k): str(v) for k, v in (entry.get("undefined") or {}).items()}
        if isinstance(entry.get("undefined"), dict) else {},
    )
