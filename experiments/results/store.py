"""Writing and reading the results of runs and experiments (the only code that does either).

Writing: :func:`store_run` stores one finished run (trajectory, ``output.log``, then its
sealed ``result.json``); :func:`lost_record` is the record of a run that was never stored;
:func:`write_experiment` writes the experiment-level files from the records of its runs and
seals them. Reading: :func:`load_run` gives a run's record when it verifies (the cache);
:func:`read_experiment` gives what a report or a comparison may show: the experiment's
files and its runs, each checked against the seal, with the damage named.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

from experiments.failures import ENVIRONMENT, classify_reason
from experiments.results import seal as sealing
from experiments.results.layout import (
    DEFINITIONS_JSON, EXPERIMENT_JSON, MANIFEST_JSON, METRICS_CSV, OUTPUT_LOG, RESULT_JSON, RUNS, SEAL_JSON,
    SWEEP_PREFIX, TRAJECTORY, VERDICTS_JSON, as_stored, atomic_write_bytes, atomic_write_json, decode_floats,
    metric_columns, metrics_csv,
)
from experiments.results.seal import Damage
from experiments.results.stats import undefined_reasons


class ResultsError(ValueError):
    """An experiment folder that cannot be shown: not results, or its experiment-level files
    damaged. The message names the folder, the file and the reason."""


# --------------------------------------------------------------------------- one run

def run_row(run: Mapping[str, Any], key: str, result: Mapping[str, Any]) -> dict[str, Any]:
    """The ``metrics.csv`` row of one run.

    run : the resolved run description (``experiments.config.expand_runs``)
    result : ``{"success", "failure_reason", "failure_class"?, "metrics": {column: float},
        "roles"?: {"position": label, "angle": label}}`` (what ``execute_run`` returns)
    """
    success = bool(result["success"])
    row = {
        "experiment": run["experiment"], "controller": run["controller"]["name"],
        "scenario": run["scenario"]["name"], "seed": run["seed"], "success": success,
        # one line in the table (the trajectory keeps the full text)
        "failure_reason": " ".join(str(result["failure_reason"]).split()),
    }
    row.update(result["metrics"])   # METRIC_COLUMNS, in that order, for every run of the runner
    row["failure_class"] = "" if success else (
        result.get("failure_class") or classify_reason(False, str(result["failure_reason"])))
    row.update({"kind": run["controller"]["kind"], "sweep_index": run["sweep"]["index"], "key": key})
    # the states the position/angle metrics are about, as measured: "revolute.phi − π [rad]"
    row.update({role: (result.get("roles") or {}).get(role, "") for role in ("position", "angle")})
    for path, value in run["sweep"]["values"].items():
        row[f"{SWEEP_PREFIX}{path}"] = value
    return row


def store_run(run_dir: Path, key: str, run: Mapping[str, Any], result: Mapping[str, Any]) -> dict:
    """Write a finished run into ``run_dir``: the trajectory, ``output.log`` (empty when the
    run printed nothing; what is already there when ``result`` has no ``output``), then the
    sealed ``result.json``, each atomically. Returns the record (non-finite floats as floats).

    result : what ``execute_run`` returns (``trajectory``, ``output``, ``design``,
        ``wall_time_s`` and the fields :func:`run_row` reads)
    """
    from experiments.capture import record_text

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    traj = result.get("trajectory")
    if traj is not None:
        traj.save(run_dir / TRAJECTORY)
    else:   # no stale trajectory of an earlier execution of this run under the new seal
        for name in sealing.TRAJECTORY_FILES:
            (run_dir / name).unlink(missing_ok=True)
    output = result.get("output")
    if output is not None or not (run_dir / OUTPUT_LOG).is_file():
        atomic_write_bytes(run_dir / OUTPUT_LOG, (output or "").encode())
    row = run_row(run, key, result)
    record = {
        "key": key, "run": run, "row": row, "design": result.get("design") or {},
        "wall_time_s": result.get("wall_time_s", 0.0), "has_trajectory": traj is not None,
        "output": record_text(output or ""), "failure_class": row["failure_class"] or None,
    }
    stored = sealing.seal(as_stored(record), run_dir)
    atomic_write_json(run_dir / RESULT_JSON, stored)
    return decode_floats(stored)


def lost_record(key: str, run: Mapping[str, Any], reason: str) -> dict:
    """The record of a run that was not stored (lost with its worker, not run): an
    ``environment`` failure, listed in the manifest, never cached."""
    from experiments.metrics import failed_metrics

    row = run_row(run, key, {"success": False, "failure_reason": reason, "failure_class": ENVIRONMENT,
                             "metrics": failed_metrics(tuple(run["constraints"].get("bounds") or ()))})
    return {"key": key, "run": run, "row": row, "design": {}, "wall_time_s": 0.0, "has_trajectory": False,
            "failure_class": ENVIRONMENT}


def load_run(run_dir: Path, key: str) -> tuple[dict | None, str | None]:
    """(record, None) for a stored run whose files verify, (None, None) for a run not stored
    yet, (None, reason) for a damaged one (:func:`experiments.results.seal.check_record`)."""
    stored, problem = sealing.read_stored(Path(run_dir) / RESULT_JSON)
    if stored is not None:
        problem = sealing.check_record(stored, Path(run_dir), key)
    if problem is not None:
        return None, problem
    return (None, None) if stored is None else (decode_floats(stored), None)


def failure_class(record: Mapping[str, Any]) -> str | None:
    """``permanent`` / ``environment`` for a failed run's record, None for a success."""
    row = record["row"]
    if row.get("success"):
        return None
    return record.get("failure_class") or row.get("failure_class") or classify_reason(
        False, row.get("failure_reason", ""))


