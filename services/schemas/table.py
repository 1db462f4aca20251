"""The message table: every kind's fields, their types and physical bounds (the contract's numbers).

:data:`SCHEMAS` maps a kind to its :class:`Schema`, a version and a tuple of :class:`Field`; the rules that
check a message against it are :mod:`.reference` (as written) and :mod:`.compiled` (the same, faster).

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


def per_entry(bound: float | tuple[float, ...], n: int) -> tuple[float, ...]:
    """The bound of each of a vector's ``n`` entries (``lo`` or ``hi`` of a :class:`Field`)."""
    return tuple(bound) if isinstance(bound, tuple) else (bound,) * n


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
