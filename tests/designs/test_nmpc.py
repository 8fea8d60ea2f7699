"""Nonlinear MPC on the CasADi twin: agreement with the linear MPC near upright, the nonlinear
prediction, soft bounds, solver choices, failure policies and bad input."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.protocol import STATUS_FALLBACK_LQR, STATUS_HOLD_LAST, STATUS_OK, STATUS_OK_RETRY, Controller
from designs import discretize, linearize
from designs.mpc import mpc_design
from designs.mpc_cvxpy import CvxpyMPC
from designs.mpc_osqp import MPCSolverError
from designs.nmpc_casadi import NonlinearMPC
from plants.casadi_model import cartpole_model
from plants.problem import Bound, symmetric_bounds

DT, N = 0.02, 20
Q = np.diag([4.0, 0.25, 100.0, 1.0])
R = 1.0 / 400.0
F_MAX, X_MAX, THETA_MAX = 5.0, 1.0, 0.5


@pytest.fixture(scope="module")
def model():
    return cartpole_model()


@pytest.fixture(scope="module")
def nmpc(model):
    return NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), on_failure="raise")


@pytest.fixture(scope="module")
def linear_oracle(model):
    return CvxpyMPC(mpc_design(discretize(linearize(model), DT), N, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX})))


def rk4(model, x, F, dt=DT):
    u = [F, 0.0, 0.0]
    k1 = model.rhs(x, u)
    k2 = model.rhs(x + dt / 2 * k1, u)
    k3 = model.rhs(x + dt / 2 * k2, u)
    k4 = model.rhs(x + dt * k3, u)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_is_a_controller(nmpc):
    assert isinstance(nmpc, Controller)


@pytest.mark.parametrize("scale, tol", [(1e-3, 1e-5), (1e-2, 2e-3)])
def test_near_upright_equals_linear_mpc(nmpc, linear_oracle, scale, tol):
    """The two problems share cost, bounds and terminal weight; they differ only in the
    prediction model. The cart-pole's nonlinear terms (θ − sin θ, 1 − cos θ, θ̇² sin θ) are
    third order in the deviation ε, and RK4 differs from the exact ZOH discretization by
    O(dt⁴)·|A|⁴ ≈ 1e-6 relative, so |Δu| ≈ C ε³: measured 2.4e-7 N at ε = 1e-3 and 3.3e-4 N at
    ε = 1e-2 (cubic growth). The tolerances leave a factor ≥ 6 of margin."""
    rng = np.random.default_rng(7)
    nmpc.reset()
    for _ in range(8):
        x = scale * rng.standard_normal(4)
        step = nmpc.step(0.0, x)
        assert step.status == STATUS_OK
        assert abs(step.u[0] - linear_oracle.solve(x).u[0]) <= tol


def test_prediction_is_the_nonlinear_model_and_bounds_hold(nmpc, model):
    nmpc.reset()
    x = np.array([0.0, 0.0, 0.25, 0.0])
    step = nmpc.step(0.0, x)
    assert step.u[0] == pytest.approx(F_MAX, abs=1e-6)          # force bound active
    pred = step.extras["x_pred"]
    assert pred.shape == (N + 1, 4)
    assert np.allclose(pred[0], x)
    assert np.allclose(pred[1], rk4(model, x, step.u[0]), atol=1e-7)
    assert step.extras["iterations"] >= 1 and step.extras["solver_status"] == "Solve_Succeeded"


def test_state_outside_track_is_handled_by_the_slack(nmpc):
    nmpc.reset()
    step = nmpc.step(0.0, np.array([1.25, 0.3, 0.02, 0.0]))
    # HPIPM's line search may stall this far outside the bound; the retry then solves it
    assert step.status == (STATUS_OK if step.extras["solver"] == nmpc.solver_name else STATUS_OK_RETRY)
    assert step.extras["violation_now"] == pytest.approx(0.25)
    assert step.extras["slack_max"] >= 0.25


def test_warm_start_and_reset(nmpc):
    x = np.array([0.1, 0.0, 0.1, 0.0])
    nmpc.reset()
    first = nmpc.step(0.0, x).u[0]
    again = nmpc.step(DT, x).u[0]              # warm started from the shifted solution
    nmpc.reset()
    assert nmpc.step(0.0, x).u[0] == pytest.approx(first, abs=1e-9)
    assert again == pytest.approx(first, abs=1e-5)


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_other_solvers_agree(model, nmpc, solver):
    x = np.array([0.2, -0.1, 0.2, 0.3])
    other = NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), solver=solver, on_failure="raise")
    nmpc.reset()
    assert other.step(0.0, x).u[0] == pytest.approx(nmpc.step(0.0, x).u[0], abs=1e-5)


def test_real_time_iteration_converges_at_a_fixed_state(model, nmpc):
    x = np.array([0.0, 0.0, 0.15, 0.0])
    rti = NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), solver="rti-hpipm", on_failure="raise")
    for k in range(8):          # one SQP step per call, each warm started from the last
        u = rti.step(k * DT, x).u[0]
    nmpc.reset()
    assert u == pytest.approx(nmpc.step(0.0, x).u[0], abs=1e-6)


#: A failure that is certain on any machine: ``max_iter = 0`` lets no solver take a step, so
#: the own SQP solves no QP and reports "Maximum_Iterations_Exceeded" whatever the state, and
#: CasADi's SQP does the same unless its first guess is already a KKT point (at θ = 0.3 rad
#: the linear MPC's guess violates the RK4 dynamics by ~1e-3 against a tolerance of 1e-8).
NO_ITERATIONS = {"max_iter": 0}

#: The issue's hard start: |F| ≤ 5 N cannot hold the pole, the first move is on its bound.
HARD_START = np.array([0.3, 0.5, 0.3, -0.5])

#: A start well inside the linear regime where −K x stays within |F| ≤ 5 N: the fallback's
#: value is the LQR law itself, not a clipped one.
MILD_START = np.array([0.05, 0.0, 0.01, 0.0])


@pytest.mark.parametrize("solver, x0", [("sqp-active-set", MILD_START), ("sqp-hpipm", HARD_START)])
def test_forced_failure_triggers_each_policy(model, solver, x0):
    """Each policy on a certain failure (:data:`NO_ITERATIONS`, retry chain off), on both step
    paths (the own condensed SQP and a CasADi solver)."""
    make = lambda policy: NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), solver=solver,
                                       on_failure=policy, solver_options=NO_ITERATIONS, retry_solver=None)
    fb = make("fallback_lqr")
    assert fb.retry_solvers == ()
    st = fb.step(0.0, x0)
    assert st.status == STATUS_FALLBACK_LQR
    assert st.extras["solver_status"] == "Maximum_Iterations_Exceeded" and st.extras["solver"] == "none"
    lqr_move = -(fb.lqr.K @ x0)[0]
    if solver == "sqp-active-set":
        assert 0.1 < abs(lqr_move) < F_MAX            # the law's value, not a bound
    assert st.u[0] == pytest.approx(np.clip(lqr_move, -F_MAX, F_MAX), abs=1e-12)
    hold = make("hold_last")
    hold.observe_applied(0.0, np.array([-0.75]))
    st = hold.step(0.0, x0)
    assert st.status == STATUS_HOLD_LAST and st.u[0] == -0.75
    with pytest.raises(MPCSolverError, match="Maximum_Iterations_Exceeded"):
        make("raise").step(0.0, x0)


def test_retry_rescues_a_forced_failure(model):
    """The own SQP forced to fail, the retry (IPOPT) solves the same problem from a mild start:
    status ``ok_retry``, both statuses recorded, and the move and prediction of the own SQP
    run without the forced failure (a different method: condensed SQP, active-set QPs)."""
    x = MILD_START
    rescued = NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), on_failure="raise",
                           solver_options=NO_ITERATIONS, retry_solver="ipopt").step(0.0, x)
    assert rescued.status == STATUS_OK_RETRY and rescued.extras["solver"] == "ipopt"
    assert rescued.extras["solver_status"] == "sqp-active-set: Maximum_Iterations_Exceeded; ipopt: Solve_Succeeded"
    own = NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), retry_solver=None,
                       on_failure="raise").step(0.0, x)
    assert own.status == STATUS_OK
    assert abs(own.u[0]) < F_MAX - 0.5                 # an interior move: the optimum, not a bound
    assert rescued.u[0] == pytest.approx(own.u[0], abs=1e-5)
    assert np.max(np.abs(rescued.extras["x_pred"] - own.extras["x_pred"])) < 1e-6


def test_the_retry_chain_goes_on_until_a_solver_converges(model):
    """The default chain is sqp-osqp, then IPOPT. With the primary and sqp-osqp both forced to
    fail, IPOPT gives the move and the status lists all three; with IPOPT forced to fail too,
    ``on_failure`` applies and the status still lists all three."""
    from designs.nmpc_casadi import RETRY_SOLVERS

    assert RETRY_SOLVERS == ("sqp-osqp", "ipopt")
    x = np.array([0.1, 0.0, 0.1, 0.0])
    args = (model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))
    second = NonlinearMPC(*args, on_failure="raise", solver_options=NO_ITERATIONS,
                          retry_options={"sqp-osqp": NO_ITERATIONS})
    assert second.retry_solvers == RETRY_SOLVERS
    st = second.step(0.0, x)
    assert st.status == STATUS_OK_RETRY and st.extras["solver"] == "ipopt"
    assert st.extras["solver_status"] == ("sqp-active-set: Maximum_Iterations_Exceeded; "
                                          "sqp-osqp: Maximum_Iterations_Exceeded; ipopt: Solve_Succeeded")
    none = NonlinearMPC(*args, on_failure="fallback_lqr", solver_options=NO_ITERATIONS,
                        retry_options={"sqp-osqp": NO_ITERATIONS, "ipopt": {"ipopt": {"max_iter": 0}}})
    st = none.step(0.0, x)
    assert st.status == STATUS_FALLBACK_LQR and st.extras["solver"] == "none"
    assert st.extras["solver_status"] == ("sqp-active-set: Maximum_Iterations_Exceeded; "
                                          "sqp-osqp: Maximum_Iterations_Exceeded; "
                                          "ipopt: Maximum_Iterations_Exceeded")
    assert st.u[0] == pytest.approx(np.clip(-(none.lqr.K @ x)[0], -F_MAX, F_MAX), abs=1e-12)


def test_the_chain_ends_in_a_solver_that_converges_from_the_hard_start(model):
    """From the hard start (|F| ≤ 5 N) the SQP retry sqp-osqp is marginal (2–17 iterations over
    starts 0.01 apart on one machine; "Search_Direction_Becomes_Too_Small" on another with the
    same package versions), so the chain ends in IPOPT. With both SQPs forced to fail, IPOPT
    solves the hard start and four starts about it (5–12 of its 200 iterations measured: not
    a marginal solve), each to the own SQP's unforced solution (an independent method)."""
    args = (model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))
    chain_end = NonlinearMPC(*args, on_failure="raise", solver_options=NO_ITERATIONS,
                             retry_options={"sqp-osqp": NO_ITERATIONS})
    own = NonlinearMPC(*args, retry_solver=None, on_failure="raise")
    rng = np.random.default_rng(1)
    for x in [HARD_START] + [HARD_START + rng.uniform(-0.02, 0.02, 4) for _ in range(4)]:
        chain_end.reset()
        own.reset()
        st = chain_end.step(0.0, x)
        assert st.status == STATUS_OK_RETRY and st.extras["solver"] == "ipopt", st.extras["solver_status"]
        assert st.extras["solver_status"].endswith("ipopt: Solve_Succeeded")
        assert st.u[0] == F_MAX                        # on the bound, not past it
        ref = own.step(0.0, x)
        assert ref.status == STATUS_OK
        assert np.max(np.abs(st.extras["x_pred"] - ref.extras["x_pred"])) < 1e-5
    # the default chain, whichever of its solvers converges, gives a usable move there
    st = NonlinearMPC(*args, on_failure="raise", solver_options=NO_ITERATIONS).step(0.0, HARD_START)
    assert st.status == STATUS_OK_RETRY and st.extras["solver"] in ("sqp-osqp", "ipopt")
    assert st.u[0] == F_MAX


