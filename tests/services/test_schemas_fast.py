"""The compiled validator against the reference one (the rules as written): same verdict, same values.

Oracle: :func:`services.schemas.validate_reference`, the field-by-field check whose rules the README
contract states. Each message is a valid example of its kind with one field replaced by a value from a
list of awkward ones (wrong types, NaN, infinities, bounds and the next float beyond them, numpy
scalars and arrays, ints for floats, bools for numbers, missing and extra fields). For every one,
:func:`validate` must raise the reference's SchemaError with the reference's message, or return what the
reference returns (same keys in the same order, same types, the same bits); :func:`encode` must give
the same bytes.
"""

import math

import msgpack
import numpy as np
import pytest

from ilosa.errors import SchemaError
from services import schemas

from .messages import VALID


def _outcome(fn, *args):
    try:
        return "ok", fn(*args)
    except SchemaError as exc:
        return "error", str(exc)


def _same(a, b) -> bool:
    """Equal values of equal types, bit for bit (NaN-free: accepted values are finite)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return math.copysign(1.0, a) == math.copysign(1.0, b) and a == b
    return a == b


def _awkward(field: schemas.Field) -> list:
    """Values around the edges of ``field``'s rule, valid and not."""
    up, down = math.inf, -math.inf
    out = [None, True, False, 0, 1, -1, 0.0, -0.0, 2**63, "x", "", b"x", [], {}, {"a": 1}, math.nan, math.inf,
           -math.inf, np.float64(0.5), np.float32(0.5), np.int64(3), np.bool_(True), 1.0 + 1e-300j]
    if field.kind in ("float", "int"):
        for bound in (field.lo, field.hi):
            if math.isfinite(bound):
                out += [bound, np.nextafter(bound, up), np.nextafter(bound, down), int(bound)]
    if field.kind == "vec":
        n = field.length
        los = schemas._per_entry(field.lo, n)
        his = schemas._per_entry(field.hi, n)
        mid = [0.5 * (a + b) for a, b in zip(los, his)]
        if field.unit:
            mid = [1.0] + [0.0] * (n - 1)
        out += [mid, [int(v) for v in mid], mid[:-1], mid + [0.0], np.array(mid), np.array(mid, dtype=np.float32),
                np.array([mid]), tuple(mid), [np.float64(v) for v in mid], [True] + mid[1:], ["0.1"] + mid[1:]]
        for i in range(n):
            for bad in (los[i], his[i], np.nextafter(los[i], down), np.nextafter(his[i], up), math.nan, math.inf):
                v = list(mid)
                v[i] = float(bad)
                out.append(v)
        if field.unit:
            for norm in (1.0 - schemas.QUAT_TOL, 1.0 + schemas.QUAT_TOL, 0.98, 1.02):
                out.append([norm] + [0.0] * (n - 1))
                out.append([norm / 2.0] * 4)
            # a turned quaternion scaled near the band's edges, where the compiled check's plain sum of squares
            # gives way to the exact one, and well inside
            turned = np.array([0.7, -0.1, 0.5, 0.3]) / np.linalg.norm([0.7, -0.1, 0.5, 0.3])
            tol = schemas.QUAT_TOL
            for scale in (1 - tol + 2e-9, 1 - tol + 5e-10, 1 - tol - 1e-12, 1.0, 1 + tol - 2e-9, 1 + tol - 5e-10,
                          1 + tol + 1e-12):
                out.append((scale * turned).tolist())
        out.append([1e308] * n)
    if field.kind == "enum":
        out += list(field.choices) + [field.choices[0].upper(), field.choices[0] + " "]
    if field.kind == "str":
        out += ["a" * schemas.MAX_STR, "a" * (schemas.MAX_STR + 1)]
    if field.kind == "map":
        out += [{"k": [1.0, 2.0]}, {"k": math.nan}, {1: 2}, {"k": {"j": {"i": {"h": {"g": 1}}}}}]
    return out


def _variants(kind: str):
    good = dict(VALID[kind])
    yield good
    yield {**good, "v": 1}
    yield {**good, "v": 2}
    yield {**good, "v": True}
    yield {**good, "v": 1.0}
    yield {**good, "surprise": 1}
    for field in schemas.SCHEMAS[kind].fields:
        missing = dict(good)
        missing.pop(field.name, None)
        yield missing
        for value in _awkward(field):
            yield {**good, field.name: value}


