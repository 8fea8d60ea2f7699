"""The answer of an experiment, as text: the results' ``verdicts.json`` put into words.

Nothing is decided here: which controllers pass, how many runs miss a requirement, the worst
value and the ranking (with its ties) all come from ``verdicts.json``, written by the
experiments runner. This module only phrases them for the headline of a report and for the
verdict matrix of the index; the few extra numbers a sentence quotes (e.g. how long the cart
was off the track) are the cell means of the metrics table.
"""

from __future__ import annotations

import math
import re
from typing import Any, Mapping

from reports.display import fmt, special_float

#: Verdict order from worst to best (the index shows an experiment's worst scenario); runs
#: that never executed are not counted (``incomplete``: the executed ones all pass; ``not
#: run``: none executed).
VERDICT_ORDER = ("fail", "partial", "not run", "incomplete", "pass")
#: Metrics whose companion (time outside the bound) a failing ``viol_<c>_max`` sentence quotes.
WHAT_LEAVES = {"track": "off the track", "angle": "beyond the angle limit", "force": "force beyond the limit"}


def slug(text: str) -> str:
    """A fragment-safe id part: lower case, runs of other characters as one '-'."""
    return re.sub(r"[^a-z0-9]+", "-", str(text).lower()).strip("-") or "x"


def anchor(scenario: str, controller: str) -> str:
    """The id of a controller's row in a scenario's verdict table (the index links to it)."""
    return f"verdict-{slug(scenario)}--{slug(controller)}"


def number(value: Any) -> float:
    """A verdicts.json number (``{"float": "inf"}`` for non-finite ones) as a float."""
    special = special_float(value)
    if special is not None:
        return special
    if isinstance(value, bool):
        return float(value)
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def value_text(value: Any, unit: str = "") -> str:
    """A value with its unit; +∞ reads "never settled"."""
    v = number(value)
    if v == math.inf:
        return "∞ (never settled)"
    text = fmt(v)
    return f"{text} {unit}".strip() if text != "n/a" and unit else text


def bound_text(bound: Mapping[str, Any], unit: str = "") -> str:
    """``{"max": 3}`` → "≤ 3 s", ``{"min": a, "max": b}`` → "a … b s", success → "every run"."""
    if "equals" in bound:
        return "every run succeeds" if bound["equals"] is True else f"= {bound['equals']}"
    u = f" {unit}" if unit else ""
    if "min" in bound and "max" in bound:
        return f"{fmt(number(bound['min']))} … {fmt(number(bound['max']))}{u}"
    if "max" in bound:
        return f"≤ {fmt(number(bound['max']))}{u}"
    if "min" in bound:
        return f"≥ {fmt(number(bound['min']))}{u}"
    return "n/a"


def _miss_text(name: str, req: Mapping[str, Any], check: Mapping[str, Any], n: int, unit: str,
               extra: Mapping[str, float]) -> str:
    """Why a controller misses one requirement, e.g. "viol_track_max ≤ 0.001 m: missed in 3/3
    runs, worst 0.03906 m (off the track 0.66 s)"."""
    missed = int(check.get("fail", 0))
    undefined = int(check.get("undefined", 0))
    if name == "success":
        reasons = list(check.get("reasons", []))
        first = f" ({reasons[0]}" + (f"; +{len(reasons) - 1} other reason(s)" if len(reasons) > 1 else "") + ")" \
            if reasons else ""
        return f"run failed in {missed}/{n} runs{first}"
    parts = [f"{name} {bound_text(req, unit)}: missed in {missed}/{n} runs" if missed else f"{name} {bound_text(req, unit)}"]
    if missed:
        parts.append(f"worst {value_text(check.get('worst'), unit)}")
    if "settled" in check:
        parts.append(f"{int(check['settled'])}/{n} settled")
    if undefined:
        why = ", ".join(f"{k} {v}" for k, v in (check.get("undefined_reasons") or {}).items())
        parts.append(f"{undefined}/{n} not evaluated ({why})")
    c = name.split("_")[1] if name.startswith("viol_") and name.endswith("_max") else None
    if missed and c in WHAT_LEAVES and math.isfinite(extra.get(f"viol_{c}_time", math.nan)):
        parts.append(f"{WHAT_LEAVES[c]} {fmt(extra[f'viol_{c}_time'])} s on average")
    return ", ".join(parts)


