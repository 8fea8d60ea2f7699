"""Cascade PID baseline for the cart-pole: an angle loop inside a cart-position loop.

Block diagram (θ from upright, positive toward +x; F pushes the cart toward +x)::

    θ_ref = clip( kp_x (r − x) + ki_x ∫(r − x) dt − kd_x D[x],  ±theta_ref_max )     outer loop
    F     = sat(  u_op + kp_θ (θ − θ_ref) + ki_θ ∫(θ − θ_ref) dt + kd_θ D[θ],  ±u_max )  inner loop

D[·] is the derivative of the *measurement* (no setpoint kick), filtered by a first-order lag of
time constant tf [s] and discretized by backward Euler:
D[k] = a D[k−1] + (1 − a) (y[k] − y[k−1]) / dt,  a = tf / (tf + dt).
Only x and θ are read; the velocities come from the filtered differences, as in a PID on sensors.

Signs: to bring the cart toward r > x the pole must first lean toward +x (θ_ref > 0); the inner
loop pushes the cart under the falling pole (F grows with θ). Without integrators and filters
the cascade is the state feedback F = kp_θ kp_x x + kp_θ kd_x v + kp_θ θ + kd_θ ω, so any
stabilizing gain with F = −K x, −K = [k1, k2, k3, k4] > 0, maps to
kp_θ = k3, kd_θ = k4, kp_x = k1/k3, kd_x = k2/k3 (:func:`cascade_from_state_feedback`).

Default tuning (:func:`default_cascade_tuning`): the gain of the pole-placement baseline
(continuous poles −1.4 ± 1.4j, −5, −8 [1/s] on the default cart-pole) mapped as above, a slow
position integrator (ki_x = kp_x / 8 s), no angle integrator, derivative filters tf = 0.01 s
(half a 50 Hz sample), θ_ref limited to ±0.3 rad. Its 50 Hz closed loop with the ZOH model is
stable (largest |z| = 0.997, the position integrator; gain interval [0.37, 4.97], PM 42.8°,
see :func:`designs.analysis.pid_margins`) and it balances the nonlinear twin from a 0.1 rad tilt
(tests/designs/test_margins.py, tests/designs/test_controllers.py).

Anti-windup (``anti_windup="clamping"``): an integrator is not advanced when its increment would
push a saturated output (F at ±u_max, or θ_ref at ±theta_ref_max) further past its limit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from cosim.protocol import STATUS_OK, ControlStep

STATE_ORDER: tuple[str, ...] = ("x", "v", "theta", "omega")


def check_u_max(u_max: float | None) -> float | None:
    """``u_max`` [N] must be None (unlimited) or a positive finite number."""
    if u_max is None:
        return None
    if isinstance(u_max, bool) or not isinstance(u_max, (int, float, np.floating)) or not math.isfinite(u_max) or u_max <= 0:
        raise ValueError(f"u_max must be None or a positive finite force [N], got {u_max!r}")
    return float(u_max)


def saturate(u: np.ndarray, u_max: float | None) -> np.ndarray:
    """Clip every entry of u to [−u_max, u_max] (no-op for None)."""
    u = np.asarray(u, dtype=float)
    return u.copy() if u_max is None else np.clip(u, -u_max, u_max)


@dataclass(frozen=True)
class PIDGains:
    """u = kp e + ki ∫e dt + kd D[y] with derivative filter time constant tf [s]; all ≥ 0."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tf: float = 0.01

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tf"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.floating)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"PIDGains.{name} must be a finite number >= 0, got {value!r}")


@dataclass(frozen=True)
class CascadePIDTuning:
    """Gains of the angle (inner, [N/rad], [N/(rad s)], ...) and position (outer, [rad/m], ...) loops."""

    angle: PIDGains
    position: PIDGains
    theta_ref_max: float = 0.3

    def __post_init__(self) -> None:
        if not (math.isfinite(self.theta_ref_max) and self.theta_ref_max > 0):
            raise ValueError(f"CascadePIDTuning.theta_ref_max must be > 0 [rad], got {self.theta_ref_max!r}")


