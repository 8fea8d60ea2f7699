"""One experiment's results folder, as the report shows it.

The folder is read and verified by :func:`experiments.results.read_experiment`, the one owner
of the results on disk: its seal, the experiment-level files, every run's ``result.json``
and files. An experiment whose ``experiment.json``, ``definitions.json``, ``verdicts.json``
or ``manifest.json`` does not match its seal (or that has no seal) has no report; a damaged
run (its ``result.json`` missing, edited or another run's, one of its files changed) is kept
out of :attr:`ExperimentResults.runs` (so out of every aggregate) and listed in
:attr:`ExperimentResults.damaged` with the file and the reason, as is a damaged
``metrics.csv`` (the report reads the rows from the sealed records, not from it).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments.results import Damage, RunResult, experiment_dirs, is_experiment_dir, read_experiment

#: One run of the matrix (:class:`experiments.results.RunResult`).
Run = RunResult

__all__ = ["ExperimentResults", "Run", "find_experiment_dirs", "is_experiment_dir", "load_experiment"]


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
    damaged: tuple[Damage, ...] = ()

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


def find_experiment_dirs(paths) -> list[Path]:
    """Experiment folders named by ``paths``: each is one, or a folder holding several.

    Raises ``ValueError`` naming the path when it does not exist or holds no experiment."""
    found: list[Path] = []
    for p in map(Path, paths):
        found.extend(experiment_dirs(p))
    return found


def load_experiment(path) -> ExperimentResults:
    """Read and verify one experiment folder into :class:`ExperimentResults`; raises
    ``ValueError`` (:class:`experiments.results.ResultsError`) naming the file when the
    experiment cannot be shown."""
    stored = read_experiment(Path(path))
    manifest, config = stored.manifest, stored.config
    return ExperimentResults(
        name=stored.name, path=stored.path,
        question=str(manifest.get("question") or config.get("question") or ""),
        config=config, runs=stored.runs, metric_columns=stored.metric_columns,
        designs=manifest.get("designs") or {}, provenance=manifest.get("provenance") or {},
        manifest=manifest, definitions=stored.definitions, verdicts=stored.verdicts, damaged=stored.damaged)
