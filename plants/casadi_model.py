"""The CasADi twin of the cart-pole: the same equations as ``plants/cartpole/model.c``.

Equations (θ from upright, positive toward +x; pole centre of mass at ``l`` from the pivot)::

    (M + m) ẍ + m l cos θ · θ̈ − m l sin θ · θ̇² = F + F_dist − b_cart ẋ
    m l cos θ · ẍ + (m l² + J) θ̈ − m g l sin θ = tau_dist − b_pole θ̇

solved as a 2×2 linear system for ẍ and θ̈ (Cramer's rule, as in the C model).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from plants.params import CartPoleParams

STATE_NAMES: tuple[str, ...] = ("x", "v", "theta", "omega")
INPUT_NAMES: tuple[str, ...] = ("F", "F_dist", "tau_dist")
CONTROL_INPUT: str = "F"
DISTURBANCE_INPUTS: tuple[str, ...] = ("F_dist", "tau_dist")
STATE_UNITS: tuple[str, ...] = ("m", "m/s", "rad", "rad/s")
INPUT_UNITS: tuple[str, ...] = ("N", "N", "N.m")


def cartpole_rhs(x, u, p):
    """Right-hand side ẋ = f(x, u, p) for CasADi symbols or plain floats.

    x = [x, v, theta, omega], u = [F, F_dist, tau_dist],
    p = [M, m, l, J, b_cart, b_pole, g] (order of :meth:`CartPoleParams.names`).
    """
    v, theta, omega = x[1], x[2], x[3]
    force, f_dist, tau_dist = u[0], u[1], u[2]
    M, m, l, J, b_cart, b_pole, g = (p[i] for i in range(7))
    s = ca.sin(theta)
    c = ca.cos(theta)
    a11 = M + m
    a12 = m * l * c
    a22 = m * l * l + J
    r1 = force + f_dist - b_cart * v + m * l * s * omega * omega
    r2 = tau_dist - b_pole * omega + m * g * l * s
    det = a11 * a22 - a12 * a12
    xdd = (a22 * r1 - a12 * r2) / det
    thdd = (a11 * r2 - a12 * r1) / det
    return ca.vertcat(v, xdd, omega, thdd)


@dataclass(frozen=True)
class NonlinearModel:
    """A continuous-time nonlinear plant ``ẋ = f(x, u, p)`` with names.

    ``f`` is a CasADi Function (x[n_x], u[n_u], p[n_p]) -> xdot[n_x]; ``params`` are the
    default parameter values used when the caller does not pass ``p``. Outputs are the states.
    """

    f: ca.Function
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    param_names: tuple[str, ...]
    params: CartPoleParams = field(default_factory=CartPoleParams)
    control_input: str = CONTROL_INPUT

    @property
    def n_x(self) -> int:
        return len(self.state_names)

    @property
    def n_u(self) -> int:
        return len(self.input_names)

    def rhs(self, x, u, p=None) -> np.ndarray:
        """Evaluate ẋ numerically; ``p`` defaults to ``self.params``. Returns shape (n_x,)."""
        pv = self.params.as_vector() if p is None else p
        return np.asarray(self.f(x, u, pv), dtype=float).reshape(-1)

    def jacobians(self, x, u, p=None) -> tuple[np.ndarray, np.ndarray]:
        """Exact Jacobians (∂f/∂x [n_x×n_x], ∂f/∂u [n_x×n_u]) at (x, u, p)."""
        pv = self.params.as_vector() if p is None else p
        A, B = self._jacobian_function()(x, u, pv)
        return np.asarray(A, dtype=float), np.asarray(B, dtype=float)

    def _jacobian_function(self) -> ca.Function:
        """CasADi Function (x, u, p) -> (A, B) of this model's ``f``, built on first use and kept
        with the model (a cache keyed by ``id(f)`` would hand a new model a dead one's Jacobian)."""
        jac = self.__dict__.get("_jac")
        if jac is None:
            xs = ca.SX.sym("x", self.n_x)
            us = ca.SX.sym("u", self.n_u)
            ps = ca.SX.sym("p", len(self.param_names))
            rhs = self.f(xs, us, ps)
            jac = ca.Function(f"{self.f.name()}_jac", [xs, us, ps], [ca.jacobian(rhs, xs), ca.jacobian(rhs, us)],
                              ["x", "u", "p"], ["A", "B"])
            object.__setattr__(self, "_jac", jac)  # frozen dataclass: a cache, not a field
        return jac


def rk4(f, x, u, p, dt: float, substeps: int = 1):
    """Classical RK4 of ``ẋ = f(x, u, p)`` over ``dt`` [s] in ``substeps`` equal steps, u held
    (zero-order hold). Works on CasADi symbols and numbers; returns x(t + dt)."""
    if substeps < 1:
        raise ValueError(f"rk4: substeps must be >= 1, got {substeps}")
    h = dt / substeps
    for _ in range(substeps):
        k1 = f(x, u, p)
        k2 = f(x + h / 2 * k1, u, p)
        k3 = f(x + h / 2 * k2, u, p)
        k4 = f(x + h * k3, u, p)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def cartpole_model(params: CartPoleParams | None = None) -> NonlinearModel:
    """The CasADi twin of the CartPole FMU with the given default parameters."""
    xs = ca.SX.sym("x", len(STATE_NAMES))
    us = ca.SX.sym("u", len(INPUT_NAMES))
    ps = ca.SX.sym("p", len(CartPoleParams.names()))
    f = ca.Function("cartpole_f", [xs, us, ps], [cartpole_rhs(xs, us, ps)], ["x", "u", "p"], ["xdot"])
    return NonlinearModel(
        f=f,
        state_names=STATE_NAMES,
        input_names=INPUT_NAMES,
        param_names=CartPoleParams.names(),
        params=params if params is not None else CartPoleParams(),
    )
