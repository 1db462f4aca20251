"""The teleop service for a real SpaceNavigator / SpaceMouse: device input on the teleop keys.

It reads one device (``--device hidraw[:/dev/hidrawN]``, ``spacenavd[:SOCKET]`` or the keyboard,
``keyboard[:TTY]``: arrows, PageUp/PageDown, space and Enter as the cap and buttons; see
:mod:`teleop.device`), maps it with :class:`teleop.mapping.MappingConfig` and publishes,
under the same keys and schemas as the scripted teacher (``source`` = ``device``):

- ``teleop/feedback`` at ``--rate`` Hz with the latest attractor increment [m]
  (``state_seq`` -1: realtime); zero while the device is absent, and a zero message
  at once when it is lost;
- ``teleop/buttons`` on every change of the button mask, with the role event of a newly
  pressed button (``goal``, ``toggle``, ...) or ``none``;
- ``teleop/status`` on connect, loss and reconnect, and every ``--status-period`` s, with
  counters (unknown report ids, short reads, reconnects, ...).

``t`` is the ``t`` of the newest robot ``state`` seen (the robot's clock), or the
monotonic wall clock before any state has arrived.

``--echo`` is the device check: no Zenoh session; one JSON line per device event on
stdout with the mapped ``translation`` [m], ``rotation`` [rad] and ``buttons`` mask.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import threading
import time
from typing import IO

import numpy as np

from ilosa.errors import ConfigError, IlosaError
from teleop.backend import Buttons, Connected, Event, Lost, Motion
from teleop.device import DEFAULT_RETRY_S, Device, make_backend, parse_device_spec
from teleop.keyboard import DEFAULT_HOLD_S, KEYBOARD_SCALE, check_terminal
from teleop.mapping import (MappingConfig, Mapped, button_events, format_axis_map, map_axes, parse_axis_map,
                            parse_button_role)

from .runtime import EXIT_FAILED, Pacer, Plan, service_main
from .session import Node

log = logging.getLogger("ilosa.teleop")


class DeviceAbsent(IlosaError):
    """No input device where the command line said to look."""

NODE_NAME = "teleop"
_ZERO = Mapped(np.zeros(3), np.zeros(3))
#: longest the loop blocks on the device, so a loss or a stop is seen quickly [s]
_MAX_POLL_S = 0.02


class DeviceTeleop:
    """Owns the publishers of one device's feedback, buttons and status."""

    def __init__(self, node: Node, device: Device, cfg: MappingConfig, status_period_s: float = 1.0) -> None:
        self.node, self.device, self.cfg = node, device, cfg
        self.status_period_s = float(status_period_s)
        k = node.keys
        self.feedback = node.sender(k.teleop_feedback, "feedback")
        self.buttons = node.sender(k.teleop_buttons, "buttons", block=True)
        self.status = node.sender(k.teleop_status, "teleop_status", block=True)
        self.mapped = _ZERO
        self.mask = 0
        self.last_buttons_seq = -1
        self._robot_t: float | None = None
        self._lock = threading.Lock()
        node.subscribe(k.state, "state", self._on_state)

    def _on_state(self, _key: str, state: dict) -> None:
        with self._lock:
            self._robot_t = float(state["t"])

    def now(self) -> float:
        with self._lock:
            return self._robot_t if self._robot_t is not None else time.monotonic()

    # -- events ----------------------------------------------------------------------------------
    def handle(self, event: Event) -> None:
        if isinstance(event, Motion):
            self.mapped = map_axes(event.axes, self.cfg)
        elif isinstance(event, Buttons):
            self._set_mask(event.mask)
        elif isinstance(event, Connected):
            self.send_status()
        elif isinstance(event, Lost):
            self.mapped = _ZERO
            self._set_mask(0)
            self.send_feedback()  # zero at once, not at the next tick
            self.send_status()

    def _set_mask(self, mask: int) -> None:
        if mask == self.mask:
            return
        events = button_events(self.mask, mask, self.cfg) or ("none",)
        self.mask = mask
        for name in events:
            self.last_buttons_seq = self.buttons.send(
                {"t": self.now(), "state_seq": -1, "buttons": mask, "event": name, "source": "device"})
            if name != "none":
                log.info("button event %s (mask %#x)", name, mask)

    # -- messages --------------------------------------------------------------------------------
    def send_feedback(self) -> None:
        self.feedback.send({"t": self.now(), "state_seq": -1, "translation": self.mapped.translation,
                            "rotation": self.mapped.rotation, "source": "device",
                            "buttons_seq": self.last_buttons_seq})

    def send_status(self, detail: str | None = None) -> None:
        self.status.send({"t": self.now(), "device": self.device.name, "connected": self.device.connected,
                          "detail": (detail or self.device.detail)[:256], "counters": self.device.counters()})

    def run(self, stop: threading.Event) -> None:
        """Poll the device and publish until ``stop`` is set: feedback every period, status every status period."""
        pacer = Pacer(self.cfg.period)
        next_status = time.monotonic()
        self.send_status()
        while not stop.is_set():
            wait = min(pacer.remaining(), next_status - time.monotonic())
            for event in self.device.poll(min(max(wait, 0.0), _MAX_POLL_S)):
                self.handle(event)
            if pacer.remaining() <= 0:
                self.send_feedback()
                pacer.advance()  # fell behind: the schedule restarts from now, no backlog
            now = time.monotonic()
            if now >= next_status:
                self.send_status()
                next_status = now + self.status_period_s
        self.mapped = _ZERO
        self.send_feedback()
        self.device.close()
        self.send_status("stopped")


