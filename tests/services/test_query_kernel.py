"""The compiled policy query (services.policy.query_kernel) keeps ilosa.query's accuracy contract.

Oracles: libm's exp (numpy) for the exponential; scikit-learn's GaussianProcessRegressor for the mean and
the variance; central finite differences of the kernel's own variance for its gradient; and the numpy
reference (ilosa.query.NUMPY_QUERY) for everything computed from them (modulation, stabilising force,
null space), through corrections that change the policy's state between queries.
"""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from ilosa import Policy, PolicyConfig
from ilosa.errors import ConfigError
from ilosa.query import NUMPY_QUERY, QueryKernel
from services.policy.query_jit import exp_nonpositive, packed_offset, variance_factor
from services.policy.query_kernel import COMPILED_QUERY
from services.policy.teaching import TeachingSession


def _curve(T: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T)[:, None]
    x = np.array([0.45, -0.1, 0.25]) + np.hstack([0.08 * np.sin(5 * t), 0.3 * t, 0.1 * np.cos(4 * t)])
    return x + 0.002 * rng.standard_normal(x.shape)


def _policy(config: PolicyConfig = PolicyConfig(), T: int = 160) -> Policy:
    X = _curve(T, 0)
    Q = np.random.default_rng(1).normal(scale=0.3, size=(T, 7)).cumsum(0) / T
    return Policy.from_demonstrations([X], joints=[Q], config=config, train=False)


def _queries(p: Policy, m: int, seed: int = 2, scale: float = 0.03) -> np.ndarray:
    rng = np.random.default_rng(seed)
    X = p.gp.X
    return X[rng.integers(0, len(X), m)] + rng.normal(scale=scale, size=(m, 3))


def _both(p: Policy, x: np.ndarray):
    p.use_query_kernel(NUMPY_QUERY)
    a = p.query(x)
    p.use_query_kernel(COMPILED_QUERY)
    return a, p.query(x)


def _assert_same_command(a, b, atol: float = 1e-10) -> None:
    for field in ("attractor", "attractor_distance", "stiffness", "f_stable", "nullspace_q"):
        u, v = getattr(a, field), getattr(b, field)
        assert (u is None) == (v is None), field
        if u is not None:
            scale = max(1.0, float(np.max(np.abs(u))))
            np.testing.assert_allclose(v, u, rtol=0, atol=atol * scale, err_msg=field)
    assert b.variance == pytest.approx(a.variance, abs=1e-12)
    assert b.nullspace_stiffness == pytest.approx(a.nullspace_stiffness, abs=1e-9)


def test_exp_matches_libm_to_round_off_and_underflows_to_zero():
    e = np.concatenate([np.linspace(-708.0, 0.0, 200_001), -np.geomspace(1e-300, 1.0, 2001), [0.0, -0.0]])
    got = e.copy()
    exp_nonpositive(got)
    ref = np.exp(e)
    assert np.max(np.abs(got - ref) / ref) <= 2.5e-16
    assert got[-1] == 1.0 and got[-2] == 1.0
    low = np.array([-708.5, -745.2, -1e5, -np.inf])
    exp_nonpositive(low)
    assert np.all(low == 0.0)


@pytest.mark.parametrize("changes", [{}, {"stabilising_gain": "per_axis"}, {"use_stabilisation": False},
                                     {"feedback_mode": "attractor_only"}, {"theta": 0.2, "max_stabilising_force": 3.0}],
                         ids=["default", "per_axis", "no_stabilisation", "attractor_only", "theta_fmax"])
def test_compiled_query_gives_the_numpy_command(changes):
    p = _policy(PolicyConfig().replace(**changes))
    for x in _queries(p, 60):
        _assert_same_command(*_both(p, x))
    far = p.gp.X[0] + np.array([0.6, -0.5, 0.4])  # no data near: variance 1, the prior's command
    a, b = _both(p, far)
    _assert_same_command(a, b)
    assert b.variance == 1.0


