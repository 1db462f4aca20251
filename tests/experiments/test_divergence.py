"""The divergence analysis of the disturbance experiment: its summary on a made-up trace, and the finding on
the seed that escapes (slow: one teaching session and one disturbed execution in process)."""

import numpy as np
import pytest

from sim_bridge.disturbance import RandomForce
from services.experiments.disturbance.divergence import DisturbedTrace, disturbance_forces, scan_summary, summarise


def _trace(variance, force=None):
    n = len(variance)
    t = np.arange(n) * 0.01
    x = np.zeros((n, 3))
    x[:, 0] = np.linspace(0.0, 0.5, n)
    return DisturbedTrace(seed=0, t=t, x=x, goal=np.zeros(3), data=np.zeros((1, 3)),
                          force=np.zeros((n, 3)) if force is None else force, variance=np.asarray(variance),
                          f_stable=np.ones((n, 3)), stiffness=np.full((n, 3), 600.0), start=0.0, bound=20.0)


def test_a_trace_that_stays_in_the_furrow_never_left_it():
    s = summarise(_trace(np.full(100, 0.1)))
    assert s["left_furrow"] is False and s["max_goal_error_m"] == 0.5


def test_leaving_the_furrow_is_dated_and_the_pushes_before_it_are_reported():
    var = np.r_[np.full(50, 0.1), np.full(50, 1.0)]
    force = np.zeros((100, 3))
    force[30:50, 0] = 25.0
    s = summarise(_trace(var, force), window_s=0.3)
    assert s["left_furrow"] and s["left_at_s"] == 0.5 and not s["came_back"]
    assert s["max_push_before_N"] == 25.0 and s["share_of_time_outside"] == 0.5


def test_the_reconstructed_pushes_are_the_plants_draws():
    t = np.round(np.arange(0.0, 2.0, 0.01), 10)
    F = disturbance_forces(seed=3, start=0.5, t=t)
    rf = RandomForce(10.0, 5.0, 0.2, seed=3)
    draws = [rf._rng.normal(10.0, 5.0, size=3) * rf._rng.choice([-1.0, 1.0], size=3) for _ in range(8)]
    assert np.all(F[t < 0.5] == 0.0)
    for k in range(7):
        in_period = (t >= 0.5 + 0.2 * k - 1e-9) & (t < 0.5 + 0.2 * (k + 1) - 1e-9)
        assert np.all(F[in_period] == draws[k]), k


def test_a_scan_names_the_seeds_that_escape_with_the_prior():
    rows = [{"seed": 3, "with_prior": 0.02, "without_prior": 0.5}, {"seed": 4, "with_prior": 0.4, "without_prior": 0.6},
            {"seed": 5, "with_prior": 0.03, "without_prior": 0.05}]
    s = scan_summary(rows)
    assert s["diverged_with_prior"] == [4] and s["diverged_without_prior"] == 2 and s["runs"] == 3
    assert s["mean_with_prior_m"] == 0.15 and s["median_with_prior_m"] == 0.03
    assert s["ratio_without_over_with"] == round((1.15 / 3) / 0.15, 2)


@pytest.mark.slow
def test_seed_18_escapes_the_furrow_where_the_prior_cannot_hold_it():
    """With one gain (the paper's literal α, the experiment's setting until the per-axis gain): the finding, made
    with the simulator's own rules only. (With the real arms' envelope and equilibrium rules, on by default since,
    the same run leaves the furrow too, 0.31 m at most, but the holds keep it near enough to come back: 3.8 cm
    from the goal at the end, against 0.41 m here; services/experiments/README.md "Guards in simulation".)"""
    from services.experiments.disturbance.divergence import trace_run

    tr = trace_run(18, "with_prior", rules=False, stabilising_gain="isotropic")
    s = summarise(tr)
    assert s["left_furrow"] and not s["came_back"]
    # the pushes before the escape exceed the prior's bound, the prior itself is near its bound ...
    assert s["max_push_before_N"] > tr.bound and s["max_prior_force_before_N"] > 0.8 * tr.bound
    # ... and outside, nothing pulls back: full variance, zero stiffness, a vanishing prior force
    after = tr.t > tr.start + 2.0
    assert np.all(tr.variance[after] > 0.99)
    assert np.all(tr.stiffness[after] < 60.0)
    assert np.max(np.linalg.norm(tr.f_stable[after], axis=1)) < 1.0
    assert tr.goal_error_m[-1] > 0.3
