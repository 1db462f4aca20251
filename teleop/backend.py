"""What every device backend produces, and the interface it implements.

Axes travel in one frame whatever the backend: the **HID frame** of a 3Dconnexion
device, as its USB input reports give it (x to the right, y toward the user, z down,
rotations right-handed about those axes), as raw integer counts (about +-350 at full
deflection). A backend whose source uses another frame (spacenavd) converts to this one,
so that one :class:`teleop.mapping.MappingConfig` serves every backend.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Union

from ilosa.errors import IlosaError

#: number of axes: tx, ty, tz, rx, ry, rz
N_AXES = 6
ZERO_AXES = (0,) * N_AXES


class DeviceError(IlosaError):
    """A device cannot be opened, or a device spec is malformed."""


class DeviceLost(DeviceError):
    """An open device went away (unplugged, daemon stopped, pipe closed)."""


@dataclass(frozen=True)
class Motion:
    """The latest deflection of the cap.

    axes: (tx, ty, tz, rx, ry, rz) in the HID frame, raw counts.
    period_ms: time since the previous motion event [ms] when the source reports it, else -1.
    """

    axes: tuple[int, ...]
    period_ms: int = -1


@dataclass(frozen=True)
class Buttons:
    """The button state: bit i set while button index i (0-based) is held."""

    mask: int


@dataclass(frozen=True)
class Connected:
    """The device was opened (first time or again after a loss)."""

    detail: str


@dataclass(frozen=True)
class Lost:
    """The device went away; the deflection and buttons are to be taken as zero."""

    detail: str


Event = Union[Motion, Buttons, Connected, Lost]


class Backend(abc.ABC):
    """One source of device input: open, read with a timeout, close.

    ``read`` returns the :class:`Motion` and :class:`Buttons` events decoded within
    ``timeout`` seconds (an empty list when nothing arrived) and raises
    :class:`DeviceLost` when the device goes away; the backend is then closed and may be
    opened again. ``open`` raises :class:`DeviceError` when the device is absent.
    """

    #: short name for logs and status messages, e.g. ``hidraw:/dev/hidraw3``
    name: str = "device"

    @abc.abstractmethod
    def open(self) -> str:
        """Open the device; return a human-readable detail (what was opened)."""

    @abc.abstractmethod
    def read(self, timeout: float) -> list[Event]:
        """Decode what arrives within ``timeout`` [s]; raise DeviceLost when the device is gone."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the device; safe to call when already closed."""

    @property
    @abc.abstractmethod
    def is_open(self) -> bool:
        """True between a successful :meth:`open` and the next loss or :meth:`close`."""

    @abc.abstractmethod
    def counters(self) -> dict[str, int]:
        """Counts of skipped input since start (e.g. unknown report ids, short reads)."""
