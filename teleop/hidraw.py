"""Linux hidraw backend for 3Dconnexion SpaceNavigator / SpaceMouse devices.

Input reports (little-endian int16 axes, roughly +-350 at full deflection, HID frame:
x right, y toward the user, z down):

=========  =====================  =================================================
report id  bytes (with the id)    content
=========  =====================  =================================================
1          7                      translation x, y, z (SpaceNavigator and older)
1          13                     x, y, z, rx, ry, rz in one report (newer devices)
2          7                      rotation rx, ry, rz (older devices)
3          2 or more              button bit mask, little-endian (bit i = button i)
=========  =====================  =================================================

Each ``read()`` of a hidraw node returns exactly one report. A FIFO standing in for the
node must keep those boundaries: its writer sets ``O_DIRECT`` (Linux packet-mode pipe).
Unknown report ids and reports too short for their id are counted and skipped.

Discovery reads ``<sysfs>/class/hidraw/hidrawN/device/uevent``, whose ``HID_ID`` line is
``bus:vendor:product`` in hex (``HID_ID=0003:0000046D:0000C626`` for a USB SpaceNavigator),
and opens ``<dev>/hidrawN``.
"""

from __future__ import annotations

import errno
import os
import re
import select
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .backend import ZERO_AXES, Backend, Buttons, DeviceError, DeviceLost, Event, Motion

#: Logitech's vendor id, under which the older 3Dconnexion devices were sold
VENDOR_LOGITECH = 0x046D
#: 3Dconnexion's own vendor id (every product under it is a 3Dconnexion device)
VENDOR_3DCONNEXION = 0x256F
#: 3Dconnexion products under the Logitech vendor id (other Logitech products are not ours)
LOGITECH_3DX_PRODUCTS = {
    0xC603: "SpaceMouse Plus XT",
    0xC605: "CadMan",
    0xC606: "SpaceMouse Classic",
    0xC621: "Spaceball 5000",
    0xC623: "Space Traveller",
    0xC625: "Space Pilot",
    0xC626: "SpaceNavigator",
    0xC627: "Space Explorer",
    0xC628: "SpaceNavigator for Notebooks",
    0xC629: "Space Pilot Pro",
    0xC62B: "SpaceMouse Pro",
    0xC640: "NuLOOQ",
}

REPORT_TRANSLATION = 1
REPORT_ROTATION = 2
REPORT_BUTTONS = 3
_LEN_SPLIT = 1 + 6    # id + three int16
_LEN_COMBINED = 1 + 12  # id + six int16
_MAX_BUTTON_BYTES = 4  # the wire carries a 32-bit mask
_READ_SIZE = 256       # larger than any report of these devices [bytes]
_THREE = struct.Struct("<3h")
_SIX = struct.Struct("<6h")
_HID_ID = re.compile(r"^([0-9A-Fa-f]{1,8}):([0-9A-Fa-f]{1,8}):([0-9A-Fa-f]{1,8})$")


def is_3dconnexion(vendor: int, product: int) -> bool:
    """True for a 3Dconnexion 6-DoF device's USB/Bluetooth vendor and product id."""
    return vendor == VENDOR_3DCONNEXION or (vendor == VENDOR_LOGITECH and product in LOGITECH_3DX_PRODUCTS)


def parse_uevent(text: str) -> dict[str, str]:
    """``KEY=value`` lines of a sysfs uevent file as a dict (other lines ignored)."""
    out = {}
    for line in text.splitlines():
        key, sep, value = line.partition("=")
        if sep:
            out[key.strip()] = value.strip()
    return out


def parse_hid_id(value: str) -> tuple[int, int, int]:
    """``0003:0000046D:0000C626`` -> (bus, vendor, product); DeviceError when malformed."""
    m = _HID_ID.match(value.strip())
    if not m:
        raise DeviceError(f"HID_ID {value!r} is not bus:vendor:product in hex")
    return tuple(int(g, 16) for g in m.groups())  # type: ignore[return-value]


@dataclass(frozen=True)
class HidrawInfo:
    """A discovered hidraw node: its device path, HID name and ids."""

    path: str
    name: str
    vendor: int
    product: int


def discover(sysfs_root: str | os.PathLike = "/sys", dev_root: str | os.PathLike = "/dev") -> list[HidrawInfo]:
    """Every 3Dconnexion hidraw node, ordered by node number (unreadable entries skipped)."""
    found = []
    for uevent in Path(sysfs_root).glob("class/hidraw/hidraw*/device/uevent"):
        node = uevent.parent.parent.name
        try:
            fields = parse_uevent(uevent.read_text(errors="replace"))
            _bus, vendor, product = parse_hid_id(fields.get("HID_ID", ""))
        except (OSError, DeviceError):
            continue
        if is_3dconnexion(vendor, product):
            found.append(HidrawInfo(str(Path(dev_root) / node), fields.get("HID_NAME", ""), vendor, product))

    def number(info: HidrawInfo) -> tuple[int, str]:
        digits = re.sub(r"\D", "", Path(info.path).name)
        return (int(digits) if digits else 0, info.path)

    return sorted(found, key=number)


