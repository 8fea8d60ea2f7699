"""Integral LQR (LQI): discrete LQR on the plant state augmented with integrated tracking errors.

With sample time ``dt`` [s] and the zero-order-hold model x[k+1] = Ad x[k] + Bd u[k] (deviation
variables), the integrator of the tracking error e = C_t x − r of the tracked outputs is

    q[k+1] = q[k] + dt · (C_t x[k] − r[k])

and the design is ``dlqr`` on z = [x; q]:

    z[k+1] = [[Ad, 0], [dt·C_t, I]] z[k] + [[Bd], [0]] u[k],   u[k] = −Kx x[k] − Ki q[k],

minimizing Σ xᵀQx + qᵀQ_int q + uᵀRu. Because the closed loop is stable and contains the
integrator, a constant disturbance force leaves zero steady-state error on the tracked outputs.
Anti-windup is implemented in :class:`designs.controllers.LQIController`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from designs.linear_model import LinearModel, as_discrete
from designs.lqr import dlqr
from designs.validation import as_matrix, as_weight, check_stabilizable


@dataclass(frozen=True)
class IntegralLQRDesign:
    """A discrete LQI design.

    Attributes
    ----------
    K : full gain on [x; q], shape (n_u, n_x + n_t)
    Kx : state part of K, shape (n_u, n_x)
    Ki : integrator part of K, shape (n_u, n_t)
    S : DARE solution of the augmented problem, (n_x + n_t, n_x + n_t)
    poles : closed-loop eigenvalues of the augmented system (z-plane), (n_x + n_t,)
    C_track : rows selecting the tracked outputs from x, shape (n_t, n_x)
    tracked : names of the tracked outputs
    model_d : the discretized plant model the design was made on (dt [s], x_op, u_op, names)
    Q, R, Q_int : the weights
    """

    K: np.ndarray
    Kx: np.ndarray
    Ki: np.ndarray
    S: np.ndarray
    poles: np.ndarray
    C_track: np.ndarray
    tracked: tuple[str, ...]
    model_d: LinearModel
    Q: np.ndarray
    R: np.ndarray
    Q_int: np.ndarray

    @property
    def dt(self) -> float:
        return self.model_d.dt


def augmented_system(model_d: LinearModel, C_track: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A_aug, B_aug) of the plant plus forward-Euler error integrators (see module docstring)."""
    n_x, n_t = model_d.n_x, C_track.shape[0]
    A_aug = np.block([[model_d.A, np.zeros((n_x, n_t))], [model_d.dt * C_track, np.eye(n_t)]])
    B_aug = np.vstack([model_d.B, np.zeros((n_t, model_d.n_u))])
    return A_aug, B_aug


def lqi(model: LinearModel, Q, R, Q_int, dt: float | None = None, tracked=None) -> IntegralLQRDesign:
    """Discrete integral LQR: u[k] = u_op − Kx (x[k] − x_op) − Ki q[k].

    Parameters
    ----------
    model : LinearModel
        Continuous (then ``dt`` is required and the model is discretized by exact ZOH) or discrete.
    Q : (n_x, n_x) state weight, R : (n_u, n_u) input weight
    Q_int : (n_t, n_t) weight on the integrator states (a scalar or 1-D list is made diagonal)
    dt : sample time [s] for a continuous ``model``; must equal ``model.dt`` if given for a discrete one
    tracked : names of the tracked outputs; each is an output of ``model`` or one of its states
        (default the model's first state)

    Raises
    ------
    ValueError
        For bad weights (named), unknown tracked names, or an augmented pair that is not
        stabilizable (a tracked output with a transmission zero at z = 1).
    """
    model_d = as_discrete(model, dt, "lqi")
    if tracked is None:
        tracked = (model.state_names[0],)
    tracked = (tracked,) if isinstance(tracked, str) else tuple(tracked)
    if not tracked:
        raise ValueError("tracked must name at least one output")
    rows = []
    for name in tracked:
        if name in model.output_names:
            if np.any(model.D[model.output_names.index(name)] != 0):
                raise ValueError(f"tracked output {name!r} has direct feedthrough (D ≠ 0), not supported")
            rows.append(model.C[model.output_names.index(name)])
        elif name in model.state_names:
            rows.append(np.eye(model.n_x)[model.state_names.index(name)])
        else:
            raise ValueError(
                f"tracked: {name!r} is neither an output {list(model.output_names)} nor a state {list(model.state_names)}"
            )
    C_track = np.array(rows, dtype=float)
    n_t = len(tracked)
    Q = as_matrix("Q", Q)
    Q_int = as_weight("Q_int", Q_int)
    if Q_int.shape != (n_t, n_t):
        raise ValueError(f"Q_int has shape {Q_int.shape}, expected ({n_t}, {n_t}) for {n_t} tracked output(s)")
    if Q.shape != (model.n_x, model.n_x):
        raise ValueError(f"Q has shape {Q.shape}, expected ({model.n_x}, {model.n_x}) for {model.n_x} states")
    A_aug, B_aug = augmented_system(model_d, C_track)
    check_stabilizable(A_aug, B_aug, discrete=True, what="the integrator-augmented pair (A_aug, B_aug)")
    Q_aug = np.block([[Q, np.zeros((model.n_x, n_t))], [np.zeros((n_t, model.n_x)), Q_int]])
    d = dlqr(A_aug, B_aug, Q_aug, R, dt=model_d.dt)
    return IntegralLQRDesign(
        K=d.K, Kx=d.K[:, : model.n_x], Ki=d.K[:, model.n_x :], S=d.S, poles=d.poles,
        C_track=C_track, tracked=tracked, model_d=model_d, Q=Q, R=d.R, Q_int=Q_int,
    )
