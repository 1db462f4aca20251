"""Property tests over random databases and query points, near and far."""

import numpy as np
from hypothesis import given, settings, strategies as st

from ilosa import Policy, PolicyConfig


def random_policy(seed: int, n_curves: int, ls: float, corrections: int) -> tuple[Policy, np.ndarray]:
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n_curves):
        T = int(rng.integers(5, 40))
        steps = rng.normal(scale=0.01, size=(T, 3)).cumsum(0)
        demos.append(rng.uniform(-0.3, 0.3, 3) + steps)
    cfg = PolicyConfig(lengthscale=(ls, ls, ls), k_mean=float(rng.uniform(100, 1500)))
    p = Policy.from_demonstrations(demos, config=cfg, train=False)
    X = np.vstack(demos)
    for _ in range(corrections):
        x = X[rng.integers(0, len(X))] + rng.normal(scale=0.05, size=3)
        p.correct(x, rng.normal(scale=0.03, size=3))
    return p, X


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_curves=st.integers(1, 3), ls=st.floats(0.025, 0.2),
       corrections=st.integers(0, 6), offset=st.floats(0.0, 3.0), data=st.data())
def test_command_invariants(seed, n_curves, ls, corrections, offset, data):
    p, X = random_policy(seed, n_curves, ls, corrections)
    cfg = p.config
    i = data.draw(st.integers(0, len(X) - 1))
    direction = np.array(data.draw(st.tuples(*[st.floats(-1, 1)] * 3)))
    x = X[i] + offset * ls * direction
    c = p.query(x)
    fields = [c.attractor, c.attractor_distance, c.stiffness, c.f_stable, np.array([c.variance])]
    assert all(np.all(np.isfinite(f)) for f in fields)
    assert np.all(np.abs(c.attractor_distance) <= cfg.delta_lim * (1 + 1e-12))
    assert np.all(c.stiffness >= 0) and np.all(c.stiffness <= cfg.k_max * (1 + 1e-12))
    assert 0.0 <= c.variance <= 1.0
    assert np.linalg.norm(c.f_stable) <= cfg.max_stabilising_force * (1 + 1e-12)
    g = p.gp.variance_gradient(x)
    if np.linalg.norm(g) > 1e-3 * p.gp.signal_variance / ls:
        cos = float(c.f_stable @ g) / (np.linalg.norm(c.f_stable) * np.linalg.norm(g))
        assert cos < -0.99  # points toward lower variance


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), corrections=st.integers(0, 4), distance=st.floats(3.0, 100.0))
def test_limp_far_away(seed, corrections, distance):
    p, X = random_policy(seed, 2, 0.1, corrections)
    x = X.mean(0) + np.array([distance, -distance, distance])
    c = p.query(x)
    assert c.variance == 1.0
    np.testing.assert_array_equal(c.stiffness, 0.0)
    assert np.all(np.abs(c.attractor_distance) < 1e-12) and c.nullspace_q is None
