"""The NMPC's own SQP (designs/nmpc_sqp.py, solver "sqp-active-set"), checked against
independent computations: CasADi's symbolic derivatives of the single-shooting problem, and
IPOPT (interior point, multiple shooting) at a tight tolerance on the same NLP."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from cosim.protocol import STATUS_OK
from designs import discretize, linearize
from designs.mpc import mpc_design
from designs.mpc_cvxpy import CvxpyMPC
from designs.nmpc_casadi import DEFAULT_SOLVER, FMU_SOLVER, OWN_SQP, NonlinearMPC
from plants.casadi_model import NonlinearModel, cartpole_model, rk4
from plants.problem import symmetric_bounds

DT = 0.02
Q = np.diag([4.0, 0.25, 100.0, 1.0])
R = 1.0 / 400.0
#: large_tilt's problem: N = 25, |F| ≤ 15 N, |x| ≤ 0.3 m and |θ| ≤ 0.5 rad soft
LARGE_TILT = dict(dt=DT, horizon=25, Q=Q, R=R, u_max=15.0, bounds=symmetric_bounds({"x": 0.3, "theta": 0.5}))
#: the first move and the predicted states against IPOPT at 1e-12 [N], [state units]
TOL_U = 1e-6
TOL_X = 1e-6


@pytest.fixture(scope="module")
def model():
    return cartpole_model()


def _advance(model, x, force: float) -> np.ndarray:
    """One control period of the twin (RK4, 4 substeps), the force held."""
    p = model.params.as_vector()
    return np.asarray(rk4(model.f, x, np.array([force, 0.0, 0.0]), p, DT, 4), float).ravel()


def ipopt(model, **kw) -> NonlinearMPC:
    return NonlinearMPC(model, solver="ipopt", retry_solver=None, on_failure="raise",
                        solver_options={"ipopt": {"tol": 1e-12, "max_iter": 500}}, **kw)


def test_default_solver_is_the_own_sqp_for_the_twin(model):
    assert DEFAULT_SOLVER == OWN_SQP
    assert NonlinearMPC(model, **LARGE_TILT).solver_name == OWN_SQP


def test_derivatives_equal_casadi_symbolic_ones(model):
    """J, ∇J, the soft rows and the exact Hessian of J + νᵀs from the condensing (C) against
    CasADi's symbolic gradient, Jacobian and Hessian of the single-shooting rollout."""
    ctrl = NonlinearMPC(model, **LARGE_TILT)
    sqp, N = ctrl._sqp, ctrl.horizon
    n_s = len(ctrl.constraints)
    xs, us = ctrl.x_scale, ctrl.u_scale
    u = ca.SX.sym("u", N)
    x0 = ca.SX.sym("x0", 4)
    nu = ca.SX.sym("nu", N * n_s)
    Qt, St = ca.DM(ctrl.Q * np.outer(xs, xs)), ca.DM(ctrl.S * np.outer(xs, xs))
    Rt = float(ctrl.R[0, 0] * us * us)
    J, x, soft = 0, x0, []
    for k in range(N):
        J += ca.bilin(Qt, x, x) + Rt * u[k] ** 2
        x = ctrl._F(x, u[k])
        soft += [x[i] for i in ctrl.design.soft_index]
    J += ca.bilin(St, x, x)
    soft = ca.vertcat(*soft)
    ref = ca.Function("ref", [u, x0, nu], [J, ca.gradient(J, u), soft, ca.jacobian(soft, u),
                                           ca.hessian(J + ca.dot(nu, soft), u)[0]])
    rng = np.random.default_rng(7)
    for _ in range(3):
        uv = rng.uniform(-0.7, 0.7, N)
        xv = rng.uniform(-1, 1, 4) * np.array([0.3, 1.0, 0.3, 1.0]) / xs
        nuv = rng.normal(0, 30, N * n_s)
        J_r, g_r, s_r, Js_r, H_r = (np.asarray(v) for v in ref(uv, xv, nuv))
        J_c, g_c, s_c, Js_c, H_c = sqp.derivatives(uv, xv, 0.0, nuv.reshape(N, n_s))
        assert J_c == pytest.approx(J_r.item(), rel=1e-12)
        np.testing.assert_allclose(g_c, g_r.ravel(), rtol=1e-10, atol=1e-10 * np.abs(g_r).max())
        np.testing.assert_allclose(s_c.ravel(), s_r.ravel(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(Js_c, Js_r, rtol=0, atol=1e-12 * max(1.0, np.abs(Js_r).max()))
        np.testing.assert_allclose(H_c, H_r, rtol=0, atol=1e-10 * np.abs(H_r).max())


def test_the_stationarity_test_holds_at_the_solution_with_the_kernels_multipliers(model):
    """At a solution with the force bound and soft track rows active (their multipliers carry
    a gradient term of ~4e3 in the scaled units), the Lagrangian gradient ∇J + Σ λ_i ∇c_i,
    computed here from CasADi's symbolic ∇J and soft-row Jacobian and the kernel's row
    multipliers λ, vanishes to the SQP's dual tolerance, and the SQP's own KKT test (which ends
    a solve after a full step without another QP) accepts the point. With the multiplier
    term's sign flipped the gradient is ~8e3: the test would never pass at an active bound,
    and every such solve would take one more QP than it needs (the moves stay the same, which
    is why no test of the moves alone can tell)."""
    from designs.nmpc_sqp import TOL_DU

    ctrl = NonlinearMPC(model, **LARGE_TILT, retry_solver=None, on_failure="raise")
    x = np.array([0.2, 0.3, 0.2, 0.1])
    st = ctrl.step(0.0, x)
    assert st.status == STATUS_OK and st.extras["solver_status"] == "Solve_Succeeded"
    assert st.u[0] == pytest.approx(15.0) and st.extras["slack_max"] > 0.1    # force and track rows active
    sqp, N, n_s = ctrl._sqp, ctrl.horizon, len(ctrl.constraints)
    u, x0 = ctrl._u_moves.copy(), x / ctrl.x_scale
    lam, _ = sqp._row_lambdas()
    b = sqp.blocks
    # CasADi's gradient of the cost and Jacobian of the soft rows (the predicted soft states)
    uu = ca.SX.sym("u", N)
    xs, us = ctrl.x_scale, ctrl.u_scale
    Qt, St = ca.DM(ctrl.Q * np.outer(xs, xs)), ca.DM(ctrl.S * np.outer(xs, xs))
    Rt = float(ctrl.R[0, 0] * us * us)
    J, xk, soft = 0, ca.DM(x0), []
    for k in range(N):
        J += ca.bilin(Qt, xk, xk) + Rt * uu[k] ** 2
        xk = ctrl._F(xk, uu[k])
        soft += [xk[i] for i in ctrl.design.soft_index]
    J += ca.bilin(St, xk, xk)
    soft = ca.vertcat(*soft)
    g, Js = (np.asarray(v) for v in ca.Function("kkt", [uu], [ca.gradient(J, uu), ca.jacobian(soft, uu)])(u))
    term = lam[b["input_upper"]] - lam[b["input_lower"]] + Js.T @ (lam[b["soft_upper"]] - lam[b["soft_lower"]])
    assert np.abs(term).max() > 10.0                 # the multipliers matter here
    assert np.abs(g.ravel() + term).max() <= TOL_DU
    assert np.abs(g.ravel() - term).max() > 10.0
    nu = (lam[b["soft_upper"]] - lam[b["soft_lower"]]).reshape(N, n_s)
    _, _, s_now, _, _ = sqp.derivatives(u, x0, 0.0, nu)
    assert sqp._kkt_point(s_now, s_now, lam)
    assert not sqp._kkt_point(s_now, s_now, 0.0 * lam)   # without the multipliers: not stationary


def _random_constrained_states(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    lo = np.array([-0.35, -1.0, -0.4, -1.5])
    return [rng.uniform(lo, -lo) for _ in range(n)]


def test_first_move_equals_ipopt_at_random_constrained_states_cold_and_warm(model):
    """At random states of large_tilt's problem (force, track and angle bounds active), from a
    cold start and warm from the solution at a nearby state: the first move within 1e-6 N and
    the predicted states within 1e-6 of IPOPT at tol 1e-12, with no retry."""
    ours = NonlinearMPC(model, **LARGE_TILT, retry_solver=None, on_failure="raise")
    ref = ipopt(model, **LARGE_TILT)
    seen = {"force": 0, "track": 0, "angle": 0}
    for x in _random_constrained_states(12, seed=3):
        for warm in (False, True):
            ours.reset()
            if warm:                                    # the previous sample, a step back
                ours.step(0.0, x - np.array([x[1], 0.0, x[3], 0.0]) * DT)
            st = ours.step(DT if warm else 0.0, x)
            ref.reset()
            rs = ref.step(0.0, x)
            assert st.status == STATUS_OK and st.extras["solver"] == OWN_SQP, st.extras["solver_status"]
            assert abs(st.u[0] - rs.u[0]) <= TOL_U, (x, warm, st.u[0], rs.u[0])
            assert np.max(np.abs(st.extras["x_pred"] - rs.extras["x_pred"])) <= TOL_X
        pred = rs.extras["x_pred"]
        seen["force"] += abs(abs(rs.u[0]) - 15.0) < 1e-6
        seen["track"] += np.max(np.abs(pred[1:, 0])) >= 0.3 - 1e-6
        seen["angle"] += np.max(np.abs(pred[1:, 2])) >= 0.5 - 1e-6
    assert all(v >= 1 for v in seen.values()), seen     # every kind of bound was active somewhere


def test_swing_state_far_from_upright_converges(model):
    """Monte Carlo point 9's swing at t = 1.5 s (θ = 0.64 rad, cart near the 1 m track end,
    |F| ≤ 20 N, N = 15): 14 of 15 moves at a bound and an indefinite Hessian on the others
    until the active rows are convexified; the move equals IPOPT's."""
    kw = dict(dt=DT, horizon=15, Q=Q, R=R, u_max=20.0, bounds=symmetric_bounds({"x": 1.0, "theta": None}))
    x = np.array([-0.88542271, -2.11522544, 0.64496017, 2.43439927])
    st = NonlinearMPC(model, **kw, retry_solver=None, on_failure="raise").step(1.5, x)
    rs = ipopt(model, **kw).step(1.5, x)
    assert st.status == STATUS_OK
    assert abs(st.u[0] - rs.u[0]) <= TOL_U
    assert np.max(np.abs(st.extras["x_pred"] - rs.extras["x_pred"])) <= TOL_X


def test_closed_loop_from_the_large_tilt_start_equals_ipopt(model):
    """40 samples from θ0 = 0.3 rad on the twin (RK4, 4 substeps): every move within 1e-5 N of
    the IPOPT-controlled loop (the loops drift apart only by the solvers' tolerances)."""
    ours = NonlinearMPC(model, **LARGE_TILT, retry_solver=None, on_failure="raise")
    ref = ipopt(model, **LARGE_TILT)
    xa = xb = np.array([0.0, 0.0, 0.3, 0.0])
    for k in range(40):
        a, b = ours.step(k * DT, xa), ref.step(k * DT, xb)
        assert a.status == STATUS_OK
        assert abs(a.u[0] - b.u[0]) <= 1e-5, (k, a.u[0], b.u[0])
        xa, xb = _advance(model, xa, a.u[0]), _advance(model, xb, b.u[0])
    assert ours.step(40 * DT, xa).extras["iterations"] <= 3          # warm: a few QPs per sample


def test_rate_bound_matches_the_linear_mpc_near_upright_and_ipopt_away(model):
    """|ΔF| ≤ 0.5 N per sample: near upright the moves ramp as the linear MPC's (cvxpy), and
    from a tilt they equal IPOPT's on the nonlinear problem."""
    kw = dict(dt=DT, horizon=20, Q=Q, R=R, u_max=10.0, bounds=symmetric_bounds({"x": 0.5, "theta": 0.5}), du_max=0.5)
    lin = CvxpyMPC(mpc_design(discretize(linearize(model), DT), 20, Q, R, 10.0, bounds=symmetric_bounds({"x": 0.5,
                              "theta": 0.5}), du_max=0.5))
    ctrl = NonlinearMPC(model, **kw, retry_solver=None, on_failure="raise")
    x = np.array([0.0, 0.0, 0.004, 0.0])
    u_prev = None
    for k in range(6):
        step = ctrl.step(k * DT, x)
        assert abs(step.u[0] - lin.solve(x, u_prev=u_prev).u[0]) <= 1e-4
        if u_prev is not None:
            assert abs(step.u[0] - u_prev[0]) <= 0.5 + 1e-9
        ctrl.observe_applied(k * DT, step.u)
        u_prev = step.u
        x = _advance(model, x, step.u[0])
    x = np.array([0.05, 0.2, 0.15, -0.3])
    ours = NonlinearMPC(model, **kw, retry_solver=None, on_failure="raise")
    ref = ipopt(model, **kw)
    for c in (ours, ref):
        c.observe_applied(0.0, np.array([2.0]))
    a, b = ours.step(0.0, x), ref.step(0.0, x)
    assert abs(a.u[0] - 2.0) <= 0.5 + 1e-9
    assert abs(a.u[0] - b.u[0]) <= TOL_U


def test_a_model_that_does_not_expand_gets_the_casadi_sqp(model):
    """An FMU import (external functions) cannot be generated as C: the default solver is then
    the CasADi SQP, and asking for the own SQP is refused by name."""
    x, u, p = ca.MX.sym("x", 4), ca.MX.sym("u", 3), ca.MX.sym("p", len(model.params.as_vector()))
    cb = _Opaque(model)
    f = ca.Function("f_cb", [x, u, p], [cb(x, u, p)])
    foreign = NonlinearModel(f=f, state_names=model.state_names, input_names=model.input_names,
                             param_names=model.param_names, params=model.params,
                             control_input=model.control_input)
    assert NonlinearMPC(foreign, DT, 5, Q, R, 20.0).solver_name == FMU_SOLVER
    with pytest.raises(ValueError, match=OWN_SQP):
        NonlinearMPC(foreign, DT, 5, Q, R, 20.0, solver=OWN_SQP)


def test_a_pure_l1_slack_penalty_gets_the_casadi_sqp(model):
    """ρ₂ = 0 on the soft bounds: the active-set kernel's soft rows need ρ₂ > 0, so the
    default is the CasADi SQP (which takes the pure L1 penalty), and the own SQP says why."""
    assert NonlinearMPC(model, DT, 5, Q, R, 20.0, symmetric_bounds({"x": 1.0}), slack_l2=0.0).solver_name == FMU_SOLVER
    with pytest.raises(ValueError, match="slack_l2"):
        NonlinearMPC(model, DT, 5, Q, R, 20.0, symmetric_bounds({"x": 1.0}), slack_l2=0.0, solver=OWN_SQP)


class _Opaque(ca.Callback):
    """The twin's right-hand side behind a Python callback: CasADi can evaluate and
    differentiate it (finite differences) but not expand it, as an FMU import."""

    def __init__(self, model):
        ca.Callback.__init__(self)
        self._f = model.f
        self.construct("opaque_rhs", {"enable_fd": True})

    def get_n_in(self):
        return 3

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self._f.size1_in(i), 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(4, 1)

    def eval(self, args):
        return [self._f(*args)]