def test_solver_exception_is_a_failure_not_a_crash(model, capfd):
    """Monte Carlo sweep point 9 (plant M = 1.50, l = 0.78, m = 0.21, θ0 = −0.295; nominal
    design, N = 15, |F| ≤ 20 N, |x| ≤ 1 m): at t = 1.5 s the pole had swung to 0.64 rad, HPIPM's
    line search stalled and the OSQP retry raised (KKT update of an indefinite exact-Hessian
    QP). Cold-started at that recorded state the OSQP SQP still faults; ``step`` must apply the
    policy and record the status. (HPIPM's stall there is a KKT point, now taken: its move is
    IPOPT's; test_hpipm_stall_at_a_kkt_point_is_a_solution.)"""
    x = np.array([-0.88542271, -2.11522544, 0.64496017, 2.43439927])
    c = NonlinearMPC(model, DT, 15, Q, R, 20.0, symmetric_bounds({"x": 1.0}), solver="sqp-osqp", retry_solver=None,
                     on_failure="fallback_lqr")
    st = c.step(1.5, x)
    status = st.extras["solver_status"]
    assert st.status == STATUS_FALLBACK_LQR, status
    assert status.startswith("exception:")
    assert st.u[0] == pytest.approx(np.clip(-(c.lqr.K @ x)[0], -20.0, 20.0))
    # the failing QP's matrices (CasADi) and OSQP's error line are not printed
    out, err = capfd.readouterr()
    assert out == "" and err == "", (out[:200], err[:200])


