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

Bounds, so that no single valid message can overflow a receiver (the largest
values the baseline experiments sent are in brackets):

- positions (``tcp_pos``, ``attractor``, hand ``target``) in the box :data:`WORKSPACE_LO`
  .. :data:`WORKSPACE_HI` [m], the Panda's reach with margin: 0.855 m from the shoulder
  at z = 0.333 m plus 0.107 m flange and about 0.2 m of tool puts the TCP within
  1.17 m of the shoulder, inside x, y in [-1.2, 1.2], z in [-0.84, 1.5]; the box
  adds 0.3-0.5 m [|x|, |y| <= 0.72, z in [0.008, 0.49]];
- ``t`` in [0, :data:`T_MAX`] s: robot time from zero, or a Unix time until 2096,
  whose nanoseconds still fit a uint64 (the MCAP log time) [<= 208 s];
- ``seq``, ``state_seq`` and ``buttons_seq`` below 2**32 (MCAP's uint32 sequence;
  49 days of states at 1 kHz) [<= 20,785];
- unit quaternions (``tcp_quat``, ``attractor_quat``): entries in [-1.01, 1.01] and
  norm in [0.99, 1.01], so a receiver's normalisation neither overflows nor meets a
  zero norm; they are passed on unchanged (not renormalised) [norm 1 +- 1e-15];
- joint angles within +-2 pi rad (Panda limits at most 3.75 rad) [3.2], joint and
  Cartesian velocities within +-100 rad/s or m/s (Panda limits 2.6 rad/s, 2 m/s) [5.1],
  external force within +-1e4 N [591], Cartesian stiffness in [0, 1e4] N/m (ILoSA's
  K_max is 2000) [2000], null-space stiffness in [0, 1e3] N m/rad [5.0].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal, Mapping, Optional

import msgpack
import msgspec
import numpy as np

from ilosa.errors import SchemaError
from teleop.mapping import FULL_DEFLECTION_M

#: largest payload any subscriber accepts [bytes]
MAX_PAYLOAD = 64 * 1024
#: longest string or map a message may hold
MAX_STR = 256
MAX_MAP = 64
#: how deep a ``map`` field may nest, and a control request or reply: a reply carries maps of those (the logger's
#: session metrics: a list of rounds, each a teacher's note, whose values may be lists)
MAP_DEPTH, CTL_DEPTH = 3, 5

#: the box every position must lie in [m] (see the module docstring)
WORKSPACE_LO = (-1.5, -1.5, -1.0)
WORKSPACE_HI = (1.5, 1.5, 2.0)
#: latest time a message may carry [s]
T_MAX = 4.0e9
#: largest sequence number (uint32)
SEQ_MAX = 2**32 - 1
#: tolerance of a unit quaternion's norm
QUAT_TOL = 0.01
Q_MAX = 2 * math.pi  # joint angle [rad]
V_MAX = 100.0  # joint [rad/s] or Cartesian [m/s, rad/s] velocity
F_MAX = 1.0e4  # force [N]
K_MAX = 1.0e4  # Cartesian stiffness [N/m]
KN_MAX = 1.0e3  # null-space stiffness [N m/rad]
W_MAX = 0.1  # gripper width [m] (the Franka Hand's stroke is 0.08 m)
COUNT_MAX = 2**63 - 1  # counters (int64)

MODES_PLANT = ("impedance", "kinesthetic", "hold")
MODES_POLICY = ("idle", "recording", "training", "trained", "executing")
BUTTON_EVENTS = ("none", "goal", "toggle", "record", "train", "execute", "stop", "gripper")
FEEDBACK_SOURCES = ("device", "scripted")
CLOCKS = ("realtime", "lockstep")


@dataclass(frozen=True)
class Field:
    """One field of a message.

    kind: ``float``, ``int``, ``bool``, ``str``, ``vec`` (``length`` floats),
    ``enum`` (one of ``choices``) or ``map`` (a small str-keyed map of JSON-like values).
    lo, hi: bounds of a number, or of every entry of a vector; a tuple bounds each entry.
    unit: a vector whose norm must be within QUAT_TOL of 1 (a quaternion).
    """

    name: str
    kind: str
    length: int = 0
    optional: bool = False
    choices: tuple[str, ...] = ()
    lo: float | tuple[float, ...] = -math.inf
    hi: float | tuple[float, ...] = math.inf
    unit: bool = False


@dataclass(frozen=True)
class Schema:
    kind: str
    version: int
    fields: tuple[Field, ...]


def _f(name, kind, **kw):
    return Field(name, kind, **kw)