def headline(verdicts: Mapping[str, Any], units: Mapping[str, str], colors: Mapping[str, str],
             cell_means: Mapping[tuple[str, str, str], float]) -> dict[str, Any]:
    """The headline's data from ``verdicts.json``.

    Returns ``{"available", "objective", "objective_unit", "requirements": [{name, text}],
    "scenarios": [{scenario, answer, ranking: [[{name, value}]], rows: [...]}]}``; each row is
    one controller with its verdict, one cell per requirement (passing runs of all, worst
    value) and the objective's median, and ``misses``: a sentence per missed requirement.
    ``cell_means[(metric, controller, scenario)]`` supplies the extra numbers of a sentence.
    """
    if not verdicts or not isinstance(verdicts.get("scenarios"), list):
        return {"available": False}
    reqs = verdicts.get("requirements") or {}
    objective = str(verdicts.get("objective", ""))
    ounit = units.get(objective, "")
    requirements = [{"name": k, "text": bound_text(v, units.get(k, "")) if isinstance(v, dict) else str(v)}
                    for k, v in reqs.items()]
    scenarios = []
    for sc in verdicts["scenarios"]:
        s = str(sc.get("scenario", ""))
        entries = {str(e.get("controller")): e for e in sc.get("controllers", [])}
        rows = []
        for name, e in entries.items():
            n = int(e.get("runs", 0))
            checks = e.get("requirements") or {}
            extra = {m: cell_means.get((m, name, s), math.nan) for m in ("viol_track_time", "viol_angle_time",
                                                                       "viol_force_time")}
            cells, misses = [], []
            for r in requirements:
                ch = checks.get(r["name"], {})
                ok = int(ch.get("pass", 0))
                text = f"{ok}/{n}"
                if r["name"] != "success" and "worst" in ch:
                    text += f" · worst {value_text(ch.get('worst'), units.get(r['name'], ''))}"
                if "settled" in ch:
                    text += f" · {int(ch['settled'])}/{n} settled"
                if ch.get("undefined"):
                    text += f" · {int(ch['undefined'])} n/e"
                cells.append({"text": text, "ok": ok == n})
                if ok < n:
                    misses.append(_miss_text(r["name"], reqs.get(r["name"], {}), ch, n, units.get(r["name"], ""), extra))
            obj = e.get("objective") or {}
            med = number(obj.get("median"))
            obj_text = value_text(med, ounit)
            if int(obj.get("n", 0)) >= 5:
                obj_text += f" [{fmt(number(obj.get('q05')))}–{fmt(number(obj.get('q95')))}]"
            rows.append({"controller": name, "verdict": str(e.get("verdict", "n/a")), "rank": e.get("rank"),
                         "passing": f"{int(e.get('runs_passing', 0))}/{n}", "cells": cells, "misses": misses,
                         "objective": obj_text, "anchor": anchor(s, name), "color": colors.get(name, "#999")})
        ranking = []
        for group in sc.get("ranking") or []:
            ranking.append([{"name": c, "value": value_text((entries.get(c, {}).get("objective") or {}).get("median"),
                                                            ounit)} for c in group])
        scenarios.append({"scenario": s, "rows": rows, "ranking": ranking,
                          "answer": _answer(sc, entries, objective, ounit)})
    return {"available": True, "objective": objective, "objective_unit": ounit, "requirements": requirements,
            "scenarios": scenarios}


def _answer(sc: Mapping[str, Any], entries: Mapping[str, Any], objective: str, unit: str) -> str:
    """One or two sentences: who passes every requirement and who is best among them, and
    how many runs never executed (so could not count)."""
    missing = sum(int(e.get("not_executed", 0)) for e in entries.values())
    text = _passing_text(sc, entries, objective, unit)
    if missing:
        reasons = [r for e in entries.values() for r in e.get("not_executed_reasons", [])]
        text += (f" {missing} run(s) never executed and are not counted"
                 + (f" ({reasons[0]})" if reasons else "") + "; run the batch again to complete them.")
    return text


