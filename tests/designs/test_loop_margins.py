"""Margins of the sampled loops of every linear law (designs/loops.py), with the computation
delay, against independent computations: python-control's ``stability_margins`` and
``disk_margins`` on the discrete loop, the delay margin as PM/ω_c, the gain interval and the
delay margin by the closed loop's eigenvalues, and the LQG loop assembled here by hand from its
gains (K, the filter's M) instead of by :func:`designs.loops.sampled_loop`."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from designs import bryson, discretize, dlqr, integral_margins, kalman, lqi, lqr, pid_margins, place
from designs.analysis import exclusion_disk, is_stable, loop_margins, nyquist_response
from designs.loops import integral_law, lqg_law, pid_law, sampled_loop, state_feedback_law
from designs.pid import cascade_from_state_feedback
from designs.pole_placement import DEFAULT_POLES

DT = 0.02
Q_SEED, R_SEED = bryson([0.5, 2.0, 0.1, 1.0], [20.0])      # diag(4, 0.25, 100, 1), 1/400


@pytest.fixture(scope="module")
def lin_d(lin):
    return discretize(lin, DT)


@pytest.fixture(scope="module")
def dlqr_K(lin_d):
    return dlqr(lin_d.A, lin_d.B, Q_SEED, R_SEED, dt=DT).K


def _margins(loop):
    return loop_margins(loop.A, loop.B, loop.K, loop.dt, delay_periods=loop.delay_periods)


def _python_control(A, B, K, dt, n_omega=4000):
    """(gm, pm [deg], wgc [rad/s], disk margin) of L = K (zI − A)⁻¹ B by python-control (the
    disk margin on ``n_omega`` frequencies, geometric from 10⁻³ rad/s to π/T)."""
    L = control.ss(A, B, K, 0, dt)
    gm, pm, _, _, wgc, _ = control.stability_margins(L)
    omega = np.geomspace(1e-3, math.pi / dt, n_omega)
    dm, _, _ = control.disk_margins(L, omega)
    return gm, pm, wgc, float(dm)


def _crossovers_on_a_grid(A, B, K, dt, n=4000):
    """(pm [deg], wgc [rad/s], delay margin [s]) from python-control's frequency response of
    L = K (zI − A)⁻¹ B: gain crossovers bracketed on ``n`` frequencies (10⁻³ rad/s to π/T) and
    refined by root finding on |L| − 1. For the loops with a filter or PID states, python-control
    0.10.2's ``stability_margins`` reports spurious crossovers (on the 8-state LQG loop a "gain
    crossover" at 1.69 rad/s where |L| = 6.0, a phase crossover at 25.6 rad/s where ∠L = −147°),
    so those are checked on its frequency response instead."""
    import scipy.optimize

    L = control.ss(A, B, K, 0, dt)
    at = lambda w: complex(np.asarray(L(np.exp(1j * w * dt))).reshape(-1)[0])
    w = np.geomspace(1e-3, math.pi / dt, n)
    mag = np.abs(np.asarray(L(np.exp(1j * w * dt))).reshape(-1))
    out = []
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)))[0]:
        wc = scipy.optimize.brentq(lambda x: abs(at(x)) - 1.0, w[i], w[i + 1], xtol=1e-12)
        Lc = at(wc)
        out.append((abs(math.degrees(np.angle(-Lc))), wc, ((np.angle(Lc) + math.pi) % (2 * math.pi)) / wc))
    pm, wgc, _ = min(out)
    return pm, wgc, min(o[2] for o in out)


def _check_interval_by_eigenvalues(loop, m, eps=1e-3):
    A, B, K, dt = loop.A, loop.B, loop.K, loop.dt
    assert is_stable(A, B, K, m.gm_low * (1 + eps), dt) and not is_stable(A, B, K, m.gm_low * (1 - eps), dt)
    assert is_stable(A, B, K, m.gm_high * (1 - eps), dt) and not is_stable(A, B, K, m.gm_high * (1 + eps), dt)


def test_discrete_lqr_on_the_seed_case(lin_d, dlqr_K):
    """seed_case's LQR (dlqr at 50 Hz): gain interval [0.127, 2.83], PM 55.0° at 36.3 rad/s,
    delay margin PM/ω_c = 0.0264 s; python-control agrees on the lower gain margin, the
    phase margin, the crossover and the disk margin, eigenvalues on both ends of the interval."""
    np.testing.assert_allclose(dlqr_K, [[-23.90, -29.32, -179.95, -32.37]], atol=0.01)
    loop = sampled_loop(lin_d, state_feedback_law(dlqr_K))
    m = _margins(loop)
    assert m.gm_low == pytest.approx(0.127, abs=1e-3) and m.gm_high == pytest.approx(2.83, abs=0.01)
    assert m.pm_deg == pytest.approx(55.0, abs=0.1) and m.wgc == pytest.approx(36.3, abs=0.1)
    assert m.delay_margin == pytest.approx(0.0264, abs=1e-4)
    gm, pm, wgc, dm = _python_control(loop.A, loop.B, loop.K, DT)
    assert m.gm_low == pytest.approx(gm, rel=1e-6)
    assert m.pm_deg == pytest.approx(pm, rel=1e-6) and m.wgc == pytest.approx(wgc, rel=1e-6)
    assert m.delay_margin == pytest.approx(math.radians(pm) / wgc, rel=1e-6)
    assert m.disk_margin == pytest.approx(dm, rel=1e-3)
    assert m.disk_margin <= dm + 1e-12                 # refined between the grid's points
    _check_interval_by_eigenvalues(loop, m)


def test_the_seed_articles_continuous_gain_at_50_hz(lin, lin_d):
    """The seed's continuous LQR gain applied at 50 Hz keeps only [0.084, 1.90] and 48.8°:
    less on every count than the DLQR designed at the sample time."""
    K = lqr(lin.A, lin.B, Q_SEED, R_SEED).K
    m = _margins(sampled_loop(lin_d, state_feedback_law(K)))
    assert m.gm_low == pytest.approx(0.0836, abs=1e-3) and m.gm_high == pytest.approx(1.90, abs=0.01)
    assert m.pm_deg == pytest.approx(48.8, abs=0.1)
    d = _margins(sampled_loop(lin_d, state_feedback_law(dlqr(lin_d.A, lin_d.B, Q_SEED, R_SEED, dt=DT).K)))
    assert m.pm_deg < d.pm_deg and m.gm_high < d.gm_high and m.disk_margin < d.disk_margin
    assert m.delay_margin < d.delay_margin


def test_a_computation_delay_of_one_sample(lin_d, dlqr_K):
    """One sample of delay: L is z⁻¹ L₀ (the delayed loop equals python-control's series with
    z⁻¹ at every frequency), |L| and so the crossover are unchanged, the phase margin drops by
    ω_c T and the delay margin by exactly T; two samples exceed the 0.0264 s margin and the loop
    is unstable (its eigenvalues), one is not."""
    m0 = _margins(sampled_loop(lin_d, state_feedback_law(dlqr_K)))
    loop = sampled_loop(lin_d, state_feedback_law(dlqr_K), delay_periods=1)
    w = np.linspace(0.1, math.pi / DT, 50)
    theirs = control.series(control.ss(lin_d.A, lin_d.B, dlqr_K, 0, DT), control.tf([1], [1, 0], DT))
    np.testing.assert_allclose(control.ss(loop.A, loop.B, loop.K, 0, DT)(np.exp(1j * w * DT)),
                               theirs(np.exp(1j * w * DT)), rtol=1e-9)
    m1 = _margins(loop)
    assert m1.delay_periods == 1
    assert m1.wgc == pytest.approx(m0.wgc, rel=1e-9)
    assert m1.pm_deg == pytest.approx(m0.pm_deg - math.degrees(m0.wgc * DT), abs=1e-6)
    assert m1.delay_margin == pytest.approx(m0.delay_margin - DT, abs=1e-9)
    gm, pm, wgc, dm = _python_control(loop.A, loop.B, loop.K, DT)
    assert m1.pm_deg == pytest.approx(pm, rel=1e-6) and m1.disk_margin == pytest.approx(dm, rel=1e-3)
    assert m1.gm_high < m0.gm_high and m1.disk_margin < m0.disk_margin
    _check_interval_by_eigenvalues(loop, m1)
    A, B, K = (getattr(sampled_loop(lin_d, state_feedback_law(dlqr_K), delay_periods=2), n) for n in "ABK")
    assert m0.delay_margin < 2 * DT and not is_stable(A, B, K, 1.0, DT)
    with pytest.raises(ValueError, match="unstable"):
        loop_margins(A, B, K, DT)


def test_lqi_and_pid_loops_equal_the_existing_constructions(lin, lin_d):
    """The LQI loop (integrator in the loop) and the cascade PID loop (filters and integrators)
    through :func:`sampled_loop` equal ``integral_margins`` and ``pid_margins``."""
    d = lqi(lin, np.diag([4.0, 0.25, 100.0, 1.0]), [[1 / 400]], [[4.0]], dt=DT)
    a, b = _margins(sampled_loop(d.model_d, integral_law(d))), integral_margins(d)
    for q in ("gm_low", "gm_high", "pm_deg", "sm", "wgc"):
        assert getattr(a, q) == pytest.approx(getattr(b, q), rel=1e-9), q
    tuning = cascade_from_state_feedback(place(lin.A, lin.B, DEFAULT_POLES).K)
    a = _margins(sampled_loop(lin_d, pid_law(tuning, DT, np.eye(4)[[0, 2]])))
    b = pid_margins(tuning, lin_d)
    for q in ("gm_low", "gm_high", "pm_deg", "sm", "wgc"):
        assert getattr(a, q) == pytest.approx(getattr(b, q), rel=1e-9), q
    loop = sampled_loop(lin_d, pid_law(tuning, DT, np.eye(4)[[0, 2]]))
    pm, wgc, delay = _crossovers_on_a_grid(*_loop_abk(loop), DT)
    assert a.pm_deg == pytest.approx(pm, abs=1e-6) and a.wgc == pytest.approx(wgc, rel=1e-8)
    assert a.delay_margin == pytest.approx(delay, rel=1e-8)
    assert a.disk_margin == pytest.approx(_python_control(*_loop_abk(loop), DT)[3], rel=1e-3)
    _check_interval_by_eigenvalues(loop, a)


def _loop_abk(loop):
    return loop.A, loop.B, loop.K


def _lqg_by_hand(Ad, Bd, C, K, M):
    """L = −C(z) P(z) of the current-estimator LQG written from its equations: x̂⁺ = x̂ + M (y −
    C x̂), u = −K x̂⁺, x̂ ← Ad x̂⁺ + Bd u (the filter is told its own u); P = C (zI − Ad)⁻¹ Bd."""
    n = Ad.shape[0]
    post = np.eye(n) - M @ C
    comp = control.ss((Ad - Bd @ K) @ post, (Ad - Bd @ K) @ M, -K @ post, -K @ M, DT)
    plant = control.ss(Ad, Bd, C, np.zeros((C.shape[0], 1)), DT)
    return -control.series(plant, comp)


def _lqg_grows(lin_d, design, kf, gain: float, delay: int = 0, steps: int = 3000) -> bool:
    """Whether the LQGController itself, on the linear ZOH plant whose actuator multiplies its
    input by ``gain`` after the master's ``delay`` (the controller is told the delayed command,
    as the master reports it), diverges from a small tilt."""
    from designs import LQGController

    ctrl = LQGController(design, kf, form="current")
    x = np.array([0.0, 0.0, 0.01, 0.0])
    pending = [np.zeros(1)] * delay
    for _ in range(steps):
        pending.append(ctrl.step(0.0, kf.model_d.C @ x).u)
        applied = pending.pop(0)
        ctrl.observe_applied(0.0, applied)
        x = lin_d.A @ x + lin_d.B[:, 0] * gain * applied[0]
    return bool(np.abs(x).max() > 1.0)


def test_lqg_margins_against_the_lqrs_on_noisy_partial(lin_d):
    """noisy_partial's LQG (x and θ measured to 2 mm / 2 mrad, σ_F = 1 N) on the DLQR gain: the
    filter in the loop takes phase, disk and lower-gain margin from the LQR it is built on (the
    known loss of LQG at the plant input): PM 37.5° against 55.0°, disk margin 0.66 against
    0.95, lowest gain 0.25 against 0.13. It also lowers the crossover (19.6 against 36.3
    rad/s), so its upper gain margin (3.2) and delay margin (0.033 s) are larger than the
    LQR's (2.83, 0.026 s). The loop equals the one written from the LQG's equations here at
    every frequency and has python-control's margins; the LQGController itself, simulated on
    the linear plant with an actuator gain, diverges just outside the gain interval and not
    just inside (its filter told the input before the gain, as the master tells it). (The
    crossovers are checked on python-control's frequency response: see
    :func:`_crossovers_on_a_grid`.)"""
    K = dlqr(lin_d.A, lin_d.B, Q_SEED, R_SEED, dt=DT)
    kf = kalman(lin_d, [0.002 ** 2, 0.002 ** 2], force_noise_var=1.0, measured=("x", "theta"))
    loop = sampled_loop(lin_d, lqg_law(K.K, kf, "current"))
    by_hand = _lqg_by_hand(lin_d.A, lin_d.B, kf.model_d.C, K.K, kf.M)
    z = np.exp(1j * np.linspace(0.1, math.pi / DT, 60) * DT)
    ours, theirs = control.ss(loop.A, loop.B, loop.K, 0, DT)(z), by_hand(z)
    np.testing.assert_allclose(ours, theirs, rtol=1e-8, atol=1e-10 * np.abs(theirs).max())
    g = _margins(loop)
    r = _margins(sampled_loop(lin_d, state_feedback_law(K.K)))
    pm, wgc, delay = _crossovers_on_a_grid(loop.A, loop.B, loop.K, DT)
    assert g.pm_deg == pytest.approx(pm, abs=1e-6) and g.wgc == pytest.approx(wgc, rel=1e-8)
    assert g.delay_margin == pytest.approx(math.radians(pm) / wgc, rel=1e-8) == pytest.approx(delay)
    assert g.disk_margin == pytest.approx(_python_control(loop.A, loop.B, loop.K, DT)[3], rel=1e-3)
    _check_interval_by_eigenvalues(loop, g)
    for k in (g.gm_low, g.gm_high):
        assert not _lqg_grows(lin_d, K, kf, k * (1 - 0.02) if k > 1 else k * (1 + 0.02))
        assert _lqg_grows(lin_d, K, kf, k * (1 + 0.02) if k > 1 else k * (1 - 0.02))
    assert g.pm_deg == pytest.approx(37.5, abs=0.1) and r.pm_deg == pytest.approx(55.0, abs=0.1)
    assert g.pm_deg < r.pm_deg and g.disk_margin < r.disk_margin and g.sm < r.sm and g.gm_low > r.gm_low
    assert g.wgc < r.wgc and g.gm_high > r.gm_high and g.delay_margin > r.delay_margin
    # the predictor form reads x̂[k|k−1], one sample older: less margin on every count but the delay's
    p = _margins(sampled_loop(lin_d, lqg_law(K.K, kf, "predictor")))
    assert p.pm_deg < g.pm_deg and p.disk_margin < g.disk_margin and p.gm_high < g.gm_high


def test_lqg_with_a_computation_delay_tells_its_filter_the_delayed_input(lin_d, dlqr_K):
    """With one sample of delay the LQG's filter predicts with the command of the sample
    before (the master tells it the delayed input), so its loop is not z⁻¹ times the undelayed
    one. It equals the compensator written here with the command in flight as its extra state,
    and the LQGController simulated with the master's delay diverges just outside the gain
    interval and not just inside."""
    kf = kalman(lin_d, [0.002 ** 2, 0.002 ** 2], force_noise_var=1.0, measured=("x", "theta"))
    loop = sampled_loop(lin_d, lqg_law(dlqr_K, kf, "current"), delay_periods=1)
    Ad, Bd, C, M, K = lin_d.A, lin_d.B, kf.model_d.C, kf.M, dlqr_K
    n, post = Ad.shape[0], np.eye(Ad.shape[0]) - kf.M @ kf.model_d.C
    # compensator states [x̂[k|k−1]; c[k−1]], output a[k] = c[k−1]
    comp = control.ss(np.block([[Ad @ post, Bd], [-K @ post, np.zeros((1, 1))]]),
                      np.vstack([Ad @ M, -K @ M]), np.hstack([np.zeros((1, n)), np.ones((1, 1))]),
                      np.zeros((1, C.shape[0])), DT)
    by_hand = -control.series(control.ss(Ad, Bd, C, np.zeros((C.shape[0], 1)), DT), comp)
    z = np.exp(1j * np.linspace(0.1, math.pi / DT, 60) * DT)
    ours, theirs = control.ss(loop.A, loop.B, loop.K, 0, DT)(z), by_hand(z)
    np.testing.assert_allclose(ours, theirs, rtol=1e-8, atol=1e-10 * np.abs(theirs).max())
    m0 = _margins(sampled_loop(lin_d, lqg_law(dlqr_K, kf, "current")))
    m1 = _margins(loop)
    assert m0.delay_margin - DT < m1.delay_margin < m0.delay_margin
    design = dlqr(lin_d.A, lin_d.B, Q_SEED, R_SEED, dt=DT)
    for k in (m1.gm_low, m1.gm_high):
        inside, outside = (k * 0.98, k * 1.02) if k > 1 else (k * 1.02, k * 0.98)
        assert not _lqg_grows(lin_d, design, kf, inside, delay=1)
        assert _lqg_grows(lin_d, design, kf, outside, delay=1)


def test_exclusion_disk_is_touched_by_the_nyquist_curve(lin_d, dlqr_K):
    """The disk of :func:`exclusion_disk` lies on the real axis between −1/γ_low and −1/γ_high,
    holds −1, and the loop's Nyquist curve comes no closer to it than its rim (the disk margin
    is the largest disk the curve avoids)."""
    loop = sampled_loop(lin_d, state_feedback_law(dlqr_K))
    m = _margins(loop)
    c, r = exclusion_disk(m.disk_margin)
    assert c - r < -1.0 < c + r
    w, L = nyquist_response(loop.A, loop.B, loop.K, DT, n=20000)
    assert w[-1] == pytest.approx(math.pi / DT)
    dist = np.abs(L - c) - r
    assert dist.min() >= -1e-6 and dist.min() <= 1e-3
    assert exclusion_disk(2.0) is None and exclusion_disk(math.nan) is None


def test_loop_construction_errors_name_the_problem(lin, lin_d, dlqr_K):
    with pytest.raises(ValueError, match="discrete"):
        sampled_loop(lin, state_feedback_law(dlqr_K))
    with pytest.raises(ValueError, match="delay_periods"):
        sampled_loop(lin_d, state_feedback_law(dlqr_K), delay_periods=-1)
    with pytest.raises(ValueError, match="measures 3 states"):
        sampled_loop(lin_d, state_feedback_law(dlqr_K[:, :3]))
