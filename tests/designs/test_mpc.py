"""Linear MPC: the OSQP controller against cvxpy/Clarabel, LQR, soft bounds, failures, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.protocol import STATUS_FALLBACK_LQR, STATUS_HOLD_LAST, STATUS_OK, STATUS_OK_RETRY, Controller
from designs import discretize, linearize
from designs.mpc import QPLayout, build_qp, mpc_design
from designs.mpc_cvxpy import CvxpyMPC, cvxpy_solve
from designs.mpc_osqp import MPCSolverError, OsqpMPC
from plants.casadi_model import cartpole_model
from plants.problem import Bound, symmetric_bounds

DT = 0.02
Q = np.diag([4.0, 0.25, 100.0, 1.0])
R = 1.0 / 400.0
F_MAX, X_MAX, THETA_MAX = 5.0, 1.0, 0.5


@pytest.fixture(scope="module")
def model_d():
    return discretize(linearize(cartpole_model()), DT)


@pytest.fixture(scope="module")
def design(model_d):
    return mpc_design(model_d, 50, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))


@pytest.fixture(scope="module")
def oracle(design):
    return CvxpyMPC(design)


def random_feasible_states(n: int, seed: int, oracle: CvxpyMPC) -> list[np.ndarray]:
    """``n`` random states from which the MPC keeps both soft bounds without slack (feasible
    with the bounds hard), drawn large enough that the force bound is often active."""
    rng = np.random.default_rng(seed)
    half = np.array([0.6, 0.6, 0.2, 0.6])
    states = []
    while len(states) < n:
        x = half * (2 * rng.random(4) - 1)
        if np.max(oracle.solve(x).slack) <= 1e-7:
            states.append(x)
    return states


def solved_status(step) -> str:
    """The status a solved step must carry: "ok" from OSQP (alone or finished by the active-set
    polish), "ok_retry" from the Clarabel retry."""
    assert step.extras["solver"] in ("osqp", "osqp+polish", "clarabel"), step.extras
    return STATUS_OK if step.extras["solver"] != "clarabel" else STATUS_OK_RETRY


def test_layout_blocks_partition_vector_and_rows():
    L = QPLayout(horizon=3, n_x=4, n_u=1, n_soft=2, has_rate=True)
    z = np.zeros(L.n_z, int)
    for k in range(4):
        z[L.x(k)] += 1
    for k in range(3):
        z[L.u(k)] += 1
    for k in range(1, 4):
        z[L.slack(k)] += 1
    assert np.all(z == 1)
    rows = np.zeros(L.n_rows, int)
    rows[L.row_initial()] += 1
    for k in range(3):
        rows[L.row_dynamics(k)] += 1
        rows[L.row_input(k)] += 1
        rows[L.row_rate(k)] += 1
    for k in range(1, 4):
        for acc in (L.row_soft_upper, L.row_soft_lower, L.row_slack):
            rows[acc(k)] += 1
    assert np.all(rows == 1)
    shift = L.shift_primal()
    assert np.array_equal(shift[L.x(0)], np.arange(L.n_z)[L.x(1)])
    assert np.array_equal(shift[L.u(2)], np.arange(L.n_z)[L.u(2)])
    with pytest.raises(IndexError):
        L.slack(0)


def test_qp_is_built_once_with_the_layout_sizes(design):
    qp = build_qp(design)
    L = qp.layout
    assert qp.P.shape == (L.n_z, L.n_z) and qp.A.shape == (L.n_rows, L.n_z)
    # scaled weights: Bryson scaling turns Q and R into 2·I (½zᵀPz convention)
    assert np.allclose(qp.P.diagonal()[L.x(0)], 2.0)
    assert np.allclose(qp.P.diagonal()[L.u(0)], 2.0)


def test_controller_satisfies_protocol(design):
    assert isinstance(OsqpMPC(design), Controller)


def test_first_move_equals_clarabel_at_random_states(design, oracle):
    ctrl = OsqpMPC(design, on_failure="raise")
    X = random_feasible_states(60, seed=4, oracle=oracle)
    saturated = 0
    for k, x in enumerate(X):   # one controller through unrelated states: warm starts are stale
        step = ctrl.step(k * DT, x)
        ref = oracle.solve(x)
        assert ref.status == "optimal"
        assert step.status == solved_status(step)
        assert abs(step.u[0] - ref.u[0]) <= 1e-4, (k, x, step.u, ref.u)
        assert np.max(np.abs(step.extras["x_pred"] - ref.x_pred)) <= 1e-3
        saturated += abs(ref.u[0]) >= F_MAX - 1e-6
    assert saturated >= 10, "test states should make the force bound active"


def test_closed_loop_moves_equal_clarabel(design, oracle):
    """Along a closed loop (linear model) the warm-started solver stays on the Clarabel moves."""
    ctrl = OsqpMPC(design, on_failure="raise")
    x = np.array([0.0, 0.0, 0.2, 0.0])
    for k in range(40):
        step = ctrl.step(k * DT, x)
        ref = oracle.solve(x)
        assert abs(step.u[0] - ref.u[0]) <= 1e-4
        x = design.model.A @ x + design.model.B @ step.u


def test_inactive_constraints_give_the_lqr_move(design):
    ctrl = OsqpMPC(design, on_failure="raise")
    rng = np.random.default_rng(1)
    K = design.lqr.K
    for k in range(20):
        x = 0.01 * rng.standard_normal(4)
        step = ctrl.step(k * DT, x)
        assert abs(step.u[0] - (-K @ x)[0]) <= 1e-5
        assert step.extras["slack_max"] <= 1e-6
        # predicted states follow the LQR closed loop x⁺ = (A − BK) x
        Acl = design.model.A - design.model.B @ K
        assert np.allclose(step.extras["x_pred"][1], Acl @ x, atol=1e-6)


def test_feasible_lqr_rollout_is_confirmed_in_one_iteration(design, oracle):
    """Where the LQR rollout violates no bound it is the optimum: OSQP, warm started from it,
    stops at its first iteration with the Clarabel move; where the force bound binds it does
    not take that path and still lands on the Clarabel move."""
    ctrl = OsqpMPC(design, on_failure="raise")
    rng = np.random.default_rng(7)
    for k in range(10):
        x = 0.005 * rng.standard_normal(4)         # LQR force along the rollout well inside 5 N
        step = ctrl.step(k * DT, x)
        assert step.extras["iterations"] == 1 and step.extras["solver"] == "osqp"
        assert abs(step.u[0] - oracle.solve(x).u[0]) <= 1e-6
    x = np.array([0.0, 0.0, 0.2, 0.0])          # LQR asks for ~ -40 N against |F| <= 5 N
    assert abs((design.lqr.K @ x)[0]) > F_MAX
    step = ctrl.step(10 * DT, x)
    assert step.extras["iterations"] > 1
    assert abs(step.u[0] - oracle.solve(x).u[0]) <= 1e-4


@pytest.mark.parametrize("x, violation", [
    ([1.3, 0.5, 0.05, 0.0], 0.3),     # 30 % beyond the track end, moving out
    ([-1.2, 0.0, 0.0, 0.0], 0.2),     # beyond the other end, at rest
    ([0.0, 0.0, 0.6, 0.0], 0.2),      # pole beyond θ_max: unrecoverable with 5 N, still solved
])
def test_state_outside_the_bounds_is_handled_by_the_slack(design, oracle, x, violation):
    ctrl = OsqpMPC(design, on_failure="raise")
    x = np.array(x)
    step = ctrl.step(0.0, x)
    assert step.status == solved_status(step)
    assert step.extras["violation_now"] == pytest.approx(violation)
    assert step.extras["slack_max"] >= violation - 1e-6      # predicted violation reported
    ref = oracle.solve(x)
    assert abs(step.u[0] - ref.u[0]) <= 1e-4
    assert np.max(ref.slack) == pytest.approx(step.extras["slack_max"], rel=1e-4)


def test_cart_riding_the_track_bound_is_solved_in_every_step(model_d):
    """large_tilt's setting (N = 40, |F| ≤ 15 N, |x| ≤ 0.3 m, |θ| ≤ 0.5 rad soft): with the cart
    on the track end ADMM needs 1e4–1e5 iterations, so OSQP stops at max_iter and its
    multipliers seed the active-set polish, which finishes the step exactly. Every step of a
    walk along the bound must return the Clarabel/cvxpy move, never a retry or a fallback."""
    d = mpc_design(model_d, 40, Q, R, 15.0, bounds=symmetric_bounds({"x": 0.3, "theta": 0.5}))
    ctrl = OsqpMPC(d, on_failure="raise")
    solvers = set()
    for xp in (0.2996, 0.3, 0.3003, 0.301, 0.305):
        x = np.array([xp, 0.01, -0.074, 0.247])
        step = ctrl.step(0.0, x)
        solvers.add(step.extras["solver"])
        assert step.status == STATUS_OK, step.extras["solver_status"]
        assert abs(step.u[0] - cvxpy_solve(d, x).u[0]) <= 1e-4, xp
    assert "osqp+polish" in solvers and "clarabel" not in solvers
    # without the polish the same walk is solved by the Clarabel retry
    plain = OsqpMPC(d, on_failure="raise", polish=False)
    x = np.array([0.3, 0.01, -0.074, 0.247])
    step = plain.step(0.0, x)
    assert step.extras["solver"] == "clarabel" and abs(step.u[0] - cvxpy_solve(d, x).u[0]) <= 1e-4


def test_l1_penalty_is_exact(model_d):
    """A state whose prediction touches the track bound: the soft bound holds exactly (σ = 0)
    and a 100× larger penalty changes nothing, as the exact-penalty argument says."""
    x = np.array([0.8, 0.5, 0.0, 0.0])
    sols = [cvxpy_solve(mpc_design(model_d, 50, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}),
                                   slack_l1=rho), x) for rho in (1e3, 1e5)]
    assert np.max(sols[0].x_pred[:, 0]) == pytest.approx(X_MAX, abs=1e-5)   # bound active
    assert np.max(sols[0].slack) <= 1e-7
    assert abs(sols[0].u[0] - sols[1].u[0]) <= 1e-5


def test_reference_and_rate_bound_equal_clarabel(model_d):
    d = mpc_design(model_d, 30, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), du_max=0.8)
    oracle = CvxpyMPC(d)
    ctrl = OsqpMPC(d, reference=lambda t: 0.4, on_failure="raise")
    x = np.array([0.0, 0.0, 0.1, 0.0])
    u_prev = None
    for k in range(15):
        step = ctrl.step(k * DT, x)
        ref = oracle.solve(x, reference=0.4, u_prev=u_prev)
        assert abs(step.u[0] - ref.u[0]) <= 1e-4
        if u_prev is not None:
            assert abs(step.u[0] - u_prev[0]) <= 0.8 + 1e-5   # ADMM primal tolerance
        ctrl.observe_applied(k * DT, step.u)
        u_prev = step.u
        x = d.model.A @ x + d.model.B @ step.u


def test_forced_failure_triggers_each_policy(design):
    x = np.array([0.2, 0.0, 0.25, 0.5])
    few = {"max_iter": 1}
    polished = OsqpMPC(design, on_failure="raise", settings=few).step(0.0, x)  # active-set polish
    assert polished.status == STATUS_OK and polished.extras["solver"] == "osqp+polish"
    assert abs(polished.u[0] - CvxpyMPC(design).solve(x).u[0]) <= 1e-4
    rescued = OsqpMPC(design, on_failure="raise", settings=few, polish=False).step(0.0, x)   # Clarabel retry
    assert rescued.status == STATUS_OK_RETRY and rescued.extras["solver"] == "clarabel"
    assert rescued.extras["solver_status"].startswith("osqp: maximum iterations reached; clarabel: Solved")
    assert abs(rescued.u[0] - CvxpyMPC(design).solve(x).u[0]) <= 1e-4
    fb = OsqpMPC(design, on_failure="fallback_lqr", settings=few, retry=False, polish=False).step(0.0, x)
    assert fb.status == STATUS_FALLBACK_LQR
    assert fb.extras["solver_status"] == "maximum iterations reached"
    assert fb.u[0] == pytest.approx(np.clip(-(design.lqr.K @ x)[0], -F_MAX, F_MAX))
    hold = OsqpMPC(design, on_failure="hold_last", settings=few, retry=False, polish=False)
    hold.observe_applied(0.0, np.array([1.25]))
    st = hold.step(0.0, x)
    assert st.status == STATUS_HOLD_LAST and st.u[0] == 1.25
    with pytest.raises(MPCSolverError, match="maximum iterations"):
        OsqpMPC(design, on_failure="raise", settings=few, retry=False, polish=False).step(0.0, x)


def test_nan_state_is_a_failure_not_a_crash(design):
    ctrl = OsqpMPC(design, on_failure="fallback_lqr")
    ok = ctrl.step(0.0, np.array([0.0, 0.0, 0.05, 0.0]))
    ctrl.observe_applied(0.0, ok.u)
    st = ctrl.step(DT, np.array([0.0, np.nan, 0.05, 0.0]))
    assert st.status == STATUS_HOLD_LAST               # LQR of NaN is undefined: held instead
    assert st.u[0] == ok.u[0] and "fallback" in st.extras
    assert ctrl.step(2 * DT, np.array([0.0, 0.0, 0.05, 0.0])).status == STATUS_OK   # recovers


@pytest.mark.parametrize("kwargs, name", [
    (dict(horizon=0), "horizon"),
    (dict(horizon=2.5), "horizon"),
    (dict(u_max=-1.0), "u_max"),
    (dict(u_max=0.0), "u_max"),
    (dict(bounds=[Bound("omega_dot", 1.0, 2.0)]), "omega_dot"),   # no such state or output
    (dict(bounds=[object()]), "bounds"),
    (dict(du_max=-1.0), "du_max"),
    (dict(Q=np.eye(3)), "Q"),
    (dict(Q=-np.eye(4)), "Q"),
    (dict(R=np.eye(2)), "R"),
    (dict(R=0.0), "R"),
    (dict(u_min=6.0), "u_min"),
    (dict(u_min=0.5), "u_max/u_min"),           # hard force bounds exclude u_op = 0: infeasible
    (dict(slack_l1=0.0), "slack_l1"),
    (dict(control_input="G"), "control_input"),
])
def test_bad_parameters_raise_value_error_naming_them(model_d, kwargs, name):
    args = dict(model_d=model_d, horizon=10, Q=Q, R=R, u_max=F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))
    args.update(kwargs)
    with pytest.raises(ValueError, match=name.replace("/", ".")):
        mpc_design(**args)


def test_continuous_model_and_bad_policy_are_rejected(model_d, design):
    with pytest.raises(ValueError, match="model_d"):
        mpc_design(linearize(cartpole_model()), 10, Q, R, F_MAX)
    with pytest.raises(ValueError, match="on_failure"):
        OsqpMPC(design, on_failure="ignore")


def test_operating_point_off_centre_equals_clarabel():
    """Deviation variables around x_op = 0.3 m: bounds stay absolute (|x| ≤ x_max) in both
    formulations, so the track end is 0.7 m away on one side and 1.3 m on the other."""
    model_off = discretize(linearize(cartpole_model(), x_op=[0.3, 0.0, 0.0, 0.0]), DT)
    d = mpc_design(model_off, 30, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))
    oracle = CvxpyMPC(d)
    ctrl = OsqpMPC(d, on_failure="raise")
    for k, x in enumerate([np.array([0.8, 0.4, 0.0, 0.0]), np.array([-0.2, -0.4, 0.1, 0.0]),
                           np.array([0.3, 0.0, 0.0, 0.0])]):
        step = ctrl.step(k * DT, x)
        ref = oracle.solve(x)
        assert abs(step.u[0] - ref.u[0]) <= 1e-4
    assert abs(step.u[0]) <= 1e-5                      # at the operating point: no force
