"""The ROS 2 plant backend: a real robot behind the same keys as the simulator.

Each tick (``--rate`` Hz, default 100) the bridge

1. takes the latest robot state from the ROS side (:class:`.ros_io.RosSide`),
2. asks the shared hold policy (:mod:`services.plant.hold`: start-up latch until
   ``plant/ctl/resume``, stale state judged per topic by :class:`.safety.StateWatch`,
   the robot's mode and errors when the profile has a robot-state topic (latched as
   ``plant_fault: robot_error: ...`` while they last), the policy's liveliness, command
   age) and then the shared :func:`services.plant.shaping.decide` what may reach the
   controller, given the latest ``impedance`` command (zero-order hold) and the limits,
3. sends that to the controller's topics (or prints it with ``--dry-run``), and for a
   profile whose stiffness is a ROS parameter offers the stiffness to its
   :class:`.parameters.ParameterSetter` (rate-limited ``set_parameters`` calls; a
   rejected, undecodable or unanswered call latches a ``plant_fault`` hold and is
   reported on ``events/plant``),
   With a profile's ``gripper`` (:mod:`.gripper`), a changed gripper target goes to the hand's
   :class:`.gripper.GripperLink` when the command is forwarded; a gripper fault latches ``plant_fault``.
4. publishes our ``state`` (with the hand's width, if any) when a new, fresh robot sample arrived, and
   ``plant_status`` at ``--status-rate`` and whenever the hold reason changes.

It runs as the Node ``plant``, so a policy sees a plant. What every backend shares -- the
command ingress (a malformed or non-finite command forces a hold instead of silently leaving the
previous command in force), the policy's liveliness, ``plant/ctl/resume`` and its refusals, the fault
latch, the hold and envelope rules, the shaping state, state, status and events -- is the one command handler,
:class:`services.plant.arm.ArmService` (its ``step`` is the tick's rules); this module is the ROS transport, its
profiles and its tick. When the policy's liveliness token goes away the bridge
holds (``policy_lost``), latched: it forwards again only after a resume and a fresh command. The
bridge starts in hold (``not_resumed``) and forwards nothing until a resume on
``plant/ctl/resume`` and then a fresh command, so a restarted bridge never moves
the arm by itself.

Entry point: ``main(argv)`` (``python -m services.ros2_bridge``, or
``ilosa plant --backend ros2``); ``add_arguments`` adds the bridge's own
options to a parser that already has the session options.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable, TextIO

import numpy as np

from ilosa.errors import ConfigError

from ..runtime import Pacer, Plan, paced, resolve_argv, run_service
from ..session import Node, SessionOptions
from . import rosnames
from .gripper import GripperLink, gripper_keys
from .parameters import ParameterFault, ParameterSetter, changed
from .profiles import Profile, load_profile, shipped_profiles, stiffness_slots
from .ros_io import STATE_ROLES, RosSide
from ..plant.arm import ArmService
from ..plant.envelope import Envelope
from ..plant.hold import HoldConfig, HoldPolicy, HoldReason
from .safety import Measured, Output, SafetyLimits, StateWatch

log = logging.getLogger("ilosa.ros2_bridge")


@dataclass(frozen=True)
class BridgeConfig:
    """How the bridge runs. rate_hz: control ticks [Hz]; status_hz: plant_status rate [Hz]; stale_recheck_s: how
    long [s] a tick that finds a state topic stale lets its samples in before it looks once more
    (:meth:`.ros_io.RosSide.look`; 0: never)."""

    profile: Profile
    limits: SafetyLimits = SafetyLimits()
    rate_hz: float = 100.0
    status_hz: float = 10.0
    dry_run: bool = False
    hold_only: bool = False
    envelope: Envelope | None = None  # None: the profile's robot's (Profile.motion_envelope)
    stale_recheck_s: float = 0.002

    def __post_init__(self) -> None:
        if self.envelope is None:
            object.__setattr__(self, "envelope", self.profile.motion_envelope())
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ConfigError(f"rate_hz={self.rate_hz} outside [1, 1000]")
        if not 0.1 <= self.status_hz <= self.rate_hz:
            raise ConfigError(f"status_hz={self.status_hz} outside [0.1, rate_hz]")
        if not 0.0 <= self.stale_recheck_s <= 0.01:
            raise ConfigError(f"stale_recheck_s={self.stale_recheck_s} outside [0, 0.01]")

    def as_dict(self) -> dict[str, Any]:
        """Every setting, JSON-able (``--print-config``): the limits, the envelope, each state topic's rate."""
        p = self.profile
        return {"profile": p.name, "robot": p.robot, "rate_hz": self.rate_hz, "status_hz": self.status_hz,
                "dry_run": self.dry_run, "hold_only": self.hold_only,
                "stale_recheck_s": self.stale_recheck_s, "rotational_stiffness": p.rotational_stiffness,
                "limits": dataclasses.asdict(self.limits), "envelope": self.envelope.as_dict(),
                "state_topics": {r: {"topic": t.topic, "rate_hz": t.rate_hz} for r, t in p.topics.items()
                                 if r.startswith("state.")}}


