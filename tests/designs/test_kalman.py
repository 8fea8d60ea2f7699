"""Steady-state Kalman filter and LQG: python-control agreement, DARE covariance by simulation."""


import control
import numpy as np
import pytest

from designs import KalmanFilter, LinearModel, LQGController, bryson, discretize, dlqr, kalman, lqr

from design_helpers import assert_same_poles

DT = 0.02
SIGMA_F = 0.5                   # [N] random force, held over each sample
SIGMA_Y = np.array([0.01, 0.005])  # [m], [rad] noise on x and theta


@pytest.fixture(scope="module")
def ld(lin):
    return discretize(lin, DT)


@pytest.fixture(scope="module")
def kd(ld):
    return kalman(ld, V=SIGMA_Y**2, force_noise_var=SIGMA_F**2, measured=("x", "theta"))


def _model(A, B, n_y):
    n = A.shape[0]
    names = tuple(f"s{i}" for i in range(n))
    return LinearModel(A=A, B=B, C=np.eye(n), D=np.zeros((n, B.shape[1])), dt=0.1, x_op=np.zeros(n),
                       u_op=np.zeros(B.shape[1]), state_names=names, input_names=("u",), output_names=names), names[:n_y]


@pytest.mark.parametrize("seed", range(6))
def test_matches_python_control_dlqe(seed):
    rng = np.random.default_rng(300 + seed)
    n = int(rng.integers(2, 6))
    n_y = int(rng.integers(1, n + 1))
    A = rng.normal(size=(n, n))
    A = 1.1 * A / np.abs(np.linalg.eigvals(A)).max()
    G = rng.normal(size=(n, 2))
    QN = np.diag(rng.uniform(0.1, 2.0, size=2))
    RN = np.diag(rng.uniform(0.01, 1.0, size=n_y))
    model, measured = _model(A, rng.normal(size=(n, 1)), n_y)
    W = G @ QN @ G.T
    W = 0.5 * (W + W.T)  # exactly symmetric (python-control checks it exactly)
    d = kalman(model, V=RN, W_x=W, measured=measured)
    L, P, E = control.dlqe(A, np.eye(n), np.eye(n)[:n_y], W, RN)
    np.testing.assert_allclose(d.L, L, rtol=1e-8, atol=1e-8 * np.abs(L).max())
    np.testing.assert_allclose(d.P, P, rtol=1e-8, atol=1e-8 * np.abs(P).max())
    assert_same_poles(d.poles, E, 1e-8)
    np.testing.assert_allclose(d.L, A @ d.M, rtol=1e-12, atol=1e-14)


def test_continuous_kalman_by_duality_matches_lqe(lin):
    """Kalman–Bucy gain = LQR gain of the dual pair (Aᵀ, Cᵀ); checks the duality our lqr relies on."""
    C = lin.with_outputs(("x", "theta")).C
    G, QN, RN = lin.B, np.array([[SIGMA_F**2]]), np.diag(SIGMA_Y**2)
    L, P, _ = control.lqe(lin.A, G, C, QN, RN)
    dual = lqr(lin.A.T, C.T, G @ QN @ G.T, RN)
    np.testing.assert_allclose(dual.K.T, L, rtol=1e-8)
    np.testing.assert_allclose(dual.S, P, rtol=1e-8)


def test_force_noise_enters_through_the_zoh_column(ld, kd):
    np.testing.assert_allclose(kd.W, SIGMA_F**2 * ld.B @ ld.B.T)
    assert kd.measured == ("x", "theta") and kd.dt == DT
    np.testing.assert_allclose(kd.P_post, (np.eye(4) - kd.M @ kd.model_d.C) @ kd.P, atol=1e-15)
    assert np.all(np.abs(kd.poles) < 1)


