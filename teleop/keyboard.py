"""The keyboard as a SpaceNavigator: a terminal read key by key, giving the same events as the device.

Keys, in the robot base frame (standing behind the robot, looking along its +x)::

    Up / Down          +x / -x   (away from you / toward you)
    Left / Right       +y / -y
    PageUp / PageDown  +z / -z
    space              button 0  (goal, by the default roles)
    Enter              button 1  (toggle: record -> train -> execute -> stop)

A key press is a full deflection of that axis, so each feedback message carries the configured
increment (``MappingConfig.translation_scale``) on it. A keyboard has no half deflection, so
``ilosa teleop --device keyboard`` defaults to :data:`KEYBOARD_SCALE` (2 mm a message) where a
SpaceNavigator defaults to 0.04 m: held, a key moves the attractor ``scale * rate`` (2 mm × 20 Hz =
4 cm/s); a tap, shorter than the hold time, is ``hold_s * rate`` messages (2 at 0.1 s and 20 Hz: 4 mm; at
most one more when the tap straddles a message). ``--scale`` changes the step, the printed key map says
it (:func:`key_map`). A terminal reports presses, not releases: the deflection lasts until no press of that
key has come for ``hold_s`` seconds (a held key repeats at the terminal's autorepeat rate, so it stays
deflected after the first autorepeat delay). A button key is a press and a release at once.

The events are those of :mod:`teleop.backend`, in the **HID frame** and in raw counts, as a
SpaceNavigator's would be: the robot-frame deflection ``r`` goes back through the mapping's
axis map and signs (``u[axis_map[i]] = sign_i * r_i``, counts ``= u * full_scale``), so that
:func:`teleop.mapping.map_axes` gives back exactly ``r * translation_scale`` and the service that
publishes a device publishes the keyboard unchanged (``source: device``, same rate and schema).

The terminal is put in non-canonical mode without echo (byte by byte; signals stay on, so Ctrl-C
stops the service) and restored on close. :class:`KeyState` is the part without a terminal, for
other key sources (the MuJoCo viewer's key callback).
"""

from __future__ import annotations

import errno
import math
import os
import select
import sys
import termios
import time
from typing import Callable

from .backend import N_AXES, Backend, Buttons, DeviceError, DeviceLost, Event, Motion
from .mapping import MappingConfig

#: key name -> (robot axis index, direction)
AXIS_KEYS = {"up": (0, 1), "down": (0, -1), "left": (1, 1), "right": (1, -1), "pageup": (2, 1), "pagedown": (2, -1)}
#: key name -> button index
BUTTON_KEYS = {"space": 0, "enter": 1, "g": 2}
KEY_MAP = """keyboard teleop keys (robot base frame, standing behind the robot):
  Up/Down     +x/-x (away/toward)    Left/Right  +y/-y    PageUp/PageDown  +z/-z
  space       button 0 (goal)        Enter       button 1 (toggle: record, train, execute, stop)
  g           button 2 (gripper: open/close the hand; while executing a learned gripper, correct it)
  Ctrl-C      quit"""
#: default time a key press deflects its axis without another press of it [s]
DEFAULT_HOLD_S = 0.1
#: the keyboard's default attractor increment per feedback message [m] (a SpaceNavigator's is 0.04 m at full
#: deflection, which a keyboard always gives: 8 cm for a tap)
KEYBOARD_SCALE = 0.002


def key_map(cfg: MappingConfig, hold_s: float = DEFAULT_HOLD_S) -> str:
    """The key map with the step a key makes under ``cfg`` (printed when the keyboard opens)."""
    step_mm, taps = 1000.0 * cfg.translation_scale, max(1, round(hold_s * cfg.rate_hz))
    return (f"{KEY_MAP}\n  a held key moves the attractor {step_mm:g} mm a message at {cfg.rate_hz:g} Hz "
            f"({100.0 * cfg.translation_scale * cfg.rate_hz:g} cm/s); a tap is {taps} message(s), "
            f"{taps * step_mm:g} mm (--scale M sets the step)")