def cascade_from_state_feedback(K, position_ti: float = 8.0, tf: float = 0.01,
                                theta_ref_max: float = 0.3) -> CascadePIDTuning:
    """The cascade equal to u = −K x (order x, v, θ, ω) plus a position integrator kp_x/position_ti.

    ``K`` must have −K > 0 entrywise (the cart-pole's stabilizing sign pattern); ``position_ti``
    [s] is the integral time of the outer loop (inf = no integrator).
    """
    k = -np.asarray(K, dtype=float).reshape(-1)
    if k.shape != (4,) or not np.all(np.isfinite(k)) or np.any(k <= 0):
        raise ValueError(f"K must be 4 gains with −K > 0 (order x, v, theta, omega), got {(-k).tolist()}")
    if not position_ti > 0:
        raise ValueError(f"position_ti must be > 0 [s] (inf for none), got {position_ti}")
    kp_x = k[0] / k[2]
    return CascadePIDTuning(
        angle=PIDGains(kp=float(k[2]), ki=0.0, kd=float(k[3]), tf=tf),
        position=PIDGains(kp=float(kp_x), ki=float(kp_x / position_ti), kd=float(k[1] / k[2]), tf=tf),
        theta_ref_max=theta_ref_max,
    )


def default_cascade_tuning(params=None) -> CascadePIDTuning:
    """Default tuning for the cart-pole with ``params`` (default ``CartPoleParams()``); see module doc."""
    from designs.linearize import linearize
    from designs.pole_placement import DEFAULT_POLES, place
    from plants.casadi_model import cartpole_model

    lin = linearize(cartpole_model(params))
    return cascade_from_state_feedback(place(lin.A, lin.B, DEFAULT_POLES).K)


