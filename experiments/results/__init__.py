"""The results of experiments on disk: one owner for what is written, how it is sealed and read.

The batch runner writes through this package, the reports and the comparison of two result
sets read through it, and the verdicts rank with it; nothing else opens a results file.

Layout of an experiment ``E`` under a results folder ``OUT``::

    OUT/E/experiment.json    resolved configuration + "question" + "source"
         /metrics.csv        one row per run (layout.columns; text cells safe for spreadsheets)
         /definitions.json   metric definitions {column: {unit, doc, better, undefined, order}}
         /verdicts.json      requirements checked per scenario and controller, ranking
         /manifest.json      runs (with the reasons of undefined metrics), designs, provenance
         /seal.json          digests of the five files above and of every stored run's result.json
         /runs/<key>/trajectory.npz + trajectory.json, output.log
         /runs/<key>/result.json   the run's record: run description, metrics row, design,
                                   failure class, and the digests of its files (written last)

The parts: :mod:`~experiments.results.layout` (file names, columns, JSON and CSV forms),
:mod:`~experiments.results.seal` (digests, checks, ``verify``),
:mod:`~experiments.results.stats` (undefined reasons, quantiles, ties, ranks) and
:mod:`~experiments.results.store` (writing and reading runs and experiments).
"""

from experiments.results.layout import (
    DEFINITIONS_JSON, EXPERIMENT_FILES, EXPERIMENT_JSON, EXTRA_COLUMNS, MANIFEST_JSON, METRICS_CSV, OUTPUT_LOG,
    RESULT_JSON, RUNS, SEAL_JSON, SWEEP_PREFIX, VERDICTS_JSON, atomic_write_bytes, atomic_write_json, columns,
    decode_floats, encode_floats, format_value, metric_columns, metrics_csv, read_metrics_csv, row_order,
    text_of_cell,
)
from experiments.results.seal import (
    Damage, FolderCheck, NoResults, check_experiment, check_record, experiment_dirs, is_experiment_dir, verify,
)
from experiments.results.stats import (
    NO_SUCH_ROLE, NOT_CONFIGURED, NOT_SETTLED, QUANTILES, RUN_FAILED, TIE_RTOL, UNDEFINED_REASONS,
    objective_summary, quantile, rank, run_value, seed_spread, tied, undefined_reason, undefined_reasons,
)
from experiments.results.store import (
    ResultsError, RunResult, StoredExperiment, failure_class, is_stored, load_run, lost_record,
    read_experiment, run_row, store_run, write_experiment,
)

__all__ = [
    "DEFINITIONS_JSON", "EXPERIMENT_FILES", "EXPERIMENT_JSON", "EXTRA_COLUMNS", "MANIFEST_JSON", "METRICS_CSV",
    "OUTPUT_LOG", "RESULT_JSON", "RUNS", "SEAL_JSON", "SWEEP_PREFIX", "VERDICTS_JSON", "atomic_write_bytes",
    "atomic_write_json", "columns", "decode_floats", "encode_floats", "format_value", "metric_columns",
    "metrics_csv", "read_metrics_csv", "row_order", "text_of_cell",
    "Damage", "FolderCheck", "NoResults", "check_experiment", "check_record", "experiment_dirs",
    "is_experiment_dir", "verify",
    "NO_SUCH_ROLE", "NOT_CONFIGURED", "NOT_SETTLED", "QUANTILES", "RUN_FAILED", "TIE_RTOL", "UNDEFINED_REASONS",
    "objective_summary", "quantile", "rank", "run_value", "seed_spread", "tied", "undefined_reason",
    "undefined_reasons",
    "ResultsError", "RunResult", "StoredExperiment", "failure_class", "is_stored", "load_run", "lost_record",
    "read_experiment", "run_row", "store_run", "write_experiment",
]
