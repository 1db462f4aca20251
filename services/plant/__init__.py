"""Robot backends behind one hold policy, one set of rules and one registry.

Three plants: the MuJoCo Panda (``sim``), a real arm through ROS 2 (``ros2``), libfranka (``franka``).
The simulator is a :class:`~services.plant.protocol.Plant` (with the :class:`~services.plant.protocol.SimExtras`
of a simulator) served by :class:`services.plant.service.PlantService`; each real arm owns an
:class:`services.plant.arm.ArmService`, which holds what real arms share. What is *not* a backend's business:

- :mod:`services.plant.service` -- the plant service of a :class:`Plant` (the simulator's): ``state``,
  commands, the hold policy, ``plant/ctl/resume``, status and events, the ``realtime`` and ``lockstep`` clocks;
  :mod:`services.plant.sim` its command line, :mod:`services.plant.viewer` its ``--viewer``.
- :mod:`services.plant.arm` -- what every real arm shares: the command ingress (decoded, numbered, stamped
  in robot time), the policy's liveliness, ``plant/ctl/resume`` and its refusals, the fault latch, the
  shaping state, state, status, events and send errors.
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

A new real arm (say a fourth backend ``services/ur/``) writes its transport and its tick::

    class URBackend:
        def __init__(self, opts, cfg):
            self.node = Node("plant", opts, log, alive=False)
            self.arm = ArmService(self.node, log=log, clock=robot_time, hold=HoldConfig(...), limits=...,
                                  envelope=..., rotational=..., status_hz=..., hold_only=cfg.hold_only)
            self.node.declare_alive()
        def tick(self):                        # once a period, on one thread
            latest = self.arm.take()           # command, its robot-time arrival, index, liveliness, resume
            self.arm.latch_fault(robot_fault, latest.resume)
            verdict = self.arm.hold.check(now=robot_time(), index=latest.index, ...)
            verdict = self.arm.guard(verdict, latest.index, pos, quat, q, twist, dq)
            out = self.arm.decide(measured, latest.command, dt, verdict)   # send ``out`` to the controller
            self.arm.publish_state(t, pos, quat, twist, q, dq, force, out.mode, out.hold_reason)
            self.arm.report(out.hold_reason, t, wall_now, rtf, self.counters)

and one line in :data:`services.plant.registry.BACKENDS` naming a module with ``add_arguments(parser)`` and
``run(args) -> int`` (the service template, :func:`services.runtime.run_service`, with ``Plan(own_node=True)``).
Its torque or controller loop stays its own (:mod:`services.franka.loop`, :mod:`services.ros2_bridge.ros_io`).
"""

from .hold import HOLD_REASONS, HoldConfig, HoldPolicy, HoldReason, Verdict, reason_code
from .protocol import Plant

__all__ = ["Plant", "HoldPolicy", "HoldConfig", "HoldReason", "HOLD_REASONS", "Verdict", "reason_code"]