#: terminal input sequences (xterm, VT100 and the Linux console) -> key name
SEQUENCES = {
    b"\x1b[A": "up", b"\x1b[B": "down", b"\x1b[C": "right", b"\x1b[D": "left",
    b"\x1bOA": "up", b"\x1bOB": "down", b"\x1bOC": "right", b"\x1bOD": "left",
    b"\x1b[5~": "pageup", b"\x1b[6~": "pagedown",
    b" ": "space", b"\r": "enter", b"\n": "enter", b"g": "g",
}
_PREFIXES = {seq[:i] for seq in SEQUENCES for i in range(1, len(seq))}


class TerminalDecoder:
    """Bytes from a terminal -> key names; keeps an incomplete escape sequence for the next call."""

    def __init__(self) -> None:
        self._buf = b""
        self.skipped = 0

    def feed(self, data: bytes) -> list[str]:
        buf, keys = self._buf + data, []
        while buf:
            for n in (4, 3, 1):
                if buf[:n] in SEQUENCES:
                    keys.append(SEQUENCES[buf[:n]])
                    buf = buf[n:]
                    break
            else:
                if buf in _PREFIXES:  # the rest of the sequence has not arrived yet
                    break
                self.skipped += 1  # a key without a role (or an unknown sequence): one byte dropped
                buf = buf[1:]
        self._buf = buf
        return keys


def to_hid_counts(deflection: tuple[int, ...], cfg: MappingConfig) -> tuple[int, ...]:
    """Robot-frame deflection (6,) in {-1, 0, 1} -> HID-frame raw counts that map back to it."""
    full = int(math.ceil(cfg.full_scale))
    u = [0] * N_AXES
    for i, r in enumerate(deflection):
        u[cfg.axis_map[i]] = cfg.axis_signs[i] * r * full
    return tuple(u)


class KeyState:
    """Key presses -> device events (:class:`Motion` in HID counts, :class:`Buttons`), with the hold time."""

    def __init__(self, cfg: MappingConfig = MappingConfig(), hold_s: float = DEFAULT_HOLD_S) -> None:
        if not (math.isfinite(hold_s) and 0.0 < hold_s <= 10.0):
            raise DeviceError(f"key hold time {hold_s!r} s must be in (0, 10]")
        self.cfg, self.hold_s = cfg, float(hold_s)
        self._pressed: dict[int, tuple[int, float]] = {}  # robot axis -> (direction, time of last press)

    def deflection(self) -> tuple[int, ...]:
        r = [0] * N_AXES
        for axis, (direction, _t) in self._pressed.items():
            r[axis] = direction
        return tuple(r)

    def press(self, key: str, now: float) -> list[Event]:
        """Events of one key press at ``now`` [s] (an unknown key gives none)."""
        if key in BUTTON_KEYS:
            return [Buttons(1 << BUTTON_KEYS[key]), Buttons(0)]
        if key not in AXIS_KEYS:
            return []
        axis, direction = AXIS_KEYS[key]
        before = self.deflection()
        self._pressed[axis] = (direction, now)
        after = self.deflection()
        return [] if after == before else [Motion(to_hid_counts(after, self.cfg))]

    def expire(self, now: float) -> list[Event]:
        """Release the keys not pressed again within ``hold_s``; a Motion if that changed the deflection."""
        gone = [a for a, (_d, t) in self._pressed.items() if now - t >= self.hold_s]
        for a in gone:
            del self._pressed[a]
        return [Motion(to_hid_counts(self.deflection(), self.cfg))] if gone else []

    def next_expiry(self) -> float:
        """When the next held key is released [s], or inf."""
        return min((t + self.hold_s for _d, t in self._pressed.values()), default=math.inf)

    def clear(self) -> None:
        self._pressed.clear()