def _sampling_std(kd, n):
    """Standard deviations of the sample mean, sample variances and correlations of n consecutive
    stationary filter errors (prior and posterior), from their exact autocovariances R(j).

    Prior error e⁻ₖ₊₁ = Φ e⁻ₖ + B wₖ − A M vₖ with Φ = A − L C, so R⁻(j) = Φʲ P. Posterior error
    e⁺ₖ = (I − M C) e⁻ₖ − M vₖ, so R⁺(j) = (I − M C) Φʲ⁻¹ G for j ≥ 1 with
    G = Φ P (I − M C)ᵀ + A M V Mᵀ. For a Gaussian sequence (Bartlett):
    var(mean_i) = Σⱼ Rᵢᵢ(j) / n, var(sample variance_i) = 2 Σⱼ Rᵢᵢ(j)² / n (sums over all j ∈ ℤ),
    and a sample correlation has std ≤ 1/√n_eff with n_eff = n / Σⱼ ρᵢᵢ(j)².
    Returns {"prior"|"post": (std of mean (4,), relative std of variance (4,), std of correlation)}.
    """
    A, C, M, L, P, V = kd.model_d.A, kd.model_d.C, kd.M, kd.L, kd.P, kd.V
    Phi, I_MC = A - L @ C, np.eye(4) - kd.M @ C
    G = Phi @ P @ I_MC.T + A @ M @ V @ M.T
    out = {}
    for name, R0, lag in (("prior", P, lambda Pj: Pj @ P), ("post", kd.P_post, lambda Pj: I_MC @ Pj @ G)):
        d0 = np.diag(R0)
        s1, s2 = d0.copy(), d0**2
        Pj = np.eye(4)  # Φʲ for the prior, Φʲ⁻¹ for the posterior
        for j in range(1, 3000):
            if name == "prior":
                Pj = Phi @ Pj
            Rj = np.diag(lag(Pj))
            if name == "post":
                Pj = Phi @ Pj
            s1, s2 = s1 + 2 * Rj, s2 + 2 * Rj**2
        out[name] = (np.sqrt(s1 / n), np.sqrt(2 * s2 / n) / d0, np.sqrt((s2 / d0**2).max() / n))
    return out


def test_error_covariance_matches_dare_on_a_long_seeded_run(ld, kd):
    """Plant under true-state DLQR, noise as modelled; the filter runs alongside on y and u.

    Tolerances are 4 standard deviations of each sample statistic, computed from the sample size
    and the errors' exact autocorrelation (:func:`_sampling_std`), not picked by hand.
    """
    rng = np.random.default_rng(2024)
    n_steps, burn_in = 60000, 500
    K = dlqr(ld.A, ld.B, *bryson([0.5, 2.0, 0.1, 1.0], [20.0])).K
    kf = KalmanFilter(kd, form="current")
    C = kd.model_d.C
    x = rng.multivariate_normal(np.zeros(4), kd.P)  # start in the stationary error distribution
    e_prior, e_post = [], []
    w = rng.normal(size=n_steps) * SIGMA_F
    v = rng.normal(size=(n_steps, 2)) * SIGMA_Y
    for k in range(n_steps):
        y = C @ x + v[k]
        x_post = kf.update(y)
        if k >= burn_in:
            e_prior.append(x - kf.x_prior)
            e_post.append(x - x_post)
        u = -K @ x
        kf.predict(u)
        x = ld.A @ x + ld.B[:, 0] * (u[0] + w[k])
    e_prior, e_post = np.array(e_prior), np.array(e_post)
    std = _sampling_std(kd, n_steps - burn_in)
    for name, errors, P in (("prior", e_prior, kd.P), ("post", e_post, kd.P_post)):
        std_mean, rel_std_var, std_corr = std[name]
        assert rel_std_var.max() < 0.03 and std_corr < 0.03  # the run is long enough to mean something
        cov = np.cov(errors.T)
        ratio = np.diag(cov) / np.diag(P)
        assert np.all(np.abs(ratio - 1.0) < 4 * rel_std_var), (name, ratio, rel_std_var)
        corr = cov / np.sqrt(np.outer(np.diag(cov), np.diag(cov)))
        corr_p = P / np.sqrt(np.outer(np.diag(P), np.diag(P)))
        np.testing.assert_allclose(corr, corr_p, atol=4 * std_corr, err_msg=name)
        assert np.all(np.abs(errors.mean(axis=0)) < 4 * std_mean), name
    # The current estimate is better than the prediction.
    assert np.all(np.diag(kd.P_post) <= np.diag(kd.P))


