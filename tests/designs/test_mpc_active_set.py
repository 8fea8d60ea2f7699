"""Linear MPC on the dual active-set kernel (mpc-active-set) and mpc-osqp against a Clarabel
reference at 1e-12 on the scaled sparse QP, at random states where the force, track, angle and
rate bounds are active; cold and warm started."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.protocol import STATUS_FALLBACK_LQR, STATUS_OK, Controller
from designs import discretize, linearize
from designs.mpc import ClarabelReference, MPCSolverError, mpc_design
from designs.mpc_active_set import ActiveSetMPC, condense, dual_data
from designs.mpc_osqp import OsqpMPC
from plants.casadi_model import cartpole_model
from plants.problem import symmetric_bounds

DT = 0.02
Q = np.diag([4.0, 0.25, 100.0, 1.0])
R = 1.0 / 400.0
#: the large_tilt limits, plus a rate bound of 1.5 N per sample (75 N/s)
F_MAX, X_MAX, THETA_MAX, DF_MAX = 15.0, 0.3, 0.5, 1.5
TOL_N = 1e-6          # the active-set kernel: the move of the reference optimum
TOL_OSQP_N = 1e-4     # mpc-osqp: ADMM at eps 1e-7 without polishing


@pytest.fixture(scope="module")
def model_d():
    return discretize(linearize(cartpole_model()), DT)


@pytest.fixture(scope="module")
def design(model_d):
    return mpc_design(model_d, 30, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), du_max=DF_MAX)


@pytest.fixture(scope="module")
def reference(design):
    return ClarabelReference(design)


@pytest.fixture(scope="module")
def constrained_states(design, reference):
    """Random (state, last force) pairs at which the reference optimum has an active bound,
    until each of the input, rate, x and theta bounds is active at ≥ 3 of them; with their moves."""
    rng = np.random.default_rng(13)
    half = np.array([0.35, 1.2, 0.55, 2.0])
    picked, seen = [], {"input": 0, "rate": 0, "x": 0, "theta": 0}
    while len(picked) < 40 or min(seen.values()) < 3:
        x = half * (2 * rng.random(4) - 1)
        u_prev = float(rng.uniform(-F_MAX, F_MAX))
        u_ref, _, z = reference.solve(x, u_prev)
        act = reference.active(z, x, u_prev)
        if any(act.values()):
            picked.append((x, u_prev, u_ref))
            for k, v in act.items():
                seen[k] += int(v)
        assert len(picked) < 400, seen
    return picked


def _step(ctrl, x, u_prev):
    ctrl.observe_applied(0.0, np.array([u_prev]))
    return ctrl.step(0.0, x)


def test_is_a_controller(design):
    assert isinstance(ActiveSetMPC(design), Controller)


def test_dual_of_the_condensed_qp_is_consistent(design):
    """G = C H⁻¹ Cᵀ is symmetric PSD and H is the Hessian of the sparse QP's cost in ũ."""
    cq = condense(design)
    dd = dual_data(cq)
    assert np.allclose(dd.G, dd.G.T)
    assert np.linalg.eigvalsh(dd.G).min() > -1e-9 * np.abs(dd.G).max()
    assert np.linalg.eigvalsh(cq.H).min() > 0


def test_first_move_equals_clarabel_cold(design, constrained_states):
    ctrl = ActiveSetMPC(design)
    for x, u_prev, u_ref in constrained_states:
        ctrl.reset()
        s = _step(ctrl, x, u_prev)
        assert s.status == STATUS_OK and s.extras["solver"] == "active-set", s.extras["solver_status"]
        assert abs(s.u[0] - u_ref) <= TOL_N, (x, u_prev, s.u[0], u_ref)


def test_first_move_equals_clarabel_warm(design, constrained_states):
    """One controller steps through all states in turn: each solve warm starts from the
    multipliers of a different state (a far harder warm start than a closed loop's)."""
    ctrl = ActiveSetMPC(design)
    for x, u_prev, u_ref in constrained_states + constrained_states[::-1]:
        s = _step(ctrl, x, u_prev)
        assert s.status == STATUS_OK and s.extras["solver"] == "active-set", s.extras["solver_status"]
        assert abs(s.u[0] - u_ref) <= TOL_N, (x, u_prev, s.u[0], u_ref)


