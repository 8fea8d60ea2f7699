"""Discrete steady-state Kalman filter.

Noise model (deviation variables, sample time dt [s]):

    x[k+1] = Ad x[k] + Bd u[k] + w[k],   w ~ N(0, W),   W = σ_F² Bd_F Bd_Fᵀ + W_x
    y[k]   = C x[k] + v[k],              v ~ N(0, V)

where σ_F² [N²] is the variance of a random force held constant over each sample (it enters
like the control force, through the ZOH column Bd_F) and W_x an optional direct state noise.
The a-priori error covariance P = cov(x[k] − x̂[k|k−1]) solves the filter DARE

    P = Ad P Adᵀ − Ad P Cᵀ (C P Cᵀ + V)⁻¹ C P Adᵀ + W,

the current-estimator (measurement-update) gain is M = P Cᵀ (C P Cᵀ + V)⁻¹, the predictor gain
L = Ad M (python-control's ``dlqe`` gain), and P_post = (I − M C) P = cov(x[k] − x̂[k|k]).

Forms:
* current estimator: x̂[k|k] = x̂[k|k−1] + M (y[k] − C x̂[k|k−1]), control uses x̂[k|k];
* predictor: control uses x̂[k|k−1] (no measurement of the same instant is needed).
Both propagate x̂[k+1|k] = Ad x̂[k|k] + Bd u_applied[k].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from designs.linear_model import LinearModel, as_discrete
from designs.validation import as_matrix, as_weight, check_detectable, check_stabilizable, check_symmetric_psd

FORMS = ("current", "predictor")


@dataclass(frozen=True)
class KalmanDesign:
    """A steady-state discrete Kalman filter.

    Attributes
    ----------
    M : current-estimator gain, (n_x, n_y)
    L : predictor gain Ad M, (n_x, n_y)
    P : a-priori steady-state error covariance (DARE solution), (n_x, n_x)
    P_post : a-posteriori covariance (I − M C) P, (n_x, n_x)
    W : process noise covariance on the state, (n_x, n_x); V : measurement noise covariance, (n_y, n_y)
    poles : eigenvalues of Ad − L C (predictor error dynamics), (n_x,)
    model_d : the discrete model with C = rows of the measured outputs (dt [s], x_op, u_op, names)
    """

    M: np.ndarray
    L: np.ndarray
    P: np.ndarray
    P_post: np.ndarray
    W: np.ndarray
    V: np.ndarray
    poles: np.ndarray
    model_d: LinearModel

    @property
    def dt(self) -> float:
        return self.model_d.dt

    @property
    def measured(self) -> tuple[str, ...]:
        return self.model_d.output_names


def kalman(
    model: LinearModel,
    V,
    force_noise_var: float | None = None,
    W_x=None,
    measured=None,
    dt: float | None = None,
    force_input: str | None = None,
) -> KalmanDesign:
    """Steady-state discrete Kalman filter for the measured states of ``model``.

    Parameters
    ----------
    model : LinearModel
        Continuous (``dt`` required, exact ZOH) or discrete.
    V : measurement noise covariance, (n_y, n_y) [units² of the outputs]; a 1-D list of
        variances is made diagonal.
    force_noise_var : variance σ_u² [input unit²] of a random input on ``force_input`` (default the
        model's first input), held over a sample
    W_x : additional process noise covariance directly on the states, (n_x, n_x)
    measured : names of the measured states or outputs of ``model`` (**required**: which of them a
        plant's sensors give is part of the problem, not of the model)
    dt : sample time [s] for a continuous model

    Raises
    ------
    ValueError
        No process noise given, bad covariance (named), (Ad, C) not detectable, or the noise
        not exciting an unstable mode on the unit circle (no stabilizing DARE solution).
    """
    model_d = as_discrete(model, dt, "kalman")
    if measured is None:
        raise ValueError("measured: name the measured states or outputs of the model, e.g. "
                         f"{list(model_d.output_names[:2])}")
    measured = (measured,) if isinstance(measured, str) else tuple(measured)
    if force_input is None:
        force_input = model_d.input_names[0]
    model_d = model_d.with_outputs(measured)
    n_x, n_y = model_d.n_x, model_d.n_y
    Vm = as_weight("V", V)
    if Vm.shape != (n_y, n_y):
        raise ValueError(f"V has shape {Vm.shape}, expected ({n_y}, {n_y}) for measured {list(measured)}")
    check_symmetric_psd("V", Vm, strict=True)
    if force_noise_var is None and W_x is None:
        raise ValueError("give force_noise_var [input unit²] and/or W_x: the filter needs a process noise model")
    W = np.zeros((n_x, n_x))
    if force_noise_var is not None:
        if not np.isfinite(force_noise_var) or force_noise_var < 0:
            raise ValueError(f"force_noise_var must be a finite number >= 0 [input unit²], got {force_noise_var}")
        if force_input not in model_d.input_names:
            raise ValueError(f"force_input {force_input!r} is not an input of the model {list(model_d.input_names)}")
        b = model_d.B[:, [model_d.input_names.index(force_input)]]
        W = W + force_noise_var * (b @ b.T)
    if W_x is not None:
        Wx = as_matrix("W_x", W_x)
        if Wx.shape != (n_x, n_x):
            raise ValueError(f"W_x has shape {Wx.shape}, expected ({n_x}, {n_x})")
        check_symmetric_psd("W_x", Wx, strict=False)
        W = W + Wx
    W = 0.5 * (W + W.T)
    Ad, C = model_d.A, model_d.C
    check_detectable(Ad, C, discrete=True, what=f"(Ad, C) with measured {list(measured)}")
    # The DARE has a stabilizing solution if the noise reaches every mode on the unit circle.
    evals, evecs = np.linalg.eigh(W)
    G = evecs[:, evals > 1e-14 * max(1.0, evals.max())] * np.sqrt(evals[evals > 1e-14 * max(1.0, evals.max())])
    on_circle = [z for z in np.linalg.eigvals(Ad) if abs(abs(z) - 1) < 1e-9]
    if on_circle:
        try:
            check_stabilizable(Ad, G if G.size else np.zeros((n_x, 1)), discrete=True, what="(Ad, W^½)")
        except ValueError as exc:
            raise ValueError(f"process noise W does not excite all marginal modes: {exc}") from None
    P = scipy.linalg.solve_discrete_are(Ad.T, C.T, W, Vm)
    P = 0.5 * (P + P.T)
    S = C @ P @ C.T + Vm
    M = np.linalg.solve(S, C @ P).T  # P Cᵀ S⁻¹ (S symmetric)
    L = Ad @ M
    P_post = (np.eye(n_x) - M @ C) @ P
    P_post = 0.5 * (P_post + P_post.T)
    poles = np.linalg.eigvals(Ad - L @ C)
    poles = poles[np.lexsort((poles.imag, poles.real))]
    return KalmanDesign(M=M, L=L, P=P, P_post=P_post, W=W, V=Vm, poles=poles, model_d=model_d)


class KalmanFilter:
    """The stateful steady-state filter in absolute coordinates (x̂ = x_op + deviation).

    Use: ``x_hat = kf.update(y)`` at every sample (returns the estimate the control law should
    use, by ``form``), then ``kf.predict(u_applied)`` once the applied input is known.
    """

    def __init__(self, design: KalmanDesign, form: str = "current", x0_hat=None):
        if form not in FORMS:
            raise ValueError(f"form must be one of {list(FORMS)}, got {form!r}")
        self.design = design
        self.form = form
        md = design.model_d
        self._x0 = md.x_op.copy() if x0_hat is None else np.asarray(x0_hat, dtype=float).reshape(md.n_x)
        self._y_op = md.output_op
        self.reset()

    def reset(self) -> None:
        self.x_prior = self._x0.copy()
        self.x_post = self._x0.copy()

    def update(self, y) -> np.ndarray:
        """Measurement update with y (n_y,) in ``design.measured`` order; returns x̂ for control."""
        md = self.design.model_d
        y = np.asarray(y, dtype=float).reshape(md.n_y)
        innovation = y - self._y_op - md.C @ (self.x_prior - md.x_op)
        self.x_post = self.x_prior + self.design.M @ innovation
        return (self.x_post if self.form == "current" else self.x_prior).copy()

    def predict(self, u_applied) -> None:
        """Time update x̂[k+1|k] = x_op + Ad (x̂[k|k] − x_op) + Bd (u − u_op)."""
        md = self.design.model_d
        du = np.asarray(u_applied, dtype=float).reshape(md.n_u) - md.u_op
        self.x_prior = md.x_op + md.A @ (self.x_post - md.x_op) + md.B @ du
