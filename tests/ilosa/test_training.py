"""Training reaches at least scikit-learn's likelihood from the same start."""

import numpy as np
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from ilosa.training import train

BOUNDS = [(5e-4, 0.04), (0.025, 0.2), (0.025, 0.2), (0.025, 0.2), (1e-4, 5e-4)]


def test_training_at_least_as_good_as_sklearn(demo):
    X = demo[:-2]
    Y = demo[2:] - demo[:-2]
    theta0 = np.log([0.01, 0.1, 0.1, 0.1, 2.5e-4])
    kernel = (ConstantKernel(0.01, (5e-4, 0.04)) * RBF([0.1] * 3, (0.025, 0.2))
              + WhiteKernel(2.5e-4, (1e-4, 5e-4)))
    ref = GaussianProcessRegressor(kernel, n_restarts_optimizer=0).fit(X, Y)
    gp0 = train(X, Y, theta0, BOUNDS, n_restarts=0, seed=0)
    gp3 = train(X, Y, theta0, BOUNDS, n_restarts=3, seed=0)
    ref_lml = ref.log_marginal_likelihood_value_
    assert gp0.log_marginal_likelihood() >= ref_lml - 1e-6 * abs(ref_lml)
    assert gp3.log_marginal_likelihood() >= gp0.log_marginal_likelihood() - 1e-9
    b = np.log(np.array(BOUNDS))
    assert np.all(gp3.theta >= b[:, 0] - 1e-12) and np.all(gp3.theta <= b[:, 1] + 1e-12)


def test_training_is_seeded(demo):
    X, Y = demo[:-2], demo[2:] - demo[:-2]
    theta0 = np.log([0.01, 0.1, 0.1, 0.1, 2.5e-4])
    a = train(X, Y, theta0, BOUNDS, n_restarts=2, seed=5).theta
    b = train(X, Y, theta0, BOUNDS, n_restarts=2, seed=5).theta
    np.testing.assert_array_equal(a, b)


def test_progress_reports_each_run_and_the_best_likelihood_and_changes_nothing(demo):
    X, Y = demo[:-2], demo[2:] - demo[:-2]
    theta0 = np.log([0.01, 0.1, 0.1, 0.1, 2.5e-4])
    calls = []
    gp = train(X, Y, theta0, BOUNDS, n_restarts=3, seed=5, progress=lambda *a: calls.append(a))
    quiet = train(X, Y, theta0, BOUNDS, n_restarts=3, seed=5)
    np.testing.assert_array_equal(gp.theta, quiet.theta)
    assert [c[:2] for c in calls] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    best = [c[2] for c in calls]
    assert best == sorted(best)  # the best so far never gets worse
    assert abs(best[-1] - gp.log_marginal_likelihood()) <= 1e-9 * abs(best[-1])  # oracle: the GP's own value