class _Quiet(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return False


def first_contact(device: Device) -> list[Event]:
    """Try the device once, without the retry warning; DeviceAbsent (one line: what was looked for) if absent."""
    quiet = _Quiet()
    dev_log = logging.getLogger(Device.__module__)
    dev_log.addFilter(quiet)
    try:
        events = device.poll(0.0)
    finally:
        dev_log.removeFilter(quiet)
    if not device.connected:
        reason = device.detail.removeprefix("absent: ")
        raise DeviceAbsent(f"no SpaceNavigator found ({reason}); plug one in, or add --wait to wait for it")
    return events


def echo(device: Device, cfg: MappingConfig, stop: threading.Event, out: IO[str], count: int = 0,
         wait: bool = True) -> int:
    """The device check: one JSON line per device event on ``out`` until ``stop`` (or ``count`` lines).

    ``wait`` False: DeviceAbsent at once when no device is there (else it waits to be plugged in).
    """
    mapped, mask, lines, started = _ZERO, 0, 0, time.monotonic()
    pending = [] if wait else first_contact(device)
    while not stop.is_set() and (count <= 0 or lines < count):
        events, pending = pending or device.poll(0.05), []
        for event in events:
            line: dict = {"event": type(event).__name__.lower(), "t": round(time.monotonic() - started, 4)}
            if isinstance(event, Motion):
                mapped = map_axes(event.axes, cfg)
                line["raw"] = list(event.axes)
            elif isinstance(event, Buttons):
                line["roles"] = list(button_events(mask, event.mask, cfg))
                mask = event.mask
            elif isinstance(event, Lost):
                mapped, mask = _ZERO, 0
            if isinstance(event, (Connected, Lost)):
                line["detail"] = event.detail
            line.update(translation=mapped.translation.tolist(), rotation=mapped.rotation.tolist(), buttons=mask)
            out.write(json.dumps(line) + "\n")
            out.flush()
            lines += 1
            if 0 < count <= lines:
                break
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The device's own options (the session options are the template's)."""
    d = MappingConfig()
    g = parser.add_argument_group("SpaceNavigator (ilosa teleop --device SPEC)")
    g.add_argument("--device", default="hidraw", metavar="SPEC",
                   help="hidraw, hidraw:/dev/hidrawN, spacenavd, spacenavd:SOCKET, keyboard (this terminal) "
                        "or keyboard:/dev/pts/N (default: %(default)s)")
    g.add_argument("--key-hold", type=float, default=DEFAULT_HOLD_S, metavar="S",
                   help="keyboard: how long a key press deflects its axis [s] (default: %(default)s)")
    g.add_argument("--echo", action="store_true",
                   help="device check: print one JSON line per device event, no Zenoh; exits 1 at once when "
                        "no device is found, unless --wait")
    g.add_argument("--wait", action="store_true", help="with --echo: wait for a device to be plugged in")
    g.add_argument("--count", type=int, default=0, metavar="N", help="with --echo: stop after N lines (default: 0, no limit)")
    g.add_argument("--rate", type=float, default=d.rate_hz, metavar="HZ", help="feedback rate [Hz] (default: %(default)s)")
    g.add_argument("--full-scale", type=float, default=d.full_scale, metavar="COUNTS",
                   help="raw device count of a full deflection (default: %(default)s)")
    g.add_argument("--dead-band", type=float, default=d.dead_band, metavar="FRACTION",
                   help="dead band on the axis normalised to [-1, 1] (default: %(default)s)")
    g.add_argument("--scale", type=float, default=None, metavar="M",
                   help=f"attractor increment at full deflection [m], that is per feedback message (default: "
                        f"{d.translation_scale:g}; {KEYBOARD_SCALE:g} for the keyboard, which has no half deflection)")
    g.add_argument("--rotation-scale", type=float, default=d.rotation_scale, metavar="RAD",
                   help="rotation at full deflection [rad] (default: %(default)s)")
    g.add_argument("--axis-map", default=format_axis_map(d.axis_map, d.axis_signs), metavar="SPEC",
                   help="signed device axis for robot x,y,z,rx,ry,rz (default: %(default)s)")
    g.add_argument("--button", action="append", default=None, metavar="INDEX=EVENT",
                   help="button role, 0-based index (repeatable; default: 0=goal 1=toggle)")
    g.add_argument("--status-period", type=float, default=1.0, metavar="S",
                   help="status message period [s] (default: %(default)s)")
    g.add_argument("--retry", type=float, default=DEFAULT_RETRY_S, metavar="S",
                   help="time between attempts to open an absent device [s] (default: %(default)s)")
    g.add_argument("--sysfs-root", default="/sys", metavar="DIR",
                   help="sysfs root for hidraw discovery (default: %(default)s)")
    g.add_argument("--dev-root", default="/dev", metavar="DIR", help="directory of hidraw nodes (default: %(default)s)")


def mapping_from_args(args: argparse.Namespace) -> MappingConfig:
    """The MappingConfig the command line asks for (ConfigError on a bad value)."""
    axis_map, axis_signs = parse_axis_map(args.axis_map)
    roles = tuple(parse_button_role(b) for b in args.button) if args.button else MappingConfig().button_roles
    scale = args.scale
    if scale is None:
        scale = KEYBOARD_SCALE if str(getattr(args, "device", "")).startswith("keyboard") \
            else MappingConfig().translation_scale
    return MappingConfig(axis_map=axis_map, axis_signs=axis_signs, full_scale=args.full_scale,
                         dead_band=args.dead_band, translation_scale=scale,
                         rotation_scale=args.rotation_scale, button_roles=roles, rate_hz=args.rate)


def prepare(args: argparse.Namespace, stop: threading.Event) -> Plan | int:
    cfg = mapping_from_args(args)
    if args.status_period <= 0:
        raise ConfigError(f"--status-period={args.status_period} must be > 0")
    if args.count < 0:
        raise ConfigError(f"--count={args.count} must be >= 0")
    spec = parse_device_spec(args.device)
    if spec.kind == "keyboard":
        check_terminal(spec.path)
    backend = make_backend(spec, args.sysfs_root, args.dev_root, cfg, args.key_hold)
    device = Device(backend, retry_s=args.retry, wait=stop.wait)
    if args.echo:
        try:
            return echo(device, cfg, stop, sys.stdout, args.count, wait=args.wait)
        except DeviceAbsent as exc:
            log.error("%s", exc)
            return EXIT_FAILED
        finally:
            device.close()
    return Plan(lambda node: DeviceTeleop(node, device, cfg, args.status_period),
                banner=f"teleop up: {device.name}, {cfg.rate_hz:.0f} Hz, axis map {args.axis_map}",
                linger_s=0.1, finish=lambda _service: device.close())


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name=NODE_NAME, prog="ilosa teleop", doc=__doc__,
                        add_arguments=add_arguments, prepare=prepare)


if __name__ == "__main__":
    raise SystemExit(main())