def check_terminal(path: str | None) -> None:
    """DeviceError unless ``path`` (None: stdin) is a terminal now: a keyboard is not hot-plugged, so a missing
    one is an error at start, not a device to wait for."""
    try:
        if path:
            fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
            try:
                ok = os.isatty(fd)
            finally:
                os.close(fd)
        else:
            ok = os.isatty(sys.stdin.fileno())
    except (OSError, ValueError) as exc:
        raise DeviceError(f"cannot open terminal {path or 'stdin'}: {getattr(exc, 'strerror', None) or exc}") from None
    if not ok:
        raise DeviceError(f"{path or 'stdin'} is not a terminal: the keyboard device reads one "
                          "(run 'ilosa teleop --device keyboard' in a terminal)")


class KeyboardBackend(Backend):
    """A terminal as a device: ``path`` a tty (e.g. ``/dev/pts/3``), or None for this process's stdin."""

    def __init__(self, path: str | None = None, cfg: MappingConfig = MappingConfig(),
                 hold_s: float = DEFAULT_HOLD_S, clock: Callable[[], float] = time.monotonic,
                 announce: bool = True) -> None:
        self.path = path
        self.name = f"keyboard:{path}" if path else "keyboard"
        self.keys = KeyState(cfg, hold_s)
        self._clock = clock
        self._announce = announce
        self._fd: int | None = None
        self._owned = False
        self._saved: list | None = None
        self._decoder = TerminalDecoder()

    def open(self) -> str:
        try:
            if self.path:
                fd, owned = os.open(self.path, os.O_RDWR | os.O_NOCTTY), True
            else:
                fd, owned = sys.stdin.fileno(), False
        except (OSError, ValueError) as exc:
            raise DeviceError(f"cannot open terminal {self.path or 'stdin'}: {exc}") from None
        if not os.isatty(fd):
            if owned:
                os.close(fd)
            raise DeviceError(f"{self.path or 'stdin'} is not a terminal: the keyboard device reads one "
                              "(run 'ilosa teleop --device keyboard' in a terminal)")
        saved = termios.tcgetattr(fd)
        mode = termios.tcgetattr(fd)
        mode[3] &= ~(termios.ICANON | termios.ECHO)  # lflags: byte by byte, no echo; ISIG kept
        mode[6][termios.VMIN], mode[6][termios.VTIME] = 0, 0
        termios.tcsetattr(fd, termios.TCSANOW, mode)
        self._fd, self._owned, self._saved = fd, owned, saved
        self._decoder = TerminalDecoder()
        self.keys.clear()
        if self._announce:
            text = key_map(self.keys.cfg, self.keys.hold_s) + "\n"
            try:
                os.write(fd, text.encode()) if owned else (sys.stderr.write(text), sys.stderr.flush())
            except OSError:
                pass
        return f"keyboard on {self.path or 'stdin'} (hold {self.keys.hold_s:g} s per key press)"

    def read(self, timeout: float) -> list[Event]:
        if self._fd is None:
            raise DeviceLost(f"{self.name} is not open")
        now = self._clock()
        events = self.keys.expire(now)
        if events:
            return events
        wait = max(0.0, min(timeout, self.keys.next_expiry() - now))
        try:
            ready, _, _ = select.select([self._fd], [], [], wait)
            data = os.read(self._fd, 256) if ready else None
        except OSError as exc:
            if exc.errno == errno.EINTR:
                return []
            self.close()
            raise DeviceLost(f"{self.name}: {exc}") from None
        if data is None:
            return self.keys.expire(self._clock())
        if data == b"":
            self.close()
            raise DeviceLost(f"{self.name}: the terminal closed")
        now = self._clock()
        for key in self._decoder.feed(data):
            events += self.keys.press(key, now)
        return events

    def close(self) -> None:
        fd, self._fd = self._fd, None
        if fd is None:
            return
        try:
            if self._saved is not None:
                termios.tcsetattr(fd, termios.TCSANOW, self._saved)
        except termios.error:
            pass
        if self._owned:
            os.close(fd)

    @property
    def is_open(self) -> bool:
        return self._fd is not None

    def counters(self) -> dict[str, int]:
        return {"keys_without_role": self._decoder.skipped}
