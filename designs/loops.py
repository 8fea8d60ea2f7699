"""The sampled loops of the linear controllers, broken at the plant input.

Every controller with a linear law at the operating point is, in deviation variables and at
the plant's sample time T [s], a discrete system (a :class:`LinearLaw`)::

    ξ[k+1] = A ξ[k] + B_y y[k] + B_a a[k],     c[k] = C ξ[k] + D y[k]

with y = C_y x the outputs it measures, c its command, and a the input it is told the plant
received (``observe_applied``: only a Kalman filter reads it). The master loop's actuator
delays each command by ``delay_periods`` = d samples (a[k] = c[k − d]; saturation and rate
limit are inactive in the linear regime), and the zero-order hold gives the plant
x[k+1] = Ad x[k] + Bd v[k] with v the input it really receives.

The loop is broken at the plant input, on the plant side of the point where the controller
learns the applied input: a gain (or phase) error of the actuator is not seen by the filter,
so it is the loop a margin is about::

    v ──▶ plant (ZOH) ──y──▶ law ──c──▶ z^{−d} ──a──▶ (back to v; the law reads a too)

:func:`sampled_loop` writes it as L(z) = K (zI − A)⁻¹ B (:class:`SampledLoop`), loop states
[x; ξ; the d commands in flight], closed loop A − B K: the form of
:func:`designs.analysis.loop_margins`. The d delay states make L = z^{−d} L₀ exactly (a
delay of whole samples is exact in z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from designs.linear_model import LinearModel
from designs.validation import as_matrix


@dataclass(frozen=True)
class LinearLaw:
    """A controller's law at the operating point (module docstring), shapes for n_c states,
    n_y measured outputs, one input.

    A : (n_c, n_c); B_y : (n_c, n_y); B_a : (n_c, 1); C : (1, n_c); D : (1, n_y);
    C_y : (n_y, n_x) the measured outputs as rows over the plant state
    """

    A: np.ndarray
    B_y: np.ndarray
    B_a: np.ndarray
    C: np.ndarray
    D: np.ndarray
    C_y: np.ndarray

    def __post_init__(self) -> None:
        n_c, n_y = self.A.shape[0], self.C_y.shape[0]
        expected = {"A": (n_c, n_c), "B_y": (n_c, n_y), "B_a": (n_c, 1), "C": (1, n_c), "D": (1, n_y)}
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"LinearLaw.{name} has shape {getattr(self, name).shape}, expected {shape}")


@dataclass(frozen=True)
class SampledLoop:
    """L(z) = K (zI − A)⁻¹ B at sample time ``dt`` [s]; the closed loop is A − B K.

    A : (n, n), B : (n, 1), K : (1, n); ``delay_periods`` : the whole-sample delay it contains
    """

    A: np.ndarray
    B: np.ndarray
    K: np.ndarray
    dt: float
    delay_periods: int = 0


def _law(A, B_y, B_a, C, D, C_y) -> LinearLaw:
    return LinearLaw(*(np.asarray(m, dtype=float) for m in (A, B_y, B_a, C, D, C_y)))


def state_feedback_law(K) -> LinearLaw:
    """c = −K x on the full state (LQR, pole placement, the MPCs' unconstrained law)."""
    K = as_matrix("K", K)
    if K.shape[0] != 1:
        raise ValueError(f"state_feedback_law needs a single input: K has shape {K.shape}")
    n = K.shape[1]
    return _law(np.zeros((0, 0)), np.zeros((0, n)), np.zeros((0, 1)), np.zeros((1, 0)), -K, np.eye(n))


def integral_law(design) -> LinearLaw:
    """The LQI (:class:`designs.lqi.IntegralLQRDesign`): q[k+1] = q[k] + T C_t x[k] (reference 0),
    c = −Kx x − Ki q; its anti-windup acts only at a limit, so not in the linear loop."""
    n_t = design.C_track.shape[0]
    if design.Kx.shape[0] != 1:
        raise ValueError(f"integral_law needs a single input: Kx has shape {design.Kx.shape}")
    n = design.Kx.shape[1]
    return _law(np.eye(n_t), design.dt * design.C_track, np.zeros((n_t, 1)), -design.Ki, -design.Kx, np.eye(n))


def lqg_law(K, kalman_design, form: str = "current") -> LinearLaw:
    """The LQG (:class:`designs.controllers.LQGController`): the steady-state filter's prior
    ξ = x̂[k|k−1] as state, x̂[k|k] = (I − M C) ξ + M y, ξ[k+1] = Ad x̂[k|k] + Bd a[k], and
    c = −K x̂[k|k] (``form`` = "current") or c = −K ξ ("predictor")."""
    K = as_matrix("K", K)
    md = kalman_design.model_d
    if np.any(np.asarray(md.D) != 0):
        raise ValueError("lqg_law: a measured output with direct feedthrough of the input is not supported")
    if form not in ("current", "predictor"):
        raise ValueError(f"form must be 'current' or 'predictor', got {form!r}")
    Ad, Bd, Cm, M = md.A, md.B, md.C, kalman_design.M
    n = Ad.shape[0]
    post = np.eye(n) - M @ Cm                     # x̂[k|k] = post ξ + M y
    C, D = (-K @ post, -K @ M) if form == "current" else (-K, np.zeros((1, Cm.shape[0])))
    return _law(Ad @ post, Ad @ M, Bd, C, D, Cm)


def pid_law(tuning, dt: float, y_rows: np.ndarray) -> LinearLaw:
    """The cascade PID (:func:`designs.pid.pid_state_space`) reading the plant rows ``y_rows``
    ((2, n_x): position, angle); its clamping and limits act only at a limit."""
    from designs.pid import pid_state_space

    Ac, Bc, Cc, Dc = pid_state_space(tuning, dt)
    return _law(Ac, Bc, np.zeros((Ac.shape[0], 1)), Cc, Dc, np.asarray(y_rows, dtype=float))


def sampled_loop(model_d: LinearModel, law: LinearLaw, delay_periods: int = 0) -> SampledLoop:
    """The loop of ``law`` on the ZOH plant ``model_d`` broken at the plant input, with a
    computation delay of ``delay_periods`` samples (module docstring)."""
    if not model_d.is_discrete:
        raise ValueError("sampled_loop needs the discrete (ZOH) plant model at the controller's sample time")
    if isinstance(delay_periods, bool) or not isinstance(delay_periods, (int, np.integer)) or delay_periods < 0:
        raise ValueError(f"delay_periods must be an integer >= 0, got {delay_periods!r}")
    Ad, Bd = np.asarray(model_d.A, float), np.asarray(model_d.B, float)
    if Bd.shape[1] != 1:
        raise ValueError(f"sampled_loop needs a single input: B has shape {Bd.shape}")
    n, n_c, d = Ad.shape[0], law.A.shape[0], int(delay_periods)
    if law.C_y.shape[1] != n:
        raise ValueError(f"the law measures {law.C_y.shape[1]} states, the plant has {n}")
    N = n + n_c + d
    ix, ic = slice(0, n), slice(n, n + n_c)
    command = np.zeros((1, N))                     # c[k] as a row over the loop state
    command[:, ix] = law.D @ law.C_y
    command[:, ic] = law.C
    applied = command.copy() if d == 0 else np.eye(N)[[N - 1]]    # a[k] = c[k − d]
    A = np.zeros((N, N))
    A[ix, ix] = Ad                                 # v enters through B
    A[ic, ix] = law.B_y @ law.C_y
    A[ic, ic] = law.A
    A[ic] += law.B_a @ applied
    if d:
        A[[n + n_c]] = command                     # the newest command in flight ...
        for i in range(1, d):                      # ... moves one slot per sample
            A[n + n_c + i, n + n_c + i - 1] = 1.0
    B = np.zeros((N, 1))
    B[ix] = Bd
    return SampledLoop(A=A, B=B, K=-applied, dt=float(model_d.dt), delay_periods=d)