def test_lqg_poles_are_the_union_separation(ld, kd):
    K = dlqr(ld.A, ld.B, *bryson([0.5, 2.0, 0.1, 1.0], [20.0])).K
    A, B, C, M = ld.A, ld.B, kd.model_d.C, kd.M
    # z = [x; x̂_prior]; current-estimator LQG closed loop.
    post_x, post_h = M @ C, np.eye(4) - M @ C
    top = np.hstack([A - B @ K @ post_x, -B @ K @ post_h])
    bot = np.hstack([(A - B @ K) @ post_x, (A - B @ K) @ post_h])
    Phi = np.vstack([top, bot])
    expected = np.concatenate([np.linalg.eigvals(A - B @ K), kd.poles])
    assert_same_poles(np.linalg.eigvals(Phi), expected, 1e-7)
    # The controller reproduces this recursion step by step.
    ctrl = LQGController(dlqr(ld.A, ld.B, *bryson([0.5, 2.0, 0.1, 1.0], [20.0]), dt=DT), kd)
    z = np.concatenate([[0.1, 0.0, 0.05, 0.0], np.zeros(4)])
    x = z[:4].copy()
    for k in range(30):
        step = ctrl.step(k * DT, C @ x)
        ctrl.observe_applied(k * DT, step.u)
        x = A @ x + B @ step.u
        z = Phi @ z
        np.testing.assert_allclose(x, z[:4], atol=1e-12)
    assert "x_hat" in step.extras and step.extras["x_hat"].shape == (4,)


def test_lqg_feeds_the_applied_input_to_the_filter(ld, kd):
    """Plant clips at 1 N, controller unlimited: with observe_applied the noise-free estimate stays exact."""
    lq = dlqr(ld.A, ld.B, *bryson([0.5, 2.0, 0.1, 1.0], [20.0]), dt=DT)
    C = kd.model_d.C
    errors = {}
    for report in (True, False):
        ctrl = LQGController(lq, kd, x0_hat=[0.0, 0.0, 0.02, 0.0])
        x = np.array([0.0, 0.0, 0.02, 0.0])
        worst = 0.0
        for k in range(100):
            step = ctrl.step(k * DT, C @ x)
            u = np.clip(step.u, -1.0, 1.0)
            if report:
                ctrl.observe_applied(k * DT, u)
            worst = max(worst, np.abs(step.extras["x_hat"] - x).max())
            x = ld.A @ x + ld.B @ u
        errors[report] = worst
    assert errors[True] < 1e-12
    assert errors[False] > 1e-3


def test_predictor_form_uses_the_prior(kd):
    kf_c, kf_p = KalmanFilter(kd, "current"), KalmanFilter(kd, "predictor")
    y = np.array([0.01, -0.02])
    np.testing.assert_allclose(kf_p.update(y), kd.model_d.x_op)
    np.testing.assert_allclose(kf_c.update(y), kd.M @ y)


def test_bad_arguments(lin, ld):
    with pytest.raises(ValueError, match=r"V has shape \(1, 1\), expected \(2, 2\)"):
        kalman(ld, V=[0.1], force_noise_var=1.0, measured=("x", "theta"))
    with pytest.raises(ValueError, match="V must be positive definite"):
        kalman(ld, V=[0.1, 0.0], force_noise_var=1.0, measured=("x", "theta"))
    with pytest.raises(ValueError, match="measured: name the measured states or outputs"):
        kalman(ld, V=[0.1, 0.1], force_noise_var=1.0)          # which sensors: the problem's, no default
    with pytest.raises(ValueError, match="process noise model"):
        kalman(ld, V=[0.1, 0.1], measured=("x", "theta"))
    with pytest.raises(ValueError, match="not detectable"):
        kalman(ld, V=[0.1], force_noise_var=1.0, measured=("theta",))
    with pytest.raises(ValueError, match="output 'y' is not a state"):
        kalman(ld, V=[0.1], force_noise_var=1.0, measured=("y",))
    with pytest.raises(ValueError, match="dt .* is required"):
        kalman(lin, V=[0.1, 0.1], force_noise_var=1.0, measured=("x", "theta"))
    with pytest.raises(ValueError, match="force_noise_var"):
        kalman(ld, V=[0.1, 0.1], force_noise_var=np.nan, measured=("x", "theta"))
    with pytest.raises(ValueError, match="W_x must be positive semidefinite"):
        kalman(ld, V=[0.1, 0.1], W_x=-np.eye(4), measured=("x", "theta"))
    with pytest.raises(ValueError, match="form must be one of"):
        KalmanFilter(kalman(ld, V=[0.1, 0.1], force_noise_var=1.0, measured=("x", "theta")), form="smoother")
