"""The seal of a results folder: digests of every file, written with it and checked before use.

Two levels, each a set of ``{"sha256", "size"}`` digests:

* **A run.** ``runs/<key>/result.json`` (written last, atomically) carries an ``integrity``
  block over every other file of its folder (``trajectory.npz``, ``trajectory.json`` when the
  run saved a trajectory, ``output.log`` always; what the folder holds besides, except
  dotfiles), over its metrics row and over the rest of the record::

      "integrity": {
        "files":  {"output.log": {"sha256": "...", "size": 0},
                   "trajectory.npz": {...}, "trajectory.json": {...}},
        "row":    {"sha256": "...", "size": 812},     canonical JSON of the metrics row
        "record": {"sha256": "...", "size": 9000}     canonical JSON of everything else
      }

* **An experiment.** ``seal.json`` (written after every other file of the experiment) holds
  the digests of ``experiment.json``, ``metrics.csv``, ``definitions.json``, ``verdicts.json``,
  ``manifest.json`` and of the ``result.json`` of each stored run::

      {"files": {"manifest.json": {...}, ...}, "runs": {"<key>": {...}}}

  A run of ``manifest.json`` without an entry in ``runs`` was never stored (lost with its
  worker, not run: its row says why).

:func:`check_record` checks a run (sizes first, then the sha256 of every file, the row and the
record); :func:`check_experiment` checks an experiment (its seal, each sealed file, each
sealed run, and the run folders the seal does not list: cache entries of other batches);
:func:`verify` checks a results folder or one experiment folder. Any difference — a truncated
or replaced file, an edited success flag, quantile or gain, a deleted ``result.json``, a
record of another run — is *damage*, named with the file and the reason. The digests guard
against accidents and quiet edits, not against someone who rewrites the seal too: there is
no secret in it. Digests are taken over the JSON form as stored (non-finite floats as
``{"float": "nan"}``), so a record read back verifies exactly.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.results.layout import (
    EXPERIMENT_FILES, OUTPUT_LOG, RESULT_JSON, RUNS, SEAL_JSON, atomic_write_json,
)

#: Files of a run folder the integrity block must cover when the run saved a trajectory.
TRAJECTORY_FILES = ("trajectory.npz", "trajectory.json")
#: Files of a run folder the integrity block must always cover (written even when empty).
ALWAYS_FILES = (OUTPUT_LOG,)
#: Keys every stored record must have.
RECORD_KEYS = ("key", "run", "row", "design", "has_trajectory", "integrity")
_CHUNK = 1 << 20


class NoResults(ValueError):
    """A folder given as results holds no experiment."""


def canonical(obj: Any) -> bytes:
    """Key-sorted compact JSON bytes (the form the digests are taken over)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True).encode()


def digest_bytes(data: bytes) -> dict[str, Any]:
    return {"sha256": hashlib.sha256(data).hexdigest(), "size": len(data)}


def digest_file(path: Path) -> dict[str, Any]:
    """``{"sha256", "size"}`` of a file, read in 1 MiB chunks."""
    h = hashlib.sha256()
    size = 0
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
            size += len(chunk)
    return {"sha256": h.hexdigest(), "size": size}


def check_file(path: Path, want: Any, name: str) -> str | None:
    """None when ``path`` has the digest ``want``, else the difference as a sentence naming ``name``."""
    if not isinstance(want, dict):
        return f"{name}: its digest in the seal is malformed"
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        return f"{name} is missing"
    except OSError as exc:
        return f"{name} cannot be read ({exc.strerror or exc})"
    if not path.is_file():
        return f"{name} is not a file"
    if size != want.get("size"):
        return f"{name} has {size} bytes, {want.get('size')} were written (truncated or replaced)"
    try:
        sha = digest_file(path)["sha256"]
    except OSError as exc:
        return f"{name} cannot be read ({exc.strerror or exc})"
    if sha != want.get("sha256"):
        return f"{name}: its sha256 differs from the one written (the file was changed)"
    return None


# --------------------------------------------------------------------------- one run

def _body(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("integrity", "row")}


def run_files(record: dict, run_dir: Path) -> list[str]:
    """The files of ``run_dir`` that ``record``'s seal covers: the required ones and every
    other regular file but ``result.json`` and dotfiles (temporary files), sorted."""
    required = set(ALWAYS_FILES) | (set(TRAJECTORY_FILES) if record.get("has_trajectory") else set())
    present = {p.name for p in run_dir.iterdir() if p.is_file() and not p.name.startswith(".")
               and p.name != RESULT_JSON} if run_dir.is_dir() else set()
    return sorted(required | present)


def seal(record: dict, run_dir: Path) -> dict:
    """``record`` (JSON-ready, as it will be stored) with its ``integrity`` block added."""
    block = {
        "files": {name: digest_file(run_dir / name) for name in run_files(record, run_dir)},
        "row": digest_bytes(canonical(record["row"])),
        "record": digest_bytes(canonical(_body(record))),
    }
    return {**record, "integrity": block}


