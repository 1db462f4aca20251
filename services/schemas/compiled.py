"""The compiled checks: per schema, a Python validator of exact types and msgspec's typed, bounded decoder.

Each accepts a subset of what :mod:`.reference` accepts and returns the same values; whatever it does not
accept outright, valid or not, it leaves to the reference (None), which gives every error message.
:data:`FAST` maps (kind, to_wire) to a validator, :data:`DECODERS` a kind to a payload decoder.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal, Optional

import msgspec
import numpy as np

from ilosa.errors import SchemaError

from .plain import check_plain
from .table import MAX_STR, QUAT_TOL, SCHEMAS, Field, Schema, per_entry

_BAD = object()  # what a fast check returns for a value it leaves to the reference
_FLOAT = frozenset({float})
_FLOAT_INT = frozenset({float, int})
_F64 = np.dtype(np.float64)


def _fast_checker(field: Field, to_wire: bool):
    """A check of one field for the compiled validator: value -> clean value, or ``_BAD``.

    It accepts only exact Python types (float, int, bool, str, dict; list or float64 ndarray for
    vectors), so every value it accepts, the reference accepts too and maps to the same result.
    """
    kind, lo, hi = field.kind, field.lo, field.hi
    if kind == "float":
        finite_bounds = math.isfinite(lo) and math.isfinite(hi)

        def check(value):
            t = type(value)
            if t is float or t is int or t is np.float64:
                value = float(value)
                if lo <= value <= hi and (finite_bounds or math.isfinite(value)):
                    return value
            return _BAD
    elif kind == "int":
        def check(value):
            return value if type(value) is int and lo <= value <= hi else _BAD
    elif kind == "bool":
        def check(value):
            return value if value is True or value is False else _BAD
    elif kind == "str":
        def check(value):
            return value if type(value) is str and len(value) <= MAX_STR else _BAD
    elif kind == "enum":
        choices = field.choices

        def check(value):
            return value if type(value) is str and value in choices else _BAD
    elif kind == "vec":
        n, unit = field.length, field.unit
        shape = (n,)
        los, his = per_entry(lo, n), per_entry(hi, n)
        uniform = len(set(los)) == 1 and len(set(his)) == 1
        lo0, hi0 = los[0], his[0]
        inner_lo, inner_hi = max(los), min(his)  # inside these every entry is within its own bounds

        def check(value):
            t = type(value)
            if t is np.ndarray:
                if value.dtype is not _F64 or value.shape != shape:  # another float64 dtype object: the reference
                    return _BAD
                vals = value.tolist()
            elif t is list and len(value) == n:
                types = set(map(type, value))
                if types == _FLOAT:
                    vals = value.copy()
                elif types <= _FLOAT_INT:  # ints are made floats, as the reference does
                    vals = [float(v) for v in value]
                else:
                    return _BAD
            else:
                return _BAD
            total = sum(vals)
            if total - total != 0.0:  # a NaN or an infinity (or a sum that overflows: the reference decides)
                return _BAD
            low, high = min(vals), max(vals)
            if uniform:
                if not (lo0 <= low and high <= hi0):
                    return _BAD
            elif not (inner_lo <= low and high <= inner_hi):
                for v, a, b in zip(vals, los, his):
                    if not a <= v <= b:
                        return _BAD
            if unit and not _unit(vals):
                return _BAD
            return vals if to_wire else np.array(vals, dtype=np.float64)
    elif kind == "map":
        name = field.name

        def check(value):
            if type(value) is not dict:
                return _BAD
            return check_plain(name, value) if value else {}
    else:  # pragma: no cover
        raise SchemaError(f"schema error: unknown field kind {kind!r}")
    return check


def _compile(schema: Schema, to_wire: bool):
    """The fast check of one schema: message -> clean copy, or None to let the reference decide."""
    allowed = frozenset(f.name for f in schema.fields) | {"v"}
    version = schema.version
    default_version = version if to_wire else None
    fields = tuple((f.name, f.optional, _fast_checker(f, to_wire)) for f in schema.fields)

    def fast(message):
        if type(message) is not dict or not message.keys() <= allowed:
            return None
        v = message.get("v", default_version)
        if type(v) is not int or v != version:
            return None
        out = {"v": version}
        get = message.get
        for name, optional, check in fields:
            value = get(name)
            if value is None:
                if not optional:
                    return None
                out[name] = None
                continue
            value = check(value)
            if value is _BAD:
                return None
            out[name] = value
        return out
    return fast


FAST = {(kind, to_wire): _compile(schema, to_wire) for kind, schema in SCHEMAS.items() for to_wire in (False, True)}


def _msgspec_type(field: Field) -> Any:
    """The msgspec type of one field: the same kind and bounds, as msgspec checks them in C.

    Bounds become ``Meta(ge=lo, le=hi)`` (a NaN fails them, an infinity fails a finite one), a vector a
    fixed-length tuple with each entry's bounds, an enum a ``Literal`` of its choices; a map is decoded as
    a plain ``dict`` and then checked by :func:`check_plain`; a quaternion's norm is checked after decoding.
    """
    kind = field.kind

    def bounded(t, lo, hi):
        meta = {}
        if math.isfinite(lo):
            meta["ge"] = lo
        if math.isfinite(hi):
            meta["le"] = hi
        return Annotated[t, msgspec.Meta(**meta)] if meta else t

    if kind == "float":
        t = bounded(float, field.lo, field.hi)
    elif kind == "int":
        t = bounded(int, field.lo, field.hi)
    elif kind == "bool":
        t = bool
    elif kind == "str":
        t = Annotated[str, msgspec.Meta(max_length=MAX_STR)]
    elif kind == "enum":
        t = Literal[field.choices]
    elif kind == "vec":
        los, his = per_entry(field.lo, field.length), per_entry(field.hi, field.length)
        t = tuple[tuple(bounded(float, a, b) for a, b in zip(los, his))]
    elif kind == "map":
        t = dict
    else:  # pragma: no cover
        raise SchemaError(f"schema error: unknown field kind {kind!r}")
    return Optional[t] if field.optional else t


def _msgspec_decoder(schema: Schema):
    """The decoder of one schema's payloads straight into a validated dict, or None to defer to the reference.

    msgspec (a compiled msgpack decoder that validates typed structs as it parses) checks the version,
    unknown fields, types and every bound; the rest (a map field's contents, a quaternion's norm, the
    conversion of vectors to arrays) is done here. Whatever it does not accept outright, valid or not,
    goes to :func:`.reference.decode_reference`, which gives every error message; so a payload it accepts, the
    reference accepts too, with the same values.
    """
    fields = [("v", Literal[schema.version])]
    fields += [(f.name, _msgspec_type(f), None) if f.optional else (f.name, _msgspec_type(f))
               for f in schema.fields]
    struct = msgspec.defstruct(f"_{schema.kind}_v{schema.version}", fields, kw_only=True,
                               forbid_unknown_fields=True)
    decoder = msgspec.msgpack.Decoder(struct)
    astuple = msgspec.structs.astuple
    names = ("v", *(f.name for f in schema.fields))  # the struct's fields, in its order
    vectors = tuple((f.name, f.length) for f in schema.fields if f.kind == "vec")
    units = tuple(f.name for f in schema.fields if f.kind == "vec" and f.unit)
    maps = tuple(f.name for f in schema.fields if f.kind == "map")
    # every vector present (a state's, always): one array, one view of it a vector, at offsets fixed here
    views, start = [], 0
    for name, n in vectors:
        views.append((name, slice(start, start + n)))
        start += n
    views = tuple(views)

    def decode_fast(payload: bytes) -> dict[str, Any] | None:
        try:
            msg = decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return None
        out = dict(zip(names, astuple(msg)))
        for name in units:
            value = out[name]
            if value is not None and not _unit(value):
                return None
        if vectors:
            values = [out[name] for name, _ in vectors]
            if None not in values:  # entries are finite and bounded
                flat = np.array(sum(values, ()), dtype=np.float64)
                for name, where in views:
                    out[name] = flat[where]
            else:
                _arrays(out, vectors)
        for name in maps:
            value = out[name]
            if value:
                try:
                    out[name] = check_plain(name, value)
                except SchemaError:
                    return None
        return out
    return decode_fast


#: inside this band a quaternion's norm from a plain sum of squares (a few ulp off the exact one) decides as the
#: reference's ``math.fsum`` would; near the band's edges the exact sum decides
_UNIT_LO, _UNIT_HI = 1.0 - QUAT_TOL + 1e-9, 1.0 + QUAT_TOL - 1e-9


def _unit(q) -> bool:
    """Whether the 4 numbers ``q`` have the reference's unit norm, 1 ± QUAT_TOL (entries finite and bounded)."""
    w, x, y, z = q
    if _UNIT_LO <= math.sqrt(w * w + x * x + y * y + z * z) <= _UNIT_HI:
        return True
    return 1.0 - QUAT_TOL <= math.sqrt(math.fsum([v * v for v in q])) <= 1.0 + QUAT_TOL


def _arrays(out: dict[str, Any], vectors: tuple[tuple[str, int], ...]) -> None:
    """The vectors of ``out`` that are present as views of one float64 array, in place."""
    present = [(name, out[name]) for name, _ in vectors if out[name] is not None]
    if not present:
        return
    flat = np.array(sum((value for _, value in present), ()), dtype=np.float64)
    start = 0
    for name, value in present:
        out[name] = flat[start:start + len(value)]
        start += len(value)


DECODERS = {kind: _msgspec_decoder(schema) for kind, schema in SCHEMAS.items()}
