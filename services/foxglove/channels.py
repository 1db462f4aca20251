"""One JSON channel a wire key in a ``foxglove.Context``, with the JSON Schema of its message kind.

:func:`json_schema` derives a kind's schema from :data:`services.schemas.SCHEMAS`, so Foxglove shows every
field; :class:`JsonChannels` logs decoded messages as they are (the logger into its MCAP file, the live
server to its clients); :func:`json_ready` is the JSON-ready copy of a map (arrays to lists, non-finite
floats to null) both use for what JSON cannot carry as it is.
"""

from __future__ import annotations

import contextlib
import json
import math
import threading
from typing import Any

import foxglove
import numpy as np

from .. import schemas

#: the JSON type of each schema field kind
_JSON_TYPES = {"float": {"type": "number"}, "int": {"type": "integer"}, "bool": {"type": "boolean"},
               "str": {"type": "string"}, "map": {"type": "object"}}


def json_schema(kind: str) -> dict[str, Any]:
    """The JSON Schema of a message kind, derived from :data:`services.schemas.SCHEMAS`."""
    sch = schemas.SCHEMAS[kind]
    props: dict[str, Any] = {"v": {"type": "integer", "const": sch.version}}
    for f in sch.fields:
        if f.kind == "vec":
            p: dict[str, Any] = {"type": "array", "items": {"type": "number"}, "minItems": f.length,
                                 "maxItems": f.length}
        elif f.kind == "enum":
            p = {"type": "string", "enum": list(f.choices)}
        else:
            p = dict(_JSON_TYPES[f.kind])
        if f.optional:
            p = {"anyOf": [p, {"type": "null"}]}
        props[f.name] = p
    return {"title": f"ilosa.{kind}.v{sch.version}", "type": "object", "properties": props,
            "required": [f.name for f in sch.fields if not f.optional]}


def json_ready(value: Any) -> Any:
    """JSON-ready copy: arrays to lists, non-finite floats to None (JSON has neither)."""
    if isinstance(value, np.ndarray):
        return json_ready(value.tolist())
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _array_list(value: Any) -> Any:
    """``json.dumps`` default: arrays and numpy scalars as plain numbers."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


class JsonChannels:
    """One JSON channel a key (schema from :func:`json_schema`) in a ``foxglove.Context``: the wire, as it is."""

    def __init__(self, context: foxglove.Context, lock: threading.Lock | None = None) -> None:
        """``lock``: held around every log call when several threads log into ``context`` (see McapRecorder)."""
        self.context = context
        self.lock = lock or contextlib.nullcontext()
        self._schemas: dict[str, foxglove.Schema] = {}
        self._channels: dict[str, foxglove.Channel] = {}

    def log(self, key: str, kind: str, msg: dict, log_time_ns: int) -> None:
        """Log one decoded message; raises on a message JSON cannot carry (the caller counts and skips it)."""
        try:
            data = json.dumps(msg, allow_nan=False, default=_array_list).encode()
        except ValueError:  # a non-finite float in a map: as null
            data = json.dumps(json_ready(msg), allow_nan=False).encode()
        if kind not in self._schemas:
            self._schemas[kind] = foxglove.Schema(name=f"ilosa.{kind}", encoding="jsonschema",
                                                  data=json.dumps(json_schema(kind)).encode())
        if key not in self._channels:
            self._channels[key] = foxglove.Channel(key, schema=self._schemas[kind], message_encoding="json",
                                                   context=self.context)
        with self.lock:
            self._channels[key].log(data, log_time=max(0, int(log_time_ns)))
