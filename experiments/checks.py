"""The checking vocabulary of experiment files: typed getters that name the key path.

A leaf module (numpy only): :mod:`experiments.config` and :mod:`experiments.registry` both
read TOML tables through :class:`Table` and raise :class:`ConfigError`, whose message reads
``<file>: <key path>: <problem>; allowed: <what is allowed>``.
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Any, Mapping, NoReturn

import numpy as np

__all__ = ["ConfigError", "Table", "check_number", "check_matrix", "check_weight", "freeze", "thaw", "type_name"]


class ConfigError(ValueError):
    """A bad experiment file; the message names the file, the key path and what is allowed."""


def freeze(value):
    """Nested dicts/lists as read-only mappings/tuples (so the dataclasses are truly frozen)."""
    if isinstance(value, Mapping):
        return MappingProxyType({k: freeze(v) for k, v in value.items()})
    if isinstance(value, (list, tuple)):
        return tuple(freeze(v) for v in value)
    return value


def thaw(value):
    """Inverse of :func:`freeze`: plain dicts and lists (JSON-serializable)."""
    if isinstance(value, Mapping):
        return {k: thaw(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [thaw(v) for v in value]
    return value


class Table:
    """A TOML table being read: typed getters that name the key path, then unknown-key check."""

    def __init__(self, file: str, path: str, data: Any):
        self.file = file
        self.path = path
        if not isinstance(data, dict):
            self.fail(path, f"must be a table, got {type_name(data)}", "a TOML table")
        self.data = data

    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, path: str, problem: str, allowed: str) -> NoReturn:
        raise ConfigError(f"{self.file}: {path or '<top level>'}: {problem}; allowed: {allowed}")

    def check_keys(self, allowed: tuple[str, ...] | list[str]) -> None:
        for k in self.data:
            if k not in allowed:
                self.fail(self.key(k), "unknown key", ", ".join(allowed))

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        return self.data.get(name, default)

    def require(self, name: str) -> Any:
        if name not in self.data:
            self.fail(self.key(name), "missing required key", f"a value for {name!r}")
        return self.data[name]

    def number(self, name: str, default: float | None = None, *, required: bool = False,
               positive: bool = False, nonneg: bool = False) -> float | None:
        if name not in self.data:
            if required:
                self.require(name)
            return default
        return check_number(self, self.key(name), self.data[name], positive=positive, nonneg=nonneg)

    def integer(self, name: str, default: int, minimum: int | None = None) -> int:
        if name not in self.data:
            return default
        v = self.data[name]
        if not isinstance(v, int) or isinstance(v, bool):
            self.fail(self.key(name), f"must be an integer, got {type_name(v)} {v!r}", "an integer")
        if minimum is not None and v < minimum:
            self.fail(self.key(name), f"must be >= {minimum}, got {v}", f"an integer >= {minimum}")
        return v

    def string(self, name: str, default: str | None = None, *, required: bool = False,
               choices: tuple[str, ...] | None = None) -> str | None:
        if name not in self.data:
            if required:
                self.require(name)
            return default
        v = self.data[name]
        if not isinstance(v, str):
            self.fail(self.key(name), f"must be a string, got {type_name(v)} {v!r}",
                      ", ".join(choices) if choices else "a string")
        if choices is not None and v not in choices:
            self.fail(self.key(name), f"unknown value {v!r}", ", ".join(choices))
        if not v.strip():
            self.fail(self.key(name), "must not be empty", "a non-empty string")
        return v

    def strings(self, name: str, default: tuple[str, ...] | None = None) -> tuple[str, ...] | None:
        if name not in self.data:
            return default
        v = self.data[name]
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            self.fail(self.key(name), f"must be a list of strings, got {v!r}", "a list of strings")
        return tuple(v)

    def table(self, name: str) -> "Table":
        return Table(self.file, self.key(name), self.data.get(name, {}))


def type_name(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "float", str: "string", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def check_number(t: Table, path: str, v: Any, *, positive: bool = False, nonneg: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        t.fail(path, f"must be a number, got {type_name(v)} {v!r}", "a finite number")
    try:
        v = float(v)
    except OverflowError:
        t.fail(path, f"{v} is too large for a float", "a finite number")
    if not math.isfinite(v):
        t.fail(path, f"must be finite, got {v!r}", "a finite number")
    if positive and v <= 0:
        t.fail(path, f"must be > 0, got {v!r}", "a number > 0")
    if nonneg and v < 0:
        t.fail(path, f"must be >= 0, got {v!r}", "a number >= 0")
    return v


def check_matrix(t: Table, path: str, v: Any, n: int, *, definite: bool) -> tuple[tuple[float, ...], ...]:
    """A weight: a number (times identity), a diagonal list of n numbers, or an n×n matrix;
    symmetric and positive semidefinite (``definite=False``) or positive definite."""
    kind = "definite" if definite else "semidefinite"
    what = ("a positive number (or [[r]])" if n == 1 and definite else
            f"a number, a list of {n} diagonal entries or a {n}x{n} matrix, symmetric positive {kind}")
    try:
        if isinstance(v, bool):
            raise TypeError
        arr = np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        t.fail(path, f"must be a numeric matrix, got {v!r}", what)
    if not np.all(np.isfinite(arr)):
        t.fail(path, "has non-finite entries", what)
    if arr.ndim == 0:
        arr = arr * np.eye(n)
    elif arr.ndim == 1 and arr.shape == (n,):
        arr = np.diag(arr)
    if arr.shape != (n, n):
        t.fail(path, f"has shape {arr.shape}, expected ({n}, {n})", what)
    if not np.all(np.isfinite(arr)):
        t.fail(path, "has non-finite entries", what)
    if not np.allclose(arr, arr.T, rtol=0, atol=1e-12 * max(1.0, np.abs(arr).max())):
        t.fail(path, "is not symmetric", what)
    eig = np.linalg.eigvalsh(arr)
    tol = 1e-12 * max(1.0, np.abs(arr).max())
    if definite and eig.min() <= tol:
        t.fail(path, f"is not positive definite (smallest eigenvalue {eig.min():.6g})", what)
    if not definite and eig.min() < -tol:
        t.fail(path, f"is not positive semidefinite (smallest eigenvalue {eig.min():.6g})", what)
    return tuple(tuple(float(x) for x in row) for row in arr)




def check_weight(t: Table, path: str, v: Any, names: tuple[str, ...]) -> tuple[tuple[float, ...], ...]:
    """A state weight over ``names`` (design order): a table ``{name = weight}`` (diagonal,
    missing names 0), or anything :func:`check_matrix` accepts for n = len(names); symmetric
    positive semidefinite."""
    if isinstance(v, dict):
        diag = []
        for k in v:
            if k not in names:
                t.fail(f"{path}.{k}", f"{k!r} is not one of plant.states", ", ".join(names))
        for n in names:
            diag.append(check_number(t, f"{path}.{n}", v[n], nonneg=True) if n in v else 0.0)
        v = diag
    return check_matrix(t, path, v, len(names), definite=False)
