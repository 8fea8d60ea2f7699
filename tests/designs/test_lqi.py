"""Integral LQR: zero steady-state error under a constant disturbance, anti-windup under saturation."""

import numpy as np
import pytest

from designs import LQIController, StateFeedbackController, bryson, discretize, dlqr, lqi
from designs.lqi import augmented_system

from design_helpers import simulate_linear

DT = 0.02


@pytest.fixture(scope="module")
def design(lin):
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    return lqi(lin, Q, R, Q_int=[1 / 0.5**2], dt=DT)


def step_at(t0, value):
    return lambda t: value if t >= t0 else 0.0


def test_design_is_dlqr_on_the_augmented_model(lin, design):
    """qₖ₊₁ = qₖ + T (xₖ − r): the augmented pair built by hand, the gain from python-control."""
    import control

    ld = discretize(lin, DT)
    A_aug, B_aug = augmented_system(ld, np.eye(4)[:1])
    A_hand = np.block([[ld.A, np.zeros((4, 1))], [DT * np.eye(4)[:1], np.ones((1, 1))]])
    B_hand = np.vstack([ld.B, np.zeros((1, 1))])
    np.testing.assert_array_equal(A_aug, A_hand)
    np.testing.assert_array_equal(B_aug, B_hand)
    K_ref, _, _ = control.dlqr(A_hand, B_hand, np.diag([4, 0.25, 100, 1, 4]), [[1 / 400]])
    np.testing.assert_allclose(design.K, K_ref, rtol=1e-8)
    ref = dlqr(A_aug, B_aug, np.diag([4, 0.25, 100, 1, 4]), [[1 / 400]])
    np.testing.assert_allclose(design.K, ref.K, rtol=1e-12)
    np.testing.assert_allclose(design.Kx, ref.K[:, :4])
    assert design.Ki.shape == (1, 1) and design.tracked == ("x",) and design.dt == DT
    assert np.all(np.abs(design.poles) < 1)


def test_zero_steady_state_error_under_constant_disturbance(lin, design):
    f_dist = 1.0  # [N], constant from t = 0
    X, U, steps = simulate_linear(design.model_d, LQIController(design, reference=step_at(0.0, 0.3)), 30.0, f_dist=f_dist)
    assert abs(X[-1, 0] - 0.3) < 1e-9
    assert np.abs(X[-1, 1:]).max() < 1e-9
    assert U[-1, 0] == pytest.approx(-f_dist, abs=1e-9)
    # The integrator settles where it cancels the disturbance: −Ki q = −F_dist.
    assert (-design.Ki @ steps[-1].extras["q"])[0] == pytest.approx(-f_dist, abs=1e-8)
    # Plain DLQR on the same plant keeps an offset.
    ld = discretize(lin, DT)
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    lq = dlqr(ld.A, ld.B, Q, R, dt=DT)
    X2, _, _ = simulate_linear(ld, StateFeedbackController(lq, ld, reference=step_at(0.0, 0.3)), 30.0, f_dist=f_dist)
    assert abs(X2[-1, 0] - 0.3) > 0.02


def _saturated_run(design, anti_windup, ref=0.3, u_max=2.0, f_dist=1.5, **kw):
    c = LQIController(design, u_max=u_max, reference=step_at(0.5, ref), anti_windup=anti_windup, **kw)
    X, U, steps = simulate_linear(design.model_d, c, 40.0, f_dist=f_dist)
    q = np.array([s.extras["q"][0] for s in steps])
    u_unsat = np.array([s.extras["u_unsat"][0] for s in steps])
    return X, U, q, u_unsat, steps