class Bridge:
    """The ROS 2 plant: its Node, the ROS side, the parameter setter, and the shared :class:`ArmService`."""

    def __init__(self, opts: SessionOptions, config: BridgeConfig, out: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.clock = clock
        self.node = Node("plant", opts, log, alive=False)  # alive below, once its handlers exist
        self.ros = RosSide(self.node.session, config.profile, dry_run=config.dry_run, out=out, clock=clock,
                           watch=StateWatch(config.profile, config.limits, STATE_ROLES))
        self.params = None if config.profile.parameters is None else \
            ParameterSetter(self.node.session, config.profile, dry_run=config.dry_run, out=out, clock=clock)
        # freshness is judged per topic by the StateWatch (passed to check() as ``stale``); robot time is the
        # ROS side's receive clock, so a command's age is measured on the clock its states are judged by
        self.arm = ArmService(self.node, log=log, clock=clock,
                              hold=HoldConfig(command_timeout_s=config.limits.command_timeout, max_state_age_s=None),
                              limits=config.limits, envelope=config.envelope,
                              rotational=config.profile.rotational_stiffness, status_hz=config.status_hz,
                              hold_only=config.hold_only, refusal=self._refusal)
        self.arm.counts.update(overruns=0, holds=0)
        # the hand (a profile's ``gripper``, services/ros2_bridge/gripper.py): its width in the state, a changed
        # gripper target sent as a goal when the arm's command is forwarded, a fault of it held as plant_fault
        self.hand, self._hand_want, self._hand_sent = None, None, None
        if config.profile.gripper is not None:
            self.hand = GripperLink(self.node.session, config.profile.gripper, self._ros_key)
        self.node.declare_alive()
        self._last_count = -1

    def _ros_key(self, name: str) -> str:
        return rosnames.ros2dds_key(name, self.config.profile.key_prefix)

    @property
    def hold(self) -> HoldPolicy:
        return self.arm.hold

    def _refusal(self) -> str:
        """Why a resume is refused besides the shared reasons ("" none): the controller's stiffness not set."""
        if self.params is not None and self.params.unresolved:
            return (f"the controller's stiffness is not set ({self.params.unresolved}); "
                    "the bridge holds until a set_parameters call succeeds")
        return ""

    # -- one tick ----------------------------------------------------------------------------
    def tick(self) -> Output:
        """Run one control tick (see the module docstring) and return what was sent."""
        dt = 1.0 / self.config.rate_hz
        now, sample, stale, robot_fault = self.ros.look(self.config.stale_recheck_s)
        measured = None
        if sample is not None:
            measured = Measured(sample.pos, sample.quat, sample.q, now - min(sample.t_pose, sample.t_joint))
        # the one command handler's tick (services.plant.arm): the fault latched again every tick while the robot
        # reports it (resume + fresh command after it), the hold policy, the motion envelope, the shaping
        hand_fault = "" if self.hand is None else self.hand.fault
        out, latest = self.arm.step(now=now, fault=f"robot_error: {robot_fault}" if robot_fault else hand_fault,
                                    measured=measured, stale=stale, dt=dt,
                                    pose=None if sample is None else
                                    (sample.pos, sample.quat, sample.q, sample.twist, sample.dq))
        self.ros.send(out)
        want = self._hand_want = latest.gripper or self._hand_want  # the newest command's that names one
        # the hand with the arm: only while the policy's command is forwarded
        if self.hand is not None and not self.config.dry_run and out.pose is not None and not out.safe_hold \
                and want is not None and want != self._hand_sent:
            self._hand_sent = want
            self.hand.command(*want)
        if self.params is not None:  # never stiffness alone: without a pose the controller keeps what it has
            fault, first = self.params.step(None if out.pose is None else stiffness_slots(out), now)
            if fault is not None:
                self._param_fault(fault, first, now)
        with self.arm.lock:
            self.arm.counts["holds"] += int(out.safe_hold)
        fresh = measured is not None and not stale
        if fresh and sample.count != self._last_count:
            self._last_count = sample.count
            self.arm.publish_state(now, sample.pos, sample.quat, sample.twist, sample.q, sample.dq, sample.force,
                                   out.mode, out.hold_reason, None if self.hand is None else self.hand.width)
        self.arm.report(out.hold_reason, now, now, 1.0, self.counters)
        return out

    def _param_fault(self, fault: ParameterFault, first: bool, now: float) -> None:
        """A stiffness that did not take effect latches a ``plant_fault`` hold: the arm holds at its measured
        pose, and a resume is refused until a later call succeeds (the hold's own stiffness calls go on). The
        first fault after a success is logged and sent as an event."""
        self.hold.latch(HoldReason.PLANT_FAULT, f"controller stiffness not set: {fault.text}"[:240])
        if not first:
            return
        log.error("controller parameters not set (%s): holding until a call succeeds and a resume", fault.text)
        self.arm.event(now, "controller_parameters_failed", kind=fault.kind, reason=fault.detail[:200],
                       service=self.config.profile.parameters.service)

    def counters(self) -> dict[str, int]:
        counts = self.arm.snapshot_counts()
        params = {} if self.params is None else self.params.counters()
        hand = {} if self.hand is None else self.hand.counters()
        return {**counts, **self.ros.counters(), **params, **hand, **self.node.dropped.snapshot()}

    # -- running -----------------------------------------------------------------------------
    def run(self, stop: threading.Event, max_ticks: int | None = None) -> None:
        """Tick at ``rate_hz`` until ``stop`` is set (or ``max_ticks`` ticks); overruns are counted."""
        pacer = Pacer(1.0 / self.config.rate_hz)  # a late tick restarts the schedule: no catch-up burst
        for ticks in paced(pacer, stop):
            if max_ticks is not None and ticks >= max_ticks:
                break
            self.tick()
            with self.arm.lock:
                self.arm.counts["overruns"] = pacer.overruns

    def last_hold(self, max_s: float = 0.5) -> Output | None:
        """On the way out (SIGINT, SIGTERM: :meth:`close`), leave the controller in a latched hold.

        Neither upstream controller times a command out (human_friendly ``a41a164``, CRISP ``8093548``: see
        the README), so what the bridge sends last stays in force. It latches ``not_resumed`` and goes on
        ticking, at most ``max_s`` [s], until the hold's stiffness is reached (and, for a profile whose
        stiffness is a parameter, accepted): the last command is the hold at the pose measured when the hold
        began. Nothing is sent without a measured pose. Returns the last output (None: nothing measured)."""
        self.hold.latch(HoldReason.NOT_RESUMED, "the bridge stopped; a restarted bridge waits for resume")
        out = None
        dt = 1.0 / self.config.rate_hz
        want = np.full(3, self.config.limits.hold_stiffness)
        for _ in range(max(3, int(max_s / dt))):
            out = self.tick()
            if out.pose is None:
                return None
            done = np.array_equal(out.stiffness, want) and \
                np.array_equal(out.rotational_stiffness, np.full(3, self.config.profile.rotational_stiffness))
            if done and (self.params is None or self._params_hold(out)):
                break
            time.sleep(dt)
        log.info("left the arm in a latched hold at %s m, stiffness %s N/m", np.round(out.pose[0], 4).tolist(),
                 out.stiffness.tolist())
        return out

    def _params_hold(self, out: Output) -> bool:
        """The controller confirmed the stiffness of ``out`` (within the parameter setter's deadband)."""
        slots = stiffness_slots(out)
        spec = self.config.profile.parameters
        applied = self.params.applied
        return applied is not None and not changed({p: slots[s] for s, p in spec.names}, applied, spec.deadband)

    def close(self) -> None:
        try:
            self.last_hold()
        except Exception as exc:  # the session may already be gone; the exit goes on
            log.error("could not send the last hold: %s", exc)
        self.arm.close()
        if self.params is not None:
            self.params.close()
        if self.hand is not None:
            self.hand.close()
        self.ros.close()
        self.node.close()


# -- command line -------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The bridge's own options (the session options come from ``services.session``; ``--backend`` and
    ``--log-level`` from :mod:`services.plant.registry`, or :func:`main`)."""
    g = parser.add_argument_group("ros2 bridge")
    g.add_argument("--profile", default="crisp",
                   help=f"shipped profile name ({', '.join(shipped_profiles())}) or a .json path "
                        "(default: %(default)s)")
    g.add_argument("--list-profiles", action="store_true", help="print the shipped profiles and exit")
    g.add_argument("--print-keys", action="store_true", help="print the Zenoh key of every profile topic and exit")
    g.add_argument("--print-config", action="store_true",
                   help="print the configuration (safety limits, motion envelope, topic rates) as JSON and exit")
    g.add_argument("--dry-run", action="store_true",
                   help="print the ROS messages that would be sent (JSON lines) instead of publishing them")
    g.add_argument("--hold-only", action="store_true",
                   help="never forward policy commands; only send the compliant hold at the measured pose")
    g.add_argument("--rate", type=float, default=100.0, help="control ticks per second [Hz] (default: %(default)s)")
    g.add_argument("--status-rate", type=float, default=10.0, help="plant_status rate [Hz] (default: %(default)s)")
    g.add_argument("--max-state-age", type=float, default=None, help="stale robot state beyond this [s] (default: the profile's)")
    g.add_argument("--stale-recheck", type=float, default=0.002,
                   help="a tick that finds a state topic stale lets its samples in for this long [s] and looks "
                        "again (0: never; default: %(default)s)")
    g.add_argument("--command-timeout", type=float, default=None, help="hold when no command for this long [s] (default: the profile's)")
    g.add_argument("--max-attractor-offset", type=float, default=None,
                   help="hold when the attractor is farther than this from the measured pose [m] "
                        "(default: the profile's)")
    g.add_argument("--max-orientation-offset", type=float, default=None,
                   help="hold when the attractor orientation is farther than this from the measured one [rad] "
                        "(default: the profile's)")
    g.add_argument("--max-stiffness", type=float, default=None, help="translational stiffness ceiling [N/m] (default: the profile's)")
    g.add_argument("--max-stiffness-rate", type=float, default=None, help="stiffness increase limit [N/m/s] (default: the profile's)")
    g.add_argument("--hold-stiffness", type=float, default=None, help="stiffness of a compliant hold [N/m] (default: the profile's)")


def config_from_args(args: argparse.Namespace) -> BridgeConfig:
    """Profile, then the profile's safety overrides, then the command line's, into one frozen config."""
    profile = load_profile(args.profile)
    limits = SafetyLimits.from_mapping(profile.safety).replace(
        max_state_age=args.max_state_age, command_timeout=args.command_timeout,
        max_attractor_offset=args.max_attractor_offset, max_orientation_offset=args.max_orientation_offset,
        max_stiffness=args.max_stiffness,
        max_stiffness_rate=args.max_stiffness_rate, hold_stiffness=args.hold_stiffness,
    )
    return BridgeConfig(profile, limits, args.rate, args.status_rate, args.dry_run, args.hold_only,
                        stale_recheck_s=args.stale_recheck)


def prepare(args: argparse.Namespace, _stop: threading.Event) -> Plan | int:
    if args.list_profiles:
        for name in shipped_profiles():
            print(name)  # the command's product
        return 0
    config = config_from_args(args)
    if args.print_config:
        print(json.dumps(config.as_dict(), indent=1))  # the command's product
        return 0
    if args.print_keys:
        for role, spec in config.profile.topics.items():
            print(f"{role:28s} {spec.topic:55s} {config.profile.key(role)}")  # the command's product
        if config.profile.parameters is not None:
            print(f"{'parameters (service)':28s} {config.profile.parameters.service:55s} "
                  f"{config.profile.service_key()}")  # the command's product
        if config.profile.gripper is not None:
            key = lambda name: rosnames.ros2dds_key(name, config.profile.key_prefix)  # noqa: E731
            for role, (ros, zkey) in gripper_keys(config.profile.gripper, key).items():
                print(f"{'gripper ' + role:28s} {ros:55s} {zkey}")  # the command's product
        return 0
    return Plan(lambda opts: Bridge(opts, config), own_node=True, finish=lambda bridge: bridge.close(),
                banner=f"ros2 bridge up: profile {config.profile.name} ({config.profile.key_format} keys)"
                       f"{', DRY RUN' if config.dry_run else ''}{', HOLD ONLY' if config.hold_only else ''}")


def run(args: argparse.Namespace) -> int:
    """Run the bridge from parsed options (``ilosa plant --backend ros2``, the service template); the exit code."""
    return run_service(args, name="plant", prog="ilosa plant --backend ros2", prepare=prepare)


def main(argv: list[str] | None = None) -> int:
    """``python -m services.ros2_bridge``: the same as ``ilosa plant --backend ros2``."""
    from ..plant import registry

    backend, args = registry.parse_args(["--backend", "ros2", *resolve_argv(argv)], description=__doc__.split("\n")[0])
    return backend.load().run(args)
