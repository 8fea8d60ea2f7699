"""Margins of the loop broken at the plant input: the seed's claims and the 50 Hz sampled loop."""

import math

import control
import numpy as np
import pytest

from designs import bryson, closed_loop_poles, dlqr, discretize, lqr, margins
from designs.analysis import is_stable, loop_margins

DT = 0.02


@pytest.fixture(scope="module")
def seed_design(lin):
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    return lqr(lin.A, lin.B, Q, R)


def _check_interval_by_eigenvalues(A, B, K, m, dt):
    eps = 1e-3
    assert is_stable(A, B, K, m.gm_low * (1 + eps), dt)
    assert not is_stable(A, B, K, m.gm_low * (1 - eps), dt)
    if math.isfinite(m.gm_high):
        assert is_stable(A, B, K, m.gm_high * (1 - eps), dt)
        assert not is_stable(A, B, K, m.gm_high * (1 + eps), dt)
    else:
        for k in (2.0, 10.0, 1e3, 1e6):
            assert is_stable(A, B, K, k, dt)


def _agrees_with_python_control(A, B, K, m, dt, quantities=("gm_low", "pm_deg", "sm", "wgc"), rel=1e-6):
    """python-control's ``stability_margins`` of L = K (sI − A)⁻¹ B (or its z-domain form) gives the
    same lower gain margin, phase margin, stability margin and crossover frequency.

    (It finds no gain crossing at the Nyquist frequency, so gm_high is checked by eigenvalues
    in :func:`_check_interval_by_eigenvalues` instead.)
    """
    gm, pm, sm, _, wgc, _ = control.stability_margins(control.ss(A, B, K, 0, dt))
    theirs = {"gm_low": gm, "pm_deg": pm, "sm": sm, "wgc": wgc}
    for q in quantities:
        assert getattr(m, q) == pytest.approx(theirs[q], rel=rel), q


def test_continuous_lqr_keeps_the_seed_guarantees(lin, seed_design):
    """|1 + L(jω)| ≥ 1 for a SISO LQR loop: GM ⊇ [0.5, ∞), PM ≥ 60°."""
    m = margins(lin, seed_design.K)
    assert m.gm_low <= 0.5 and m.gm_high == math.inf
    assert m.pm_deg >= 60.0
    assert m.sm >= 1.0 - 1e-6
    # Computed values (the open-loop-unstable plant needs a gain of at least ~0.08).
    assert m.gm_low == pytest.approx(0.08053, abs=1e-4)
    assert m.pm_deg == pytest.approx(79.04, abs=0.02)
    assert m.wgc == pytest.approx(52.88, abs=0.02)
    _check_interval_by_eigenvalues(lin.A, lin.B, seed_design.K, m, 0.0)
    # python-control agrees on the lower gain margin and the phase margin.
    gm, pm, _, _, _, _ = control.stability_margins(control.ss(lin.A, lin.B, seed_design.K, 0))
    assert gm == pytest.approx(m.gm_low, rel=1e-6)
    assert pm == pytest.approx(m.pm_deg, rel=1e-6)


def test_sampled_loop_at_50_hz_loses_margin(lin, seed_design):
    """The continuous gain applied by a 50 Hz ZOH controller: the guarantees no longer hold."""
    m = margins(lin, seed_design.K, dt=DT)
    assert m.dt == DT
    assert m.gm_low == pytest.approx(0.08356, abs=1e-4)
    assert m.gm_high == pytest.approx(1.9017, abs=1e-3)
    assert m.wpc_high == pytest.approx(math.pi / DT)
    assert m.pm_deg == pytest.approx(48.81, abs=0.02)
    assert m.sm == pytest.approx(0.4742, abs=1e-3)
    ld = discretize(lin, DT)
    _check_interval_by_eigenvalues(ld.A, ld.B, seed_design.K, m, DT)
    _agrees_with_python_control(ld.A, ld.B, seed_design.K, m, DT)


def test_dlqr_at_50_hz(lin):
    ld = discretize(lin, DT)
    Q, R = bryson([0.5, 2.0, 0.1, 1.0], [20.0])
    d = dlqr(ld.A, ld.B, Q, R, dt=DT)
    m = margins(ld, d.K)
    assert m.gm_low == pytest.approx(0.1270, abs=1e-3)
    assert m.gm_high == pytest.approx(2.826, abs=1e-2)
    assert m.pm_deg == pytest.approx(55.04, abs=0.05)
    _check_interval_by_eigenvalues(ld.A, ld.B, d.K, m, DT)
    # The margins agree with python-control on the discrete loop too.
    _agrees_with_python_control(ld.A, ld.B, d.K, m, DT)