def read_stored(path: Path) -> tuple[dict | None, str | None]:
    """(record as stored, None), (None, None) when there is no ``result.json``, or
    (None, reason) when it cannot be read as a JSON object."""
    try:
        text = path.read_bytes()
    except FileNotFoundError:
        return None, None
    except OSError as exc:
        return None, f"result.json cannot be read ({exc.strerror or exc})"
    try:
        record = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        return None, f"result.json is not valid JSON ({exc})"
    if not isinstance(record, dict):
        return None, "result.json does not hold a JSON object"
    return record, None


def check_record(record: dict, run_dir: Path, key: str | None = None) -> str | None:
    """None when the stored ``record`` and the files of ``run_dir`` are what was written,
    else the first difference found, as a sentence naming the file."""
    missing = [k for k in RECORD_KEYS if k not in record]
    if missing:
        what = "an integrity record (written before runs were sealed)" if missing == ["integrity"] else \
            ", ".join(repr(k) for k in missing)
        return f"result.json has no {what}"
    if key is not None and record["key"] != key:
        return f"result.json belongs to run {record['key']!r}, not {key!r}"
    block = record["integrity"]
    if not isinstance(block, dict) or not all(isinstance(block.get(k), dict) for k in ("files", "row", "record")):
        return "result.json: its integrity record is malformed"
    if not isinstance(record["row"], dict):
        return "result.json: 'row' is not a table"
    if digest_bytes(canonical(record["row"])) != block["row"]:
        return "result.json: the metrics row differs from the one written (edited?)"
    if digest_bytes(canonical(_body(record))) != block["record"]:
        return "result.json: the record differs from the one written (edited?)"
    required = set(ALWAYS_FILES) | (set(TRAJECTORY_FILES) if record["has_trajectory"] else set())
    if not required <= set(block["files"]):
        return (f"result.json: the integrity record lists {sorted(block['files'])}, "
                f"expected at least {sorted(required)}")
    for name, want in sorted(block["files"].items()):
        if not isinstance(name, str) or "/" in name or name.startswith("."):
            return f"result.json: the integrity record lists {name!r}, not a file of the run folder"
        problem = check_file(run_dir / name, want, name)
        if problem is not None:
            return problem
    return None


def sealed_bytes(record: dict) -> int:
    """Bytes of the files a stored record's seal covers (what checking it hashes)."""
    files = record.get("integrity", {}).get("files", {}) if isinstance(record.get("integrity"), dict) else {}
    return sum(f["size"] for f in files.values() if isinstance(f, dict) and isinstance(f.get("size"), int))


# --------------------------------------------------------------------------- one experiment

def seal_experiment(experiment_dir: Path, run_keys: list[str]) -> dict:
    """Write ``seal.json`` of ``experiment_dir`` over its experiment-level files (those that
    exist) and the ``result.json`` of each run in ``run_keys`` (the stored runs); returns it."""
    d = Path(experiment_dir)
    block = {
        "files": {name: digest_file(d / name) for name in EXPERIMENT_FILES if (d / name).is_file()},
        "runs": {key: digest_file(d / RUNS / key / RESULT_JSON) for key in sorted(run_keys)},
    }
    atomic_write_json(d / SEAL_JSON, block)
    return block


def read_seal(experiment_dir: Path) -> tuple[dict | None, str | None]:
    """(the experiment's seal, None), or (None, why it cannot be used)."""
    path = Path(experiment_dir) / SEAL_JSON
    try:
        data = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None, (f"{SEAL_JSON} is missing: these results were never sealed (written by an older "
                      "version, or by a batch that did not finish writing them); run the experiment again")
    except OSError as exc:
        return None, f"{SEAL_JSON} cannot be read ({exc.strerror or exc})"
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        return None, f"{SEAL_JSON} is not valid JSON ({exc})"
    if not (isinstance(data, dict) and isinstance(data.get("files"), dict) and isinstance(data.get("runs"), dict)):
        return None, f"{SEAL_JSON} is malformed (expected {{\"files\": {{...}}, \"runs\": {{...}}}})"
    return data, None


@dataclass(frozen=True)
class Damage:
    """Something of a results folder that is not what was written.

    path : the damaged file or run folder, relative to the experiment folder
        (``manifest.json``, ``runs/<key>/trajectory.npz``, ``runs/<key>``)
    reason : one sentence
    key : the run it belongs to ("" for an experiment-level file)
    controller, scenario, seed : the run's, when the manifest names it (else "")
    """

    path: str
    reason: str
    key: str = ""
    controller: str = ""
    scenario: str = ""
    seed: str = ""


def check_experiment_files(experiment_dir: Path, sealed: dict) -> list[Damage]:
    """The experiment-level files of ``experiment_dir`` that differ from ``sealed``, or exist
    without being sealed."""
    d = Path(experiment_dir)
    out = []
    for name in EXPERIMENT_FILES:
        if name in sealed["files"]:
            problem = check_file(d / name, sealed["files"][name], name)
            if problem is not None:
                out.append(Damage(name, problem.replace("the one written", "the one sealed")))
        elif (d / name).exists():
            out.append(Damage(name, f"{name} is not in {SEAL_JSON} (written after the experiment was sealed)"))
    return out