def test_closed_loop_from_a_large_tilt_equals_clarabel(model_d):
    """large_tilt's problem (N = 40, no rate bound) in closed loop on the linear model: every
    move within 1e-6 N of the reference, never a retry; the track bound is reached."""
    d = mpc_design(model_d, 40, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))
    ref = ClarabelReference(d)
    ctrl = ActiveSetMPC(d)
    x = np.array([0.0, 0.0, 0.3, 0.0])
    hard = 0
    for k in range(60):
        s = ctrl.step(k * DT, x)
        u_ref, _, z = ref.solve(x)
        hard += ref.is_hard(z, x)
        assert s.extras["solver"] == "active-set", s.extras["solver_status"]
        assert abs(s.u[0] - u_ref) <= TOL_N, (k, s.u[0], u_ref)
        x = d.model.A @ x + d.model.B[:, 0] * u_ref
    assert hard >= 10


def test_osqp_first_move_equals_clarabel_cold_and_warm(design, constrained_states):
    """mpc-osqp, never retried: where ADMM stops at max_iter its multipliers seed the polish."""
    cold, warm = OsqpMPC(design), OsqpMPC(design)
    for x, u_prev, u_ref in constrained_states:
        cold.reset()
        for ctrl in (cold, warm):
            s = _step(ctrl, x, u_prev)
            assert s.extras["solver"] in ("osqp", "osqp+polish"), s.extras["solver_status"]
            assert abs(s.u[0] - u_ref) <= TOL_OSQP_N, (x, u_prev, s.u[0], u_ref, s.extras["solver"])


def test_unconstrained_state_gives_the_lqr_move_without_iterations(design):
    ctrl = ActiveSetMPC(design)
    x = np.array([0.01, 0.0, 0.01, 0.0])
    s = ctrl.step(0.0, x)
    assert s.extras["iterations"] == 0
    assert s.u[0] == pytest.approx(float((-design.lqr.K @ x)[0]), abs=1e-9)


def test_prediction_and_slack_match_the_reference(design, reference):
    """Far outside the track the soft bound is violated: σ and the predicted states equal
    Clarabel's."""
    x = np.array([0.36, 0.5, 0.0, 0.0])
    ctrl = ActiveSetMPC(design)
    s = ctrl.step(0.0, x)
    _, _, z = reference.solve(x)
    L = reference.qp.layout
    xs = z[L.x_all()].reshape(L.horizon + 1, design.n_x) * design.x_scale
    assert np.max(np.abs(s.extras["x_pred"] - xs)) < 1e-6
    sigma = z[L.slack_all()].max() * design.slack_scale
    assert sigma > 0.1 and s.extras["slack_max"] == pytest.approx(sigma, abs=1e-7)
    assert s.extras["violation_now"] == pytest.approx(0.36 / X_MAX - 1.0)


def test_reference_setpoint_equals_clarabel(model_d):
    d = mpc_design(model_d, 30, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))
    ref = ClarabelReference(d)
    ctrl = ActiveSetMPC(d, reference=lambda t: 0.25)
    x = np.array([-0.2, 0.0, 0.05, 0.0])
    s = ctrl.step(0.0, x)
    assert abs(s.u[0] - ref.solve(x, reference=0.25)[0]) <= TOL_N
    assert s.extras["reference"][0] == 0.25


def test_kernel_failure_applies_the_policy(design):
    x = np.array([0.25, 1.0, 0.4, 1.0])
    ctrl = ActiveSetMPC(design, max_iter=1, retry=False)
    s = ctrl.step(0.0, x)
    assert s.status == STATUS_FALLBACK_LQR and "maximum iterations" in s.extras["solver_status"]
    with pytest.raises(MPCSolverError):
        ActiveSetMPC(design, max_iter=1, retry=False, on_failure="raise").step(0.0, x)
    retried = ActiveSetMPC(design, max_iter=1).step(0.0, x)
    assert retried.extras["solver"] == "clarabel"


def test_nan_state_is_a_failure_not_a_crash(design):
    s = ActiveSetMPC(design, on_failure="hold_last").step(0.0, np.array([np.nan, 0, 0, 0]))
    assert s.status == "hold_last" and s.u[0] == 0.0


@pytest.mark.parametrize("kwargs, name", [({"max_iter": 0}, "max_iter"), ({"tol": -1.0}, "tol")])
def test_bad_parameters_raise_value_error_naming_them(design, kwargs, name):
    with pytest.raises(ValueError, match=name):
        ActiveSetMPC(design, **kwargs)


