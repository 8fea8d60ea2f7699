"""What differs between the two sides of a comparison, from what each results folder recorded.

Three kinds of difference, each a list of :class:`Difference` rows:

* :func:`config_changes`: the resolved experiment file (``experiment.json``) key by key, lists of
  named tables (controllers, scenarios) matched by their ``name``;
* :func:`design_changes`: the designs of ``manifest.json`` (parameters, gains, poles, margins)
  per controller, key by key;
* :func:`provenance_changes`: the code (git commit, uncommitted changes, the sources' sha256),
  each FMU's sha256 and generation tool, Python and the package versions.

Numbers are equal when they agree to :data:`NUMBER_RTOL` relative (a gain recomputed by the
same code on another machine may differ in its last bits); a list of numbers (a gain, a pole
set) is one value, shown whole when any element differs. Nothing is judged here: these rows
explain a change, the verdicts judge it.
"""

from __future__ import annotations

import hashlib
import json
import math
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping

from reports.display import fmt, matrix_text, special_float
from reports.results import ExperimentResults

#: Relative tolerance under which two recorded numbers are the same.
NUMBER_RTOL = 1e-9
#: Largest modelDescription.xml read from an FMU to find its generation tool [bytes].
MODEL_DESCRIPTION_MAX_BYTES = 16 << 20


class _Missing:
    """A key present on one side only."""

    def __repr__(self) -> str:
        return "MISSING"


MISSING = _Missing()


@dataclass(frozen=True)
class Difference:
    """One value that differs: ``key`` (a dotted path, e.g. ``controllers["MPC"].params.horizon``),
    the value on each side (:data:`MISSING` when absent) and the experiments it concerns
    (empty for the whole side)."""

    key: str
    before: Any
    after: Any
    experiments: tuple[str, ...] = ()

    def to_json(self) -> dict[str, Any]:
        return {"key": self.key, "before": _plain(self.before), "after": _plain(self.after),
                "experiments": list(self.experiments)}

    @property
    def before_text(self) -> str:
        return value_text(self.before)

    @property
    def after_text(self) -> str:
        return value_text(self.after)


def _plain(value: Any) -> Any:
    return None if value is MISSING else value


def value_text(value: Any) -> str:
    """A recorded value as the page shows it: "—" when absent, numbers to 4 digits, lists of
    numbers as bracketed rows, anything else as compact JSON."""
    if value is MISSING:
        return "—"
    special = special_float(value)
    if special is not None:
        return "∞" if special == math.inf else "−∞" if special == -math.inf else "NaN"
    if value is None:
        return "null"
    if isinstance(value, bool) or isinstance(value, str):
        return str(value).lower() if isinstance(value, bool) else value
    if isinstance(value, (int, float)):
        return fmt(value, 6)
    if isinstance(value, list) and _numeric(value):
        return matrix_text(value)
    return json.dumps(value, ensure_ascii=False, sort_keys=True, default=str)


def _number(value: Any) -> float | None:
    special = special_float(value)
    if special is not None:
        return special
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return None


def _numeric(value: Any) -> bool:
    """Whether ``value`` is a (nested) list of numbers."""
    if isinstance(value, list):
        return bool(value) and all(_numeric(v) for v in value)
    return _number(value) is not None