def is_stored(record: Mapping[str, Any]) -> bool:
    """Whether ``record`` was written to disk (sealed), not made for a lost run."""
    return "integrity" in record


# --------------------------------------------------------------------------- one experiment

def manifest_runs(records: Sequence[Mapping[str, Any]], limits: Mapping[str, float | None]) -> list[dict]:
    """The ``runs`` list of ``manifest.json``: one entry per record, in the given order."""
    out = []
    for rec in records:
        row = rec["row"]
        out.append({"key": rec["key"], "controller": row["controller"], "kind": row["kind"],
                    "scenario": row["scenario"], "seed": row["seed"], "sweep_index": row["sweep_index"],
                    "sweep": dict(rec["run"]["sweep"]["values"]), "success": row["success"],
                    "failure_reason": row["failure_reason"], "failure_class": failure_class(rec),
                    "stored": is_stored(rec),
                    "trajectory": f"{RUNS}/{rec['key']}/{TRAJECTORY}" if rec.get("has_trajectory") else None,
                    "undefined": {k: v for k, v in undefined_reasons(dict(row), dict(limits)).items() if k in row}})
    return out


def manifest_designs(records: Sequence[Mapping[str, Any]]) -> dict[str, dict]:
    """Controller name -> its design (gains, poles, margins), from its first record with gains
    (controllers none of whose records holds a design are left out)."""
    designs: dict[str, dict] = {}
    for rec in records:
        row = rec["row"]
        name = row["controller"]
        if not rec["design"]:
            continue
        if name not in designs or (not designs[name].get("gains") and rec["design"].get("gains")):
            designs[name] = {"kind": row["kind"], "gains": {}, "poles": [], "margins": {}, **rec["design"]}
    return designs


