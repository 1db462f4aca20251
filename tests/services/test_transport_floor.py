"""The floors of services.tools.bench table 2, as real processes on 127.0.0.1: every message comes back, timed."""

import pytest

from services.tools.transport_floor import KINDS, ping_pong


@pytest.mark.parametrize("kind", KINDS)
def test_every_message_is_echoed_and_timed(kind):
    r = ping_pong(kind, rate_hz=200.0, seconds=1.0, reliable=True)
    assert r["sent"] == 200  # 1 s at 200 Hz: a count, paced
    # reliable: Zenoh blocks instead of dropping (at load 20 the default DROP lost over 10 %), TCP always is
    assert r["answered"] == r["sent"]
    q = r["q"]
    assert 0.0 < q["p50"] <= q["p99"] <= q["p99.9"] <= q["max"] < 5000.0


def test_an_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="not one of zenoh, zenoh-shm, tcp"):
        ping_pong("udp", 100.0, 0.1)