def pid_state_space(tuning: CascadePIDTuning, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The unsaturated cascade as a discrete linear system ξ[k+1] = Ac ξ + Bc y, F = Cc ξ + Dc y.

    y = [x, θ] (deviations, reference 0); ξ = [x[k−1], θ[k−1], D[x], D[θ], ∫(r − x), ∫(θ − θ_ref)]
    with the integrator states dropped when their gain is 0 (so that no uncontrollable unit
    pole remains). Equal to :class:`PIDController` while θ_ref and F are inside their limits and
    from the second sample on (the controller starts with zero derivatives).
    """
    pos, ang = tuning.position, tuning.angle
    a_x, a_t = pos.tf / (pos.tf + dt), ang.tf / (ang.tf + dt)
    # Filter updates as rows over [ξ; y]: D_new = a D + (1 − a)(y − y_prev)/dt.
    # Order of the full state: 0 x_prev, 1 th_prev, 2 Dx, 3 Dth, 4 i_pos, 5 i_ang; then y: 6 x, 7 θ.
    dx_new = np.zeros(8)
    dx_new[[2, 0, 6]] = [a_x, -(1 - a_x) / dt, (1 - a_x) / dt]
    dth_new = np.zeros(8)
    dth_new[[3, 1, 7]] = [a_t, -(1 - a_t) / dt, (1 - a_t) / dt]
    th_ref = -pos.kp * np.eye(8)[6] + pos.ki * np.eye(8)[4] - pos.kd * dx_new
    e_th = np.eye(8)[7] - th_ref
    force = ang.kp * e_th + ang.ki * np.eye(8)[5] + ang.kd * dth_new
    nxt = np.vstack([np.eye(8)[6], np.eye(8)[7], dx_new, dth_new,
                     np.eye(8)[4] - dt * np.eye(8)[6], np.eye(8)[5] + dt * e_th])
    keep = [0, 1, 2, 3] + ([4] if pos.ki > 0 else []) + ([5] if ang.ki > 0 else [])
    cols = keep + [6, 7]
    M = nxt[np.ix_(keep, cols)]
    n = len(keep)
    Ac, Bc = M[:, :n], M[:, n:]
    Cc, Dc = force[keep].reshape(1, -1), force[[6, 7]].reshape(1, 2)
    return Ac, Bc, Cc, Dc


class _FilteredDerivative:
    def __init__(self, tf: float, dt: float):
        self.a = tf / (tf + dt)
        self.dt = dt
        self.reset()

    def reset(self) -> None:
        self.prev: float | None = None
        self.value = 0.0

    def __call__(self, y: float) -> float:
        if self.prev is not None:
            self.value = self.a * self.value + (1 - self.a) * (y - self.prev) / self.dt
        self.prev = y
        return self.value


class PIDController:
    """Cascade PID (see module docstring) sampled every ``dt`` [s].

    Parameters
    ----------
    tuning : CascadePIDTuning
    dt : sample time [s] (the master loop's control period)
    u_max : force limit [N] (None = unlimited); reference : t [s] -> cart setpoint [m], returned
        in ``ControlStep.extras["reference"]`` (shape (1,)) when given
    y_names : names of the entries of y (default all states x, v, theta, omega); only
        ``position`` and ``angle`` are read
    u_op : force at the operating point [N]
    anti_windup : ``"clamping"`` or ``"none"``
    """

    def __init__(self, tuning: CascadePIDTuning, dt: float, u_max: float | None = None,
                 reference: Callable[[float], float] | None = None,
                 y_names: Sequence[str] = STATE_ORDER, position: str = "x", angle: str = "theta",
                 u_op: float = 0.0, anti_windup: str = "clamping"):
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sample time [s], got {dt!r}")
        if anti_windup not in ("clamping", "none"):
            raise ValueError(f"anti_windup must be 'clamping' or 'none', got {anti_windup!r}")
        y_names = tuple(y_names)
        for role, name in (("position", position), ("angle", angle)):
            if name not in y_names:
                raise ValueError(f"{role} {name!r} is not in y_names {list(y_names)}")
        if reference is not None and not callable(reference):
            raise ValueError("reference must be a callable t [s] -> setpoint [m] or None")
        self.tuning, self.dt = tuning, float(dt)
        self.u_max = check_u_max(u_max)
        self.reference = reference
        self.y_names = y_names
        self._ix, self._ith = y_names.index(position), y_names.index(angle)
        self.u_op = float(u_op)
        self.anti_windup = anti_windup
        self._dx = _FilteredDerivative(tuning.position.tf, self.dt)
        self._dth = _FilteredDerivative(tuning.angle.tf, self.dt)
        self.reset()

    def reset(self) -> None:
        self.i_pos = 0.0    # ∫(r − x) dt [m s]
        self.i_ang = 0.0    # ∫(θ − θ_ref) dt [rad s]
        self._dx.reset()
        self._dth.reset()

    def step(self, t: float, y) -> ControlStep:
        t0 = time.perf_counter()
        y = np.asarray(y, dtype=float).reshape(-1)
        if y.shape != (len(self.y_names),):
            raise ValueError(f"PIDController.step: y must have {len(self.y_names)} entries {list(self.y_names)}")
        pos, ang = self.tuning.position, self.tuning.angle
        x, theta = float(y[self._ix]), float(y[self._ith])
        r = 0.0 if self.reference is None else float(self.reference(t))
        # Outer loop: position -> angle setpoint.
        e_x = r - x
        d_x = self._dx(x)
        th_unsat = pos.kp * e_x + pos.ki * self.i_pos - pos.kd * d_x
        th_ref = float(np.clip(th_unsat, -self.tuning.theta_ref_max, self.tuning.theta_ref_max))
        # Inner loop: angle -> force.
        e_th = theta - th_ref
        d_th = self._dth(theta)
        f_unsat = self.u_op + ang.kp * e_th + ang.ki * self.i_ang + ang.kd * d_th
        force = f_unsat if self.u_max is None else float(np.clip(f_unsat, -self.u_max, self.u_max))
        # Integrators (conditional integration when an output is saturated).
        excess_f = f_unsat - force
        excess_th = th_unsat - th_ref
        inc_pos, inc_ang = self.dt * e_x, self.dt * e_th
        if self.anti_windup == "clamping":
            dF_pos = -ang.kp * pos.ki * inc_pos  # effect on F through θ_ref
            if (excess_f != 0 and np.sign(dF_pos) == np.sign(excess_f)) or (
                excess_th != 0 and np.sign(pos.ki * inc_pos) == np.sign(excess_th)
            ):
                inc_pos = 0.0
            if excess_f != 0 and np.sign(ang.ki * inc_ang) == np.sign(excess_f):
                inc_ang = 0.0
        extras = {"theta_ref": th_ref, "i_pos": self.i_pos, "i_ang": self.i_ang, "u_unsat": np.array([f_unsat])}
        if self.reference is not None:
            extras["reference"] = np.array([r])
        self.i_pos += inc_pos
        self.i_ang += inc_ang
        return ControlStep(u=np.array([force]), status=STATUS_OK, solve_time=time.perf_counter() - t0, extras=extras)

    def observe_applied(self, t: float, u_applied) -> None:
        return None