_COMMON = (_f("seq", "int", lo=0, hi=SEQ_MAX), _f("t", "float", lo=0.0, hi=T_MAX))
_POS = dict(length=3, lo=WORKSPACE_LO, hi=WORKSPACE_HI)
_QUAT = dict(length=4, lo=-1.0 - QUAT_TOL, hi=1.0 + QUAT_TOL, unit=True)
_SEQ_REF = dict(lo=-1, hi=SEQ_MAX)  # the seq of a message answered, or -1 for none

SCHEMAS: dict[str, Schema] = {}


def _schema(kind: str, version: int, *fields: Field) -> None:
    SCHEMAS[kind] = Schema(kind, version, _COMMON + tuple(fields))


_schema(
    "state", 1,
    _f("tcp_pos", "vec", **_POS),
    _f("tcp_quat", "vec", **_QUAT),
    _f("twist", "vec", length=6, lo=-V_MAX, hi=V_MAX),
    _f("q", "vec", length=7, lo=-Q_MAX, hi=Q_MAX),
    _f("dq", "vec", length=7, lo=-V_MAX, hi=V_MAX),
    _f("f_ext", "vec", length=3, lo=-F_MAX, hi=F_MAX),
    _f("mode", "enum", choices=MODES_PLANT),
    _f("safe_hold", "bool"),
    _f("hold_reason", "str"),
    _f("scene", "str"),
    _f("clock", "enum", choices=CLOCKS),
    _f("task", "map"),
    _f("participants", "str", optional=True),  # lockstep: the roles the clock counts, comma separated
    _f("gripper_width", "float", optional=True, lo=0.0, hi=W_MAX),  # a plant with a hand: its width [m]
)
_schema(
    "impedance", 1,
    _f("state_seq", "int", **_SEQ_REF),
    _f("mode", "enum", choices=MODES_PLANT),
    _f("attractor", "vec", **_POS),
    _f("attractor_quat", "vec", optional=True, **_QUAT),
    _f("stiffness", "vec", length=3, lo=0.0, hi=K_MAX),
    _f("nullspace_q", "vec", length=7, optional=True, lo=-Q_MAX, hi=Q_MAX),
    _f("nullspace_stiffness", "float", lo=0.0, hi=KN_MAX),
    # orientation="learned" (ilosa.rotation): the rotational stiffness per base axis [N m/rad]; absent: the
    # plant's own constant (its profile's, 30 N m/rad); every plant clips it to its max_rotational_stiffness
    _f("rotational_stiffness", "vec", length=3, optional=True, lo=0.0, hi=KN_MAX),
    # lockstep: a provisional answer, for the plant to apply only if the teacher's feedback to the same state
    # is zero and carries this buttons_seq (services.roster's module text); absent: the command stands
    _f("if_quiet", "int", optional=True, **_SEQ_REF),
    # the hand's target width [m] (a policy with a learned gripper, or a person's gripper button); absent: keep
    _f("gripper_width", "float", optional=True, lo=0.0, hi=W_MAX),
    # with gripper_width: true grasps (close onto the object with the hand's grasp force), false moves to the width
    _f("gripper_grasp", "bool", optional=True),
)
_schema(
    "feedback", 1,
    _f("state_seq", "int", **_SEQ_REF),
    _f("translation", "vec", length=3, lo=-FULL_DEFLECTION_M, hi=FULL_DEFLECTION_M),
    _f("rotation", "vec", length=3, lo=-math.pi, hi=math.pi),
    _f("source", "enum", choices=FEEDBACK_SOURCES),
    _f("buttons_seq", "int", **_SEQ_REF),
)
_schema(
    "buttons", 1,
    _f("state_seq", "int", **_SEQ_REF),
    _f("buttons", "int", lo=0, hi=2**32 - 1),
    _f("event", "enum", choices=BUTTON_EVENTS),
    _f("source", "enum", choices=FEEDBACK_SOURCES),
)
_schema(
    "teleop_status", 1,
    _f("device", "str"),
    _f("connected", "bool"),
    _f("detail", "str"),
    _f("counters", "map"),
)
_schema(
    "hand", 1,
    _f("state_seq", "int", **_SEQ_REF),
    _f("active", "bool"),
    _f("target", "vec", **_POS),
    _f("stiffness", "float", lo=0.0, hi=10000.0),
    _f("damping", "float", lo=0.0, hi=1000.0),
    _f("action", "str"),  # "none" or an action of the plant's scene, checked by the plant
)
_schema(
    "policy_status", 1,
    _f("mode", "enum", choices=MODES_POLICY),
    _f("n_points", "int", lo=0, hi=COUNT_MAX),
    _f("n_corrections", "int", lo=0, hi=COUNT_MAX),
    _f("n_appended", "int", lo=0, hi=COUNT_MAX),
    _f("rate_hz", "float", lo=0.0, hi=1.0e6),
    _f("overruns", "int", lo=0, hi=COUNT_MAX),
    _f("variance", "float", lo=0.0, hi=1.0),
    _f("hyperparameters", "map"),
    _f("counters", "map"),
)
_schema(
    "plant_status", 1,
    _f("safe_hold", "bool"),
    _f("hold_reason", "str"),
    _f("scene", "str"),
    _f("clock", "enum", choices=CLOCKS),
    _f("rtf", "float", lo=0.0, hi=1.0e6),
    _f("counters", "map"),
)
_schema(
    "event", 1,
    _f("source", "str"),
    _f("name", "str"),
    _f("detail", "map"),
)
_schema(
    "metrics", 1,
    _f("values", "map"),
)