def test_random_lqr_loops_have_unit_disk_margin():
    rng = np.random.default_rng(11)
    for _ in range(5):
        n = int(rng.integers(2, 6))
        A, B = rng.normal(size=(n, n)), rng.normal(size=(n, 1))
        d = lqr(A, B, np.eye(n), [[rng.uniform(0.1, 10)]])
        m = loop_margins(A, B, d.K)
        assert m.sm >= 1 - 1e-6 and m.gm_low <= 0.5 + 1e-9 and m.gm_high == math.inf
        assert math.isnan(m.pm_deg) or m.pm_deg >= 60 - 1e-6


def test_closed_loop_poles_and_errors(lin, seed_design):
    np.testing.assert_allclose(closed_loop_poles(lin.A, lin.B, seed_design.K), seed_design.poles)
    with pytest.raises(ValueError, match="K has shape"):
        closed_loop_poles(lin.A, lin.B, np.ones((1, 3)))
    with pytest.raises(ValueError, match="unstable"):
        loop_margins(lin.A, lin.B, np.zeros((1, 4)))
    with pytest.raises(ValueError, match="single input"):
        loop_margins(lin.A, np.ones((4, 2)), np.ones((2, 4)))


def test_lqi_loop_margins_include_the_integrator(lin):
    from designs import lqi
    from designs.analysis import integral_margins
    from designs.lqi import augmented_system

    d = lqi(lin, *bryson([0.5, 2.0, 0.1, 1.0], [20.0]), Q_int=[4.0], dt=DT)
    m = integral_margins(d)
    A_aug, B_aug = augmented_system(d.model_d, d.C_track)
    _check_interval_by_eigenvalues(A_aug, B_aug, d.K, m, DT)
    assert m.gm_low == pytest.approx(0.1441, abs=1e-3)
    assert m.gm_high == pytest.approx(2.786, abs=1e-2)
    assert m.pm_deg == pytest.approx(54.10, abs=0.05)
    _agrees_with_python_control(A_aug, B_aug, d.K, m, DT, rel=1e-5)


def test_pid_loop_is_stable_at_50_hz_with_computed_margins(lin):
    from designs import PIDController, default_cascade_tuning
    from designs.analysis import pid_loop, pid_margins
    from designs.pid import pid_state_space

    ld = discretize(lin, DT)
    tuning = default_cascade_tuning()
    A, B, K = pid_loop(tuning, ld)
    assert np.abs(np.linalg.eigvals(A - B @ K)).max() < 0.999
    m = pid_margins(tuning, ld)
    _check_interval_by_eigenvalues(A, B, K, m, DT)
    assert m.gm_low == pytest.approx(0.3694, abs=1e-3)
    assert m.gm_high == pytest.approx(4.972, abs=1e-2)
    assert m.pm_deg == pytest.approx(42.84, abs=0.05)
    # python-control 0.10 agrees on min |1 + L| but finds no gain crossover on this 9-state loop
    # (it reports PM = inf), so the crossings are checked by evaluating L(e^{jωT}) directly.
    _agrees_with_python_control(A, B, K, m, DT, quantities=("sm",))

    def L(w):
        return (K @ np.linalg.solve(np.exp(1j * w * DT) * np.eye(A.shape[0]) - A, B))[0, 0]

    assert abs(L(m.wgc)) == pytest.approx(1.0, abs=1e-9)
    assert 180.0 + np.angle(L(m.wgc), deg=True) == pytest.approx(m.pm_deg, abs=1e-6)
    for w, gm in ((m.wpc_low, m.gm_low), (m.wpc_high, m.gm_high)):
        assert L(w) == pytest.approx(-1.0 / gm, abs=1e-9)
    # The state-space form reproduces the controller (unsaturated, from the first sample on).
    Ac, Bc, Cc, Dc = pid_state_space(tuning, DT)
    rng = np.random.default_rng(5)
    ys = rng.normal(size=(60, 2)) * [0.01, 0.002]
    ctrl = PIDController(tuning, DT)
    xi = np.zeros(Ac.shape[0])
    xi[:2] = ys[0]
    for k, y in enumerate(ys):
        u = ctrl.step(k * DT, [y[0], 0.0, y[1], 0.0]).u[0]
        assert u == pytest.approx((Cc @ xi + Dc @ y)[0], abs=1e-12)
        xi = Ac @ xi + Bc @ y
