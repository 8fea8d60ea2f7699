"""The record of one closed-loop run, saved and loaded losslessly (npz arrays + JSON metadata)."""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

_ARRAYS = ("t", "x", "y", "u_cmd", "u", "d", "x_hat", "reference", "t_ctrl", "status", "solve_time")


@dataclass(frozen=True)
class Trajectory:
    """Everything recorded in one run.

    Communication grid (K samples, one per communication step, the first at the start time;
    a run that failed early is truncated at the last good sample):

    t : (K,) time [s], ``t_k = start + k h``
    x : (K, n_x) true plant states at ``t_k``, in ``state_names`` order
    y : (K, n_y) measurements at ``t_k``, noise included; the controller reads them at ``t_ctrl``
    u_cmd : (K, n_u) input commanded by the controller at its last sample ``<= t_k``
    u : (K, n_u) input applied to the plant after delay, rate limit and saturation
    d : (K, n_d) disturbance inputs applied to the plant
    x_hat : (K, n_x) controller's state estimate from its last sample ``<= t_k``, NaN where the
        controller has none
    reference : (K, n_r) reference of the tracked outputs (``reference_names``), e.g. the position setpoint

    Inputs are zero-order held: ``u[k]``, ``u_cmd[k]`` and ``d[k]`` act over ``[t_k, t_{k+1})``,
    so ``∫ g(u) dt = Σ_{k=0}^{K-2} g(u[k]) (t_{k+1} − t_k)`` exactly (left rectangles). Their last
    row, at the stop time, acts over no interval (``u``, ``u_cmd``: the last held value; ``d``:
    the profile's value at that time).

    Controller grid (J samples, one per controller period):

    t_ctrl : (J,) controller sample instants [s]
    status : (J,) str, the controller's status at each sample
    solve_time : (J,) wall time of each ``step`` call [s]

    success / failure_reason : whether the run completed; if not, why it stopped
    names : dict of tuples ``state_names``, ``output_names``, ``input_names``,
        ``disturbance_names``, ``reference_names``
    meta : JSON-serializable provenance (FMU path and sha256, plant and design parameters,
        seeds, controller period, bounds, package versions, ...)
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u_cmd: np.ndarray
    u: np.ndarray
    d: np.ndarray
    x_hat: np.ndarray
    reference: np.ndarray
    t_ctrl: np.ndarray
    status: np.ndarray
    solve_time: np.ndarray
    names: dict[str, tuple[str, ...]] = field(default_factory=dict)
    success: bool = True
    failure_reason: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def state(self, name: str) -> np.ndarray:
        """Column of ``x`` for the state called ``name``, shape (K,)."""
        return self.x[:, self._index("state_names", name)]

    def output(self, name: str) -> np.ndarray:
        """Column of ``y`` for the output called ``name``, shape (K,)."""
        return self.y[:, self._index("output_names", name)]

    def _index(self, group: str, name: str) -> int:
        names = tuple(self.names.get(group, ()))
        if name not in names:
            raise KeyError(f"{name!r} is not one of the trajectory's {group}: {list(names)}")
        return names.index(name)

    def save(self, path: str | os.PathLike) -> Path:
        """Write ``<path>.npz`` (arrays) and ``<path>.json`` (names, flags, meta) atomically.

        ``path`` is given without extension; returns the npz path.
        """
        base = Path(path)
        base.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: np.asarray(getattr(self, k)) for k in _ARRAYS}
        arrays["status"] = np.asarray(self.status, dtype=str)
        header = {
            "names": {k: list(v) for k, v in self.names.items()},
            "success": bool(self.success),
            "failure_reason": str(self.failure_reason),
            "meta": self.meta,
        }
        npz_path = base.with_suffix(".npz")
        json_path = base.with_suffix(".json")
        atomic_write(npz_path, lambda f: np.savez(f, **arrays))
        atomic_write(json_path, lambda f: f.write(json.dumps(header, indent=1, sort_keys=True, default=json_default).encode()))
        return npz_path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Trajectory":
        """Read what :meth:`save` wrote (``path`` with or without extension)."""
        base = Path(path)
        if base.suffix in (".npz", ".json"):
            base = base.with_suffix("")
        with np.load(base.with_suffix(".npz"), allow_pickle=False) as data:
            arrays = {k: data[k] for k in _ARRAYS}
        header = json.loads(base.with_suffix(".json").read_text())
        return cls(
            **arrays,
            names={k: tuple(v) for k, v in header["names"].items()},
            success=header["success"],
            failure_reason=header["failure_reason"],
            meta=header["meta"],
        )


def json_default(obj):
    """``default`` for :func:`json.dumps`: numpy arrays and scalars, tuples, sets and paths as
    plain JSON values; anything else raises TypeError."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return obj.item()
    if isinstance(obj, (tuple, set)):
        return list(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serializable: {type(obj).__name__}")


def atomic_write(path: Path, write) -> None:
    """Write a file atomically: ``write(f)`` fills a temporary file (binary) in the same folder,
    which is flushed, fsynced and moved over ``path`` with :func:`os.replace`; on any error the
    temporary file is removed and ``path`` is untouched."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """:func:`atomic_write` of ``data``."""
    atomic_write(path, lambda f: f.write(data))
