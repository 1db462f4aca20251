"""GaussianProcess against scikit-learn (oracle) and finite differences."""

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from ilosa.errors import ConfigError, IlosaError
from ilosa.gp import GaussianProcess
from ilosa.kernel import covariance_row, cross_covariance

LS, S2, SN2 = np.array([0.1, 0.13, 0.08]), 0.01, 2.5e-4


def sk(X, Y):
    kernel = ConstantKernel(S2, "fixed") * RBF(LS, "fixed") + WhiteKernel(SN2, "fixed")
    return GaussianProcessRegressor(kernel, alpha=1e-10, optimizer=None, normalize_y=False).fit(X, Y)


def data(n, rng, d=3):
    X = rng.uniform(0.0, 0.5, size=(n, 3))
    Y = np.column_stack([np.sin(6 * X[:, 0]) * 0.02, X[:, 1] ** 2, 100 * np.cos(4 * X[:, 2])])[:, :d]
    return X, Y + rng.normal(scale=1e-3, size=Y.shape)


def check_against_sklearn(gp, X, Y, rng):
    ref = sk(X, Y)
    Q = np.vstack([X[: min(len(X), 20)] + 1e-3, rng.uniform(-0.3, 0.8, size=(20, 3))])
    m_ref, sd_ref = ref.predict(Q, return_std=True)
    m, v = gp.predict(Q)
    scale = np.abs(Y).max(0)
    np.testing.assert_allclose(m / scale, m_ref / scale, rtol=0, atol=1e-8)
    np.testing.assert_allclose(v, sd_ref[:, 0] ** 2, rtol=1e-8)


@pytest.mark.parametrize("n", [1, 7, 200, 3000])
def test_predict_matches_sklearn(n, rng):
    X, Y = data(n, rng)
    gp = GaussianProcess(LS, S2, SN2).fit(X, Y)
    check_against_sklearn(gp, X, Y, rng)


def test_append_one_at_a_time_matches_sklearn(rng):
    X, Y = data(60, rng)
    gp = GaussianProcess(LS, S2, SN2).fit(X[:1], Y[:1])
    for i in range(1, 60):
        gp.append(X[i], Y[i])
        if i in (1, 2, 30, 59):
            check_against_sklearn(gp, X[: i + 1], Y[: i + 1], rng)


def test_replace_targets_matches_sklearn(rng):
    X, Y = data(100, rng)
    gp = GaussianProcess(LS, S2, SN2).fit(X, Y)
    Y2 = Y[::-1].copy() * 1.7
    gp.replace_targets(Y2)
    check_against_sklearn(gp, X, Y2, rng)


def test_interpolates_data_and_prior_far_away(rng):
    X, Y = data(30, rng)
    gp = GaussianProcess(LS, S2, 1e-8).fit(X, Y)
    m, _ = gp.predict(X)
    np.testing.assert_allclose(m, Y, atol=1e-4 * np.abs(Y).max())
    m, v = gp.predict(np.array([[10.0, 10.0, 10.0]]))
    assert np.all(m == 0.0) and v[0] == pytest.approx(gp.max_variance)


def test_variance_gradient_finite_differences(rng):
    X, Y = data(50, rng)
    gp = GaussianProcess(LS, S2, SN2).fit(X, Y)
    for x in [X[3] + 0.02, X[10] - 0.05, np.array([0.6, 0.2, 0.1])]:
        h = 1e-6
        fd = np.array([(gp.predict((x + h * e)[None])[1][0] - gp.predict((x - h * e)[None])[1][0]) / (2 * h)
                       for e in np.eye(3)])
        np.testing.assert_allclose(gp.variance_gradient(x), fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())


def test_lml_and_gradient_match_sklearn_and_finite_differences(rng):
    X, Y = data(40, rng, d=2)
    gp = GaussianProcess(LS, S2, SN2).fit(X, Y)
    lml, grad = gp.log_marginal_likelihood_and_gradient()
    ref = sk(X, Y)
    kernel = ConstantKernel(S2) * RBF(LS) + WhiteKernel(SN2)
    ref_lml, ref_grad = GaussianProcessRegressor(kernel, optimizer=None).fit(X, Y).log_marginal_likelihood(
        gp.theta, eval_gradient=True)
    assert lml == pytest.approx(ref_lml, rel=1e-10)
    np.testing.assert_allclose(grad, ref_grad, rtol=1e-8)
    theta = gp.theta + np.array([0.3, -0.2, 0.1, 0.2, -0.4])
    _, g = gp.log_marginal_likelihood_and_gradient(theta)
    h = 1e-6
    fd = np.array([(gp.log_marginal_likelihood(theta + h * e) - gp.log_marginal_likelihood(theta - h * e)) / (2 * h)
                   for e in np.eye(5)])
    np.testing.assert_allclose(g, fd, rtol=1e-5)
    del ref


