"""From raw device axes to an attractor increment in the robot base frame, and buttons to events.

The pipeline, per axis, for the six raw counts ``a`` in the HID frame (see :mod:`teleop.backend`)::

    u  = clip(a / full_scale, -1, 1)                 normalised deflection
    u' = 0 if |u| < dead_band else u                 dead band on the normalised value
    r_i = sign_i * u'[axis_map[i]]                   device frame -> robot base frame
    translation = r[0:3] * translation_scale [m]     attractor increment per feedback message
    rotation    = r[3:6] * rotation_scale    [rad]

Defaults follow the authors' code (``../shared/REFERENCE.md`` section 2): full deflection
gives 0.04 m, dead band 0.05, as a hard threshold (values inside it are zero, values
outside are not rescaled).

Default axis map. The device reports x right, y toward the user, z down. The robot base
frame (Franka Panda) is x forward, y left, z up. With the user standing behind the robot
base and looking along its +x, pushing the cap away moves the attractor forward (+x),
pushing it left moves it to +y and lifting it moves it up (+z): robot = (-y, -x, -z) of
the device, and the same for rotations (the change of frame is a proper rotation, so
rotation vectors map the same way). This is the convention of ROS ``spacenav_node``'s
``/spacenav/offset`` (forward, left, up), which the authors' ROS code consumed. A user on
the other side of the table flips x and y: ``--axis-map y,x,-z,ry,rx,-rz``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from ilosa.errors import ConfigError

from .backend import N_AXES

#: event names a button may be given (the ``buttons`` message's ``event`` values, minus ``none``)
BUTTON_EVENTS = ("goal", "toggle", "record", "train", "execute", "stop", "gripper")
AXIS_NAMES = ("x", "y", "z", "rx", "ry", "rz")
MAX_BUTTONS = 32
#: a SpaceNavigator's attractor increment at full deflection, per axis [m] (the authors' 0.04 m): the default
#: ``translation_scale``, its upper bound, and the ``feedback`` message's bound on ``translation`` (the one place)
FULL_DEFLECTION_M = 0.04


def parse_axis_map(text: str) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """``"-y,-x,-z,-ry,-rx,-rz"`` -> (axis_map, axis_signs).

    Item i names the signed device axis that drives robot axis i (x, y, z, rx, ry, rz).
    """
    items = [s.strip().lower() for s in str(text).split(",")]
    if len(items) != N_AXES:
        raise ConfigError(f"axis_map {text!r} must name {N_AXES} signed axes, e.g. -y,-x,-z,-ry,-rx,-rz")
    axes, signs = [], []
    for item in items:
        sign = -1 if item.startswith("-") else 1
        name = item.lstrip("+-")
        if name not in AXIS_NAMES:
            raise ConfigError(f"axis_map item {item!r} unknown; valid: {', '.join(AXIS_NAMES)} with an optional sign")
        axes.append(AXIS_NAMES.index(name))
        signs.append(sign)
    return tuple(axes), tuple(signs)


def format_axis_map(axis_map: Sequence[int], axis_signs: Sequence[int]) -> str:
    """The inverse of :func:`parse_axis_map`."""
    return ",".join(("-" if s < 0 else "") + AXIS_NAMES[a] for a, s in zip(axis_map, axis_signs))


def parse_button_role(text: str) -> tuple[int, str]:
    """``"0=goal"`` -> (0, "goal"): button index (0-based, 0 is the first/left button) and event."""
    index, sep, event = str(text).partition("=")
    if not sep or not index.strip().isdigit():
        raise ConfigError(f"button role {text!r} must look like INDEX=EVENT, e.g. 0=goal")
    return int(index), event.strip()


_DEFAULT_MAP, _DEFAULT_SIGNS = parse_axis_map("-y,-x,-z,-ry,-rx,-rz")


@dataclass(frozen=True)
class MappingConfig:
    """How device input becomes feedback. Validated on construction (ConfigError names the field).

    axis_map: for robot axis i (x, y, z, rx, ry, rz), the device axis index it reads (a permutation of 0..5).
    axis_signs: +1 or -1 per robot axis.
    full_scale: raw count of a full deflection (about 350 for these devices).
    dead_band: normalised deflection below which an axis reads zero, in [0, 1).
    translation_scale: attractor increment at full deflection [m], in (0, :data:`FULL_DEFLECTION_M`].
    rotation_scale: rotation at full deflection [rad], in [0, pi].
    button_roles: (button index, event) pairs; index 0 is the first (left) button.
    rate_hz: feedback publishing rate [Hz].
    """

    axis_map: tuple[int, ...] = _DEFAULT_MAP
    axis_signs: tuple[int, ...] = _DEFAULT_SIGNS
    full_scale: float = 350.0
    dead_band: float = 0.05
    translation_scale: float = FULL_DEFLECTION_M
    rotation_scale: float = 0.1
    button_roles: tuple[tuple[int, str], ...] = ((0, "goal"), (1, "toggle"), (2, "gripper"))
    rate_hz: float = 20.0

    def __post_init__(self) -> None:
        amap = tuple(self.axis_map)
        if sorted(amap) != list(range(N_AXES)) or not all(isinstance(a, int) for a in amap):
            raise ConfigError(f"axis_map {self.axis_map!r} must be a permutation of 0..{N_AXES - 1}")
        if len(self.axis_signs) != N_AXES or any(s not in (1, -1) for s in self.axis_signs):
            raise ConfigError(f"axis_signs {self.axis_signs!r} must be {N_AXES} values of +1 or -1")
        _positive("full_scale", self.full_scale)
        _positive("rate_hz", self.rate_hz, hi=1000.0)
        if not (math.isfinite(self.dead_band) and 0.0 <= self.dead_band < 1.0):
            raise ConfigError(f"dead_band={self.dead_band} must be in [0, 1)")
        _positive("translation_scale", self.translation_scale, hi=FULL_DEFLECTION_M)
        if not (math.isfinite(self.rotation_scale) and 0.0 <= self.rotation_scale <= math.pi):
            raise ConfigError(f"rotation_scale={self.rotation_scale} rad must be in [0, pi]")
        seen = set()
        for item in self.button_roles:
            if not (isinstance(item, tuple) and len(item) == 2):
                raise ConfigError(f"button_roles item {item!r} must be (index, event)")
            index, event = item
            if not (isinstance(index, int) and 0 <= index < MAX_BUTTONS):
                raise ConfigError(f"button_roles index {index!r} must be in 0..{MAX_BUTTONS - 1}")
            if event not in BUTTON_EVENTS:
                raise ConfigError(f"button_roles event {event!r} unknown; valid: {', '.join(BUTTON_EVENTS)}")
            if index in seen:
                raise ConfigError(f"button_roles gives button {index} two roles")
            seen.add(index)
        object.__setattr__(self, "axis_map", amap)
        object.__setattr__(self, "axis_signs", tuple(int(s) for s in self.axis_signs))

    @property
    def period(self) -> float:
        """Feedback publishing period [s]."""
        return 1.0 / self.rate_hz


def _positive(name: str, value: float, hi: float = math.inf) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and 0 < value <= hi):
        raise ConfigError(f"{name}={value!r} must be a finite number in (0, {hi}]")


class Mapped(NamedTuple):
    """One device reading in the robot base frame."""

    translation: np.ndarray  # (3,) attractor increment [m]
    rotation: np.ndarray     # (3,) [rad]


def normalise(axes: Sequence[float], full_scale: float) -> np.ndarray:
    """Raw counts (6,) -> deflection in [-1, 1] (6,)."""
    return np.clip(np.asarray(axes, dtype=np.float64) / full_scale, -1.0, 1.0)


def dead_band(u: np.ndarray, band: float) -> np.ndarray:
    """Zero every component with ``|u| < band``; the rest unchanged."""
    return np.where(np.abs(u) < band, 0.0, u)


def to_robot_frame(u: np.ndarray, cfg: MappingConfig) -> np.ndarray:
    """Device-frame (6,) -> robot-base-frame (6,) through ``axis_map`` and ``axis_signs``."""
    return np.asarray(cfg.axis_signs, dtype=np.float64) * u[list(cfg.axis_map)]


def map_axes(axes: Sequence[float], cfg: MappingConfig) -> Mapped:
    """Raw counts (6,) in the HID frame -> translation [m] and rotation [rad] in the robot base frame."""
    r = to_robot_frame(dead_band(normalise(axes, cfg.full_scale), cfg.dead_band), cfg)
    r = r + 0.0  # no negative zeros on the wire
    return Mapped(r[:3] * cfg.translation_scale, r[3:] * cfg.rotation_scale)


def button_events(previous: int, mask: int, cfg: MappingConfig) -> tuple[str, ...]:
    """Events of the buttons pressed between two masks (0 -> 1 transitions with a role), by index."""
    pressed = mask & ~previous
    roles = dict(cfg.button_roles)
    return tuple(roles[i] for i in sorted(roles) if pressed >> i & 1)