def test_operating_point_off_centre_equals_clarabel():
    """Deviation variables around x_op = 0.3 m: the soft bounds stay absolute (|x| ≤ x_max)
    in the condensed rows too; the move equals the reference's, and 0 at the operating point."""
    model_off = discretize(linearize(cartpole_model(), x_op=[0.3, 0.0, 0.0, 0.0]), DT)
    d = mpc_design(model_off, 30, Q, R, F_MAX, bounds=symmetric_bounds({"x": 0.5, "theta": THETA_MAX}))
    ref = ClarabelReference(d)
    ctrl = ActiveSetMPC(d, on_failure="raise")
    hard = []
    for x in (np.array([0.75, 0.8, 0.0, 0.0]), np.array([-0.1, -0.8, 0.1, 0.0]), np.array([0.3, 0.0, 0.0, 0.0])):
        s = ctrl.step(0.0, x)
        u_ref, _, z = ref.solve(x)
        hard.append(ref.is_hard(z, x))
        assert abs(s.u[0] - u_ref) <= TOL_N, (x, s.u[0], u_ref)
    assert hard[0]                                     # the track end 0.2 m away is reached
    assert abs(s.u[0]) <= 1e-9


def _row_multipliers(ctrl) -> np.ndarray:
    """λ (m,) of the condensed rows from the kernel's last solution: α, plus β on a soft row."""
    xp = ctrl._work["x_prev"]
    m = ctrl.cq.m
    return xp[:m] + np.bincount(ctrl._vrow[m:], weights=xp[m:], minlength=m)


def test_warm_start_from_the_previous_solution_shifted_by_one_stage(design):
    """The kernel's warm start (warm = 1) takes the previous sample's multipliers one stage on.
    From x0 the optimum saturates the first moves and leaves the tail of the horizon free, so
    at x1 = x_pred[1] (the design's own model, the optimal move applied) the principle of
    optimality makes the shifted solution plus one LQR move the optimum again (checked here on
    the moves): started from its shifted multipliers the kernel needs exactly one iteration,
    where the cold start needs several and the unshifted multipliers (the previous problem's
    active set one stage off) more than one."""
    ctrl, cold = ActiveSetMPC(design, retry=False), ActiveSetMPC(design, retry=False)
    x0 = np.array([-0.2, 0.0, 0.25, 0.0])
    s0 = ctrl.step(0.0, x0)
    z0 = ctrl._z.copy()
    assert s0.extras["iterations"] >= 3 and s0.u[0] == pytest.approx(11.7695, abs=1e-4)
    lam0 = _row_multipliers(ctrl)
    x1 = s0.extras["x_pred"][1]
    ctrl.observe_applied(0.0, s0.u)
    s1 = ctrl.step(DT, x1)
    cold.observe_applied(0.0, s0.u)
    c1 = cold.step(DT, x1)
    np.testing.assert_allclose(ctrl._z[:-1], z0[1:], atol=1e-9)   # the shifted moves are optimal
    assert s1.u[0] == pytest.approx(c1.u[0], abs=1e-9)
    assert c1.extras["iterations"] >= 3
    assert s1.extras["iterations"] == 1
    # the same problem from the unshifted multipliers (warm = 2): not its optimum
    unshifted = ActiveSetMPC(design, retry=False)
    unshifted.observe_applied(0.0, s0.u)
    unshifted.set_multipliers(lam0)
    u1 = unshifted.step(DT, x1)
    assert u1.u[0] == pytest.approx(c1.u[0], abs=1e-9) and u1.extras["iterations"] > 1


def test_multipliers_of_the_same_problem_start_at_its_optimum(design):
    """``set_multipliers`` (warm = 2) starts the kernel from the given multipliers as they are:
    given the optimum's own, the same problem is solved in one iteration; the same
    multipliers shifted one stage (warm = 1) are one stage off and need more."""
    x0 = np.array([0.0, 0.0, 0.3, 0.0])
    ctrl = ActiveSetMPC(design, retry=False)
    s0 = ctrl.step(0.0, x0)
    assert s0.extras["iterations"] >= 10
    lam = _row_multipliers(ctrl)
    again = ActiveSetMPC(design, retry=False)
    again.set_multipliers(lam)
    s = again.step(0.0, x0)
    assert s.u[0] == pytest.approx(s0.u[0], abs=1e-9)
    assert s.extras["iterations"] == 1
    shifted = ActiveSetMPC(design, retry=False)
    shifted.step(0.0, x0)                          # leaves warm = 1 with the same multipliers
    s = shifted.step(0.0, x0)
    assert s.u[0] == pytest.approx(s0.u[0], abs=1e-9) and s.extras["iterations"] > 1
