"""Integrity of a stored run: what ``result.json`` promises about its folder, checked on reuse.

``result.json`` (written last, atomically) carries an ``integrity`` block::

    "integrity": {
      "files":  {"trajectory.npz":  {"sha256": "...", "size": 123456},
                 "trajectory.json": {"sha256": "...", "size": 2345},
                 "output.log":      {...}},                when the run printed something
      "row":    {"sha256": "...", "size": 812},      canonical JSON of the metrics row
      "record": {"sha256": "...", "size": 9000}      canonical JSON of everything else
    }

Before a cached run is reused, :func:`check_record` compares each file's size, then its
sha256, and the digests of the row and the record, with what is on disk. Any difference —
a truncated or deleted trajectory, an edited metric, a missing row, a record of another
run — is *damage*: the run is run again, and the batch says which run and why. Digests are
taken over the JSON form as stored (non-finite floats as ``{"float": "nan"}``), so a record
read back verifies exactly.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

#: Files of a run folder covered by the integrity block when the run saved a trajectory.
TRAJECTORY_FILES = ("trajectory.npz", "trajectory.json")
#: Files covered when they exist (what the run printed, :mod:`experiments.capture`).
OPTIONAL_FILES = ("output.log",)
#: Keys every stored record must have.
RECORD_KEYS = ("key", "run", "row", "design", "has_trajectory", "integrity")
_CHUNK = 1 << 20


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


def _body(record: dict) -> dict:
    return {k: v for k, v in record.items() if k not in ("integrity", "row")}


def seal(record: dict, run_dir: Path) -> dict:
    """``record`` (JSON-ready, as it will be stored) with its ``integrity`` block added."""
    files = (TRAJECTORY_FILES if record.get("has_trajectory") else ()) + tuple(
        name for name in OPTIONAL_FILES if (run_dir / name).is_file())
    block = {
        "files": {name: digest_file(run_dir / name) for name in files},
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
    expected = set(TRAJECTORY_FILES) if record["has_trajectory"] else set()
    if not expected <= set(block["files"]) <= expected | set(OPTIONAL_FILES):
        return f"result.json: the integrity record lists {sorted(block['files'])}, expected {sorted(expected)}"
    for name, want in sorted(block["files"].items()):
        path = run_dir / name
        try:
            size = path.stat().st_size
        except FileNotFoundError:
            return f"{name} is missing"
        if size != want.get("size"):
            return f"{name} has {size} bytes, {want.get('size')} were written (truncated or replaced)"
        if digest_file(path)["sha256"] != want.get("sha256"):
            return f"{name}: its sha256 differs from the one written (the file was changed)"
    return None


def verify_folder(out: Path) -> tuple[int, int, list[tuple[Path, str]]]:
    """Check every stored run under the results folder ``out`` (``<out>/<experiment>/runs/*``):
    (runs checked, bytes of files hashed, [(run folder, reason) of the damaged ones])."""
    checked, hashed, damaged = 0, 0, []
    for run_dir in sorted(Path(out).glob("*/runs/*")):
        if not run_dir.is_dir():
            continue
        checked += 1
        record, problem = read_stored(run_dir / "result.json")
        if record is None and problem is None:
            problem = "result.json is missing (the run never completed)"
        if problem is None:
            problem = check_record(record, run_dir, run_dir.name)
            hashed += sum(f.get("size", 0) for f in record.get("integrity", {}).get("files", {}).values()
                          if isinstance(f, dict) and isinstance(f.get("size"), int))
        if problem is not None:
            damaged.append((run_dir, problem))
    return checked, hashed, damaged