def _passing_text(sc: Mapping[str, Any], entries: Mapping[str, Any], objective: str, unit: str) -> str:
    passing = [str(c) for c in sc.get("passing", [])]
    ranking = sc.get("ranking") or []
    if not passing:
        order = [c for c in sc.get("by_pass_rate", entries) if c in entries]
        rates = ", ".join(f"{c} {entries[c].get('runs_passing', 0)}/{entries[c].get('runs', 0)}" for c in order[:4])
        return ("No controller meets every requirement in every run." +
                (f" Runs meeting all: {rates}." if rates else ""))
    names = ", ".join(passing)
    if len(passing) == len(entries):
        text = f"All {len(passing)} controllers pass every requirement in every run."
    else:
        text = f"Only {names} pass{'es' if len(passing) == 1 else ''} every requirement in every run."
    if len(passing) > 1 and ranking:
        best = ranking[0]
        med = value_text((entries[best[0]].get("objective") or {}).get("median"), unit)
        if len(best) > 1:
            text += f" Best on {objective}: {' = '.join(best)} (tied, {med})."
        else:
            text += f" Best on {objective}: {best[0]} ({med})"
            if len(ranking) > 1:
                nxt = ranking[1][0]
                text += f", then {' = '.join(ranking[1])} " \
                        f"({value_text((entries[nxt].get('objective') or {}).get('median'), unit)})"
            text += "."
    return text


def index_cell(verdicts: Mapping[str, Any], controller: str, href: str, units: Mapping[str, str]) -> dict[str, Any] | None:
    """The index matrix cell of ``controller`` in one experiment: ``pass`` when it passes in
    every scenario, ``fail`` when it fails in every one, else ``partial``; the decisive number
    of its worst scenario (the objective's median for a pass, else the worst value of the
    requirement most runs miss) and the link to that scenario's row."""
    worst = None
    seen = set()
    for sc in verdicts.get("scenarios") or []:
        for e in sc.get("controllers") or []:
            if e.get("controller") != controller:
                continue
            v = str(e.get("verdict"))
            seen.add(v)
            rank = VERDICT_ORDER.index(v) if v in VERDICT_ORDER else -1
            if worst is None or rank < worst[0]:
                worst = (rank, v, sc, e)
    if worst is None:
        return None
    _, v, sc, e = worst
    overall = _overall(seen)
    d = e.get("decisive") or {}
    name = str(d.get("name", ""))
    if d.get("kind") == "not_executed":
        text = f"{e.get('not_executed', e.get('runs', 0))}/{e.get('runs', 0)} runs never executed"
    elif d.get("kind") == "requirement":
        text = f"{name}: {value_text(d.get('value'), units.get(name, ''))}" if name != "success" else \
            f"{e.get('runs', 0) - e.get('runs_passing', 0)}/{e.get('runs', 0)} runs failed"
        text += f" ({e.get('runs_passing', 0)}/{e.get('runs', 0)} pass)"
    else:
        text = f"{name} {value_text(d.get('value'), units.get(name, ''))}"
        if e.get("rank") is not None:
            text = f"#{e['rank']} · " + text
    if len(verdicts.get("scenarios") or []) > 1:
        text += f" in {sc.get('scenario', '')}"
    return {"verdict": overall, "text": text, "href": f"{href}#{anchor(str(sc.get('scenario', '')), controller)}"}


def _overall(seen: set[str]) -> str:
    """One verdict over the scenarios: the common one, ``incomplete`` for passes some of
    which are incomplete, ``fail`` when no scenario has a passing run, else ``partial``."""
    if len(seen) == 1:
        return next(iter(seen))
    if seen <= {"pass", "incomplete"}:
        return "incomplete"
    if seen <= {"fail", "not run"}:
        return "fail"
    return "partial"
