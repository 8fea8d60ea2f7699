"""Linear state-space models of a plant around an operating point, and their discretization."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import scipy.linalg


@dataclass(frozen=True)
class LinearModel:
    """ẋ = A (x − x_op) + B (u − u_op),  y = C (x − x_op) + D (u − u_op)  (continuous, dt = 0)
    or x[k+1] = A x[k] + B u[k] in deviation variables (discrete, dt > 0 [s]).

    Shapes: A (n_x, n_x), B (n_x, n_u), C (n_y, n_x), D (n_y, n_u), x_op (n_x,), u_op (n_u,).
    ``input_names`` names the columns of B (usually only the control input), ``output_names``
    the rows of C. ``y_op`` (n_y,) is the outputs' value at the operating point, so that
    y ≈ y_op + C (x − x_op) + D (u − u_op) also for outputs that are not linear in the states
    (an FMU's ``y = h(x, u)``); None means y_op = C x_op (outputs that select states).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float
    x_op: np.ndarray
    u_op: np.ndarray
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    y_op: np.ndarray | None = None

    def __post_init__(self) -> None:
        for name in ("A", "B", "C", "D", "x_op", "u_op"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"LinearModel.{name} has non-finite entries (NaN or inf)")
            object.__setattr__(self, name, arr)
        for name in ("state_names", "input_names", "output_names"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        n_x = self.A.shape[0] if self.A.ndim == 2 else -1
        checks = {
            "A": (self.A, (n_x, n_x)),
            "B": (self.B, (n_x, self.B.shape[1] if self.B.ndim == 2 else -1)),
            "C": (self.C, (self.C.shape[0] if self.C.ndim == 2 else -1, n_x)),
        }
        for name, (mat, shape) in checks.items():
            if mat.ndim != 2 or mat.shape != shape:
                raise ValueError(f"LinearModel.{name} has shape {mat.shape}, expected {shape}")
        if self.D.shape != (self.C.shape[0], self.B.shape[1]):
            raise ValueError(f"LinearModel.D has shape {self.D.shape}, expected {(self.C.shape[0], self.B.shape[1])}")
        if len(self.state_names) != n_x or len(self.input_names) != self.B.shape[1] or len(self.output_names) != self.C.shape[0]:
            raise ValueError("LinearModel names do not match the matrix sizes")
        if self.x_op.shape != (n_x,) or self.u_op.shape != (self.B.shape[1],):
            raise ValueError(
                f"LinearModel.x_op {self.x_op.shape} / u_op {self.u_op.shape} must have shapes ({n_x},) / ({self.B.shape[1]},)"
            )
        if self.y_op is not None:
            y_op = np.asarray(self.y_op, dtype=float).reshape(-1)
            if y_op.shape != (self.C.shape[0],) or not np.all(np.isfinite(y_op)):
                raise ValueError(f"LinearModel.y_op must be {self.C.shape[0]} finite values, got {self.y_op!r}")
            object.__setattr__(self, "y_op", y_op)
        if not np.isfinite(self.dt) or self.dt < 0:
            raise ValueError(f"LinearModel.dt must be >= 0 (0 = continuous), got {self.dt}")

    @property
    def output_op(self) -> np.ndarray:
        """The outputs at the operating point: ``y_op``, or C x_op when it is not given."""
        return self.C @ self.x_op if self.y_op is None else self.y_op

    @property
    def n_x(self) -> int:
        return self.A.shape[0]

    @property
    def n_u(self) -> int:
        return self.B.shape[1]

    @property
    def n_y(self) -> int:
        return self.C.shape[0]

    @property
    def is_discrete(self) -> bool:
        return self.dt > 0

    def with_outputs(self, names: tuple[str, ...] | list[str]) -> "LinearModel":
        """The same model measuring only the named variables: an output of the model keeps its
        rows of C and D, a state that is not an output is selected (C = e_i, D = 0)."""
        C, D, y_op = [], [], []
        for n in names:
            if n in self.output_names:
                i = self.output_names.index(n)
                C.append(self.C[i])
                D.append(self.D[i])
                y_op.append(self.output_op[i])
            elif n in self.state_names:
                C.append(np.eye(self.n_x)[self.state_names.index(n)])
                D.append(np.zeros(self.n_u))
                y_op.append(self.x_op[self.state_names.index(n)])
            else:
                raise ValueError(f"output {n!r} is not a state nor an output; outputs are "
                                 f"{list(self.output_names)}, states {list(self.state_names)}")
        return replace(self, C=np.array(C, dtype=float).reshape(len(names), self.n_x),
                       D=np.array(D, dtype=float).reshape(len(names), self.n_u), output_names=tuple(names),
                       y_op=None if self.y_op is None else np.array(y_op, dtype=float))


def discretize(model: LinearModel, dt: float) -> LinearModel:
    """Exact zero-order-hold discretization with sample time ``dt`` [s] (matrix exponential)."""
    if model.is_discrete:
        raise ValueError("discretize: model is already discrete")
    if not dt > 0:
        raise ValueError(f"discretize: dt must be > 0 [s], got {dt}")
    n_x, n_u = model.n_x, model.n_u
    block = np.zeros((n_x + n_u, n_x + n_u))
    block[:n_x, :n_x] = model.A
    block[:n_x, n_x:] = model.B
    phi = scipy.linalg.expm(block * dt)
    return replace(model, A=phi[:n_x, :n_x], B=phi[:n_x, n_x:], dt=float(dt))


def as_discrete(model: LinearModel, dt: float | None, design: str) -> LinearModel:
    """``model`` itself when discrete (``dt`` must then be None or equal to its dt), else its
    exact ZOH discretization at ``dt`` [s]; ``design`` names the caller in error messages."""
    if model.is_discrete:
        if dt is not None and not np.isclose(dt, model.dt):
            raise ValueError(f"dt={dt} differs from the discrete model's dt={model.dt}")
        return model
    if dt is None:
        raise ValueError(f"dt [s] is required to discretize a continuous model for {design}")
    return discretize(model, dt)

