"""The Franka Hand over FCI: pylibfranka's ``Gripper`` on a thread of its own, never in the torque loop.

libfranka's gripper commands block until the fingers have finished (``homing``, ``move``, ``grasp``; ``stop``
interrupts them), and its ``read_once`` is a network round trip: none of that may run in the 1 kHz torque
callback. :class:`HandLink` owns one ``pylibfranka.Gripper`` on its own thread:

- at start it connects (FCI port 1338 of the robot's address) and, unless told not to, homes the fingers;
- :meth:`HandLink.command` hands it the newest target (``width`` [m], ``grasp``) and returns at once; the thread
  carries out the newest target when the previous command has finished (a target given meanwhile replaces any
  not yet started: latest wins, as the ``impedance`` command does). ``grasp`` true is ``Gripper.grasp(width,
  speed, force, epsilon_inner, epsilon_outer)`` with ε_outer up to the whole stroke, so a grasp succeeds on any
  object at most ``epsilon_inner`` narrower than the width asked; false is ``Gripper.move(width, speed)``;
- between commands it reads the state (``read_once``) every ``1 / read_hz`` s: :attr:`HandLink.width` [m] and
  :attr:`HandLink.grasped` are the newest (None before the first read);
- a libfranka exception (``CommandException``, ``NetworkException``) stops the link and is kept as
  :attr:`HandLink.fault`, one line naming the command; the franka backend (``--gripper``) then holds the arm as
  ``plant_fault`` with that detail, latched while it lasts.

The speed is clipped to the hand's 0.05 m/s a finger, the force to its 70 N continuous rating (Franka Hand
data as franky-sim 1.0.4 restates them, ``franky_sim/constants.py``; libfranka's own arguments are in m/s and
N, ``pylibfranka.Gripper.grasp``).

Tested against franky-sim 1.0.4's gripper server (``franky_sim/franka_gripper_server.py``, port 1338 beside the
robot's 1337, libfranka's gripper protocol: homing, move, grasp, stop and the 32-byte ``GripperState``), reached
through pylibfranka itself.
"""

from __future__ import annotations

import logging
import math
import threading
from dataclasses import dataclass
from typing import Any, Callable

from ilosa.errors import ConfigError

log = logging.getLogger("ilosa.franka.gripper")

#: the Franka Hand's stroke [m], finger speed limit [m/s] and continuous grasp force [N]
MAX_WIDTH = 0.08
MAX_SPEED = 0.05
MAX_FORCE = 70.0


@dataclass(frozen=True)
class HandConfig:
    """speed [m/s] (≤ 0.05), force [N] (≤ 70), epsilon_inner [m] of a grasp, read_hz [Hz] of the state reads,
    homing at start."""

    speed: float = MAX_SPEED
    force: float = 40.0
    epsilon_inner: float = 0.005
    read_hz: float = 10.0
    homing: bool = True

    def __post_init__(self) -> None:
        for name, hi in (("speed", MAX_SPEED), ("force", MAX_FORCE), ("epsilon_inner", MAX_WIDTH), ("read_hz", 1000.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 < v <= hi:
                raise ConfigError(f"HandConfig.{name} must be in (0, {hi}], got {v!r}")
        if not isinstance(self.homing, bool):
            raise ConfigError(f"HandConfig.homing must be true or false, got {self.homing!r}")


class HandLink:
    """One Franka Hand at ``host`` (see the module docstring). ``connect(host)`` makes the gripper object
    (default ``pylibfranka.Gripper``)."""

    def __init__(self, host: str, config: HandConfig = HandConfig(),
                 connect: Callable[[str], Any] | None = None) -> None:
        self.host, self.cfg = host, config
        self._connect = connect
        self._lock = threading.Condition()
        self._target: tuple[float, bool] | None = None
        self._stop = False
        self.width: float | None = None
        self.grasped: bool | None = None
        self.fault: str | None = None
        self.commands_done = 0
        self.ready = threading.Event()  # connected (and homed)
        self._gripper = None
        self._thread = threading.Thread(target=self._run, name="franka-hand", daemon=True)

    def start(self) -> "HandLink":
        self._thread.start()
        return self

    def command(self, width: float, grasp: bool) -> bool:
        """The newest target: ``width`` [m] (clipped into the stroke), ``grasp`` (else a move); False (ignored)
        for a non-finite width or after a fault."""
        if not isinstance(width, (int, float)) or isinstance(width, bool) or not math.isfinite(width) \
                or self.fault is not None:
            return False
        with self._lock:
            self._target = (min(max(float(width), 0.0), MAX_WIDTH), bool(grasp))
            self._lock.notify()
        return True

    def close(self, timeout: float = 5.0) -> None:
        """Stop the thread (and the fingers, best effort)."""
        with self._lock:
            self._stop = True
            self._lock.notify()
        g = self._gripper
        if g is not None:
            try:
                g.stop()
            except Exception as exc:  # noqa: BLE001 (libfranka's exceptions have no common base we can import)
                log.debug("gripper stop on close: %s", exc)
        if self._thread.is_alive():
            self._thread.join(timeout)

    # -- the thread ------------------------------------------------------------------------------------------
    def _run(self) -> None:
        what = "connect"
        try:
            if self._connect is None:
                import pylibfranka

                self._connect = pylibfranka.Gripper
            self._gripper = g = self._connect(self.host)
            if self.cfg.homing:
                what = "homing"
                g.homing()
            self._read(g)
            self.ready.set()
            period = 1.0 / self.cfg.read_hz
            while True:
                with self._lock:
                    if self._target is None and not self._stop:
                        self._lock.wait(period)
                    if self._stop:
                        return
                    target, self._target = self._target, None
                if target is not None:
                    width, grasp = target
                    what = f"{'grasp' if grasp else 'move'} to {width:.4f} m"
                    if grasp:
                        g.grasp(width, self.cfg.speed, self.cfg.force, self.cfg.epsilon_inner, MAX_WIDTH)
                    else:
                        g.move(width, self.cfg.speed)
                    self.commands_done += 1
                what = "read_once"
                self._read(g)
        except Exception as exc:  # noqa: BLE001 (CommandException / NetworkException of pylibfranka)
            self.fault = f"gripper {what} failed: {type(exc).__name__}: {str(exc)[:160]}"
            log.error("%s", self.fault)
        finally:
            self.ready.set()

    def _read(self, g: Any) -> None:
        s = g.read_once()
        self.width, self.grasped = float(s.width), bool(s.is_grasped)
