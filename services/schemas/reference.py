"""The rules as written: a message checked field by field against its :class:`~.table.Schema`, with every
error message (the contract the compiled checks of :mod:`.compiled` keep)."""

from __future__ import annotations

import math
from typing import Any, Mapping

import msgpack
import numpy as np

from ilosa.errors import SchemaError

from .plain import check_plain
from .table import MAX_PAYLOAD, MAX_STR, QUAT_TOL, SCHEMAS, Field, per_entry


def _check_float(name: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SchemaError(f"field {name!r} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise SchemaError(f"field {name!r} must be finite, got {value}")
    if not lo <= value <= hi:
        raise SchemaError(f"field {name!r}={value} outside [{lo}, {hi}]")
    return value


def _check_field(field: Field, value: Any, to_wire: bool) -> Any:
    name, kind = field.name, field.kind
    if value is None:
        if field.optional:
            return None
        raise SchemaError(f"field {name!r} is missing")
    if kind == "float":
        return _check_float(name, value, field.lo, field.hi)
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise SchemaError(f"field {name!r} must be an int, got {type(value).__name__}")
        value = int(value)
        if not field.lo <= value <= field.hi:
            raise SchemaError(f"field {name!r}={value} outside [{field.lo}, {field.hi}]")
        return value
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise SchemaError(f"field {name!r} must be a bool, got {type(value).__name__}")
        return bool(value)
    if kind == "str":
        if not isinstance(value, str) or len(value) > MAX_STR:
            raise SchemaError(f"field {name!r} must be a string of at most {MAX_STR} characters")
        return value
    if kind == "enum":
        if value not in field.choices:
            raise SchemaError(f"field {name!r}={value!r} is not one of {', '.join(field.choices)}")
        return value
    if kind == "vec":
        if isinstance(value, np.ndarray):
            value = value.tolist()
        if not isinstance(value, (list, tuple)) or len(value) != field.length:
            got = len(value) if isinstance(value, (list, tuple)) else type(value).__name__
            raise SchemaError(f"field {name!r} must be {field.length} numbers, got {got}")
        lo, hi = per_entry(field.lo, field.length), per_entry(field.hi, field.length)
        vals = [_check_float(f"{name}[{i}]", v, lo[i], hi[i]) for i, v in enumerate(value)]
        if field.unit:  # entries are bounded, so the squares cannot overflow
            norm = math.sqrt(math.fsum(v * v for v in vals))
            if not 1.0 - QUAT_TOL <= norm <= 1.0 + QUAT_TOL:
                raise SchemaError(f"field {name!r} must be a unit quaternion, got norm {norm:.6g}")
        return vals if to_wire else np.asarray(vals, dtype=np.float64)
    if kind == "map":
        if not isinstance(value, Mapping):
            raise SchemaError(f"field {name!r} must be a map, got {type(value).__name__}")
        return check_plain(name, value)
    raise SchemaError(f"schema error: unknown field kind {kind!r}")  # pragma: no cover


def validate_reference(kind: str, message: Mapping[str, Any], to_wire: bool = False) -> dict[str, Any]:
    """:func:`~services.schemas.validate` field by field, the rules as written (the contract the fast check keeps)."""
    schema = SCHEMAS.get(kind)
    if schema is None:
        raise SchemaError(f"unknown message kind {kind!r}; known: {', '.join(sorted(SCHEMAS))}")
    if not isinstance(message, Mapping):
        raise SchemaError(f"{kind} message must be a map, got {type(message).__name__}")
    version = message.get("v", schema.version if to_wire else None)
    if isinstance(version, bool) or version != schema.version:
        raise SchemaError(f"{kind} message has schema version {version!r}; this build speaks v{schema.version}")
    names = {f.name for f in schema.fields}
    extra = set(message) - names - {"v"}
    if extra:
        raise SchemaError(f"{kind} message has unknown fields: {', '.join(sorted(map(str, extra)))}")
    out: dict[str, Any] = {"v": schema.version}
    for field in schema.fields:
        out[field.name] = _check_field(field, message.get(field.name), to_wire)
    return out


def decode_reference(kind: str, payload: bytes) -> dict[str, Any]:
    """:func:`~services.schemas.decode` by msgpack's unpacker and :func:`validate_reference` (the contract the msgspec path keeps)."""
    if not isinstance(payload, (bytes, bytearray)):
        raise SchemaError(f"{kind} payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_PAYLOAD:
        raise SchemaError(f"{kind} payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    try:
        message = msgpack.unpackb(
            bytes(payload), raw=False, strict_map_key=True,
            max_str_len=MAX_PAYLOAD, max_bin_len=MAX_PAYLOAD, max_array_len=4096, max_map_len=256,
        )
    except Exception as exc:  # msgpack raises many types (ExtraData, ValueError, UnpackValueError, ...)
        raise SchemaError(f"{kind} payload is not valid msgpack: {exc}") from None
    return validate_reference(kind, message)
