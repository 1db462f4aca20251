"""Freshness follows each topic's measured rate (services.plant.freshness), as a pure rule.

A topic is sampled the way a publisher under load delivers it: seeded jitter on every interval (a draw
from a seeded generator, so the run is the same everywhere), checked every 10 ms as the bridge ticks.
Oracle: counts of stale ticks, and the closed form of the limit, max(declared, min(cap, 3 T)).
"""

from __future__ import annotations

import numpy as np
import pytest

from services.plant.freshness import TopicClock, age_limit

DECLARED = 0.05  # --max-state-age [s]


def flaps(rate_hz: float, seconds: float, jitter: float, declared_rate: float = 0.0, seed: int = 1,
          max_limit: float = 0.2) -> tuple[int, TopicClock]:
    """Entries into 'stale' for a topic at ``rate_hz`` with intervals T (1 + U(-jitter, +jitter))."""
    rng = np.random.default_rng(seed)
    clock = TopicClock("joint_states", age_limit(DECLARED, declared_rate, 3.0), stale_periods=3.0,
                       max_limit=max_limit)
    t, samples = 0.0, []
    while t < seconds:
        t += (1.0 / rate_hz) * (1.0 + rng.uniform(-jitter, jitter))
        samples.append(t)
    entries, stale, i = 0, False, 0
    for tick in np.arange(0.0, seconds, 0.01):
        while i < len(samples) and samples[i] <= tick:
            clock.accept(samples[i], samples[i] - 0.002)  # stamped 2 ms before receipt
            i += 1
        now_stale = bool(clock.stale(tick)) and i > clock.warmup
        entries += int(now_stale and not stale)
        stale = now_stale
    return entries, clock


@pytest.mark.parametrize("rate_hz", [30.0, 1000.0])
@pytest.mark.parametrize("seed", range(8))
def test_30_hz_and_1_khz_joint_topics_never_flap_without_a_declared_rate(rate_hz, seed):
    entries, clock = flaps(rate_hz, 8.0, jitter=0.8, seed=seed)
    assert entries == 0
    expected = max(DECLARED, min(0.2, 3.0 * clock.measured_period))
    assert clock.limit_now() == pytest.approx(expected)


def test_without_the_measured_rate_a_30_hz_topic_flaps_under_the_50_ms_limit():
    entries, _ = flaps(30.0, 8.0, jitter=0.8, max_limit=0.0)  # the old rule: the declared limit only
    assert entries > 10


def test_a_topic_that_slows_down_is_still_stale_past_the_cap():
    clock = TopicClock("pose", DECLARED, stale_periods=3.0, max_limit=0.2)
    for k in range(20):
        clock.accept(0.5 * k, 0.0)  # 2 Hz
    assert clock.measured_period == pytest.approx(0.5)
    assert clock.limit_now() == 0.2
    assert clock.stale(9.5 + 0.21)
    assert not clock.stale(9.5 + 0.19)
