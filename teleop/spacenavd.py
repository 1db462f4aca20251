"""Client of the spacenavd daemon's UNIX socket (protocol v0, what libspnav speaks by default).

After ``connect`` the daemon sends a stream of fixed-size events, each eight native
``int`` (32 bytes)::

    [0] type: 0 motion, 1 button press, 2 button release (3 device, 4 config: v1 only)
    motion: [1..6] x, y, z, rx, ry, rz (raw counts times the client sensitivity, 1.0
            unless changed), [7] period since the previous motion event [ms]
    button: [1] button number (0-based)

Its frame (libspnav's, also what ROS ``spacenav_node`` reads) is x right, y up,
z away from the user; :func:`spnav_to_hid` turns it into the HID frame every backend
delivers (x right, y toward the user, z down), so the same mapping serves hidraw and
spacenavd. A user who inverted axes in ``spnavrc`` adjusts ``--axis-map`` instead.
Protocol v0 does not say whether a device is plugged into the daemon: *connected*
here means connected to the daemon.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct

from .backend import Backend, Buttons, DeviceError, DeviceLost, Event, Motion

DEFAULT_SOCKET = "/var/run/spnav.sock"
UEV_MOTION, UEV_PRESS, UEV_RELEASE = 0, 1, 2
EVENT = struct.Struct("=8i")  # native byte order, as the daemon writes its int[8]
MAX_BUTTONS = 32              # the wire's button mask is 32 bits
_CONNECT_TIMEOUT = 1.0        # [s]


def spnav_to_hid(values: tuple[int, ...]) -> tuple[int, ...]:
    """(x, y, z, rx, ry, rz) in spacenavd's frame -> the HID frame (y and z swapped and negated)."""
    x, y, z, rx, ry, rz = values
    return (x, -z, -y, rx, -rz, -ry)


class EventDecoder:
    """Frames the byte stream into events and keeps the button mask from press/release."""

    def __init__(self) -> None:
        self._buf = b""
        self.mask = 0
        self.unknown_event_types = 0
        self.buttons_out_of_range = 0
        self.events = 0

    def reset(self) -> None:
        self._buf = b""
        self.mask = 0

    def feed(self, data: bytes) -> list[Event]:
        """Decode every complete event in ``data`` (a partial tail waits for the next call)."""
        self._buf += data
        out: list[Event] = []
        n = len(self._buf) // EVENT.size
        for i in range(n):
            ev = EVENT.unpack_from(self._buf, i * EVENT.size)
            self.events += 1
            kind = ev[0]
            if kind == UEV_MOTION:
                out.append(Motion(spnav_to_hid(ev[1:7]), period_ms=int(ev[7])))
            elif kind in (UEV_PRESS, UEV_RELEASE):
                bnum = ev[1]
                if not 0 <= bnum < MAX_BUTTONS:
                    self.buttons_out_of_range += 1
                    continue
                if kind == UEV_PRESS:
                    self.mask |= 1 << bnum
                else:
                    self.mask &= ~(1 << bnum)
                out.append(Buttons(self.mask))
            else:
                self.unknown_event_types += 1
        self._buf = self._buf[n * EVENT.size:]
        return out


class SpacenavdBackend(Backend):
    """Reads motion and button events from spacenavd over its UNIX socket at ``path``."""

    def __init__(self, path: str | os.PathLike = DEFAULT_SOCKET) -> None:
        self.path = os.fspath(path)
        self.name = f"spacenavd:{self.path}"
        self._sock: socket.socket | None = None
        self.decoder = EventDecoder()

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def open(self) -> str:
        if self._sock is not None:
            return f"{self.name} already connected"
        self.decoder.reset()
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.settimeout(_CONNECT_TIMEOUT)
        try:
            sock.connect(self.path)
        except OSError as exc:
            sock.close()
            raise DeviceError(f"cannot connect to spacenavd at {self.path}: {exc.strerror or exc}") from None
        sock.setblocking(False)
        self._sock = sock
        return f"connected to spacenavd at {self.path}"

    def read(self, timeout: float) -> list[Event]:
        if self._sock is None:
            raise DeviceLost(f"{self.name} is not connected")
        ready, _, _ = select.select([self._sock], [], [], max(0.0, timeout))
        events: list[Event] = []
        if not ready:
            return events
        for _ in range(64):
            try:
                data = self._sock.recv(4096)
            except BlockingIOError:
                break
            except OSError as exc:  # ECONNRESET and friends: the daemon went away
                self._lose()
                reason = errno.errorcode.get(exc.errno or 0, str(exc.errno))
                raise DeviceLost(f"{self.name}: receive failed ({reason})") from None
            if not data:
                self._lose()
                raise DeviceLost(f"{self.name}: the daemon closed the connection")
            events.extend(self.decoder.feed(data))
        return events

    def _lose(self) -> None:
        self.close()
        self.decoder.reset()

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            sock.close()

    def counters(self) -> dict[str, int]:
        return {"unknown_event_types": self.decoder.unknown_event_types,
                "buttons_out_of_range": self.decoder.buttons_out_of_range, "events": self.decoder.events}

