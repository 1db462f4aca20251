"""Shared fixtures: small seeded demonstration data."""

import numpy as np
import pytest


def curve(T=60, seed=0, start=(0.4, 0.0, 0.3)):
    """A smooth (T, 3) demonstration-like curve [m]."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T)[:, None]
    amp = rng.normal(scale=0.1, size=(3, 3))
    x = np.asarray(start) + sum(amp[j] * np.sin((j + 1) * 0.5 * np.pi * t + j) for j in range(3))
    return x + rng.normal(scale=0.001, size=x.shape)


@pytest.fixture
def demo():
    return curve()


@pytest.fixture
def rng():
    return np.random.default_rng(1234)


@pytest.fixture
def make_curve():
    """Factory fixture: make_curve(T, seed) → (T, 3) curve [m]."""
    return curve