def write_experiment(experiment_dir: Path, *, config: Mapping[str, Any], records: Sequence[Mapping[str, Any]],
                     limits: Mapping[str, float | None], definitions: Mapping[str, Any],
                     verdicts: Mapping[str, Any], provenance: Mapping[str, Any]) -> None:
    """Write the experiment-level files of ``experiment_dir`` and seal them with its runs.

    config : the resolved experiment (``ExperimentConfig.to_dict()``: ``name``, ``question``, ...)
    records : one record per run of the experiment (stored or lost), in plan order
    limits : ``force``, ``track``, ``angle`` (None = not configured), for the undefined reasons
    definitions, verdicts, provenance : the contents of ``definitions.json``, ``verdicts.json``
        and the manifest's ``provenance``

    The old seal goes first, the new one last, so a batch stopped in between leaves an
    experiment that reads as "not sealed" rather than one with mismatching digests.
    """
    d = Path(experiment_dir)
    (d / SEAL_JSON).unlink(missing_ok=True)
    atomic_write_json(d / EXPERIMENT_JSON, config)
    atomic_write_bytes(d / METRICS_CSV, metrics_csv([r["row"] for r in records]).encode())
    atomic_write_json(d / DEFINITIONS_JSON, definitions)
    atomic_write_json(d / VERDICTS_JSON, verdicts)
    atomic_write_json(d / MANIFEST_JSON, {
        "experiment": config["name"], "question": config.get("question", ""),
        "runs": manifest_runs(records, limits), "designs": manifest_designs(records),
        "provenance": provenance})
    sealing.seal_experiment(d, [r["key"] for r in records if is_stored(r)])


@dataclass(frozen=True)
class RunResult:
    """One run of an experiment as its verified results give it.

    seed : the seed (an integer)
    sweep_index, sweep : the sweep point and its values by path (0 and {} without a sweep)
    metrics : metric column -> float (NaN = undefined; ``undefined`` says why)
    failure_class : None for a success, else ``permanent`` or ``environment``
    stored : False for a run that was never stored (lost with its worker, not run)
    trajectory_path : the base path given to :meth:`cosim.Trajectory.load` (None if not saved)
    row : the ``metrics.csv`` row as stored (floats decoded)
    """

    key: str
    controller: str
    kind: str
    scenario: str
    seed: int
    success: bool
    failure_reason: str
    metrics: dict[str, float]
    trajectory_path: Path | None
    sweep_index: int = 0
    sweep: dict[str, Any] = field(default_factory=dict)
    undefined: dict[str, str] = field(default_factory=dict)
    failure_class: str | None = None
    stored: bool = True
    row: dict[str, Any] = field(default_factory=dict)

    @property
    def order(self) -> tuple:
        """The order of runs within a (controller, scenario): sweep point, then seed."""
        return (self.sweep_index, self.seed)

    @property
    def executed(self) -> bool:
        """False when the run never ran to a result of its own (an ``environment`` failure:
        lost, not run, interrupted, the machine's fault); such a run says nothing about the
        controller."""
        return self.failure_class != ENVIRONMENT

    def load_trajectory(self):
        """The run's :class:`cosim.Trajectory` (verified with the run), or None when not saved."""
        from cosim.trajectory import Trajectory

        return None if self.trajectory_path is None else Trajectory.load(self.trajectory_path)


@dataclass(frozen=True)
class StoredExperiment:
    """An experiment's results folder, verified (:func:`read_experiment`).

    config, manifest, definitions, verdicts : the JSON files as stored (non-finite floats as
        ``{"float": "inf"}``; :func:`~experiments.results.layout.decode_floats` turns them into floats)
    runs : the runs of ``manifest.json`` that verify, in its order
    metric_columns : the metric columns of the runs, in the definitions' order
    damaged : what did not verify: runs (left out of ``runs``) and ``metrics.csv`` (which no
        reader needs: the rows come from the sealed records)
    """

    path: Path
    config: dict[str, Any]
    manifest: dict[str, Any]
    definitions: dict[str, Any]
    verdicts: dict[str, Any]
    runs: tuple[RunResult, ...]
    metric_columns: tuple[str, ...]
    damaged: tuple[Damage, ...] = ()

    @property
    def name(self) -> str:
        return str(self.manifest.get("experiment") or self.config.get("name") or self.path.name)

    @property
    def rows(self) -> list[dict[str, Any]]:
        """The ``metrics.csv`` rows of the verified runs (floats decoded), in manifest order."""
        return [r.row for r in self.runs]


