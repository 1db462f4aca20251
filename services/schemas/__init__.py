"""Versioned message schemas: msgpack maps, validated on both ends.

Every message is a msgpack map with three common fields besides its own:

- ``v``: the schema version of its kind (an int; a receiver refuses any other),
- ``seq``: the sender's own message counter (int >= 0),
- ``t``: the robot's clock in seconds: the plant stamps its state with the
  robot's (simulated) time, and every answer to a state carries that state's ``t``.

:func:`encode` validates a dict and packs it; :func:`decode` unpacks and
validates. Both raise :class:`ilosa.errors.SchemaError` naming the bad field.
Vectors travel as lists of floats and come back as ``float64`` numpy arrays;
every float must be finite and within its field's physical bounds (below), and
every int within its type. Payloads larger than :data:`MAX_PAYLOAD` bytes are
refused before they are unpacked.

The package, by idea: :mod:`.table` (the kinds, their fields and bounds: the contract's numbers, and
their reasons), :mod:`.reference` (the rules as written, every error message), :mod:`.compiled` (the same
rules compiled per schema: the fast path every message takes), :mod:`.plain` (map fields' values and the
control requests and replies). This module is the import surface every caller uses.
"""

from __future__ import annotations

from typing import Any, Mapping

import msgspec

from ilosa.errors import SchemaError

from .compiled import DECODERS, FAST
from .plain import pack_plain, unpack_plain
from .reference import decode_reference, validate_reference
from .table import (BUTTON_EVENTS, CLOCKS, COUNT_MAX, CTL_DEPTH, F_MAX, FEEDBACK_SOURCES, FULL_DEFLECTION_M, K_MAX,
                    KN_MAX, MAP_DEPTH, MAX_MAP, MAX_PAYLOAD, MAX_STR, MODES_PLANT, MODES_POLICY, Q_MAX, QUAT_TOL,
                    SCHEMAS, SEQ_MAX, T_MAX, V_MAX, W_MAX, WORKSPACE_HI, WORKSPACE_LO, Field, Schema, per_entry)

__all__ = ["BUTTON_EVENTS", "CLOCKS", "COUNT_MAX", "CTL_DEPTH", "F_MAX", "FEEDBACK_SOURCES", "FULL_DEFLECTION_M",
           "K_MAX", "KN_MAX", "MAP_DEPTH", "MAX_MAP", "MAX_PAYLOAD", "MAX_STR", "MODES_PLANT", "MODES_POLICY", "Q_MAX",
           "QUAT_TOL", "SCHEMAS", "SEQ_MAX", "T_MAX", "V_MAX", "W_MAX", "WORKSPACE_HI", "WORKSPACE_LO", "Field",
           "Schema", "SchemaError", "decode", "decode_reference", "encode", "pack_plain", "unpack_plain", "validate",
           "validate_reference"]

_per_entry = per_entry  # the name the schema tests use
#: msgpack of a validated message (plain floats, ints, strings, bools, None, lists and maps): msgspec's encoder
#: writes the bytes msgpack's ``packb(use_bin_type=True)`` writes (tests), in a quarter of its time
_pack = msgspec.msgpack.Encoder().encode


def validate(kind: str, message: Mapping[str, Any], to_wire: bool = False) -> dict[str, Any]:
    """Check ``message`` against the schema of ``kind`` and return a clean copy.

    With ``to_wire`` vectors stay lists (for packing); otherwise they become arrays.
    Unknown fields are refused so that typos surface at the sender.

    The common case (a plain dict of Python floats, ints, lists or float64 arrays) goes through a
    check compiled per schema (:func:`_fast_validate`); anything it does not accept outright, valid
    or not, is decided by :func:`validate_reference`, which gives every error message. The fast
    check accepts a subset of what the reference accepts and returns the same values.
    """
    fast = FAST.get((kind, bool(to_wire)))
    if fast is not None:
        out = fast(message)
        if out is not None:
            return out
    return validate_reference(kind, message, to_wire)


def _fast_validate(kind: str, message: Mapping[str, Any], to_wire: bool = False) -> dict[str, Any] | None:
    """The compiled check alone (None where it defers to :func:`validate_reference`); for tests."""
    return FAST[kind, to_wire](message)


def encode(kind: str, message: Mapping[str, Any]) -> bytes:
    """Validate and pack a message of ``kind``; ``v`` is filled in when absent."""
    packed = _pack(validate(kind, message, to_wire=True))
    if len(packed) > MAX_PAYLOAD:
        raise SchemaError(f"{kind} message of {len(packed)} bytes exceeds {MAX_PAYLOAD}")
    return packed


def decode(kind: str, payload: bytes) -> dict[str, Any]:
    """Unpack and validate a payload of ``kind``; raise SchemaError on anything wrong.

    A payload msgspec accepts outright is returned from it (:func:`.compiled._msgspec_decoder`); every other one,
    and every error message, comes from :func:`decode_reference`.
    """
    fast = DECODERS.get(kind)
    if fast is not None and type(payload) is bytes and len(payload) <= MAX_PAYLOAD:
        out = fast(payload)
        if out is not None:
            return out
    return decode_reference(kind, payload)


def _msgspec_decode(kind: str, payload: bytes) -> dict[str, Any] | None:
    """The msgspec path alone (None where it defers to :func:`decode_reference`); for tests."""
    return DECODERS[kind](payload)