def test_bad_arguments_raise():
    with pytest.raises(ConfigError, match="lengthscales"):
        GaussianProcess([0.1, 0.1], S2, SN2)
    with pytest.raises(ConfigError, match="noise_variance"):
        GaussianProcess(LS, S2, -1.0)
    gp = GaussianProcess(LS, S2, SN2)
    with pytest.raises(IlosaError, match="fit"):
        gp.predict(np.zeros((1, 3)))
    with pytest.raises(ConfigError, match="shape"):
        gp.fit(np.zeros((4, 2)), np.zeros(4))


def test_factor_grows_in_place_and_still_matches_sklearn(rng):
    """Appends beyond the buffer's capacity (several doublings) keep the factor exact."""
    X, Y = data(140, rng)
    gp = GaussianProcess(LS, S2, SN2).fit(X[:4], Y[:4])
    caps = {gp.capacity}
    for i in range(4, 140):
        gp.append(X[i], Y[i])
        caps.add(gp.capacity)
    assert caps == {16, 32, 64, 128, 256} and gp.n == 140 and gp.n_fit == 4
    check_against_sklearn(gp, X, Y, rng)
    K = sk(X, Y).kernel_(X) + 1e-10 * np.eye(140)
    np.testing.assert_allclose(gp.L @ gp.L.T, K, rtol=0, atol=1e-14)


def test_fitted_state_is_read_only_and_rank_one_shifts_need_the_gps_own_solve(rng):
    X, Y = data(30, rng)
    gp = GaussianProcess(LS, S2, SN2).fit(X, Y)
    for name in ("X", "Y", "alpha", "lengthscales"):
        with pytest.raises(ValueError, match="read-only"):
            getattr(gp, name)[0] = 1.0
    for name in ("X", "Y", "alpha", "L", "n"):
        with pytest.raises(AttributeError):
            setattr(gp, name, np.zeros(3))
    with pytest.raises(AttributeError, match="fixed"):
        gp.noise_variance = 1.0
    v = rng.normal(size=30)
    e = np.array([1.0, 2.0, 3.0])
    s = gp.solved(v)
    gp.shift_targets(s, e, 2.0)
    np.testing.assert_allclose(gp.Y, Y + np.outer(v / 2.0, e), rtol=1e-14)
    check_against_sklearn(gp, X, gp.Y, rng)  # α followed Y: sklearn refitted on the new targets agrees
    other = GaussianProcess(LS, S2, SN2).fit(X, Y)
    with pytest.raises(IlosaError, match="shift_targets"):
        gp.shift_targets(other.solved(v), e, 2.0)  # another GP's solve
    gp.append(X[0] + 0.3, Y[0])
    with pytest.raises(IlosaError, match="current factor"):
        gp.shift_targets(s, e, 2.0)  # solved before the factor changed
    with pytest.raises(ConfigError, match="divisor"):
        gp.shift_targets(gp.solved(np.ones(31)), e, 0.0)


def test_forward_half_solves_match_the_plain_ones(rng):
    """forward(v) = L⁻¹v: |L⁻¹k|² is kᵀ(K+σ²I)⁻¹k (dense numpy solve as the oracle); solved(v, forward) gives
    the bits of solved(v)."""
    X = rng.uniform(0, 0.3, size=(60, 3))
    gp = GaussianProcess([0.1, 0.12, 0.08], 0.01, 2.5e-4).fit(X, rng.normal(size=(60, 2)))
    k = covariance_row(np.array([0.1, 0.2, 0.15]), X, gp.inv_l2, gp.signal_variance)
    A = cross_covariance(X, X, gp.lengthscales, gp.signal_variance) + (gp.noise_variance + gp.jitter) * np.eye(60)
    f = gp.forward(k)
    assert float(f @ f) == pytest.approx(float(k @ np.linalg.solve(A, k)), rel=1e-10)
    np.testing.assert_allclose(gp.solved(k).Wv, np.linalg.solve(A, k), rtol=1e-8, atol=0)
    np.testing.assert_array_equal(gp.solved(k, forward=f).Wv, gp.solved(k).Wv)
    with pytest.raises(ConfigError, match="forward"):
        gp.solved(k, forward=np.zeros(3))
