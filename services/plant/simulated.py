"""The real arms' equilibrium and envelope rules on the simulated arm (``ilosa plant --envelope panda|FILE``).

Pure (numpy only). :class:`SimRules` is what :class:`services.plant.service.PlantService` and the in-process
harness (:mod:`services.experiments.inprocess`) run around :class:`sim_bridge.SimPlant` every tick, so that a
simulated arm obeys the very rules a real one does, from the same objects:

- **the motion envelope** (:mod:`services.plant.envelope`, the Panda's by default): a measured TCP outside the
  workspace box holds ``workspace``, a TCP speed over ``max_tcp_speed`` holds ``speed_limit`` (until the speed is
  at most ``speed_release_fraction`` of it), a joint within
  ``joint_margin`` of its limit or faster than ``joint_speed_fraction`` of its limit holds ``joint_limit``
  (:func:`services.plant.envelope.guard`; the hold latches the last pose measured inside the envelope);
- **the equilibrium** (:mod:`services.plant.equilibrium`): an ``impedance`` attractor is clipped into the
  workspace box and the equilibrium the simulator receives moves from the one it received last towards it by
  at most ``max_equilibrium_speed``·dt [m] and ``max_equilibrium_angular_speed``·dt [rad] per tick of dt [s];
  every hold (a safe hold, or the policy's own ``hold`` mode) is at the pose measured when it began, and the
  ramp out of it starts there; in ``kinesthetic`` mode the equilibrium is the measured pose.

On by default (the plant service's ``--envelope``, default ``panda``; the harness's ``envelope=``), with the
workspace floor of the scene (:func:`scene_envelope`): the Panda's own floor, 5 cm over the mounting plane, is
the project's stand-in for a table it does not know, and it is above the tables the task scenes put their
objects on; a scene knows its table and its tool (``sim_bridge.scenes.base.Scene.workspace_floor``: where the
tool touches the table, less 1 cm), and its floor replaces the robot's. The rest of the box (the reach, x, y and
the top) stays the robot's. ``--envelope off`` (``envelope=None``) runs the simulator's own rules only.

What the simulator receives is the shaped command (:meth:`SimRules.shape`); a hold is
:meth:`SimRules.hold_pose` (``SimPlant.hold(pos, quat)``). The counters (:attr:`SimRules.counts`) say how often
a rule acted: ``ramped`` ticks (the equilibrium sent was not the attractor commanded), ``clipped`` ticks (the
attractor was outside the box) and ``envelope_holds`` (holds entered by the envelope).

A command whose ``attractor_quat`` is None keeps the simulator's orientation target (it is not ramped: there
is nothing to ramp towards).
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from .envelope import Envelope, envelope_for, guard
from .equilibrium import Equilibrium, Pose
from .hold import FORWARD, HoldPolicy, Verdict


def scene_envelope(envelope: Envelope, floor: float | None) -> Envelope:
    """``envelope`` with the workspace floor ``floor`` [m] (a scene's ``workspace_floor``; None: unchanged).

    Only the floor changes: the box's sides and top are the robot's reach (its datasheet). The floor is never
    below the mounting plane (z = 0), which the arm stands on; ConfigError if it is not below the box's top."""
    if floor is None:
        return envelope
    lower = list(envelope.workspace_lower)
    lower[2] = max(0.0, float(floor))
    return envelope.replace({"workspace_lower": tuple(lower)})


class _NoPolicy:
    """The gate of a harness without a hold policy: an envelope hold is this tick's verdict (every tick of a
    lockstep session carries a new command, so a hold policy's transient hold would end on the next one too)."""

    @staticmethod
    def hold(reason: Any, detail: str, _index: int) -> Verdict:
        return Verdict(reason, detail)


class SimRules:
    """The rules of one simulated arm (see the module docstring); ``envelope`` None: the Panda's default; ``eq``:
    the equilibrium to shape with (the plant service's, which its command handler's envelope guard shares; None:
    a new one)."""

    def __init__(self, envelope: Envelope | None = None, eq: Equilibrium | None = None) -> None:
        self.envelope = envelope if envelope is not None else envelope_for("panda")
        env = self.envelope
        self.eq = eq if eq is not None else \
            Equilibrium(env.max_equilibrium_speed, env.max_equilibrium_angular_speed, env.box)
        self.counts = {"ramped": 0, "clipped": 0, "envelope_holds": 0}
        self._holding = False
        self.ramping = False  # the last impedance command shaped has not reached its (clipped) attractor yet

    def check(self, reading: Mapping[str, Any], verdict: Verdict = FORWARD, gate: HoldPolicy | None = None,
              index: int = 0) -> Verdict:
        """This tick's verdict: ``verdict`` (the hold policy's), or the envelope's hold on the measured ``reading``
        (``tcp_pos`` (3,) [m], ``tcp_quat`` (4,), ``q``, ``dq`` (7,), ``twist`` (6,)); reported through ``gate``
        (None: none, the verdict is the envelope's own)."""
        before = self.eq.latched_at_inside
        out = guard(self.envelope, self.eq, gate if gate is not None else _NoPolicy(), verdict, index,
                    reading["tcp_pos"], reading["tcp_quat"], reading["q"], reading["twist"], reading["dq"])
        if self.eq.latched_at_inside and not before:
            self.counts["envelope_holds"] += 1
        return out

    def hold_pose(self, reading: Mapping[str, Any]) -> Pose:
        """The pose of the hold in force: latched at its first tick (the measured pose, or for an envelope hold
        the last pose measured inside the envelope), the same until the hold ends."""
        self._holding = True
        self.ramping = False
        if self.eq.latched_at_inside:
            return self.eq.latch.held
        return self.eq.hold(reading["tcp_pos"], reading["tcp_quat"], reading["q"])

    def shape(self, cmd: Mapping[str, Any], reading: Mapping[str, Any], dt: float) -> dict[str, Any]:
        """The command the simulator receives this tick of ``dt`` [s] for the policy's ``cmd`` (a decoded
        ``impedance`` message), at the measured ``reading``."""
        out = dict(cmd)
        mode = cmd["mode"]
        if mode == "hold":  # the policy's own hold: the simulator latches the pose of its first tick, as here
            self.hold_pose(reading)
            return out
        self._holding = False
        self.ramping = False
        if mode == "kinesthetic":
            self.eq.follow(reading["tcp_pos"], reading["tcp_quat"])
            return out
        attractor = np.asarray(cmd["attractor"], dtype=float)
        clipped = self.envelope.clip(attractor)
        if np.any(clipped != attractor):
            self.counts["clipped"] += 1
        given = cmd["attractor_quat"] is not None
        last = self.eq.last
        quat = (np.asarray(cmd["attractor_quat"], dtype=float) if given else
                (last.quat if last is not None else np.asarray(reading["tcp_quat"], dtype=float)))
        target = self.eq.track(clipped, quat, reading["tcp_pos"], reading["tcp_quat"], dt)
        self.ramping = bool(np.any(target.pos != clipped) or (given and np.any(target.quat != quat)))
        if self.ramping:
            self.counts["ramped"] += 1
        out["attractor"] = target.pos.copy()
        out["attractor_quat"] = target.quat.copy() if given else None
        return out

    @property
    def holding(self) -> bool:
        """A hold is in force (the last tick held)."""
        return self._holding
