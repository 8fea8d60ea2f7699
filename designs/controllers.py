"""Stateful controllers built from the frozen designs; all implement ``cosim.protocol.Controller``.

Every controller is sampled by the master loop at its design's sample time: ``reset()`` before a
run, ``step(t, y)`` at every control instant, ``observe_applied(t, u)`` with what the plant
really received (after saturation, rate limit and delay). ``u_max`` [input unit] saturates the command
inside the controller (None = unlimited); tracking controllers take ``reference(t)`` = the
position setpoint (of the reference state, in its unit) at time t [s] (None = the operating point) and, when given one,
return the setpoint they used in ``ControlStep.extras["reference"]`` (shape (1,), its unit), which the
master loop records as ``Trajectory.reference``.

* :class:`StateFeedbackController` — u = u_op − K (x − x_ref) (LQR, DLQR, pole placement)
* :class:`LQIController` — u = u_op − Kx (x − x_ref) − Ki q with anti-windup
* :class:`LQGController` — steady-state Kalman filter + state-feedback gain
* :class:`designs.pid.PIDController` — cascade PID baseline (re-exported here)
* :class:`OpenLoopController` — u = u_op, no feedback
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from cosim.protocol import STATUS_OK, ControlStep, StatelessObserveMixin
from designs.kalman import KalmanDesign, KalmanFilter
from designs.linear_model import LinearModel
from designs.lqi import IntegralLQRDesign
from designs.pid import PIDController, check_u_max, saturate

ANTI_WINDUP = ("clamping", "back-calculation", "none")

__all__ = ["StateFeedbackController", "LQIController", "LQGController", "PIDController", "OpenLoopController",
           "ANTI_WINDUP"]


def _gain(design_or_K, n_u: int, n_x: int) -> np.ndarray:
    K = np.asarray(getattr(design_or_K, "K", design_or_K), dtype=float)
    K = K.reshape(1, -1) if K.ndim == 1 else K
    if K.shape != (n_u, n_x):
        raise ValueError(f"K has shape {K.shape}, expected ({n_u}, {n_x}) for the model")
    if not np.all(np.isfinite(K)):
        raise ValueError("K has non-finite entries (NaN or inf)")
    return K


def _reference_index(state_names: tuple[str, ...], reference_state: str | None, reference) -> int | None:
    if reference is None:
        return None
    if not callable(reference):
        raise ValueError(f"reference must be a callable t [s] -> setpoint or None, got {type(reference).__name__}")
    if reference_state is None:
        reference_state = state_names[0]        # a setpoint moves the first state unless told
    if reference_state not in state_names:
        raise ValueError(f"reference_state {reference_state!r} is not a state {list(state_names)}")
    return state_names.index(reference_state)


def _measurement(y, n: int, who: str) -> np.ndarray:
    y = np.asarray(y, dtype=float).reshape(-1)
    if y.shape != (n,):
        raise ValueError(f"{who}.step: y must have {n} entries, got {y.shape[0]}")
    return y


class StateFeedbackController(StatelessObserveMixin):
    """u = sat(u_op − K (x − x_ref)) with y = all states in the model's order.

    Parameters
    ----------
    design : an object with ``K`` (n_u, n_x) (``LQRDesign``, ``PolePlacementDesign``) or K itself
    model : the LinearModel the gain was designed on (operating point and state names)
    u_max : symmetric limit on each input [its unit], None = unlimited
    reference : t [s] -> setpoint of ``reference_state`` (default: the model's first state), in its unit
    """

    def __init__(self, design, model: LinearModel, u_max: float | None = None,
                 reference: Callable[[float], float] | None = None, reference_state: str | None = None):
        self.K = _gain(design, model.n_u, model.n_x)
        self.model = model
        self.u_max = check_u_max(u_max)
        self.reference = reference
        self._ref_idx = _reference_index(model.state_names, reference_state, reference)

    def reset(self) -> None:
        return None

    def x_ref(self, t: float) -> np.ndarray:
        """The state setpoint at time t: x_op with the reference state replaced by reference(t)."""
        x_ref = self.model.x_op.astype(float).copy()
        if self._ref_idx is not None:
            x_ref[self._ref_idx] = float(self.reference(t))
        return x_ref

    def step(self, t: float, y) -> ControlStep:
        t0 = time.perf_counter()
        x = _measurement(y, self.model.n_x, type(self).__name__)
        x_ref = self.x_ref(t)
        u_unsat = self.model.u_op - self.K @ (x - x_ref)
        u = saturate(u_unsat, self.u_max)
        extras = {"u_unsat": u_unsat}
        if self._ref_idx is not None:
            extras["reference"] = x_ref[[self._ref_idx]]
        return ControlStep(u=u, status=STATUS_OK, solve_time=time.perf_counter() - t0, extras=extras)


class LQIController:
    """Integral LQR with anti-windup; y = all states in the design model's order.

    Control law at sample k (deviation from the operating point, tracked output 0 follows the
    reference, the others their operating values)::

        e[k] = C_t x[k] − r[k],   u[k] = sat(u_op − Kx (x[k] − x_ref[k]) − Ki q[k])
        q[k+1] = q[k] + dt·e[k] + (anti-windup term)

    The integrator update of step k is completed at step k+1, when the input really applied at
    step k is known (``observe_applied``; the controller's own saturated command if it was not
    reported). With Δ = u_applied − u_unsat (non-zero only while saturated):

    * ``"clamping"`` (conditional integration): the e·dt increment is skipped when Δ ≠ 0 and the
      increment would drive u_unsat further past the limit;
    * ``"back-calculation"``: q[k+1] = q[k] + dt·e[k] + (dt/T_t)·(−Ki)⁺ Δ, which pulls u_unsat
      back to the limit with time constant T_t = ``tracking_time`` [s] (default 0.1 s, ≥ dt);
    * ``"none"``: plain integration (for comparisons; winds up).
    """

    def __init__(self, design: IntegralLQRDesign, u_max: float | None = None,
                 reference: Callable[[float], float] | None = None, anti_windup: str = "clamping",
                 tracking_time: float | None = None):
        if anti_windup not in ANTI_WINDUP:
            raise ValueError(f"anti_windup must be one of {list(ANTI_WINDUP)}, got {anti_windup!r}")
        self.design = design
        self.u_max = check_u_max(u_max)
        self.reference = reference
        self.anti_windup = anti_windup
        dt = design.dt
        self.tracking_time = 0.1 if tracking_time is None else float(tracking_time)
        if not (math.isfinite(self.tracking_time) and self.tracking_time >= dt):
            raise ValueError(f"tracking_time must be a finite time >= dt = {dt} [s], got {tracking_time}")
        md = design.model_d
        if reference is not None and not callable(reference):
            raise ValueError(f"reference must be a callable t [s] -> setpoint or None, got {type(reference).__name__}")
        first = design.tracked[0]
        # The reference is the setpoint of the first tracked output; when that output is a state
        # the proportional part also acts on x − x_ref (no integrator lag on setpoint changes).
        self._ref_idx = md.state_names.index(first) if (reference is not None and first in md.state_names) else None
        self._back = np.linalg.pinv(-design.Ki)  # (n_t, n_u)
        self.reset()

    def reset(self) -> None:
        n_t = self.design.C_track.shape[0]
        self.q = np.zeros(n_t)
        self._pending: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (e, u_unsat, u_cmd)
        self._u_applied: np.ndarray | None = None

    def _setpoints(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        md = self.design.model_d
        x_ref = md.x_op.astype(float).copy()
        r = self.design.C_track @ md.x_op
        if self.reference is not None:
            r = r.copy()
            r[0] = float(self.reference(t))
            if self._ref_idx is not None:
                x_ref[self._ref_idx] = r[0]
        return x_ref, r

    def _finish_integration(self) -> None:
        if self._pending is None:
            return
        e, u_unsat, u_cmd = self._pending
        u_applied = u_cmd if self._u_applied is None else self._u_applied
        dt = self.design.dt
        excess = u_unsat - u_applied
        dq = dt * e
        if self.anti_windup == "clamping":
            du_int = -self.design.Ki @ dq
            if np.any((np.abs(excess) > 1e-12) & (np.sign(du_int) == np.sign(excess))):
                dq = np.zeros_like(dq)
        elif self.anti_windup == "back-calculation":
            dq = dq - (dt / self.tracking_time) * (self._back @ excess)
        self.q = self.q + dq
        self._pending = None
        self._u_applied = None

    def step(self, t: float, y) -> ControlStep:
        t0 = time.perf_counter()
        md = self.design.model_d
        x = _measurement(y, md.n_x, "LQIController")
        self._finish_integration()
        x_ref, r = self._setpoints(t)
        e = self.design.C_track @ x - r
        u_unsat = md.u_op - self.design.Kx @ (x - x_ref) - self.design.Ki @ self.q
        u = saturate(u_unsat, self.u_max)
        self._pending = (e, u_unsat, u)
        extras = {"q": self.q.copy(), "e": e, "u_unsat": u_unsat}
        if self.reference is not None:
            extras["reference"] = r[:1].copy()  # setpoint of the first tracked output
        return ControlStep(u=u, status=STATUS_OK, solve_time=time.perf_counter() - t0, extras=extras)

    def observe_applied(self, t: float, u_applied) -> None:
        self._u_applied = np.asarray(u_applied, dtype=float).reshape(self.design.model_d.n_u)


class LQGController:
    """Kalman filter + state feedback (separation principle): u = sat(u_op − K (x̂ − x_ref)).

    ``y`` holds the measured outputs in ``kalman_design.measured`` order. The filter's time
    update uses the input the plant really received (``observe_applied``), so a saturated or
    rate-limited actuator does not bias the estimate; without a report the controller's own
    (saturated) command is used.

    Parameters
    ----------
    design : object with ``K`` (n_u, n_x): a discrete LQR at the filter's sample time (its
        ``dt`` must equal the filter's; None = unknown, not checked), or a continuous gain
        (dt = 0) applied at the samples
    kalman_design : KalmanDesign
    form : ``"current"`` (control from x̂[k|k]) or ``"predictor"`` (from x̂[k|k−1])
    x0_hat : initial estimate (absolute), default the operating point
    """

    def __init__(self, design, kalman_design: KalmanDesign, u_max: float | None = None,
                 reference: Callable[[float], float] | None = None, form: str = "current",
                 x0_hat=None, reference_state: str | None = None):
        md = kalman_design.model_d
        self.K = _gain(design, md.n_u, md.n_x)
        dt_design = getattr(design, "dt", None)  # None: a bare K or a discrete gain of unknown sample time
        if dt_design and not np.isclose(dt_design, kalman_design.dt):
            raise ValueError(f"the gain's dt={dt_design} differs from the filter's dt={kalman_design.dt}")
        self.kalman_design = kalman_design
        self.filter = KalmanFilter(kalman_design, form=form, x0_hat=x0_hat)
        self.u_max = check_u_max(u_max)
        self.reference = reference
        self._ref_idx = _reference_index(md.state_names, reference_state, reference)
        self.reset()

    def reset(self) -> None:
        self.filter.reset()
        self._u_last: np.ndarray | None = None
        self._u_applied: np.ndarray | None = None

    def step(self, t: float, y) -> ControlStep:
        t0 = time.perf_counter()
        md = self.kalman_design.model_d
        y = _measurement(y, md.n_y, "LQGController")
        if self._u_last is not None:
            self.filter.predict(self._u_last if self._u_applied is None else self._u_applied)
        x_hat = self.filter.update(y)
        x_ref = md.x_op.astype(float).copy()
        if self._ref_idx is not None:
            x_ref[self._ref_idx] = float(self.reference(t))
        u_unsat = md.u_op - self.K @ (x_hat - x_ref)
        u = saturate(u_unsat, self.u_max)
        self._u_last = u
        self._u_applied = None
        extras = {"x_hat": x_hat, "u_unsat": u_unsat}
        if self._ref_idx is not None:
            extras["reference"] = x_ref[[self._ref_idx]]
        return ControlStep(u=u, status=STATUS_OK, solve_time=time.perf_counter() - t0, extras=extras)

    def observe_applied(self, t: float, u_applied) -> None:
        self._u_applied = np.asarray(u_applied, dtype=float).reshape(self.kalman_design.model_d.n_u)


class OpenLoopController(StatelessObserveMixin):
    """u = u_op at every sample, whatever is measured: no feedback (a baseline, and the only
    controller of a plant without inputs, where u has shape (0,))."""

    def __init__(self, u_op) -> None:
        self.u_op = np.asarray(u_op, dtype=float).reshape(-1)
        if not np.all(np.isfinite(self.u_op)):
            raise ValueError(f"u_op must be finite, got {self.u_op}")

    def reset(self) -> None:
        return None

    def step(self, t: float, y) -> ControlStep:
        return ControlStep(u=self.u_op.copy(), status=STATUS_OK, solve_time=0.0)
