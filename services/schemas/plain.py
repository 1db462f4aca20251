"""Plain values: what a ``map`` field may hold, and control requests and replies (small plain maps in msgpack).

Finite numbers, bools, short strings, small lists and str-keyed maps, nested at most :data:`~.table.MAP_DEPTH`
levels in a message's map field and :data:`~.table.CTL_DEPTH` in a control payload.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import msgpack
import numpy as np

from ilosa.errors import SchemaError

from .table import CTL_DEPTH, MAP_DEPTH, MAX_MAP, MAX_PAYLOAD, MAX_STR


def check_plain(name: str, value: Any, depth: int = 0, max_depth: int = MAP_DEPTH) -> Any:
    """A JSON-like value inside a ``map`` field: finite numbers, bools, short strings, small lists and maps,
    nested at most ``max_depth`` levels below ``value``."""
    if depth > max_depth:
        raise SchemaError(f"field {name!r} is nested too deeply")
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            raise SchemaError(f"field {name!r} holds a non-finite number")
        return value
    if isinstance(value, str):
        if len(value) > MAX_STR:
            raise SchemaError(f"field {name!r} holds a string longer than {MAX_STR}")
        return value
    if isinstance(value, (list, tuple)):
        if len(value) > 1024:
            raise SchemaError(f"field {name!r} holds a list longer than 1024")
        return [check_plain(name, v, depth + 1, max_depth) for v in value]
    if isinstance(value, Mapping):
        if len(value) > MAX_MAP:
            raise SchemaError(f"field {name!r} holds a map larger than {MAX_MAP}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str) or len(k) > MAX_STR:
                raise SchemaError(f"field {name!r} has a key that is not a short string")
            out[k] = check_plain(f"{name}.{k}", v, depth + 1, max_depth)
        return out
    if isinstance(value, np.ndarray) and value.size <= 1024:
        return check_plain(name, value.tolist(), depth, max_depth)
    if isinstance(value, np.generic):
        return check_plain(name, value.item(), depth, max_depth)
    raise SchemaError(f"field {name!r} holds a {type(value).__name__}, not a plain value")


def pack_plain(obj: Mapping[str, Any]) -> bytes:
    """Pack a control request or reply (a small plain map, validated like a ``map`` field)."""
    return msgpack.packb(check_plain("ctl", dict(obj), max_depth=CTL_DEPTH), use_bin_type=True)


def unpack_plain(payload: bytes | None) -> dict[str, Any]:
    """Unpack a control request or reply; an empty payload is an empty map."""
    if not payload:
        return {}
    if len(payload) > MAX_PAYLOAD:
        raise SchemaError(f"control payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    try:
        obj = msgpack.unpackb(bytes(payload), raw=False, strict_map_key=True, max_array_len=4096, max_map_len=256)
    except Exception as exc:
        raise SchemaError(f"control payload is not valid msgpack: {exc}") from None
    if not isinstance(obj, Mapping):
        raise SchemaError("control payload must be a map")
    return check_plain("ctl", obj, max_depth=CTL_DEPTH)