class ReportParser:
    """Decodes input reports into events, keeping the latest value of every axis.

    Older devices send translation and rotation in separate reports, so each report
    updates part of the six axes and the emitted :class:`Motion` carries all six.
    """

    def __init__(self) -> None:
        self.axes = list(ZERO_AXES)
        self.unknown_report_ids = 0
        self.short_reads = 0
        self.reports = 0

    def reset(self) -> None:
        """Forget the deflection (after a loss): every axis back to zero."""
        self.axes = list(ZERO_AXES)

    def feed(self, report: bytes) -> list[Event]:
        """Decode one report; an unknown id or a short report gives no event and is counted."""
        if not report:
            return []
        rid, n = report[0], len(report)
        if rid == REPORT_TRANSLATION:
            if n >= _LEN_COMBINED:
                self.axes[:] = _SIX.unpack_from(report, 1)
            elif n >= _LEN_SPLIT:
                self.axes[0:3] = _THREE.unpack_from(report, 1)
            else:
                self.short_reads += 1
                return []
        elif rid == REPORT_ROTATION:
            if n < _LEN_SPLIT:
                self.short_reads += 1
                return []
            self.axes[3:6] = _THREE.unpack_from(report, 1)
        elif rid == REPORT_BUTTONS:
            if n < 2:
                self.short_reads += 1
                return []
            self.reports += 1
            return [Buttons(int.from_bytes(report[1:1 + _MAX_BUTTON_BYTES], "little"))]
        else:
            self.unknown_report_ids += 1
            return []
        self.reports += 1
        return [Motion(tuple(self.axes))]


class HidrawBackend(Backend):
    """Reads a hidraw node (or a packet-mode FIFO, or an open file object).

    source: a path such as ``/dev/hidraw3``, an object with ``fileno()``, or None to
    discover the first 3Dconnexion node under ``sysfs_root`` (looked up again on every
    :meth:`open`, so a device that comes back under another number is found).
    """

    def __init__(self, source: str | os.PathLike | Any | None = None,
                 sysfs_root: str | os.PathLike = "/sys", dev_root: str | os.PathLike = "/dev") -> None:
        self._source = source
        self._sysfs_root = sysfs_root
        self._dev_root = dev_root
        self._fd: int | None = None
        self._owns_fd = False
        self._used_file = False
        self.parser = ReportParser()
        self.path = os.fspath(source) if isinstance(source, (str, os.PathLike)) else None
        self.name = f"hidraw:{self.path}" if self.path else ("hidraw" if source is None else "hidraw:<file>")

    @property
    def is_open(self) -> bool:
        return self._fd is not None

    def open(self) -> str:
        if self._fd is not None:
            return f"{self.name} already open"
        self.parser.reset()
        if self._source is not None and not isinstance(self._source, (str, os.PathLike)):
            if self._used_file:
                raise DeviceError(f"{self.name}: a file object cannot be reopened after it was lost")
            self._fd, self._owns_fd, self._used_file = self._source.fileno(), False, True
            return "opened the given file"
        detail = ""
        path = self.path
        if self._source is None:
            found = discover(self._sysfs_root, self._dev_root)
            if not found:
                raise DeviceError(f"no 3Dconnexion hidraw device under {self._sysfs_root}/class/hidraw")
            path = found[0].path
            detail = f" ({found[0].name or 'unnamed'}, {found[0].vendor:04x}:{found[0].product:04x})"
        try:
            self._fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)  # type: ignore[arg-type]
        except OSError as exc:
            raise DeviceError(f"cannot open {path}: {exc.strerror}") from None
        self._owns_fd = True
        self.path = path
        return f"opened {path}{detail}"

    def read(self, timeout: float) -> list[Event]:
        if self._fd is None:
            raise DeviceLost(f"{self.name} is not open")
        try:
            ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout))
        except (OSError, ValueError) as exc:
            self._lose()
            raise DeviceLost(f"{self.name}: {exc}") from None
        events: list[Event] = []
        if not ready:
            return events
        for _ in range(64):  # drain what is queued, one report a read
            try:
                report = os.read(self._fd, _READ_SIZE)
            except BlockingIOError:
                break
            except OSError as exc:  # ENODEV / EIO: unplugged
                self._lose()
                reason = errno.errorcode.get(exc.errno or 0, str(exc.errno))
                raise DeviceLost(f"{self.name}: read failed ({reason}: {exc.strerror})") from None
            if not report:  # EOF: the writer end closed (a FIFO), or the node went away
                self._lose()
                raise DeviceLost(f"{self.name}: end of file (unplugged)")
            events.extend(self.parser.feed(report))
        return events

    def _lose(self) -> None:
        self.close()
        self.parser.reset()

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None and self._owns_fd:
            try:
                os.close(fd)
            except OSError:
                pass

    def counters(self) -> dict[str, int]:
        return {"unknown_report_ids": self.parser.unknown_report_ids,
                "short_reads": self.parser.short_reads, "reports": self.parser.reports}

