"""Robot backends behind one command handler, one hold policy, one set of rules and one registry.

Three plants: the MuJoCo Panda (``sim``), a real arm through ROS 2 (``ros2``), libfranka (``franka``). Each owns
the one command handler, :class:`services.plant.arm.ArmService`, and keeps only its transport: reading the
state, applying the output, its robot clock. What is *not* a backend's business:

- :mod:`services.plant.arm` -- the command handler of every backend: the command ingress (decoded, numbered,
  stamped in robot time; a malformed one counted and held), the policy's liveliness, ``plant/ctl/resume`` and
  its refusals, the fault latch, the hold policy and the envelope called from one place (``ArmService.rule``),
  the shaping state, state, status, events and send errors.
- :mod:`services.plant.service` -- the simulator's side of it: a :class:`~services.plant.protocol.Plant` (with the
  :class:`~services.plant.protocol.SimExtras` of a simulator) served on the ``realtime`` and ``lockstep`` clocks,
  the hand, actions, render and info; :mod:`services.plant.sim` its command line, :mod:`services.plant.viewer`
  its ``--viewer``.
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
- :mod:`services.plant.simulated` -- the equilibrium's shaping on the simulated arm, around
  :class:`sim_bridge.SimPlant`, for the plant service and the in-process harness alike.
- :mod:`services.plant.freshness` -- a real arm's state freshness judged per topic: its own declared and
  measured rate, and its header stamps against an estimated robot clock offset.
- :mod:`services.plant.registry` -- the list of backends (``ilosa plant --backend NAME``); each
  backend module brings its own ``add_arguments(parser)`` and ``run(args) -> int``.

A new real arm (say a fourth backend ``services/ur/``) writes its transport -- read the state, send the output,
its robot clock -- and hands the rest to the handler::

    class URBackend:
        def __init__(self, opts, cfg):
            self.node = Node("plant", opts, log, alive=False)
            self.arm = ArmService(self.node, log=log, clock=self.robot.time, hold=HoldConfig(...), limits=...,
                                  envelope=..., rotational=..., status_hz=..., hold_only=cfg.hold_only)
            self.node.declare_alive()
        def tick(self):                        # once a period, on one thread
            s = self.robot.read()              # the transport: the measured state, its robot time, its fault
            out, latest = self.arm.step(now=s.t, fault=s.fault, measured=Measured(s.pos, s.quat, s.q, s.age),
                                        pose=(s.pos, s.quat, s.q, s.twist, s.dq), dt=self.period)
            self.robot.send(out)               # the transport: the shaped command, or the hold at its pose
            self.arm.publish_state(s.t, s.pos, s.quat, s.twist, s.q, s.dq, s.force, out.mode, out.hold_reason)
            self.arm.report(out.hold_reason, s.t, time.monotonic(), 1.0, self.arm.snapshot_counts)

(the ROS 2 bridge's tick, :meth:`services.ros2_bridge.bridge.Bridge.tick`, is this, with its parameter setter and
its hand), and one line in :data:`services.plant.registry.BACKENDS` naming a module with ``add_arguments(parser)``
and ``run(args) -> int`` (the service template, :func:`services.runtime.run_service`, with ``Plan(own_node=True)``).
Its torque or controller loop stays its own (:mod:`services.franka.loop`, :mod:`services.ros2_bridge.ros_io`).
"""

from .hold import HOLD_REASONS, HoldConfig, HoldPolicy, HoldReason, Verdict, reason_code
from .protocol import Plant

__all__ = ["Plant", "HoldPolicy", "HoldConfig", "HoldReason", "HOLD_REASONS", "Verdict", "reason_code"]
