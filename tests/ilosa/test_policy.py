"""Policy: demonstrations, queries, corrections (paper eq. 3), goals, counters."""

import numpy as np
import pytest

from ilosa import ConfigError, InputError, Policy, PolicyConfig
from ilosa.demonstrations import attractor_targets

CFG = PolicyConfig()


@pytest.fixture
def two_regions(make_curve):
    """Two demonstrations 1.5 m apart (≥ 15 lengthscales), with joints."""
    a = make_curve(50, seed=1)
    b = make_curve(50, seed=2) + np.array([1.5, 0.0, 0.0])
    joints = [np.tile(np.linspace(-1, 1, 7), (50, 1)) + 0.2 * d[:, :1] for d in (a, b)]
    return [a, b], joints


def test_targets_and_last_samples(demo):
    D = attractor_targets(demo, 2)
    np.testing.assert_array_equal(D[:-2], demo[2:] - demo[:-2])
    np.testing.assert_array_equal(D[-2], demo[-1] - demo[-2])
    np.testing.assert_array_equal(D[-1], 0.0)
    p = Policy.from_demonstrations([demo], train=False)
    assert p.size == len(demo)
    np.testing.assert_array_equal(p.gp.Y[:, :3], D)
    np.testing.assert_array_equal(p.gp.Y[:, 3:], 0.0)
    assert not p.has_nullspace and p.query(demo[5]).nullspace_q is None


def test_query_near_data(two_regions):
    demos, joints = two_regions
    p = Policy.from_demonstrations(demos, joints, train=False)
    x = demos[0][10]
    c = p.query(x)
    assert c.variance < 0.05
    np.testing.assert_allclose(c.attractor, x + c.attractor_distance)
    mean, _ = p.gp.predict(x[None])
    # f_stable is small at the data; the attractor is the GP mean plus f_stable/K
    np.testing.assert_allclose(c.attractor_distance, mean[0, :3] + c.f_stable / c.stiffness, atol=1e-12)
    np.testing.assert_allclose(c.stiffness, CFG.k_mean)
    np.testing.assert_allclose(c.nullspace_q, joints[0][10], atol=0.02)
    assert c.nullspace_stiffness == pytest.approx(CFG.nullspace_stiffness * (1 - c.variance))


def test_query_matches_query_batch_and_exact_variance(two_regions, rng):
    demos, joints = two_regions
    p = Policy.from_demonstrations(demos, joints, train=False)
    Q = np.vstack([demos[0][rng.integers(0, 50, 10)] + rng.normal(scale=0.03, size=(10, 3)),
                   rng.uniform(-1, 2.5, size=(10, 3))])
    batch = p.query_batch(Q)
    _, v = p.gp.predict(Q)
    exact = np.clip((v - p.gp.noise_variance) / p.gp.signal_variance, 0, 1)
    np.testing.assert_allclose(batch.variance, exact, atol=5e-5)
    for i, x in enumerate(Q):
        c = p.query(x)
        for name in ("attractor", "attractor_distance", "stiffness", "f_stable", "nullspace_q"):
            np.testing.assert_allclose(getattr(c, name), getattr(batch, name)[i], rtol=1e-7, atol=1e-9)
        assert c.variance == pytest.approx(batch.variance[i], abs=1e-12)


@pytest.mark.parametrize("rule", ["pseudoinverse", "kernel"])
def test_correction_inside_data_spreads(two_regions, rule):
    demos, joints = two_regions
    p = Policy.from_demonstrations(demos, joints, config=PolicyConfig(correction_rule=rule), train=False)
    x = demos[0][20]
    far = demos[1][20]
    before, _ = p.gp.predict(np.vstack([x, far]))
    res = p.correct(x, np.array([0.004, -0.003, 0.002]))
    after, _ = p.gp.predict(np.vstack([x, far]))
    assert not res.appended and p.size == 100
    eps = np.r_[res.attractor_increment, res.stiffness_increment]
    np.testing.assert_allclose(res.attractor_increment, [0.004, -0.003, 0.002])
    if rule == "pseudoinverse":
        np.testing.assert_allclose(after[0, :6] - before[0, :6], eps, rtol=0, atol=1e-9)
    else:
        moved = after[0, :3] - before[0, :3]
        assert np.all(np.sign(moved) == np.sign(eps[:3])) and np.all(np.abs(moved) < np.abs(eps[:3]))
    np.testing.assert_allclose(after[1], before[1], atol=1e-12)  # far-away region unchanged
    np.testing.assert_allclose(after[0, 6:], before[0, 6:], atol=1e-12)  # null space untouched
    assert p.n_corrections == 1 and p.n_appended == 0 and p.data_efficiency == 1.0


def test_stiffness_correction_moves_stiffness_by_exactly_k_inc(two_regions):
    demos, _ = two_regions
    p = Policy.from_demonstrations(demos, train=False)
    x = demos[0][25]
    mean, _ = p.gp.predict(x[None])
    fb = np.array([0.06, 0.0, -0.06])  # beyond Δ_lim on x and z
    res = p.correct(x, fb)
    assert res.stiffness_increment[0] > 0 and res.stiffness_increment[2] > 0 and res.stiffness_increment[1] == 0
    after, _ = p.gp.predict(x[None])
    np.testing.assert_allclose(after[0, 3:6] - mean[0, 3:6], res.stiffness_increment, atol=1e-9)