def _json_file(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_bytes())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: cannot be read as JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise ResultsError(f"{path}: expected a JSON object at the top level")
    return data


def _run_of(d: Path, entry: Mapping[str, Any], record: Mapping[str, Any] | None, columns) -> RunResult:
    row = decode_floats(dict(record["row"])) if record is not None else {}
    pick = (lambda k, default="": row.get(k, entry.get(k, default))) if row else \
        (lambda k, default="": entry.get(k, default))
    key = str(entry.get("key", ""))
    has_traj = bool(record.get("has_trajectory")) if record is not None else False
    failure = None if pick("success", False) is True else (
        (record or {}).get("failure_class") or entry.get("failure_class") or row.get("failure_class") or None)
    return RunResult(
        key=key, controller=str(pick("controller")), kind=str(pick("kind")), scenario=str(pick("scenario")),
        seed=int(pick("seed", 0)), success=pick("success", False) is True,
        failure_reason=str(pick("failure_reason") or ""),
        metrics={c: float(row.get(c, math.nan)) for c in columns},
        trajectory_path=d / RUNS / key / TRAJECTORY if has_traj else None,
        sweep_index=int(pick("sweep_index", 0) or 0),
        sweep=dict(entry.get("sweep") or {k[len(SWEEP_PREFIX):]: v for k, v in row.items()
                                          if k.startswith(SWEEP_PREFIX)}),
        undefined={str(k): str(v) for k, v in (entry.get("undefined") or {}).items()},
        failure_class=failure, stored=record is not None, row=row)


def read_experiment(path: Path) -> StoredExperiment:
    """Read and verify one experiment folder (the seal, the experiment-level files, each run).

    Raises :class:`ResultsError` when ``path`` is not an experiment folder, has no valid seal,
    or one of ``experiment.json``, ``definitions.json``, ``verdicts.json``, ``manifest.json``
    differs from its seal (nothing of it can then be shown). A damaged run (its
    ``result.json`` missing, edited or of another run, one of its files changed) is left out
    of ``runs`` and listed in ``damaged``; so is a damaged ``metrics.csv``.
    """
    d = Path(path)
    if not sealing.is_experiment_dir(d):
        raise ResultsError(f"{d}: not an experiment's results folder (no {SEAL_JSON}, {MANIFEST_JSON} or {RUNS}/)")
    checked = sealing.check_experiment(d, unsealed_runs=False)
    fatal = [x for x in checked.damaged if not x.key and x.path != METRICS_CSV]
    if fatal:
        raise ResultsError(f"{d / fatal[0].path}: {fatal[0].reason}")
    manifest = _json_file(d / MANIFEST_JSON)
    if not isinstance(manifest.get("runs"), list):
        raise ResultsError(f"{d / MANIFEST_JSON}: no 'runs' list")
    definitions = _json_file(d / DEFINITIONS_JSON)
    records = checked.records
    rows = [r["row"] for r in records.values()]
    columns = metric_columns(rows, definitions)
    damaged = {x.key: x for x in checked.damaged if x.key}
    runs = []
    for entry in manifest["runs"]:
        if not isinstance(entry, dict):
            raise ResultsError(f"{d / MANIFEST_JSON}: a run entry is not a JSON object")
        key = str(entry.get("key", ""))
        if key in damaged:
            damaged[key] = replace(damaged[key], controller=str(entry.get("controller", "")),
                                   scenario=str(entry.get("scenario", "")), seed=str(entry.get("seed", "")))
            continue
        if key in checked.sealed_runs:
            runs.append(_run_of(d, entry, records[key], columns))
        else:
            runs.append(_run_of(d, entry, None, columns))
    return StoredExperiment(path=d, config=_json_file(d / EXPERIMENT_JSON), manifest=manifest,
                            definitions=definitions, verdicts=_json_file(d / VERDICTS_JSON), runs=tuple(runs),
                            metric_columns=columns,
                            damaged=tuple(x for x in checked.damaged if not x.key) + tuple(damaged.values()))