def same_value(a: Any, b: Any) -> bool:
    """Equal as recorded values: numbers within :data:`NUMBER_RTOL` (NaN equals NaN), lists
    element by element, anything else by ==."""
    x, y = _number(a), _number(b)
    if x is not None and y is not None:
        if math.isnan(x) or math.isnan(y):
            return math.isnan(x) and math.isnan(y)
        if math.isinf(x) or math.isinf(y):
            return x == y
        return math.isclose(x, y, rel_tol=NUMBER_RTOL, abs_tol=1e-300)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same_value(u, v) for u, v in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict) and not (special_float(a) or special_float(b)):
        return a.keys() == b.keys() and all(same_value(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def _named(items: Any) -> dict[str, Any] | None:
    """A list of tables that each carry a distinct string ``name``, keyed by it; else None."""
    if not isinstance(items, list) or not items:
        return None
    if not all(isinstance(i, dict) and isinstance(i.get("name"), str) for i in items):
        return None
    names = [i["name"] for i in items]
    return {n: i for n, i in zip(names, items)} if len(set(names)) == len(names) else None


def diff_tree(before: Any, after: Any, prefix: str = "") -> list[tuple[str, Any, Any]]:
    """The leaves of two JSON trees that differ, as (key path, before, after), in the order
    of ``before`` then the keys only ``after`` has. Tables recurse, lists of named tables are
    matched by name (``controllers["LQR"]``), every other list is one value."""
    if isinstance(before, dict) and isinstance(after, dict) and not (special_float(before) or special_float(after)):
        out = []
        for k in list(before) + [k for k in after if k not in before]:
            key = f"{prefix}.{k}" if prefix else str(k)
            out += diff_tree(before.get(k, MISSING), after.get(k, MISSING), key)
        return out
    named_b, named_a = _named(before), _named(after)
    if named_b is not None and named_a is not None:
        out = []
        for n in list(named_b) + [n for n in named_a if n not in named_b]:
            out += diff_tree(named_b.get(n, MISSING), named_a.get(n, MISSING), f"{prefix}[{json.dumps(n)}]")
        return out
    if before is MISSING or after is MISSING:
        return [] if before is after else [(prefix, before, after)]
    return [] if same_value(before, after) else [(prefix, before, after)]


#: experiment.json keys that say where a file was, not what it asked for.
_CONFIG_WHERE = ("source",)


def config_changes(base: ExperimentResults, candidate: ExperimentResults) -> list[Difference]:
    """The experiment file's changes, key by key (the resolved configuration of each side's
    ``experiment.json``; the file's own path is a provenance fact, not a change)."""
    b = {k: v for k, v in base.config.items() if k not in _CONFIG_WHERE}
    a = {k: v for k, v in candidate.config.items() if k not in _CONFIG_WHERE}
    return [Difference(k, x, y, (base.name,)) for k, x, y in diff_tree(b, a)]


def design_changes(base: ExperimentResults, candidate: ExperimentResults) -> list[Difference]:
    """Per controller on both sides, what its recorded design changed: parameters, gains,
    poles, margins (``manifest.json`` designs)."""
    out = []
    for name in [c for c in base.designs if c in candidate.designs]:
        for k, x, y in diff_tree(base.designs[name], candidate.designs[name], json.dumps(name)):
            out.append(Difference(k, x, y, (base.name,)))
    return out


def _fmu_facts(results: ExperimentResults) -> dict[str, Any]:
    """{"name", "sha256", "generation_tool"} of the FMU an experiment ran on."""
    fmu = results.provenance.get("fmu") if isinstance(results.provenance.get("fmu"), dict) else {}
    path = str(fmu.get("path") or "")
    sha = fmu.get("sha256")
    tool = fmu.get("generation_tool")
    if not tool and path:   # results written before the provenance recorded it
        tool = generation_tool(Path(path), sha)
    return {"name": Path(path).name if path else None, "sha256": sha, "generation_tool": tool}


def generation_tool(path: Path, sha256: str | None) -> str | None:
    """The ``generationTool`` of the FMU at ``path`` when it is still the file that ran (its
    sha256 is the recorded one), else None. Reads modelDescription.xml only, at most
    :data:`MODEL_DESCRIPTION_MAX_BYTES`, and never loads the FMU's binary."""
    if not sha256 or not path.is_file():
        return None
    import xml.etree.ElementTree as ElementTree

    try:
        h = hashlib.sha256()
        with path.open("rb") as f:
            while chunk := f.read(1 << 20):
                h.update(chunk)
        if h.hexdigest() != sha256:
            return None
        with zipfile.ZipFile(path) as z:
            info = z.getinfo("modelDescription.xml")
            if info.file_size > MODEL_DESCRIPTION_MAX_BYTES:
                return None
            with z.open(info) as f:
                text = f.read(MODEL_DESCRIPTION_MAX_BYTES + 1)
        root = ElementTree.fromstring(text)
    except (OSError, KeyError, zipfile.BadZipFile, ElementTree.ParseError, ValueError):
        return None
    tool = root.get("generationTool")
    return str(tool) if tool else None


def side_facts(experiments: Mapping[str, ExperimentResults]) -> dict[str, dict[str, Any]]:
    """Per experiment the provenance facts compared: commit, uncommitted changes, code
    version, Python, machine, package versions and the FMU."""
    out = {}
    for name, res in experiments.items():
        prov = res.provenance
        out[name] = {
            "git_commit": prov.get("git_commit"),
            "git_dirty": prov.get("git_dirty"),
            "code_version": prov.get("code_version"),
            "python": prov.get("python"),
            "machine": (prov.get("machine") or {}).get("node") if isinstance(prov.get("machine"), dict) else None,
            "packages": dict(prov.get("packages") or {}),
            "fmu": _fmu_facts(res),
        }
    return out


def _flat_facts(facts: Mapping[str, Any]) -> dict[str, Any]:
    flat = {k: v for k, v in facts.items() if k not in ("packages", "fmu")}
    fmu = facts.get("fmu") or {}
    label = fmu.get("name") or "FMU"
    flat[f"{label} sha256"] = fmu.get("sha256")
    flat[f"{label} generation tool"] = fmu.get("generation_tool")
    for pkg, version in sorted((facts.get("packages") or {}).items()):
        flat[f"package {pkg}"] = version
    return flat


#: Fact labels as the page names them.
FACT_LABELS = {"git_commit": "code commit", "git_dirty": "uncommitted changes",
               "code_version": "code version (sha256 of the sources)", "python": "Python",
               "machine": "machine"}


def provenance_changes(base: Mapping[str, Mapping[str, Any]], candidate: Mapping[str, Mapping[str, Any]]
                       ) -> list[Difference]:
    """The provenance facts (:func:`side_facts`) that differ, over the experiments of both
    sides; a difference shared by every such experiment is one row with ``experiments`` empty."""
    common = [e for e in base if e in candidate]
    rows: dict[tuple[str, str, str], list[str]] = {}
    values: dict[tuple[str, str, str], tuple[Any, Any]] = {}
    order: list[tuple[str, str, str]] = []
    for e in common:
        b, a = _flat_facts(base[e]), _flat_facts(candidate[e])
        for k in list(b) + [k for k in a if k not in b]:
            x, y = b.get(k, MISSING), a.get(k, MISSING)
            if same_value(x, y):
                continue
            ident = (k, json.dumps(_plain(x), default=str), json.dumps(_plain(y), default=str))
            if ident not in rows:
                rows[ident], values[ident] = [], (x, y)
                order.append(ident)
            rows[ident].append(e)
    out = []
    for ident in order:
        names = rows[ident]
        label = FACT_LABELS.get(ident[0], ident[0])
        out.append(Difference(label, *values[ident], () if len(names) == len(common) else tuple(names)))
    return out


def union(first: Iterable[str], second: Iterable[str]) -> list[str]:
    """The names of ``first`` in order, then those only ``second`` has."""
    out = list(dict.fromkeys(first))
    out += [n for n in dict.fromkeys(second) if n not in out]
    return out