def test_correction_in_new_region_appends(two_regions):
    demos, _ = two_regions
    p = Policy.from_demonstrations(demos, train=False)
    x = np.array([0.5, 0.8, 0.3])
    res = p.correct(x, np.array([0.01, 0.0, 0.0]))
    assert res.appended and p.size == 101
    np.testing.assert_array_equal(p.gp.X[-1], x)
    assert p.data_efficiency == 0.0


def test_zero_feedback_is_a_no_op(demo):
    p = Policy.from_demonstrations([demo], train=False)
    res = p.correct(demo[3], np.zeros(3))
    assert not res.appended and p.n_corrections == 0 and np.isnan(p.data_efficiency)


def test_mark_goal_appends_and_the_label_holds_exactly(demo):
    p = Policy.from_demonstrations([demo], train=False)
    goal = demo[-1] + np.array([0.0, 0.0, 0.01])
    before, _ = p.gp.predict(goal[None])
    far = demo[0] + np.array([1.5, 0.0, 0.0])
    far_before, _ = p.gp.predict(far[None])
    res = p.mark_goal(goal)
    assert res.appended and p.size == len(demo) + 1 and p.n_corrections == 1 and p.n_appended == 1
    np.testing.assert_allclose(res.attractor_increment, -before[0, :3])
    mean, _ = p.gp.predict(goal[None])  # the exact GP, independent of the query cache
    np.testing.assert_allclose(mean[0, :3], 0.0, atol=1e-9)
    np.testing.assert_allclose(mean[0, 3:6], CFG.goal_stiffness - CFG.k_mean, atol=1e-6)
    np.testing.assert_allclose(p.gp.predict(far[None])[0], far_before, atol=1e-12)


def test_mark_goal_append_rule_only_pulls(demo):
    cfg = PolicyConfig(goal_rule="append")
    p = Policy.from_demonstrations([demo], config=cfg, train=False)
    goal = demo[-1] + np.array([0.0, 0.0, 0.01])
    before, _ = p.gp.predict(goal[None])
    p.mark_goal(goal)
    np.testing.assert_array_equal(p.gp.Y[-1, :3], 0.0)
    np.testing.assert_array_equal(p.gp.Y[-1, 3:6], cfg.goal_stiffness - cfg.k_mean)
    mean, _ = p.gp.predict(goal[None])
    # one noisy point pulls the prediction toward the label (a GP does not interpolate exactly)
    assert np.linalg.norm(mean[0, :3]) < 0.75 * np.linalg.norm(before[0, :3])
    assert np.linalg.norm(mean[0, :3]) > 1e-6
    assert np.all(mean[0, 3:6] > 0.3 * (cfg.goal_stiffness - cfg.k_mean))


def test_switches(demo):
    p = Policy.from_demonstrations([demo], config=PolicyConfig(use_stabilisation=False), train=False)
    c = p.query(demo[5] + np.array([0.0, 0.1, 0.0]))
    np.testing.assert_array_equal(c.f_stable, 0.0)
    q = Policy.from_demonstrations([demo], config=PolicyConfig(feedback_mode="attractor_only"), train=False)
    for _ in range(5):
        q.correct(demo[10], np.array([0.05, 0.0, 0.0]))
    c = q.query(demo[10])
    assert c.attractor_distance[0] > CFG.delta_lim and np.all(c.stiffness == CFG.k_mean)


def test_trained_policy_and_counters(demo):
    p = Policy.from_demonstrations([demo], config=PolicyConfig(n_restarts=2), seed=3)
    h = p.hyperparameters
    assert set(h) == {"signal_variance", "lengthscale_x", "lengthscale_y", "lengthscale_z", "noise_variance"}
    assert 5e-4 <= h["signal_variance"] <= 0.04 and all(0.025 <= h[f"lengthscale_{a}"] <= 0.2 for a in "xyz")
    assert p.stabilising_gain > 0


def test_bad_inputs(demo):
    with pytest.raises(InputError, match="demonstration 0"):
        Policy.from_demonstrations([np.zeros((5, 2))])
    with pytest.raises(InputError, match="joint array"):
        Policy.from_demonstrations([demo], joints=[np.zeros((3, 7))])
    p = Policy.from_demonstrations([demo], train=False)
    with pytest.raises(InputError):
        p.query(np.array([0.0, np.nan, 0.0]))
    with pytest.raises(InputError, match="feedback"):
        p.correct(demo[0], np.zeros(2))


def test_configure_execution_switches_the_prior_and_refuses_data_fields(demo):
    p = Policy.from_demonstrations([demo], train=False)
    x = demo[5] + np.array([0.0, 0.05, 0.0])
    assert np.linalg.norm(p.query(x).f_stable) > 0
    p.configure_execution_inplace(use_stabilisation=False)
    np.testing.assert_array_equal(p.query(x).f_stable, 0.0)
    p.configure_execution_inplace(use_stabilisation=True, max_stabilising_force=2.0)
    assert np.linalg.norm(p.query(x).f_stable) <= 2.0 + 1e-9
    with pytest.raises(ConfigError, match="k_mean"):
        p.configure_execution_inplace(k_mean=100.0)