def _check_float(name: str, value: Any, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SchemaError(f"field {name!r} must be a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise SchemaError(f"field {name!r} must be finite, got {value}")
    if not lo <= value <= hi:
        raise SchemaError(f"field {name!r}={value} outside [{lo}, {hi}]")
    return value


def _per_entry(bound: float | tuple[float, ...], n: int) -> tuple[float, ...]:
    return tuple(bound) if isinstance(bound, tuple) else (bound,) * n


def _check_plain(name: str, value: Any, depth: int = 0, max_depth: int = MAP_DEPTH) -> Any:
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
        return [_check_plain(name, v, depth + 1, max_depth) for v in value]
    if isinstance(value, Mapping):
        if len(value) > MAX_MAP:
            raise SchemaError(f"field {name!r} holds a map larger than {MAX_MAP}")
        out = {}
        for k, v in value.items():
            if not isinstance(k, str) or len(k) > MAX_STR:
                raise SchemaError(f"field {name!r} has a key that is not a short string")
            out[k] = _check_plain(f"{name}.{k}", v, depth + 1, max_depth)
        return out
    if isinstance(value, np.ndarray) and value.size <= 1024:
        return _check_plain(name, value.tolist(), depth, max_depth)
    if isinstance(value, np.generic):
        return _check_plain(name, value.item(), depth, max_depth)
    raise SchemaError(f"field {name!r} holds a {type(value).__name__}, not a plain value")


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
        lo, hi = _per_entry(field.lo, field.length), _per_entry(field.hi, field.length)
        vals = [_check_float(f"{name}[{i}]", v, lo[i], hi[i]) for i, v in enumerate(value)]
        if field.unit:  # entries are bounded, so the squares cannot overflow
            norm = math.sqrt(math.fsum(v * v for v in vals))
            if not 1.0 - QUAT_TOL <= norm <= 1.0 + QUAT_TOL:
                raise SchemaError(f"field {name!r} must be a unit quaternion, got norm {norm:.6g}")
        return vals if to_wire else np.asarray(vals, dtype=np.float64)
    if kind == "map":
        if not isinstance(value, Mapping):
            raise SchemaError(f"field {name!r} must be a map, got {type(value).__name__}")
        return _check_plain(name, value)
    raise SchemaError(f"schema error: unknown field kind {kind!r}")  # pragma: no cover


def validate(kind: str, message: Mapping[str, Any], to_wire: bool = False) -> dict[str, Any]:
    """Check ``message`` against the schema of ``kind`` and return a clean copy.

    With ``to_wire`` vectors stay lists (for packing); otherwise they become arrays.
    Unknown fields are refused so that typos surface at the sender.

    The common case (a plain dict of Python floats, ints, lists or float64 arrays) goes through a
    check compiled per schema (:func:`_fast_validate`); anything it does not accept outright, valid
    or not, is decided by :func:`validate_reference`, which gives every error message. The fast
    check accepts a subset of what the reference accepts and returns the same values.
    """
    fast = _FAST.get((kind, bool(to_wire)))
    if fast is not None:
        out = fast(message)
        if out is not None:
            return out
    return validate_reference(kind, message, to_wire)


def validate_reference(kind: str, message: Mapping[str, Any], to_wire: bool = False) -> dict[str, Any]:
    """:func:`validate` field by field, the rules as written (the contract the fast check keeps)."""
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


_BAD = object()  # what a fast check returns for a value it leaves to the reference
_FLOAT = frozenset({float})
_FLOAT_INT = frozenset({float, int})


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
        los, his = _per_entry(lo, n), _per_entry(hi, n)
        uniform = len(set(los)) == 1 and len(set(his)) == 1
        lo0, hi0 = los[0], his[0]
        inner_lo, inner_hi = max(los), min(his)  # inside these every entry is within its own bounds

        def check(value):
            t = type(value)
            if t is np.ndarray:
                if value.dtype != np.float64 or value.shape != (n,):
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
            if unit:
                norm = math.sqrt(math.fsum([v * v for v in vals]))
                if not 1.0 - QUAT_TOL <= norm <= 1.0 + QUAT_TOL:
                    return _BAD
            return vals if to_wire else np.array(vals, dtype=np.float64)
    elif kind == "map":
        name = field.name

        def check(value):
            if type(value) is not dict:
                return _BAD
            return _check_plain(name, value) if value else {}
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


def _fast_validate(kind: str, message: Mapping[str, Any], to_wire: bool = False) -> dict[str, Any] | None:
    """The compiled check alone (None where it defers to :func:`validate_reference`); for tests."""
    return _FAST[kind, to_wire](message)


_FAST = {(kind, to_wire): _compile(schema, to_wire) for kind, schema in SCHEMAS.items() for to_wire in (False, True)}


def encode(kind: str, message: Mapping[str, Any]) -> bytes:
    """Validate and pack a message of ``kind``; ``v`` is filled in when absent."""
    packed = msgpack.packb(validate(kind, message, to_wire=True), use_bin_type=True)
    if len(packed) > MAX_PAYLOAD:
        raise SchemaError(f"{kind} message of {len(packed)} bytes exceeds {MAX_PAYLOAD}")
    return packed


def _msgspec_type(field: Field) -> Any:
    """The msgspec type of one field: the same kind and bounds, as msgspec checks them in C.

    Bounds become ``Meta(ge=lo, le=hi)`` (a NaN fails them, an infinity fails a finite one), a vector a
    fixed-length tuple with each entry's bounds, an enum a ``Literal`` of its choices; a map is decoded as
    a plain ``dict`` and then checked by :func:`_check_plain`; a quaternion's norm is checked after decoding.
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
        los, his = _per_entry(field.lo, field.length), _per_entry(field.hi, field.length)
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
    goes to :func:`decode_reference`, which gives every error message; so a payload it accepts, the
    reference accepts too, with the same values.
    """
    fields = [("v", Literal[schema.version])]
    fields += [(f.name, _msgspec_type(f), None) if f.optional else (f.name, _msgspec_type(f))
               for f in schema.fields]
    struct = msgspec.defstruct(f"_{schema.kind}_v{schema.version}", fields, kw_only=True,
                               forbid_unknown_fields=True)
    decoder = msgspec.msgpack.Decoder(struct)
    names = tuple(f.name for f in schema.fields)
    vectors = tuple((f.name, f.length, f.unit) for f in schema.fields if f.kind == "vec")
    maps = tuple(f.name for f in schema.fields if f.kind == "map")
    version = schema.version

    def decode_fast(payload: bytes) -> dict[str, Any] | None:
        try:
            msg = decoder.decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError):
            return None
        out: dict[str, Any] = {"v": version}
        for name in names:
            out[name] = getattr(msg, name)
        present = []
        for name, n, unit in vectors:
            value = out[name]
            if value is not None:
                if unit and not 1.0 - QUAT_TOL <= math.sqrt(math.fsum([v * v for v in value])) <= 1.0 + QUAT_TOL:
                    return None
                present.append((name, n, value))
        if present:  # one array for all the vectors, one view of it each (entries are finite and bounded)
            flat = np.array(sum((value for _, _, value in present), ()), dtype=np.float64)
            start = 0
            for name, n, _ in present:
                out[name] = flat[start:start + n]
                start += n
        for name in maps:
            value = out[name]
            if value:
                try:
                    out[name] = _check_plain(name, value)
                except SchemaError:
                    return None
        return out
    return decode_fast


_DECODERS = {kind: _msgspec_decoder(schema) for kind, schema in SCHEMAS.items()}


def decode(kind: str, payload: bytes) -> dict[str, Any]:
    """Unpack and validate a payload of ``kind``; raise SchemaError on anything wrong.

    A payload msgspec accepts outright is returned from it (:func:`_msgspec_decoder`); every other one,
    and every error message, comes from :func:`decode_reference`.
    """
    fast = _DECODERS.get(kind)
    if fast is not None and type(payload) is bytes and len(payload) <= MAX_PAYLOAD:
        out = fast(payload)
        if out is not None:
            return out
    return decode_reference(kind, payload)


def _msgspec_decode(kind: str, payload: bytes) -> dict[str, Any] | None:
    """The msgspec path alone (None where it defers to :func:`decode_reference`); for tests."""
    return _DECODERS[kind](payload)


def decode_reference(kind: str, payload: bytes) -> dict[str, Any]:
    """:func:`decode` by msgpack's unpacker and :func:`validate` (the contract the msgspec path keeps)."""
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
    return validate(kind, message)


def pack_plain(obj: Mapping[str, Any]) -> bytes:
    """Pack a control request or reply (a small plain map, validated like a ``map`` field)."""
    return msgpack.packb(_check_plain("ctl", dict(obj), max_depth=CTL_DEPTH), use_bin_type=True)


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
    return _check_plain("ctl", obj, max_depth=CTL_DEPTH)
