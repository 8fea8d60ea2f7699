"""Small helpers shared by the design tests: random systems and a nonlinear simulator."""

from __future__ import annotations

import numpy as np

from plants.casadi_model import rk4


def random_system(rng: np.random.Generator, n: int, m: int):
    """A random (almost surely controllable) pair with weights Q ≥ 0, R > 0 and a feasible cross term N."""
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    F = rng.normal(size=(n + m, n + m))
    H = F @ F.T + 0.1 * np.eye(n + m)
    return A, B, H[:n, :n], H[n:, n:], H[:n, n:]


_STEP_CACHE: dict = {}


def _rk4_step(model, dt: float, substeps: int):
    """CasADi function (x, u) -> x after dt [s] by ``substeps`` RK4 steps with u held (ZOH)."""
    import casadi as ca

    key = (id(model.f), dt, substeps)
    if key not in _STEP_CACHE:
        x = ca.SX.sym("x", model.n_x)
        u = ca.SX.sym("u", model.n_u)
        xk = rk4(model.f, x, u, model.params.as_vector(), dt, substeps)
        _STEP_CACHE[key] = ca.Function("rk4_step", [x, u], [xk])
    return _STEP_CACHE[key]


def simulate_nonlinear(model, controller, x0, duration, dt, f_dist=0.0, substeps=10, u_max_plant=None):
    """RK4 simulation of the CasADi twin under a sampled controller (ZOH), returns (t, X, U, steps)."""
    step_fn = _rk4_step(model, dt, substeps)
    x = np.asarray(x0, dtype=float).copy()
    n_steps = int(round(duration / dt))
    X, U, steps = [x.copy()], [], []
    controller.reset()
    for k in range(n_steps):
        t = k * dt
        step = controller.step(t, x)
        u = step.u if u_max_plant is None else np.clip(step.u, -u_max_plant, u_max_plant)
        controller.observe_applied(t, u)
        x = np.asarray(step_fn(x, [float(u[0]), f_dist, 0.0]), dtype=float).reshape(-1)
        X.append(x.copy())
        U.append(u.copy())
        steps.append(step)
    return np.arange(n_steps + 1) * dt, np.array(X), np.array(U), steps


def assert_same_poles(actual, desired, tol: float = 1e-8) -> None:
    """Each desired eigenvalue matched to a distinct actual one within tol·max(1, |λ|)."""
    actual = list(np.asarray(actual, dtype=complex))
    desired = np.asarray(desired, dtype=complex)
    assert len(actual) == len(desired)
    for lam in desired:
        j = int(np.argmin([abs(a - lam) for a in actual]))
        assert abs(actual[j] - lam) <= tol * max(1.0, abs(lam)), (actual, desired)
        actual.pop(j)


def simulate_linear(model_d, controller, duration, x0=None, f_dist=0.0, u_max_plant=None):
    """x[k+1] = Ad x + Bd (u + f_dist) (the disturbance force enters like F) under a controller
    reading all states; the plant's own clipping ``u_max_plant`` is reported through
    ``observe_applied``. Returns (X (n+1, n_x), U (n, n_u), steps)."""
    x = np.zeros(model_d.n_x) if x0 is None else np.asarray(x0, dtype=float).copy()
    controller.reset()
    X, U, steps = [x.copy()], [], []
    for k in range(int(round(duration / model_d.dt))):
        t = k * model_d.dt
        step = controller.step(t, model_d.x_op + x)
        u = step.u if u_max_plant is None else np.clip(step.u, -u_max_plant, u_max_plant)
        controller.observe_applied(t, u)
        x = model_d.A @ x + model_d.B @ (u - model_d.u_op + f_dist)
        X.append(x.copy())
        U.append(np.array(u, dtype=float))
        steps.append(step)
    return np.array(X), np.array(U), steps