def test_hpipm_sqp_converges_from_the_large_tilt_start(model, nmpc):
    """large_tilt's start (θ0 = 0.3 rad, |F| ≤ 15 N, |x| ≤ 0.3 m soft, N = 25): HPIPM's
    multipliers leave a stationarity residual of ~1e-7, so a dual tolerance of 1e-8 made the
    SQP stall ("Search_Direction_Becomes_Too_Small") there; with SQP_TOL_DU it converges
    without the retry, to the interior-point (IPOPT) move within the ~2e-5 N that tolerance
    allows."""
    args = (model, DT, 25, Q, R, 15.0, symmetric_bounds({"x": 0.3, "theta": 0.5}))
    x = np.array([-0.001, 0.0, 0.3, 0.0])
    st = NonlinearMPC(*args, solver="sqp-hpipm", retry_solver=None, on_failure="raise").step(0.0, x)
    assert st.status == STATUS_OK and st.extras["solver_status"] == "Solve_Succeeded"
    ref = NonlinearMPC(*args, solver="ipopt", retry_solver=None, on_failure="raise",
                       solver_options={"ipopt": {"tol": 1e-10}}).step(0.0, x)
    assert st.u[0] == pytest.approx(ref.u[0], abs=2e-5)


def test_nan_state_holds_the_last_input(model):
    ctrl = NonlinearMPC(model, DT, 5, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), on_failure="fallback_lqr")
    ctrl.observe_applied(0.0, np.array([0.5]))
    st = ctrl.step(0.0, np.array([np.nan, 0.0, 0.0, 0.0]))
    assert st.status == STATUS_HOLD_LAST and st.u[0] == 0.5


