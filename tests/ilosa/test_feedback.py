"""Feedback interpretation against the paper's equation, per axis, both directions."""

import numpy as np
import pytest

from ilosa.config import PolicyConfig
from ilosa.feedback import interpret_feedback

CFG = PolicyConfig()  # K_mean 600, K_max 2000, K_min 0, Δ_lim 0.04


def one(eps, dx, K, cfg=CFG):
    dxi, ki = interpret_feedback(np.array([eps, 0.0, 0.0]), np.array([dx, 0.0, 0.0]), np.array([K, 600.0, 600.0]), cfg)
    assert dxi[1:].tolist() == [0.0, 0.0] and ki[1:].tolist() == [0.0, 0.0]
    return dxi[0], ki[0]


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_attractor_branch(sign):
    dxi, ki = one(sign * 0.005, sign * 0.01, 600.0)
    assert dxi == sign * 0.005 and ki == 0.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_stiffness_branch_matches_paper_equation(sign):
    dx, eps, K = sign * 0.035, sign * 0.015, 600.0
    dxi, ki = one(eps, dx, K)
    assert (K + ki) * CFG.delta_lim == pytest.approx(K * abs(dx + eps), rel=1e-12)
    assert dx + dxi == pytest.approx(sign * CFG.delta_lim)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_stiffened_axis_uses_equation_even_inside_limit(sign):
    dx, eps, K = sign * 0.04, -sign * 0.01, 1200.0  # reverse feedback on a stiff axis
    dxi, ki = one(eps, dx, K)
    assert K + ki == pytest.approx(K * 0.03 / 0.04)
    assert dx + dxi == pytest.approx(sign * 0.04)
    assert (K + ki) * abs(dx + dxi) == pytest.approx(K * abs(dx + eps))  # force conserved


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_softening_stops_at_k_mean_and_moves_attractor(sign):
    dx, eps, K = sign * 0.04, -sign * 0.03, 800.0  # equation would give 200 < K_mean
    dxi, ki = one(eps, dx, K)
    assert K + ki == CFG.k_mean
    assert dx + dxi == pytest.approx(K * (dx + eps) / CFG.k_mean)
    assert abs(dx + dxi) < CFG.delta_lim


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_saturation_at_k_max_and_k_min(sign):
    dxi, ki = one(sign * 0.5, sign * 0.04, 1500.0)
    assert 1500.0 + ki == CFG.k_max
    cfg = PolicyConfig(k_min=100.0, k_mean=600.0)
    dxi, ki = one(-sign * 0.04, sign * 0.04, 700.0, cfg)  # d = 0 → equation gives 0
    assert 700.0 + ki == cfg.k_mean  # floor at K_mean (reverse rule), never below K_min
    assert 700.0 + ki >= cfg.k_min


def test_symmetric_in_both_directions(rng):
    for _ in range(200):
        eps, dx, K = rng.uniform(-0.06, 0.06), rng.uniform(-0.04, 0.04), rng.uniform(0, 2000)
        a = one(eps, dx, K)
        b = one(-eps, -dx, K)
        assert a[0] == pytest.approx(-b[0], abs=1e-15) and a[1] == pytest.approx(b[1], abs=1e-9)


def test_attractor_only_mode():
    cfg = PolicyConfig(feedback_mode="attractor_only")
    assert one(0.5, 0.04, 1500.0, cfg) == (0.5, 0.0)
