"""Robot backends behind one protocol, one hold policy and one registry.

Every plant -- the MuJoCo Panda (``sim``), a real arm through ROS 2 (``ros2``), libfranka
(``franka``) -- is a :class:`~services.plant.protocol.Plant`: it reads its measured state, applies
an impedance command or a compliant hold, performs named actions, advances time (simulation only)
and closes. What is *not* the backend's business is shared:

- :mod:`services.plant.hold` -- the one safe-hold policy and its :class:`HoldReason` vocabulary
  (``not_resumed``, ``policy_lost``, ``command_timeout``, ...). A plant starts in hold and moves
  only after an explicit resume followed by a fresh command; so does a plant whose policy's liveliness
  token went away (``policy_lost`` latches: a router outage that ends does not restart motion).
- :mod:`services.plant.shaping` -- what a *real* arm's controller may receive (the ROS 2 and Franka
  backends): position and orientation bounds of the attractor, every stiffness increase rate-limited
  (translational, rotational, null-space), the hold at the measured pose, and nothing without one.
  The simulator does not shape; it runs the envelope and equilibrium rules below by default (:mod:`.simulated`, ``--envelope``).
- :mod:`services.plant.equilibrium` -- the one hold rule of a real arm: a hold's equilibrium is the
  pose measured when it began, latched until it ends; out of a hold the equilibrium ramps at v_max.
- :mod:`services.plant.envelope` -- the motion envelope per robot (Panda, FR3): equilibrium speed,
  workspace box, TCP speed, joint positions and speeds (``workspace``, ``speed_limit``, ``joint_limit``).
- :mod:`services.plant.simulated` -- the envelope and equilibrium rules on the simulated arm, around
  :class:`sim_bridge.SimPlant`, for the plant service and the in-process harness alike.
- :mod:`services.plant.freshness` -- a real arm's state freshness judged per topic: its own declared and
  measured rate, and its header stamps against an estimated robot clock offset.
- :mod:`services.plant.registry` -- the list of backends (``ilosa plant --backend NAME``); each
  backend module brings its own ``add_arguments(parser)`` and ``run(args) -> int``.

API for a new backend (say ``services/franka/``)::

    class FrankaPlant:                     # satisfies services.plant.protocol.Plant
        scene = "real"; clocks = ("realtime",)
        time: float                        # robot time now [s] (a property)
        def reading(self) -> dict | None   # state-message fields (+ "age" [s]), None before the first sample
        def command(self, cmd) -> bool     # a decoded ``impedance`` message; False: refused
        def hold(self) -> None             # compliant hold at the pose of its start, never refused
        def actions(self) -> tuple[str, ...]
        def act(self, name, request) -> str | None   # the event to publish, or None
        def advance(self, dt) -> None      # real arms: nothing (time passes by itself)
        def close(self) -> None

and one line in :data:`services.plant.registry.BACKENDS` naming a module with
``add_arguments(parser)`` and ``run(args) -> int``. ``services.plant.service.PlantService(node, plant,
PlantConfig(clock="realtime", ...))`` serves any such plant on the wire (state, commands, hold policy,
``plant/ctl/resume``, status and events, send errors caught); the simulator is served by the same class. The shared gate is
``HoldPolicy(HoldConfig(command_timeout_s=..., max_state_age_s=...))``; call ``check(...)`` once per
tick, ``resume(index)`` on ``plant/ctl/resume``, ``latch(HoldReason.SEND_FAILED, why)`` when the
state cannot be sent.
"""

from .hold import HOLD_REASONS, HoldConfig, HoldPolicy, HoldReason, Verdict, reason_code
from .protocol import Plant

__all__ = ["Plant", "HoldPolicy", "HoldConfig", "HoldReason", "HOLD_REASONS", "Verdict", "reason_code"]