@pytest.mark.parametrize("kwargs, name", [
    (dict(horizon=0), "horizon"),
    (dict(dt=-0.02), "dt"),
    (dict(Q=np.eye(2)), "Q"),
    (dict(R=np.eye(2)), "R"),
    (dict(u_max=-5.0), "u_max"),
    (dict(bounds=[Bound("omega_dot", 1.0, 2.0)]), "omega_dot"),   # no such state or output
    (dict(bounds=[object()]), "bounds"),
    (dict(solver="snopt"), "solver"),
    (dict(on_failure="ignore"), "on_failure"),
    (dict(substeps=0), "substeps"),
    (dict(du_max=-0.5), "du_max"),
    (dict(retry_solver="snopt"), "retry_solver"),
    (dict(retry_solver=("ipopt", "ipopt")), "retry_solver"),
    (dict(retry_options={"fatrop": {}}), "retry_options"),
    (dict(hessian="bfgs"), "hessian"),
])
def test_bad_parameters_raise_value_error_naming_them(model, kwargs, name):
    args = dict(model=model, dt=DT, horizon=5, Q=Q, R=R, u_max=F_MAX, bounds=symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}))
    args.update(kwargs)
    with pytest.raises(ValueError, match=name):
        NonlinearMPC(**args)


def test_reference_moves_the_cart_like_the_linear_mpc(model, linear_oracle):
    ctrl = NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), reference=lambda t: 0.3, on_failure="raise")
    x = np.array([0.299, 0.0, 0.001, 0.0])        # near the new set point: linear regime
    assert ctrl.step(0.0, x).u[0] == pytest.approx(linear_oracle.solve(x, reference=0.3).u[0], abs=1e-5)