def test_compiled_mean_and_variance_match_scikit_learn():
    p = _policy()
    p.use_query_kernel(COMPILED_QUERY)
    g = p.gp
    kernel = (ConstantKernel(g.signal_variance, "fixed") * RBF(list(g.lengthscales), "fixed")
              + WhiteKernel(g.noise_variance, "fixed"))
    Xq = _queries(p, 40, scale=0.05)
    sk = GaussianProcessRegressor(kernel, alpha=g.jitter, optimizer=None).fit(g.X, g.Y[:, 6:13])
    mean, std = sk.predict(Xq, return_std=True)
    std = std.reshape(len(Xq), -1)[:, 0]  # one kernel: the same spread for every output
    for x, m, s in zip(Xq, mean, std):
        c = p.query(x)
        np.testing.assert_allclose(c.nullspace_q - p.nullspace_mean, m, rtol=0, atol=1e-9)  # the mean: exact
        exact = (s * s - g.noise_variance) / g.signal_variance  # normalised exact variance
        assert abs(c.variance - exact) * g.signal_variance <= 1e-4 * g.max_variance


def test_compiled_gradient_is_that_of_its_variance():
    """∇Σ = −f_stable / α where the force is not clipped (α = f_max / the steepest candidate's |∇Σ|, so a
    steeper query point is clipped even at this f_max); central differences of Σ = s²·variance + σn²."""
    p = _policy(PolicyConfig().replace(max_stabilising_force=1e9, stabilising_gain="per_axis"))
    p.use_query_kernel(COMPILED_QUERY)
    gain = np.asarray(p.stabilising_gain)
    s2, h = p.gp.signal_variance, 1e-6
    checked = 0
    for x in _queries(p, 30, scale=0.04):
        c = p.query(x)
        if not 1e-3 < c.variance < 0.999 or np.linalg.norm(c.f_stable) >= 0.999e9:  # clipped: not −α∇Σ
            continue
        grad = -np.asarray(c.f_stable) / gain
        fd = np.array([(p.query(x + h * e).variance - p.query(x - h * e).variance) * s2 / (2 * h) for e in np.eye(3)])
        np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-5 * np.max(np.abs(grad)) + 1e-9)
        checked += 1
    assert checked >= 10


def test_compiled_query_follows_corrections_and_goals():
    """Each spread, append and goal changes α, the factor or the cache: the next query reads the new state."""
    p = _policy(PolicyConfig().replace(lowrank_spread_from=100))  # n = 160: spreads along the low-rank cache
    xs = _queries(p, 12)
    far = p.gp.X[5] + np.array([0.0, 0.0, 0.15])
    steps = [("correct", xs[0], [0.004, 0.0, -0.002]), ("correct", far, [0.0, 0.003, 0.0]),
             ("goal", xs[1], None), ("correct", xs[2], [-0.002, 0.001, 0.0])]
    n0 = p.size
    for kind, x, fb in steps:
        if kind == "goal":
            p.mark_goal(x)
        else:
            p.correct(x, np.asarray(fb))
        for q in xs[3:]:
            _assert_same_command(*_both(p, q))
    assert p.size > n0 and p.n_corrections == len(steps)


def test_teaching_session_hands_its_kernel_to_every_policy(tmp_path):
    p = _policy()
    session = TeachingSession(policy=p, query_kernel=COMPILED_QUERY)
    assert session.policy.query_kernel is COMPILED_QUERY
    path = tmp_path / "m.npz"
    _policy().save(path)
    loaded = Policy.load(path)
    assert loaded.query_kernel is NUMPY_QUERY
    session.load(loaded, str(path))
    assert session.policy is loaded and loaded.query_kernel is COMPILED_QUERY
    assert TeachingSession(policy=_policy()).policy.query_kernel is NUMPY_QUERY
    assert isinstance(COMPILED_QUERY, QueryKernel)


