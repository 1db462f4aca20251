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
from teleop.keyboard import DEFAULT_HOLD_S
from teleop.mapping import (MappingConfig, Mapped, button_events, format_axis_map, map_axes, parse_axis_map,
                            parse_button_role)

from .session import Node, add_session_arguments, session_options_from_args, setup_logging, stop_on_signals

log = logging.getLogger("ilosa.teleop")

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
        """Poll the device and publish until ``stop`` is set."""
        period = self.cfg.period
        next_feedback = next_status = time.monotonic()
        self.send_status()
        while not stop.is_set():
            wait = min(next_feedback, next_status) - time.monotonic()
            for event in self.device.poll(min(max(wait, 0.0), _MAX_POLL_S)):
                self.handle(event)
            now = time.monotonic()
            if now >= next_feedback:
                self.send_feedback()
                next_feedback += period
                if next_feedback < now:  # fell behind: keep the rate, skip the backlog
                    next_feedback = now + period
            if now >= next_status:
                self.send_status()
                next_status = now + self.status_period_s
        self.mapped = _ZERO
        self.send_feedback()
        self.device.close()
        self.send_status("stopped")


def echo(device: Device, cfg: MappingConfig, stop: threading.Event, out: IO[str], count: int = 0) -> int:
    """The device check: one JSON line per device event on ``out`` until ``stop`` (or ``count`` lines)."""
    mapped, mask, lines, started = _ZERO, 0, 0, time.monotonic()
    while not stop.is_set() and (count <= 0 or lines < count):
        for event in device.poll(0.05):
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
    add_session_arguments(parser)
    d = MappingConfig()
    g = parser.add_argument_group("device teleop")
    g.add_argument("--device", default="hidraw", metavar="SPEC",
                   help="hidraw, hidraw:/dev/hidrawN, spacenavd, spacenavd:SOCKET, keyboard (this terminal) "
                        "or keyboard:/dev/pts/N (default %(default)s)")
    g.add_argument("--key-hold", type=float, default=DEFAULT_HOLD_S, metavar="SECONDS",
                   help="keyboard: how long a key press deflects its axis (default %(default)s)")
    g.add_argument("--echo", action="store_true", help="device check: print one JSON line per device event, no Zenoh")
    g.add_argument("--count", type=int, default=0, metavar="N", help="with --echo: stop after N lines (0: no limit)")
    g.add_argument("--rate", type=float, default=d.rate_hz, help="feedback rate [Hz] (default %(default)s)")
    g.add_argument("--full-scale", type=float, default=d.full_scale, help="raw count of a full deflection (default %(default)s)")
    g.add_argument("--dead-band", type=float, default=d.dead_band, help="dead band on the normalised axis (default %(default)s)")
    g.add_argument("--scale", type=float, default=d.translation_scale,
                   help="attractor increment at full deflection [m] (default %(default)s)")
    g.add_argument("--rotation-scale", type=float, default=d.rotation_scale,
                   help="rotation at full deflection [rad] (default %(default)s)")
    g.add_argument("--axis-map", default=format_axis_map(d.axis_map, d.axis_signs), metavar="SPEC",
                   help="signed device axis for robot x,y,z,rx,ry,rz (default %(default)s)")
    g.add_argument("--button", action="append", default=None, metavar="INDEX=EVENT",
                   help="button role, 0-based index (repeatable; replaces the default 0=goal 1=toggle)")
    g.add_argument("--status-period", type=float, default=1.0, help="status message period [s] (default %(default)s)")
    g.add_argument("--retry", type=float, default=DEFAULT_RETRY_S,
                   help="time between attempts to open an absent device [s] (default %(default)s)")
    g.add_argument("--sysfs-root", default="/sys", help="sysfs root for hidraw discovery (default %(default)s)")
    g.add_argument("--dev-root", default="/dev", help="directory of hidraw nodes (default %(default)s)")
    g.add_argument("--log-level", default="INFO")


def mapping_from_args(args: argparse.Namespace) -> MappingConfig:
    """The MappingConfig the command line asks for (ConfigError on a bad value)."""
    axis_map, axis_signs = parse_axis_map(args.axis_map)
    roles = tuple(parse_button_role(b) for b in args.button) if args.button else MappingConfig().button_roles
    return MappingConfig(axis_map=axis_map, axis_signs=axis_signs, full_scale=args.full_scale,
                         dead_band=args.dead_band, translation_scale=args.scale,
                         rotation_scale=args.rotation_scale, button_roles=roles, rate_hz=args.rate)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ilosa teleop", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    setup_logging(args.log_level)
    stop = threading.Event()
    stop_on_signals(stop)
    try:
        cfg = mapping_from_args(args)
        backend = make_backend(parse_device_spec(args.device), args.sysfs_root, args.dev_root, cfg, args.key_hold)
        device = Device(backend, retry_s=args.retry, wait=stop.wait)
        if args.status_period <= 0:
            raise ConfigError(f"--status-period={args.status_period} must be > 0")
        opts = None if args.echo else session_options_from_args(args)
    except IlosaError as exc:
        log.error("%s", exc)
        return 2
    try:
        if args.echo:
            return echo(device, cfg, stop, sys.stdout, args.count)
        with Node(NODE_NAME, opts, log) as node:
            service = DeviceTeleop(node, device, cfg, args.status_period)
            log.info("teleop up: %s, %.0f Hz, axis map %s", device.name, cfg.rate_hz, args.axis_map)
            service.run(stop)
            time.sleep(0.1)  # let the last messages leave before the session closes
        return 0
    finally:
        device.close()


if __name__ == "__main__":
    raise SystemExit(main())
