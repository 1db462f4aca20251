"""The fuzz suite as CI runs it: 10,000 messages on each of the ten subscribed keys against real processes in
realtime on loopback (``python -m services.tools.fuzz --per-key 100000`` is the long run)."""

from __future__ import annotations

import pytest

from services import schemas
from services.tools import fuzz


@pytest.mark.parametrize("kind", sorted({kind for kind, _ in fuzz.TARGETS.values()}))
def test_the_mix_is_seeded_and_mostly_invalid(kind):
    a, bad = fuzz.messages(kind, 2000, seed=3)
    b, _ = fuzz.messages(kind, 2000, seed=3)
    assert a == b and 1400 < bad < 1800
    refused = 0
    for payload in a:  # the oracle for "invalid": the receivers' own decoder
        try:
            schemas.decode(kind, payload)
        except schemas.SchemaError:
            refused += 1
    assert refused == bad


def test_every_service_survives_10000_messages_per_key(tmp_path):
    # a link the transport closed (a service starved past its lease on a busy machine) loses what was queued on
    # it, which says nothing of the services' checks: that run is done again, at most twice
    for attempt in range(3):
        r = fuzz.run(10_000, seed=0, folder=tmp_path / f"run{attempt}")
        print(fuzz.report(r))
        if not r.links_lost:
            break
    assert not r.links_lost, r.links_lost
    assert all(r.alive.values()), r.alive
    for key, per in r.counted.items():
        for service, n in per.items():
            assert n >= r.invalid[key], (key, service, n, r.invalid[key])
    assert r.moved_m <= 0.01
    assert r.finite_after
