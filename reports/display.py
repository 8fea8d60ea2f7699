"""Turning numbers, matrices and nested JSON into the text a report shows.

Every function returns plain text; the Jinja2 templates escape it. Non-finite numbers show as
"n/a" (or ∞ where the results say so), never as "nan".
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


#: The mark of each reason an undefined metric has (reports.aggregate): distinct, so a reader
#: never takes "never settled" for "no limit configured".
UNDEFINED_MARKS = {"not settled": "∞", "not configured": "—", "run failed": "✕", "no such role": "∅"}


def fmt(value: Any, digits: int = 4) -> str:
    """A number with ``digits`` significant digits, or "n/a" when it is not a finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        return "n/a"
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"


def percent(fraction: float) -> str:
    """|fraction| as a percentage: whole percent from 10 %, two significant digits below,
    "< 0.01 %" for smaller differences."""
    p = abs(fraction) * 100
    if p < 0.01:
        return "< 0.01 %"
    return f"{p:.0f} %" if p >= 10 else f"{p:.2g} %"


def special_float(value: Any) -> float | None:
    """The results' JSON spelling of a non-finite number, ``{"float": "inf"}``, as a float;
    None for anything else."""
    if isinstance(value, dict) and set(value) == {"float"}:
        try:
            return float(value["float"])
        except (TypeError, ValueError):
            return None
    return None


def matrix_text(value: Any) -> str:
    """A gain or other numeric array as bracketed rows of 4-significant-digit numbers."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return json.dumps(value, default=str)
    if arr.ndim == 0:
        return fmt(arr)
    arr = np.atleast_2d(arr)
    if arr.ndim > 2:
        return json.dumps(value, default=str)
    return "\n".join("[" + ", ".join(fmt(v) for v in row) + "]" for row in arr)


def complex_text(p: complex) -> str:
    """A pole as "re" or "re ± |im|j"."""
    if abs(p.imag) < 1e-12 * max(1.0, abs(p.real)):
        return fmt(p.real)
    return f"{fmt(p.real)} {'+' if p.imag >= 0 else '−'} {fmt(abs(p.imag))}j"


def poles_array(value: Any) -> np.ndarray | None:
    """Poles given as ``[[re, im], ...]`` (or real numbers) as a complex array; None if absent
    or malformed."""
    if not isinstance(value, list) or not value:
        return None
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
    if arr.ndim == 2 and arr.shape[1] == 2:
        return arr[:, 0] + 1j * arr[:, 1]
    if arr.ndim == 1:
        return arr.astype(complex)
    return None


def flatten(d: Any, prefix: str = "") -> list[tuple[str, str]]:
    """Nested dicts as (dotted key, text) rows: numbers formatted, lists as matrices."""
    rows: list[tuple[str, str]] = []
    if not isinstance(d, dict):
        return rows
    for k, v in d.items():
        key = f"{prefix}{k}"
        special = special_float(v)
        if special is not None:
            rows.append((key, "∞" if special == math.inf else "−∞" if special == -math.inf else "n/a"))
        elif isinstance(v, dict):
            rows += flatten(v, key + ".")
        elif isinstance(v, bool) or v is None or isinstance(v, str):
            rows.append((key, "n/a" if v is None else str(v)))
        elif isinstance(v, (int, float)):
            rows.append((key, fmt(v)))
        else:
            rows.append((key, matrix_text(v)))
    return rows


def margin_table(margins: dict) -> dict[str, Any]:
    """Margins as ``{"columns": [...], "rows": [(quantity, [text per column]), ...]}``: one
    column per variant (e.g. continuous, sampled) when ``margins`` is {variant: {quantity:
    value}}, else a single "value" column.

    A variant's sample time ``dt`` [s] is not a margin: it goes into the column's name
    ("sampled, dt = 0.02 s"; nothing for dt = 0, the continuous loop)."""
    variants = [k for k, v in margins.items() if isinstance(v, dict) and special_float(v) is None]
    if variants and len(variants) == len(margins):
        quantities: list[str] = []
        for v in variants:
            quantities += [q for q in margins[v] if q not in quantities and q != "dt"]
        cells = {v: dict(flatten(margins[v])) for v in variants}
        columns = [_with_dt(v, margins[v].get("dt")) for v in variants]
        return {"columns": columns, "rows": [(q, [cells[v].get(q, "n/a") for v in variants]) for q in quantities]}
    return {"columns": ["value"], "rows": [(k, [v]) for k, v in flatten(margins)]}


def _with_dt(variant: str, dt: Any) -> str:
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        return variant
    return f"{variant}, dt = {fmt(dt)} s" if math.isfinite(dt) and dt > 0 else variant


def finite_json(obj: Any) -> Any:
    """``obj`` with NaN/inf floats replaced by None, recursively (plotly draws null as a gap)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    return obj


def json_script(data: Any) -> str:
    """Compact JSON of ``data`` that is safe inside a ``<script>`` element."""
    text = json.dumps(finite_json(data), separators=(",", ":"), allow_nan=False, ensure_ascii=False,
                      default=_json_default)
    return text.replace("</", "<\\/").replace("<!--", "<\\!--")


def _json_default(obj):
    if isinstance(obj, np.ndarray):
        return finite_json(obj.tolist())
    if isinstance(obj, np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, (np.integer, np.bool_)):
        return obj.item()
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")
