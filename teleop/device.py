"""Device spec strings and a device that reconnects by itself.

Spec strings (the ``--device`` option)::

    hidraw:/dev/hidraw3      that hidraw node (or a packet-mode FIFO standing in for it)
    hidraw                   the first 3Dconnexion node found under /sys/class/hidraw
    spacenavd                the daemon's socket at /var/run/spnav.sock
    spacenavd:/path/to.sock  the daemon's socket elsewhere
    keyboard                 this terminal's keys (arrows, PageUp/PageDown, space, Enter; teleop.keyboard)
    keyboard:/dev/pts/3      another terminal's keys
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from typing import Any, Callable

from .backend import Backend, Connected, DeviceError, DeviceLost, Event, Lost
from .hidraw import HidrawBackend
from .keyboard import DEFAULT_HOLD_S, KeyboardBackend
from .mapping import MappingConfig
from .spacenavd import DEFAULT_SOCKET, SpacenavdBackend

log = logging.getLogger(__name__)

#: the devices: kind -> backend for (path or None, sysfs root, dev root, mapping, key hold time [s])
BACKENDS: dict[str, Callable[..., Backend]] = {
    "hidraw": lambda path, sysfs, dev, _m, _h: HidrawBackend(path, sysfs_root=sysfs, dev_root=dev),
    "spacenavd": lambda path, _s, _d, _m, _h: SpacenavdBackend(path or DEFAULT_SOCKET),
    "keyboard": lambda path, _s, _d, mapping, hold: KeyboardBackend(path, mapping, hold),
}
KINDS = tuple(BACKENDS)
#: time between attempts to open an absent device [s]
DEFAULT_RETRY_S = 0.25


@dataclass(frozen=True)
class DeviceSpec:
    """A parsed ``--device`` value: the backend kind and its path (None: discover / default)."""

    kind: str
    path: str | None = None

    def __str__(self) -> str:
        return self.kind if self.path is None else f"{self.kind}:{self.path}"


def parse_device_spec(text: str) -> DeviceSpec:
    """``hidraw[:PATH]``, ``spacenavd[:SOCKET]`` or ``keyboard[:TTY]`` -> DeviceSpec; DeviceError otherwise."""
    kind, sep, path = str(text).strip().partition(":")
    if kind not in KINDS:
        raise DeviceError(f"device {text!r} unknown; valid: hidraw, hidraw:/dev/hidrawN, spacenavd, spacenavd:SOCKET, "
                          "keyboard, keyboard:/dev/pts/N")
    if sep and not path:
        raise DeviceError(f"device {text!r} has an empty path after ':'")
    return DeviceSpec(kind, path or None)


def make_backend(spec: DeviceSpec, sysfs_root: str | os.PathLike = "/sys",
                 dev_root: str | os.PathLike = "/dev", mapping: MappingConfig = MappingConfig(),
                 key_hold_s: float = DEFAULT_HOLD_S) -> Backend:
    """The backend for ``spec``; ``sysfs_root`` and ``dev_root`` serve hidraw discovery, ``mapping`` and
    ``key_hold_s`` the keyboard (its keys name robot axes, so it inverts the mapping)."""
    return BACKENDS[spec.kind](spec.path, sysfs_root, dev_root, mapping, key_hold_s)


class Device:
    """A backend plus the connection life cycle: open, lose, retry every ``retry_s`` seconds.

    :meth:`poll` returns device events, with :class:`Connected` when the device (re)appears
    and :class:`Lost` when it goes away; it never raises for an absent or lost device.
    ``wait(seconds)`` is how it idles while the device is absent (``threading.Event.wait``
    makes that interruptible).
    """

    def __init__(self, backend: Backend, retry_s: float = DEFAULT_RETRY_S,
                 clock: Callable[[], float] = time.monotonic, wait: Callable[[float], Any] = time.sleep) -> None:
        if not retry_s > 0:
            raise DeviceError(f"retry_s={retry_s} must be > 0")
        self.backend = backend
        self.retry_s = float(retry_s)
        self._clock = clock
        self._wait = wait
        self._next_try = clock()
        self._ever_connected = False
        self._last_error = ""
        self.reconnects = 0
        self.losses = 0
        self.open_failures = 0
        self.detail = f"{backend.name}: not opened yet"

    @property
    def name(self) -> str:
        return self.backend.name

    @property
    def connected(self) -> bool:
        return self.backend.is_open

    def poll(self, timeout: float) -> list[Event]:
        """Events within about ``timeout`` seconds (possibly none)."""
        timeout = max(0.0, timeout)
        if not self.backend.is_open:
            now = self._clock()
            if now >= self._next_try:
                event = self._try_open(now)
                if event is not None:
                    return [event]
            self._wait(min(timeout, max(0.0, self._next_try - self._clock())))
            return []
        try:
            return self.backend.read(timeout)
        except DeviceLost as exc:
            self.losses += 1
            self.detail = f"lost: {exc}"
            self._next_try = self._clock() + self.retry_s
            log.warning("%s", self.detail)
            return [Lost(self.detail)]

    def _try_open(self, now: float) -> Connected | None:
        try:
            opened = self.backend.open()
        except DeviceError as exc:
            self.open_failures += 1
            self._next_try = now + self.retry_s
            message = str(exc)
            if message != self._last_error:  # log each distinct reason once, not every retry
                log.warning("%s (retrying every %.2f s)", message, self.retry_s)
                self._last_error = message
            if not self._ever_connected:  # after a loss the detail keeps saying why it was lost
                self.detail = f"absent: {message}"
            return None
        if self._ever_connected:
            self.reconnects += 1
        self._ever_connected = True
        self._last_error = ""
        self.detail = opened
        log.info("%s", opened)
        return Connected(opened)

    def counters(self) -> dict[str, int]:
        """Backend counters plus reconnects, losses and failed open attempts."""
        return {**self.backend.counters(), "reconnects": self.reconnects, "losses": self.losses,
                "open_failures": self.open_failures}

    def close(self) -> None:
        self.backend.close()