def test_anti_windup_bounds_the_integrator(design):
    runs = {aw: _saturated_run(design, aw) for aw in ("none", "clamping", "back-calculation")}
    excursion = {}
    for aw, (X, U, q, u_unsat, _) in runs.items():
        assert np.abs(U).max() <= 2.0 + 1e-12
        assert abs(X[-1, 0] - 0.3) < 1e-6, aw  # all recover to the setpoint
        excursion[aw] = np.abs(q - q[-1]).max()
    assert excursion["clamping"] < 0.8 * excursion["none"]
    # Clamping: on every saturated step whose increment would push further, q is frozen.
    X, U, q, u_unsat, steps = runs["clamping"]
    e = np.array([s.extras["e"][0] for s in steps])
    frozen = 0
    for k in range(len(q) - 1):
        excess = u_unsat[k] - U[k, 0]
        pushes = np.sign(-design.Ki[0, 0] * DT * e[k]) == np.sign(excess)
        if abs(excess) > 1e-12 and pushes:
            assert q[k + 1] == q[k]
            frozen += 1
        else:
            assert q[k + 1] == pytest.approx(q[k] + DT * e[k], abs=1e-15)
    assert frozen > 5
    # Back-calculation pulls the unsaturated command back to the limit: less total excess.
    over_none = np.abs(runs["none"][3] - runs["none"][1][:, 0]).sum() * DT
    over_back = np.abs(runs["back-calculation"][3] - runs["back-calculation"][1][:, 0]).sum() * DT
    assert over_back < 0.8 * over_none


def test_back_calculation_survives_a_large_saturated_step(design):
    """A 1 m step with |F| ≤ 3 N against 2 N: plain integration diverges, back-calculation does not.

    (Clamping does not help here: the saturated state feedback Kx alone already loses the pole;
    back-calculation acts like a reference governor and keeps u_unsat near the limit.)
    """
    X, U, q, _, _ = _saturated_run(design, "none", ref=1.0, u_max=3.0, f_dist=2.0)
    assert np.abs(q).max() > 1e3
    X, U, q, _, _ = _saturated_run(design, "back-calculation", ref=1.0, u_max=3.0, f_dist=2.0)
    assert np.abs(q).max() < 2.0 and abs(X[-1, 0] - 1.0) < 1e-6


def test_applied_input_reported_by_the_plant_drives_anti_windup(design):
    """Controller without its own limit, plant clipping at 2 N: same run as internal saturation."""
    X1, U1, q1, _, _ = _saturated_run(design, "back-calculation")
    c = LQIController(design, u_max=None, reference=step_at(0.5, 0.3), anti_windup="back-calculation")
    X2, U2, steps = simulate_linear(design.model_d, c, 40.0, f_dist=1.5, u_max_plant=2.0)
    q2 = np.array([s.extras["q"][0] for s in steps])
    np.testing.assert_allclose(q2, q1, atol=1e-12)
    np.testing.assert_allclose(X2, X1, atol=1e-12)


def test_reset_restarts_the_integrator(design):
    c = LQIController(design, reference=step_at(0.0, 0.3))
    a = simulate_linear(design.model_d, c, 2.0)[0]
    b = simulate_linear(design.model_d, c, 2.0)[0]  # simulate_linear calls reset()
    np.testing.assert_array_equal(a, b)


def test_bad_arguments(lin, design):
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    with pytest.raises(ValueError, match=r"Q_int has shape \(2, 2\), expected \(1, 1\)"):
        lqi(lin, Q, R, Q_int=[1.0, 1.0], dt=DT)
    with pytest.raises(ValueError, match="dt .* is required"):
        lqi(lin, Q, R, Q_int=[1.0])
    with pytest.raises(ValueError, match="tracked: 'y' is neither"):
        lqi(lin, Q, R, Q_int=[1.0], dt=DT, tracked=("y",))
    with pytest.raises(ValueError, match="Q has shape"):
        lqi(lin, np.eye(3), R, Q_int=[1.0], dt=DT)
    with pytest.raises(ValueError, match="R must be positive definite"):
        lqi(lin, Q, [[0.0]], Q_int=[1.0], dt=DT)
    with pytest.raises(ValueError, match="not stabilizable"):
        lqi(lin, Q, R, Q_int=[1.0], dt=DT, tracked=("v",))  # v has a zero at z = 1
    with pytest.raises(ValueError, match="anti_windup must be one of"):
        LQIController(design, anti_windup="reset")
    with pytest.raises(ValueError, match="tracking_time"):
        LQIController(design, anti_windup="back-calculation", tracking_time=0.001)
    with pytest.raises(ValueError, match="u_max"):
        LQIController(design, u_max=-1.0)
    with pytest.raises(ValueError, match="y must have 4 entries"):
        LQIController(design).step(0.0, [0.0, 0.0])
