"""Scalar *elements* of FMU variables, the names every package uses for FMI 3 arrays.

A scalar variable is one element, named as in the model description. An FMI 3 array variable
``x`` of shape (3,) is the three elements ``x[1]``, ``x[2]``, ``x[3]``; a matrix ``A`` of shape
(2, 3) is ``A[1,1]``, ``A[1,2]``, … ``A[2,3]`` (1-based, row-major: the order of the array's
values in ``fmi3GetFloat64`` and in its ``start`` attribute). Where a list of names is expected,
an array's own name stands for all its elements, in that order (:meth:`ElementTable.expand`).

FMI 3 reads and writes an array variable whole: an element is the pair (variable, offset in
the flattened values), :class:`Element`. Shapes must be fixed (``<Dimension start="n"/>``);
a dimension given by a structural parameter is refused with a ``ValueError``.
"""

from __future__ import annotations

import math
from typing import Iterable, NamedTuple, Sequence

__all__ = ["Element", "ElementTable", "element_names", "shape", "size", "start_values"]


def shape(var) -> tuple[int, ...]:
    """Fixed shape of an FMI 3 array variable, () for a scalar."""
    dims = getattr(var, "dimensions", None) or []
    out = []
    for d in dims:
        if getattr(d, "start", None) is None:
            raise ValueError(f"variable {var.name!r}: array dimension given by a structural parameter is not supported")
        out.append(int(d.start))
    return tuple(out)


def size(var) -> int:
    """Number of scalar values of a variable (1 for a scalar)."""
    return math.prod(shape(var))


def element_names(var) -> list[str]:
    """Names of the scalar elements of a variable: ``[name]`` for a scalar, ``x[1]``, ``x[2]``, ...
    (row-major, 1-based, ``A[1,2]`` for matrices) for an FMI 3 array."""
    dims = shape(var)
    if not dims:
        return [var.name]
    names = [var.name + "["]
    for n in dims:
        names = [f"{p}{',' if p[-1] != '[' else ''}{i}" for p in names for i in range(1, n + 1)]
    return [p + "]" for p in names]


def start_values(var) -> list[float]:
    """The declared start values of a real variable, flattened row-major (0.0 where none is
    declared; one value given for an array applies to every element)."""
    n = size(var)
    start = getattr(var, "start", None)
    if start is None:
        return [0.0] * n
    values = [float(s) for s in str(start).split()]
    if len(values) == 1:
        return values * n
    if len(values) != n:
        raise ValueError(f"variable {var.name!r}: {len(values)} start values for {n} elements")
    return values


class Element(NamedTuple):
    """One scalar element: its variable (an fmpy ``ModelVariable``) and its offset in the
    variable's flattened values (0 for a scalar)."""

    variable: object
    offset: int

    @property
    def is_scalar(self) -> bool:
        return not shape(self.variable)


class ElementTable:
    """Every element of a model description's variables, by element name."""

    def __init__(self, variables: Iterable) -> None:
        self.variables = {v.name: v for v in variables}
        self.elements: dict[str, Element] = {}
        for v in self.variables.values():
            for k, n in enumerate(element_names(v)):
                self.elements.setdefault(n, Element(v, k))

    def __contains__(self, name: str) -> bool:
        return name in self.elements

    def __getitem__(self, name: str) -> Element:
        return self.elements[name]

    def get(self, name: str) -> Element | None:
        return self.elements.get(name)

    def is_array(self, name: str) -> bool:
        """Whether ``name`` is the name of a whole array variable."""
        var = self.variables.get(name)
        return var is not None and bool(shape(var))

    def expand(self, names: Sequence[str]) -> tuple[str, ...]:
        """Element names of ``names``: an array's own name becomes all its elements; other names
        (elements, scalars and unknown names, which the caller reports) are kept."""
        out: list[str] = []
        for n in names:
            out += element_names(self.variables[n]) if self.is_array(n) else [n]
        return tuple(out)

    def names(self, keep=lambda var: True) -> tuple[str, ...]:
        """Element names of the variables for which ``keep(var)`` holds, in model order."""
        return tuple(n for v in self.variables.values() if keep(v) for n in element_names(v))
