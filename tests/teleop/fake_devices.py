"""Stand-ins for a real device in tests: a hidraw FIFO and a spacenavd socket.

- :class:`HidrawFifo` creates a FIFO where a ``/dev/hidrawN`` node would be and writes
  input reports into it in packet mode (``O_DIRECT``), so that each ``read()`` on the
  other end returns exactly one report, as hidraw does. :meth:`HidrawFifo.unplug` closes
  the writer and removes the node, as udev does when the device is pulled out.
- :class:`FakeSpacenavd` listens on a UNIX socket and sends spacenavd protocol-v0 events
  (eight native ints) to the clients that connect.

The report and event encoders mirror the decoders in :mod:`teleop.hidraw` and
:mod:`teleop.spacenavd`.
"""

from __future__ import annotations

import fcntl
import os
import socket
import struct
import threading
import time
from pathlib import Path

from teleop.backend import DeviceError
from teleop.hidraw import REPORT_BUTTONS, REPORT_ROTATION, REPORT_TRANSLATION
from teleop.spacenavd import EVENT, UEV_MOTION, UEV_PRESS, UEV_RELEASE


def translation_report(x: int, y: int, z: int) -> bytes:
    """Report id 1 of the older (split) layout: 7 bytes."""
    return bytes([REPORT_TRANSLATION]) + struct.pack("<3h", x, y, z)


def rotation_report(rx: int, ry: int, rz: int) -> bytes:
    """Report id 2 of the older (split) layout: 7 bytes."""
    return bytes([REPORT_ROTATION]) + struct.pack("<3h", rx, ry, rz)


def combined_report(axes: tuple[int, ...]) -> bytes:
    """Report id 1 of the newer layout: all six axes, 13 bytes."""
    return bytes([REPORT_TRANSLATION]) + struct.pack("<6h", *axes)


def buttons_report(mask: int, nbytes: int = 2) -> bytes:
    """Report id 3: the button mask in ``nbytes`` little-endian bytes."""
    return bytes([REPORT_BUTTONS]) + int(mask).to_bytes(nbytes, "little")


def split_reports(axes: tuple[int, ...]) -> list[bytes]:
    """The two reports an older device sends for one six-axis reading."""
    return [translation_report(*axes[:3]), rotation_report(*axes[3:])]


class HidrawFifo:
    """A FIFO standing in for ``/dev/hidrawN`` at ``path``, written in packet mode."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._fd: int | None = None

    def plug(self, timeout: float = 60.0) -> None:
        """Create the node and open the writer once a reader has opened it (bounded by ``timeout`` [s])."""
        if not self.path.exists():
            os.mkfifo(self.path)
        deadline = time.monotonic() + timeout
        while True:
            try:  # non-blocking open fails with ENXIO until a reader exists
                fd = os.open(self.path, os.O_WRONLY | os.O_NONBLOCK)
                break
            except OSError as exc:
                if time.monotonic() > deadline:
                    raise DeviceError(f"no reader opened {self.path} within {timeout} s") from exc
                time.sleep(0.005)
        flags = fcntl.fcntl(fd, fcntl.F_GETFL)
        fcntl.fcntl(fd, fcntl.F_SETFL, (flags | os.O_DIRECT) & ~os.O_NONBLOCK)
        self._fd = fd

    def write(self, *reports: bytes) -> None:
        """Write each report as one packet."""
        if self._fd is None:
            raise DeviceError(f"{self.path} is not plugged in")
        for report in reports:
            os.write(self._fd, report)

    def unplug(self) -> None:
        """Close the writer (the reader sees end of file) and remove the node."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)
        self.path.unlink(missing_ok=True)

    close = unplug


class FakeSpacenavd:
    """A spacenavd stand-in on a UNIX socket; every event goes to every connected client."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = str(path)
        self._listener: socket.socket | None = None
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def start(self) -> "FakeSpacenavd":
        Path(self.path).unlink(missing_ok=True)
        listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        listener.bind(self.path)
        listener.listen(4)
        listener.settimeout(0.05)
        self._listener = listener
        self._thread = threading.Thread(target=self._accept, args=(listener,), daemon=True)
        self._thread.start()
        return self

    def _accept(self, listener: socket.socket) -> None:
        while self._listener is listener:
            try:
                conn, _ = listener.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with self._lock:
                if self._listener is listener:
                    self._clients.append(conn)
                else:  # stopped while accepting
                    conn.close()

    def wait_for_client(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._lock:
                if self._clients:
                    return
            time.sleep(0.005)
        raise DeviceError(f"no client connected to {self.path} within {timeout} s")

    def send_raw(self, data: bytes) -> None:
        with self._lock:
            for conn in self._clients:
                conn.sendall(data)

    def motion(self, axes: tuple[int, ...], period_ms: int = 8) -> None:
        """A motion event; ``axes`` in spacenavd's own frame (x right, y up, z away from the user)."""
        self.send_raw(EVENT.pack(UEV_MOTION, *axes, period_ms))

    def button(self, bnum: int, press: bool) -> None:
        self.send_raw(EVENT.pack(UEV_PRESS if press else UEV_RELEASE, bnum, 0, 0, 0, 0, 0, 0))

    def stop(self) -> None:
        """Close every connection and the socket (clients see the daemon go away)."""
        listener, self._listener = self._listener, None
        if listener is not None:
            listener.close()
        with self._lock:  # clients first: they see the loss at once, not after the accept thread ends
            for conn in self._clients:
                conn.close()
            self._clients.clear()
        Path(self.path).unlink(missing_ok=True)
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    close = stop