@pytest.mark.parametrize("kind", sorted(VALID))
@pytest.mark.parametrize("to_wire", [False, True])
def test_validate_agrees_with_the_reference(kind, to_wire):
    n_fast = 0
    for msg in _variants(kind):
        ref = _outcome(schemas.validate_reference, kind, msg, to_wire)
        got = _outcome(schemas.validate, kind, msg, to_wire)
        assert got[0] == ref[0], (msg, got, ref)
        if ref[0] == "ok":
            assert _same(got[1], ref[1]), (msg, got, ref)
            fast = schemas._fast_validate(kind, msg, to_wire)
            if fast is not None:
                n_fast += 1
                assert _same(fast, ref[1]), (msg, fast, ref)
        else:
            assert got[1] == ref[1]
            fast = _outcome(schemas._fast_validate, kind, msg, to_wire)  # defers, or raises the same error
            assert fast in (("ok", None), ref), (msg, fast, ref)
    assert n_fast > 0  # the compiled path did answer the plain messages


@pytest.mark.parametrize("kind", sorted(VALID))
def test_encode_and_decode_give_the_reference_bytes_and_values(kind):
    for msg in _variants(kind):
        ref = _outcome(lambda m: msgpack.packb(schemas.validate_reference(kind, m, True), use_bin_type=True), msg)
        got = _outcome(schemas.encode, kind, msg)
        assert got[0] == ref[0] and (got[0] == "error" or got[1] == ref[1]), msg
        if got[0] == "ok":
            assert _same(schemas.decode(kind, got[1]), schemas.validate_reference(kind, msgpack.unpackb(got[1])))


def test_the_state_of_the_benchmark_takes_the_compiled_path():
    from services.tools.bench import state_payload
    msg = msgpack.unpackb(state_payload(np.array([0.4, 0.1, 0.3]), 5))
    assert schemas._fast_validate("state", msg) is not None


def _payloads(kind: str):
    """Every variant packed by msgpack (where msgpack can pack it), plus payloads broken on the wire."""
    good = msgpack.packb(dict(VALID[kind]), use_bin_type=True)
    yield good
    yield good + b"\x00"  # trailing data
    yield good[:-1]  # truncated
    yield b"\xc1"  # a byte msgpack never uses
    yield msgpack.packb([1, 2, 3])
    yield msgpack.packb({1: 2, "v": 1})  # a key that is not a string
    yield msgpack.packb({**VALID[kind], "v": msgpack.ExtType(1, b"x")})
    yield msgpack.packb({**VALID[kind], "seq": msgpack.ExtType(1, b"x")})
    yield msgpack.packb({**VALID[kind], "seq": b"x"}, use_bin_type=True)
    yield good.replace(b"\xa1v", b"\xa1w", 1)  # the version's key misspelt
    for msg in _variants(kind):
        try:
            yield msgpack.packb({k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in msg.items()},
                                use_bin_type=True)
        except (TypeError, ValueError, OverflowError):
            pass  # what msgpack cannot pack never reaches a receiver
    # a map field holding what only the wire can carry: an Ext, bytes, an int key
    for field in schemas.SCHEMAS[kind].fields:
        if field.kind == "map":
            for bad in ({"k": msgpack.ExtType(3, b"ab")}, {"k": b"raw"}, {1: 1.0}, {"k": [msgpack.ExtType(3, b"")]}):
                yield msgpack.packb({**VALID[kind], field.name: bad}, use_bin_type=True, strict_types=False)


@pytest.mark.parametrize("kind", sorted(VALID))
def test_decode_agrees_with_the_reference_on_every_payload(kind):
    """msgspec's decoder answers what it can; every verdict, value and error message is the reference's."""
    n_fast = 0
    for payload in _payloads(kind):
        ref = _outcome(schemas.decode_reference, kind, payload)
        got = _outcome(schemas.decode, kind, payload)
        assert got[0] == ref[0], (payload, got, ref)
        if ref[0] == "ok":
            assert _same(got[1], ref[1]), (payload, got, ref)
        else:
            assert got[1] == ref[1], (payload, got, ref)
        fast = schemas._msgspec_decode(kind, payload)
        if fast is not None:
            n_fast += 1
            assert ref[0] == "ok" and _same(fast, ref[1]), (payload, fast, ref)
    assert n_fast > 0  # msgspec did answer the plain payloads


def test_the_state_of_the_benchmark_takes_the_msgspec_path():
    from services.tools.bench import state_payload
    assert schemas._msgspec_decode("state", state_payload(np.array([0.4, 0.1, 0.3]), 5)) is not None