def test_the_kernel_loads_off_the_control_thread_and_takes_strided_points():
    import services.policy.query_kernel as qk

    COMPILED_QUERY.warm_in_background()
    qk._WARMING.join(timeout=120)
    assert not qk._WARMING.is_alive()
    p = _policy()
    p.use_query_kernel(COMPILED_QUERY)
    X = np.asfortranarray(_queries(p, 5))  # rows of a Fortran array: strided (3,) views
    for x in X:
        a = p.query(x)
        _assert_same_command(_both(p, np.ascontiguousarray(x))[0], a)


def _unpack_upper(Np: np.ndarray, r: int) -> np.ndarray:
    U = np.zeros((r, r))
    for j in range(r):
        o = packed_offset(j, r)
        U[j, j:] = Np[o:o + r - j]
    return U


@pytest.mark.parametrize("rank_deficient", [False, True], ids=["definite", "semidefinite"])
def test_variance_factor_gives_the_quadratic_form_of_M_and_T(rank_deficient):
    """N = Uᵀ T with M = U Uᵀ: N lower triangular and NᵀN = Tᵀ M T, against the product formed by numpy (a
    well-conditioned T here, so the product has no cancellation to speak of); a semi-definite M (rank r − 5)
    gives the same form with no NaN."""
    rng = np.random.default_rng(7)
    r = 37
    B = rng.standard_normal((r, r - 5 if rank_deficient else r))
    M = B @ B.T / r
    T = np.tril(rng.standard_normal((r, r))) / np.sqrt(r) + np.eye(r)
    N = _unpack_upper(variance_factor(M, np.ascontiguousarray(T)), r).T
    assert np.isfinite(N).all() and np.all(np.triu(N, 1) == 0.0)
    F = T.T @ M @ T
    np.testing.assert_allclose(N.T @ N, F, rtol=0, atol=1e-12 * np.abs(F).max())
    kz = rng.random(r)
    assert np.sum((N @ kz) ** 2) == pytest.approx(kz @ F @ kz, rel=1e-12)


def test_the_variance_factor_is_made_again_only_when_the_factor_changes():
    """A spread or a goal keeps ilosa.lowrank's M and T, so the query keeps its N; an append replaces them."""
    p = _policy(PolicyConfig().replace(lowrank_spread_from=100))
    p.use_query_kernel(COMPILED_QUERY)
    xs = _queries(p, 6)
    far = p.gp.X[5] + np.array([0.0, 0.0, 0.15])
    kept = made = 0
    for x, fb in ((xs[0], [0.004, 0.0, -0.002]), (far, [0.0, 0.003, 0.0]), (xs[1], [-0.002, 0.001, 0.0]),
                  (far + 0.05, [0.001, 0.0, 0.0])):
        p.query(xs[2])
        lr, N = p._lr, p._prepared[3][1][3]
        M, T = lr.M, lr.T
        p.correct(x, np.asarray(fb))
        p.query(xs[2])
        same = p._lr.M is M and p._lr.T is T
        assert (p._prepared[3][1][3] is N) == same
        kept, made = kept + same, made + (not same)
        _assert_same_command(*_both(p, xs[3]))
    assert kept and made


def test_the_compiled_command_is_an_ordinary_frozen_policy_command():
    import dataclasses

    from ilosa.commands import PolicyCommand

    p = _policy()
    p.use_query_kernel(COMPILED_QUERY)
    c = p.query(_queries(p, 1)[0])
    assert type(c) is PolicyCommand
    assert set(vars(c)) == {f.name for f in dataclasses.fields(PolicyCommand)}
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.variance = 0.5
    again = dataclasses.replace(c)
    for f in dataclasses.fields(PolicyCommand):
        assert getattr(again, f.name) is getattr(c, f.name)


def test_a_kernel_without_the_protocol_is_refused():
    p = _policy()
    with pytest.raises(ConfigError, match="query kernel"):
        p.use_query_kernel(object())
    assert p.query_kernel is NUMPY_QUERY
