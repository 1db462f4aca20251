"""Large-n corrections through the low-rank cache (config.lowrank_spread_from), against the exact GP.

Oracles: dense numpy solves of K+σ²I for the variance, the dual weights and eq. 3's direction; the
exact decision (normalised variance from ``GaussianProcess.predict``); a policy read back from its file.
The threshold is lowered to a few points so that the large-n path runs on small data.
"""

import numpy as np
import pytest

from ilosa import Policy, PolicyConfig
from ilosa.kernel import covariance_row, cross_covariance

CFG = PolicyConfig(lowrank_spread_from=10)


def _dense(gp):
    return cross_covariance(gp.X, gp.X, gp.lengthscales, gp.signal_variance) + \
        (gp.noise_variance + gp.jitter) * np.eye(gp.n)


@pytest.fixture
def policy(make_curve):
    demos = [make_curve(80, seed=s) for s in range(3)]
    return Policy.from_demonstrations(demos, config=CFG, train=False)


def _mixed_corrections(p, rng, count=40):
    X = p.gp.X.copy()
    for i in range(count):
        x = X[rng.integers(0, len(X))]
        x = x + (rng.normal(scale=0.3, size=3) if i % 4 == 0 else rng.normal(scale=0.005, size=3))
        p.correct(x, rng.normal(scale=0.003, size=3))


def test_the_cache_keeps_exact_dual_weights_of_its_features_through_appends(policy, rng):
    rank0 = policy._lr.rank
    _mixed_corrections(policy, rng)
    gp, lr = policy.gp, policy._lr
    assert policy.n_appended > 3 and policy._n_lowrank_spreads > 10
    assert lr.rank > rank0  # far appends added pivots, whose dual weights come from the block inverse
    A = _dense(gp)
    np.testing.assert_allclose(lr.G, np.linalg.solve(A, lr.phi), rtol=0, atol=1e-8 * np.abs(lr.G).max())
    M = lr.phi.T @ np.linalg.solve(A, lr.phi)
    np.testing.assert_allclose(lr.M, M, rtol=0, atol=1e-8 * np.abs(M).max())
    np.testing.assert_allclose(lr.S, lr.phi.T @ lr.phi, rtol=1e-12, atol=1e-14)
    # α stays (K+σ²I)⁻¹Y, so the mean is the GP's of the current targets
    np.testing.assert_allclose(gp.alpha, np.linalg.solve(A, gp.Y), rtol=0, atol=1e-8 * np.abs(gp.alpha).max())


def test_bounds_hold_the_exact_variance_and_decide_as_it_does(policy, rng):
    gp, lr = policy.gp, policy._lr
    A = _dense(gp)
    Q = np.vstack([gp.X[rng.integers(0, gp.n, 30)] + rng.normal(scale=s, size=(30, 3)) for s in (0.0, 0.02, 0.08, 0.3)])
    _, var = gp.predict(Q)
    for x, v in zip(Q, var):
        k = covariance_row(x, gp.X, gp.inv_l2, gp.signal_variance)
        q = float(k @ np.linalg.solve(A, k))
        lo, hi, _ = lr.variance_bounds(gp, k)
        slack = 1e-12 * gp.signal_variance
        assert lo - slack <= q <= hi + slack
        assert hi - lo <= 1e-6 * gp.signal_variance
    decisions = []
    for x in Q:  # each decision against the exact variance of the policy as it is then
        _, v = gp.predict(x[None])
        want = (v[0] - gp.noise_variance) / gp.signal_variance > CFG.append_threshold
        assert policy.correct(x, np.array([0.001, 0.0, -0.001])).appended == want
        decisions.append(want)
    assert 0 < sum(decisions) < len(Q)  # both kinds of decision were exercised


def test_a_spread_moves_the_mean_at_the_point_by_exactly_the_increment(policy, rng):
    gp = policy.gp
    for i in range(10):
        x = gp.X[rng.integers(0, gp.n)] + rng.normal(scale=0.004, size=3)
        before, _ = gp.predict(x[None])
        n0 = policy._n_lowrank_spreads
        res = policy.correct(x, rng.normal(scale=0.003, size=3))
        after, _ = gp.predict(x[None])
        assert not res.appended and policy._n_lowrank_spreads == n0 + 1
        e = np.r_[res.attractor_increment, res.stiffness_increment]
        np.testing.assert_allclose(after[0, :6] - before[0, :6], e, rtol=0, atol=1e-9)


def test_the_direction_is_close_to_eq3(policy, rng):
    """Δy along the cache's direction against eq. 3's A⁺e = (K+σ²I)⁻¹k* eᵀ/|(K+σ²I)⁻¹k*|² (dense solve)."""
    exact = Policy.from_demonstrations([policy.gp.X[:80], policy.gp.X[80:160], policy.gp.X[160:]],
                                       config=CFG.replace(lowrank_spread_from=10**6), train=False)
    x = policy.gp.X[37] + 0.003
    eps = np.array([0.002, -0.001, 0.0])
    Y0 = policy.gp.Y.copy()
    policy.correct(x, eps)
    exact.correct(x, eps)
    assert policy._n_lowrank_spreads == 1 and exact._n_lowrank_spreads == 0
    d_ours, d_exact = policy.gp.Y - Y0, exact.gp.Y - Y0
    assert np.linalg.norm(d_ours - d_exact) <= 1e-3 * np.linalg.norm(d_exact)