@pytest.mark.parametrize("solver, tol", [("sqp-osqp", 1e-4), ("sqp-hpipm", 1e-3)])
def test_rate_bound_matches_the_linear_mpc(model, solver, tol):
    """With |ΔF| ≤ 0.5 N per sample both controllers ramp the force the same way near upright.
    With the rate bound active, HPIPM's default QP tolerance leaves the SQP ~3e-4 N short of
    the optimum (measured; tighter HPIPM tolerances cost 10× the time), OSQP-based SQP not."""
    lin = CvxpyMPC(mpc_design(discretize(linearize(model), DT), N, Q, R, F_MAX, bounds=symmetric_bounds({"x": X_MAX,
                              "theta": THETA_MAX}), du_max=0.5))
    ctrl = NonlinearMPC(model, DT, N, Q, R, F_MAX, symmetric_bounds({"x": X_MAX, "theta": THETA_MAX}), du_max=0.5, on_failure="raise",
                        solver=solver)
    x = np.array([0.0, 0.0, 0.004, 0.0])          # LQR would ask for ~0.7 N at once
    u_prev = None
    for k in range(6):
        step = ctrl.step(k * DT, x)
        ref = lin.solve(x, u_prev=u_prev)
        assert abs(step.u[0] - ref.u[0]) <= tol
        if u_prev is not None:
            assert abs(step.u[0] - u_prev[0]) <= 0.5 + 1e-7
        ctrl.observe_applied(k * DT, step.u)
        u_prev = step.u
        x = rk4(model, x, step.u[0])


def test_cold_start_at_rest_is_a_solution_not_a_failure(model):
    """At rest at the setpoint the cold start is already optimal. With zero bound multipliers
    the L1 slack penalty's gradient looked like a dual residual, the SQP made a zero step and
    reported "Search_Direction_Becomes_Too_Small" (then LQR fallback); consistent multipliers
    let it converge at iteration 0."""
    c = NonlinearMPC(model, DT, 10, Q, R, 20.0, symmetric_bounds({"x": 1.0, "theta": 0.5}), retry_solver=None, on_failure="raise")
    st = c.step(0.0, np.zeros(4))
    assert st.status == STATUS_OK and st.extras["solver_status"] == "Solve_Succeeded"
    assert st.u[0] == 0.0


@pytest.mark.parametrize("x0", [[0.0, 0.0, -0.2947, 0.0], [0.0, 0.0, 0.2947, 0.0], [0.0, 0.0, -0.3, 0.0],
                                [-0.88542271, -2.11522544, 0.64496017, 2.43439927]])
def test_hpipm_stall_at_a_kkt_point_is_a_solution(model, x0):
    """From the Monte Carlo tilts (|F| ≤ 20 N, |x| ≤ 1 m soft, N = 15), and from the swing of
    its point 9 at t = 1.5 s, the HPIPM SQP stops on "Search_Direction_Becomes_Too_Small": its
    QP step is zero, but its dual test with HPIPM's multipliers stays above 1e-6. The iterate
    is primal feasible, so it is a KKT point and is taken (no retry); its move and predicted
    states equal IPOPT's at tol 1e-12."""
    args = (model, DT, 15, Q, R, 20.0, symmetric_bounds({"x": 1.0}))
    x = np.array(x0)
    ctrl = NonlinearMPC(*args, solver="sqp-hpipm", retry_solver=None, on_failure="raise")
    st = ctrl.step(0.0, x)
    assert st.status == STATUS_OK
    assert st.extras["solver_status"].startswith("Search_Direction_Becomes_Too_Small (a KKT point")
    ref = NonlinearMPC(*args, solver="ipopt", retry_solver=None, on_failure="raise",
                       solver_options={"ipopt": {"tol": 1e-12}}).step(0.0, x)
    assert st.u[0] == pytest.approx(ref.u[0], abs=1e-6)
    assert np.max(np.abs(st.extras["x_pred"] - ref.extras["x_pred"])) < 1e-6


def test_a_stall_away_from_feasibility_is_not_taken(model):
    """The stall test accepts an iterate only when every bound and constraint holds: the same
    solution with one predicted state moved off its dynamics is refused."""
    ctrl = NonlinearMPC(model, DT, 15, Q, R, 20.0, symmetric_bounds({"x": 1.0}), solver="sqp-hpipm", retry_solver=None,
                        on_failure="raise")
    ctrl.step(0.0, np.array([0.0, 0.0, -0.2947, 0.0]))
    p = 0.0
    args = dict(lbx=ctrl._lbw, ubx=ctrl._ubw, lbg=ctrl._lbg, ubg=ctrl._ubg, p=p)
    assert ctrl._stalled_but_converged({"x": ctrl._w.copy()}, args)
    off = ctrl._w.copy()
    off[ctrl.layout.x(5)][2] += 1e-6              # θ̃ at stage 5 no longer F(x_4, u_4)
    assert not ctrl._stalled_but_converged({"x": off}, args)
    assert not ctrl._stalled_but_converged(None, args)
