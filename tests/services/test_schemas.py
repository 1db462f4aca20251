"""Message schemas: valid messages round-trip, every kind of bad payload is refused with SchemaError."""

import math

import msgpack
import numpy as np
import pytest

from ilosa.errors import SchemaError
from services import schemas
from services.keys import Keys

from .messages import VALID


@pytest.mark.parametrize("kind", sorted(VALID))
def test_round_trip(kind):
    msg = VALID[kind]
    back = schemas.decode(kind, schemas.encode(kind, msg))
    for name, value in msg.items():
        if isinstance(value, (list, np.ndarray)) and value is not None and name not in ("task",):
            np.testing.assert_array_equal(back[name], np.asarray(value, dtype=float))
        else:
            assert back[name] == value
    assert back["v"] == schemas.SCHEMAS[kind].version


def test_every_kind_has_a_valid_example():
    assert set(VALID) == set(schemas.SCHEMAS)


def _raw(msg):
    return msgpack.packb({"v": 1, **{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in msg.items()}})


@pytest.mark.parametrize("kind", sorted(VALID))
def test_bad_payloads_are_refused(kind):
    rng = np.random.default_rng(1)
    good = dict(VALID[kind])
    bad = [
        rng.bytes(40),
        b"",
        msgpack.packb([1, 2, 3]),
        msgpack.packb({**good, "v": 99}),
        _raw({**good, "surprise": 1}),
        b"\x00" * (schemas.MAX_PAYLOAD + 1),
    ]
    vec = [f for f in schemas.SCHEMAS[kind].fields if f.kind == "vec" and not f.optional]
    if vec:
        f = vec[0]
        bad.append(_raw({**good, f.name: [math.nan] * f.length}))
        bad.append(_raw({**good, f.name: [0.0] * (f.length + 1)}))
        bad.append(_raw({**good, f.name: [0.0] * 4000}))
        bad.append(_raw({**good, f.name: "abc"}))
    for payload in bad:
        with pytest.raises(SchemaError):
            schemas.decode(kind, payload)


def test_ranges_and_enums_hold():
    cmd = dict(VALID["impedance"])
    with pytest.raises(SchemaError, match="stiffness"):
        schemas.encode("impedance", {**cmd, "stiffness": [-1.0, 0.0, 0.0]})
    with pytest.raises(SchemaError, match="mode"):
        schemas.encode("impedance", {**cmd, "mode": "fly"})
    with pytest.raises(SchemaError, match="translation"):
        schemas.encode("feedback", {**VALID["feedback"], "translation": [2.0, 0.0, 0.0]})
    with pytest.raises(SchemaError, match="missing"):
        schemas.encode("impedance", {k: v for k, v in cmd.items() if k != "attractor"})


def test_keys_map_to_kinds():
    k = Keys("panda")
    assert k.kind_of(k.state) == "state"
    assert k.kind_of(k.cmd_impedance) == "impedance"
    assert k.kind_of(k.events("policy")) == "event"
    assert k.kind_of("ilosa/panda/unknown") is None
    with pytest.raises(ValueError):
        Keys("bad/robot")
    with pytest.raises(ValueError):
        k.policy_ctl("explode")