def test_a_restart_from_file_gives_the_same_cache_and_spreads_bit_for_bit(policy, rng, tmp_path):
    _mixed_corrections(policy, rng, 20)
    policy.save(tmp_path / "p.npz")
    back = Policy.load(tmp_path / "p.npz")
    np.testing.assert_array_equal(back._lr.G, policy._lr.G)
    np.testing.assert_array_equal(back._lr.S, policy._lr.S)
    for _ in range(5):
        x = policy.gp.X[rng.integers(0, policy.size)] + rng.normal(scale=0.004, size=3)
        eps = rng.normal(scale=0.003, size=3)
        assert policy.correct(x, eps).appended == back.correct(x, eps).appended
        np.testing.assert_array_equal(back.gp.alpha, policy.gp.alpha)
        np.testing.assert_array_equal(back.gp.Y, policy.gp.Y)


def test_a_variance_at_the_threshold_is_decided_by_the_exact_pass(make_curve):
    """A variance at append_threshold (the bounds straddle it) is decided by the exact pass, and a spread there
    is eq. 3's (the same bits as a policy that never takes the low-rank path)."""
    demos = [make_curve(80, seed=s) for s in range(3)]
    probe = Policy.from_demonstrations(demos, config=CFG, train=False)
    x = probe.gp.X[40] + np.array([0.0, 0.0, 0.06])
    _, v = probe.gp.predict(x[None])
    threshold = float((v[0] - probe.gp.noise_variance) / probe.gp.signal_variance)
    ours = Policy.from_demonstrations(demos, config=CFG.replace(append_threshold=threshold), train=False)
    exact = Policy.from_demonstrations(demos, config=CFG.replace(append_threshold=threshold,
                                                                 lowrank_spread_from=10**6), train=False)
    eps = np.array([0.001, 0.002, -0.001])
    assert ours.correct(x, eps).appended == exact.correct(x, eps).appended
    assert ours._n_lowrank_spreads == 0
    np.testing.assert_array_equal(ours.gp.Y, exact.gp.Y)
    np.testing.assert_array_equal(ours.gp.alpha, exact.gp.alpha)


def test_the_spread_factor_is_updated_by_appends_not_remade(policy, rng, monkeypatch):
    """After the first spread makes the factor of σ²I + S, appends (rank-one terms and new pivots) update it:
    it stays a Cholesky factor of the current σ²I + S, and dpotrf is not called again."""
    import ilosa.lowrank as lowrank

    calls = []
    real = lowrank.cho_factor
    monkeypatch.setattr(lowrank, "cho_factor", lambda *a, **k: calls.append(1) or real(*a, **k))
    rank0, n0 = policy._lr.rank, policy.size
    _mixed_corrections(policy, rng, 60)
    lr = policy._lr
    assert policy.size > n0 + 5 and lr.rank > rank0 + 3 and len(calls) == 1
    C = lr._spread_factor[0]
    A = lr.S + lr._noise * np.eye(lr.rank)
    np.testing.assert_array_equal(C, np.tril(C))
    np.testing.assert_allclose(C @ C.T, A, rtol=0, atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(C, np.linalg.cholesky(A), rtol=0, atol=1e-9 * np.abs(C).max())
    # a snapshot drops it, so the writer goes on as a reader of the file
    policy.to_snapshot()
    assert lr._spread_factor is None


def test_features_and_dual_weights_survive_their_buffers_growing(make_curve, rng):
    """Φ and G live in buffers with spare rows and columns; far appends outgrow both, and the views keep
    exact values (dense solve as oracle) and the pivots' rows of Φ equal L_Z bit for bit."""
    p = Policy.from_demonstrations([make_curve(12, seed=1)], config=CFG, train=False)
    lr = p._lr
    rows0, cols0 = lr._phi_buf.shape
    for i in range(2 * rows0):
        x = rng.uniform(-1.5, 1.5, size=3)
        p.correct(x, np.array([0.002, -0.001, 0.001]))
    gp = p.gp
    assert lr._phi_buf.shape[0] > rows0 and lr._phi_buf.shape[1] > cols0
    assert lr.phi.base is lr._phi_buf and lr.G.base is lr._G_buf and lr.phi.shape == lr.G.shape == (gp.n, lr.rank)
    np.testing.assert_array_equal(lr.phi[lr.pivots], lr.LZ)
    A = _dense(gp)
    np.testing.assert_allclose(lr.G, np.linalg.solve(A, lr.phi), rtol=0, atol=1e-8 * np.abs(lr.G).max())
    np.testing.assert_allclose(lr.S, lr.phi.T @ lr.phi, rtol=1e-12, atol=1e-14)
    Q = gp.X[rng.integers(0, gp.n, 20)] + rng.normal(scale=0.02, size=(20, 3))
    _, var = gp.predict(Q)
    ours = p.query_batch(Q).variance
    exact = (var - gp.noise_variance) / gp.signal_variance
    np.testing.assert_allclose(ours, np.clip(exact, 0, 1), rtol=0, atol=1e-4)