def check_run(experiment_dir: Path, key: str, want: Any | None) -> tuple[dict | None, Damage | None]:
    """(the stored record, None) when run ``key`` verifies (its ``result.json`` against the
    experiment's digest ``want`` when it is sealed, then its own seal), else (None, damage)."""
    run_dir = Path(experiment_dir) / RUNS / key
    rel = f"{RUNS}/{key}"
    path = run_dir / RESULT_JSON
    if want is not None:
        problem = check_file(path, want, RESULT_JSON)
        if problem is not None:
            return None, Damage(f"{rel}/{RESULT_JSON}", problem.replace("the one written", "the one sealed"), key)
    record, problem = read_stored(path)
    if record is None and problem is None:
        problem = "result.json is missing (the run never completed)"
    if problem is None:
        problem = check_record(record, run_dir, key)
    if problem is not None:
        first = problem.split(" ", 1)[0].split(":", 1)[0]
        where = f"{rel}/{first}" if first in (RESULT_JSON, *TRAJECTORY_FILES, *ALWAYS_FILES) else rel
        return None, Damage(where, problem, key)
    return record, None


@dataclass(frozen=True)
class Verified:
    """What checking one experiment folder found.

    records : {key: record as stored} of the runs that verify (sealed and other cache entries)
    sealed_runs : keys of the runs the seal lists (the experiment's stored runs)
    damaged : everything that does not verify
    hashed : bytes of files hashed
    """

    records: dict[str, dict]
    sealed_runs: frozenset[str]
    damaged: tuple[Damage, ...]
    hashed: int
    seal: dict | None


def check_experiment(experiment_dir: Path, *, unsealed_runs: bool = True) -> Verified:
    """Check an experiment folder: its seal, the sealed files and runs, and (with
    ``unsealed_runs``) every other run folder under ``runs/``."""
    d = Path(experiment_dir)
    sealed, problem = read_seal(d)
    damaged: list[Damage] = []
    records: dict[str, dict] = {}
    hashed = 0
    if problem is not None:
        damaged.append(Damage(SEAL_JSON, problem))
        sealed_runs: dict = {}
    else:
        damaged += check_experiment_files(d, sealed)
        hashed += sum(v.get("size", 0) for v in sealed["files"].values() if isinstance(v, dict)
                      and isinstance(v.get("size"), int))
        sealed_runs = sealed["runs"]
    keys = set(sealed_runs)
    if unsealed_runs and (d / RUNS).is_dir():
        keys |= {p.name for p in (d / RUNS).iterdir() if p.is_dir() and not p.name.startswith(".")}
    for key in sorted(keys):
        record, damage = check_run(d, key, sealed_runs.get(key))
        if damage is not None:
            damaged.append(damage)
        else:
            records[key] = record
            hashed += sealed_bytes(record)
    return Verified(records=records, sealed_runs=frozenset(sealed_runs), damaged=tuple(damaged), hashed=hashed,
                    seal=sealed)


def is_experiment_dir(path: Path) -> bool:
    """Whether ``path`` looks like an experiment's results folder (a seal, an experiment-level
    file or a ``runs`` folder in it)."""
    p = Path(path)
    return p.is_dir() and ((p / SEAL_JSON).exists() or (p / RUNS).is_dir()
                           or any((p / name).exists() for name in EXPERIMENT_FILES))


def experiment_dirs(path: Path) -> list[Path]:
    """The experiment folders of ``path``: itself when it is one, else its subfolders that are.

    Raises :class:`NoResults` naming ``path`` when it is not a folder or holds no experiment."""
    p = Path(path)
    if not p.is_dir():
        raise NoResults(f"{str(p)!r} is not a directory; allowed: a results folder written by "
                        "`python -m experiments run`, or one experiment folder of it")
    if is_experiment_dir(p):
        return [p]
    found = sorted(c for c in p.iterdir() if not c.name.startswith(".") and is_experiment_dir(c))
    if not found:
        raise NoResults(f"{str(p)!r} holds no results: no experiment folder ({SEAL_JSON}, manifest.json or "
                        f"{RUNS}/) in it or in its subfolders; allowed: a results folder written by "
                        "`python -m experiments run`, or one experiment folder of it")
    return found


@dataclass(frozen=True)
class FolderCheck:
    """What :func:`verify` found: experiments and runs checked, bytes hashed, and the damage
    as (path of the damaged file or run folder, reason)."""

    experiments: int
    runs: int
    hashed: int
    damaged: tuple[tuple[Path, str], ...]


def verify(path: Path) -> FolderCheck:
    """Check every experiment of the results folder ``path`` (or the one experiment folder
    ``path``): seals, sealed files, every run folder. Raises :class:`NoResults`."""
    dirs = experiment_dirs(path)
    runs = hashed = 0
    damaged: list[tuple[Path, str]] = []
    for d in dirs:
        v = check_experiment(d)
        runs += len(v.records) + sum(1 for x in v.damaged if x.key)
        hashed += v.hashed
        damaged += [(d / x.path, x.reason) for x in v.damaged]
    return FolderCheck(experiments=len(dirs), runs=runs, hashed=hashed, damaged=tuple(damaged))
