"""The low-rank variance cache against the exact GP, through appends."""

import numpy as np

from ilosa.gp import GaussianProcess
from ilosa.kernel import covariance_row, cross_covariance
from ilosa.lowrank import LowRankVariance


def compare(gp, lr, Q):
    _, v = gp.predict(Q)
    q, grad = lr.quadratic_batch(cross_covariance(Q, lr.Z, gp.lengthscales, gp.signal_variance), Q)
    err_v = np.abs((gp.max_variance - q) - v).max() / gp.signal_variance
    ge = np.array([gp.variance_gradient(x) for x in Q])
    err_g = np.abs(grad - ge).max() / (gp.signal_variance / gp.lengthscales.min())
    for i in (0, len(Q) - 1):
        q1, g1 = lr.quadratic(cross_covariance(Q[i:i + 1], lr.Z, gp.lengthscales, gp.signal_variance)[0], Q[i])
        np.testing.assert_allclose([q1, *g1], [q[i], *grad[i]], rtol=1e-8, atol=1e-12)
    return err_v, err_g


def test_cache_matches_exact_variance_through_appends(rng, make_curve):
    curve = make_curve
    X = np.vstack([curve(150, seed=s) for s in range(3)])
    gp = GaussianProcess([0.1, 0.1, 0.1], 0.01, 2.5e-4).fit(X[:300], np.zeros((300, 2)))
    lr = LowRankVariance(gp)
    assert lr.rank < 300
    Q = np.vstack([X[rng.integers(0, 450, 40)] + rng.normal(scale=0.03, size=(40, 3)),
                   rng.uniform(-0.5, 1.2, size=(20, 3))])
    err_v, err_g = compare(gp, lr, Q)
    assert err_v < 5e-5 and err_g < 2e-4
    far = rng.uniform(-1.0, 1.5, size=(15, 3))
    for x in list(X[300:]) + list(far):
        k = covariance_row(x, gp.X, gp.inv_l2, gp.signal_variance)
        lr.append(gp, k, gp.append(x, np.zeros(2)))
    err_v, err_g = compare(gp, lr, np.vstack([Q, far + 0.02]))
    assert err_v < 5e-5 and err_g < 2e-4
    # the pivoted-Cholesky guarantee on the diagonal still holds for the whole database
    resid = gp.signal_variance - np.einsum("ij,ij->i", lr.phi, lr.phi)
    assert resid.max() <= lr.tolerance * gp.signal_variance * (1 + 1e-6)


def test_smaller_tolerance_is_more_accurate(rng, make_curve):
    X = np.vstack([make_curve(100, seed=s) for s in range(2)])
    gp = GaussianProcess([0.1, 0.1, 0.1], 0.01, 2.5e-4).fit(X, np.zeros((200, 1)))
    Q = X[rng.integers(0, 200, 30)] + rng.normal(scale=0.03, size=(30, 3))
    coarse = compare(gp, LowRankVariance(gp, 1e-7), Q)
    fine = compare(gp, LowRankVariance(gp, 1e-10), Q)
    assert fine[0] < coarse[0] and fine[0] < 3e-6
