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
4. publishes our ``state`` when a new, fresh robot sample arrived, and
   ``plant_status`` at ``--status-rate`` and whenever the hold reason changes.

It runs as the Node ``plant``, so a policy sees a plant. Commands are decoded
here rather than by ``Node.subscribe`` so that a malformed one (for example a
non-finite value) forces a hold instead of silently leaving the previous
command in force. When the policy's liveliness token goes away the bridge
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
import zenoh

from ilosa.errors import ConfigError

from .. import schemas
from ..runtime import Pacer, Plan, paced, resolve_argv, run_service
from ..session import Node, SessionOptions
from .parameters import ParameterFault, ParameterSetter, changed
from .profiles import Profile, load_profile, shipped_profiles, stiffness_slots
from .ros_io import STATE_ROLES, RosSide
from ..plant.envelope import Envelope, guard
from ..plant.equilibrium import Equilibrium
from ..plant.hold import HoldConfig, HoldPolicy, HoldReason
from .safety import Command, Measured, Output, SafetyLimits, StateWatch, Stiffness, decide, decode_command

log = logging.getLogger("ilosa.ros2_bridge")
SCENE = "real"


@dataclass(frozen=True)
class BridgeConfig:
    """How the bridge runs. rate_hz: control ticks [Hz]; status_hz: plant_status rate [Hz]."""

    profile: Profile
    limits: SafetyLimits = SafetyLimits()
    rate_hz: float = 100.0
    status_hz: float = 10.0
    dry_run: bool = False
    hold_only: bool = False
    envelope: Envelope | None = None  # None: the profile's robot's (Profile.motion_envelope)

    def __post_init__(self) -> None:
        if self.envelope is None:
            object.__setattr__(self, "envelope", self.profile.motion_envelope())
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ConfigError(f"rate_hz={self.rate_hz} outside [1, 1000]")
        if not 0.1 <= self.status_hz <= self.rate_hz:
            raise ConfigError(f"status_hz={self.status_hz} outside [0.1, rate_hz]")

    def as_dict(self) -> dict[str, Any]:
        """Every setting, JSON-able (``--print-config``): the limits, the envelope, each state topic's rate."""
        p = self.profile
        return {"profile": p.name, "robot": p.robot, "rate_hz": self.rate_hz, "status_hz": self.status_hz,
                "dry_run": self.dry_run, "hold_only": self.hold_only, "rotational_stiffness": p.rotational_stiffness,
                "limits": dataclasses.asdict(self.limits), "envelope": self.envelope.as_dict(),
                "state_topics": {r: {"topic": t.topic, "rate_hz": t.rate_hz} for r, t in p.topics.items()
                                 if r.startswith("state.")}}


class Bridge:
    """The plant service for a real robot: owns its Node, the ROS side and the latest command."""

    def __init__(self, opts: SessionOptions, config: BridgeConfig, out: TextIO | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.clock = clock
        self.node = Node("plant", opts, log, alive=False)  # alive below, once its handlers exist
        keys = self.node.keys
        self.ros = RosSide(self.node.session, config.profile, dry_run=config.dry_run, out=out, clock=clock,
                           watch=StateWatch(config.profile, config.limits, STATE_ROLES))
        self.params = None if config.profile.parameters is None else \
            ParameterSetter(self.node.session, config.profile, dry_run=config.dry_run, out=out, clock=clock)
        self.state_port = self.node.sender(keys.state, "state")
        self.status_port = self.node.sender(keys.plant_status, "plant_status", block=True)
        self.event_port = self.node.sender(keys.events("plant"), "event", block=True)
        self._lock = threading.Lock()  # guards everything below that the Zenoh threads touch, counts included
        self._command: Command | None = None
        self._t_command = 0.0
        self._n_commands = 0  # commands received so far, valid or not: the index of the latest
        self._policy_alive = False
        self._resume_at: int | None = None
        self.counts = {"commands": 0, "commands_invalid": 0, "ticks": 0, "overruns": 0, "states": 0, "holds": 0}
        # freshness is judged per topic by the StateWatch (passed to check() as ``stale``)
        self.hold = HoldPolicy(HoldConfig(command_timeout_s=config.limits.command_timeout, max_state_age_s=None))
        if config.hold_only:
            self.hold.latch(HoldReason.HOLD_ONLY, "started with --hold-only")
        self._cmd_sub = self.node.session.declare_subscriber(keys.cmd_impedance, self._on_command)
        self.node.watch_liveliness(keys.alive("policy"), self._on_policy_alive)
        self.node.serve(keys.plant_ctl("resume"), self._on_resume)
        self.node.declare_alive()
        self._last = Stiffness.zero()  # what the controller holds (assumed nothing at start)
        env = config.envelope
        self.eq = Equilibrium(env.max_equilibrium_speed, env.max_equilibrium_angular_speed, env.box)
        self._fault = ""
        self._last_count = -1
        self._last_reason: str | None = None
        self._t_status = -np.inf

    # -- inputs ------------------------------------------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        now = self.clock()
        cmd = decode_command(sample.payload.to_bytes(), self.node.dropped, log)
        with self._lock:
            self._command, self._t_command = cmd, now
            self._n_commands += 1
            self.counts["commands" if cmd.valid else "commands_invalid"] += 1

    def _on_policy_alive(self, key: str, alive: bool) -> None:
        with self._lock:
            self._policy_alive = alive
        if not alive:
            log.warning("policy liveliness token gone: holding until commands arrive again")

    def _on_resume(self, request: dict[str, Any]) -> dict[str, Any]:
        if self.config.hold_only:
            raise ConfigError("not resumed: the bridge was started with --hold-only and never forwards commands")
        if self.params is not None and self.params.unresolved:
            raise ConfigError(f"not resumed: the controller's stiffness is not set ({self.params.unresolved}); "
                              "the bridge holds until a set_parameters call succeeds")
        robot_fault = self._fault
        if robot_fault:
            raise ConfigError(f"not resumed: the robot reports {robot_fault}; resume once it is gone")
        with self._lock:
            self._resume_at = self._n_commands
        log.info("resume requested: commands after #%d may move the arm", self._resume_at)
        return {}

    def _command_now(self, now: float) -> tuple[Command | None, int, float, bool, int | None]:
        """The latest command with its age, its index, when it came, the policy's liveliness, a pending resume."""
        with self._lock:
            cmd, resume, self._resume_at = self._command, self._resume_at, None
            aged = None if cmd is None else dataclasses.replace(cmd, age=now - self._t_command)
            return aged, self._n_commands, self._t_command, self._policy_alive, resume

    # -- one tick ----------------------------------------------------------------------------
    def tick(self) -> Output:
        """Run one control tick (see the module docstring) and return what was sent."""
        now = self.clock()
        dt = 1.0 / self.config.rate_hz
        sample = self.ros.snapshot()
        stale, robot_fault = self.ros.judge(now)
        measured = None
        if sample is not None:
            measured = Measured(sample.pos, sample.quat, sample.q, now - min(sample.t_pose, sample.t_joint))
        command, index, received_at, alive, resume = self._command_now(now)
        if robot_fault:  # latched again every tick while the robot reports it; resume + fresh command after it
            self.hold.latch(HoldReason.PLANT_FAULT, f"robot_error: {robot_fault}")
            resume = None  # a resume while the robot reports an error is void (see _on_resume)
            if robot_fault != self._fault:
                log.error("the robot reports %s: holding until it is gone, a resume and a fresh command",
                          robot_fault)
        self._fault = robot_fault
        if resume is not None:
            self.hold.resume(resume)
        verdict = self.hold.check(now=now, index=index if command is not None else 0, received_at=received_at,
                                  valid=command is None or command.valid,
                                  detail="" if command is None else command.detail, policy_alive=alive,
                                  state_age=None if measured is None else measured.age, stale=stale)
        if sample is not None:  # the motion envelope (services.plant.envelope)
            verdict = guard(self.config.envelope, self.eq, self.hold, verdict, index, sample.pos, sample.quat,
                            sample.q, sample.twist, sample.dq)
        out = decide(measured, command, self.config.limits, self._last, dt, verdict,
                     rotational=self.config.profile.rotational_stiffness, eq=self.eq,
                     envelope=self.config.envelope)
        self.ros.send(out)
        if self.params is not None:  # never stiffness alone: without a pose the controller keeps what it has
            fault, first = self.params.step(None if out.pose is None else stiffness_slots(out), now)
            if fault is not None:
                self._param_fault(fault, first, now)
        self._last = out.applied
        with self._lock:
            self.counts["ticks"] += 1
            self.counts["holds"] += int(out.safe_hold)
        fresh = measured is not None and not stale
        if fresh and sample.count != self._last_count:
            self._last_count = sample.count
            self._publish_state(sample, out, now)
        self._report(out, now)
        return out

    def _param_fault(self, fault: ParameterFault, first: bool, now: float) -> None:
        """A stiffness that did not take effect latches a ``plant_fault`` hold: the arm holds at its measured
        pose, and a resume is refused until a later call succeeds (the hold's own stiffness calls go on). The
        first fault after a success is logged and sent as an event."""
        self.hold.latch(HoldReason.PLANT_FAULT, f"controller stiffness not set: {fault.text}"[:240])
        if not first:
            return
        log.error("controller parameters not set (%s): holding until a call succeeds and a resume", fault.text)
        self._send(self.event_port, {"t": now, "source": "plant", "name": "controller_parameters_failed",
                                     "detail": {"kind": fault.kind, "reason": fault.detail[:200],
                                                "service": self.config.profile.parameters.service}}, "event")

    def _send(self, port: Any, msg: dict, what: str) -> bool:
        """Send ``msg``; a failure (a non-finite sample, a closed link) is counted and logged, never raised."""
        try:
            port.send(msg)
            return True
        except Exception as exc:  # the bridge must outlive any message it cannot send
            with self._lock:
                self.counts["send_errors"] = n = self.counts.get("send_errors", 0) + 1
            if n == 1 or n % 1000 == 0:
                log.error("could not send the bridge's %s (#%d): %s", what, n, exc)
            return False

    def _publish_state(self, sample: Any, out: Output, now: float) -> None:
        sent = self._send(self.state_port, {
            "t": now, "tcp_pos": sample.pos, "tcp_quat": sample.quat, "twist": sample.twist, "q": sample.q,
            "dq": sample.dq, "f_ext": sample.force, "mode": out.mode, "safe_hold": out.safe_hold,
            "hold_reason": out.hold_reason[:schemas.MAX_STR], "scene": SCENE, "clock": "realtime", "task": {},
        }, "state")
        if not sent:
            self.hold.latch(HoldReason.SEND_FAILED, "the robot state could not be sent (see the bridge log); "
                            "waiting for resume")
            return
        with self._lock:
            self.counts["states"] += 1

    def counters(self) -> dict[str, int]:
        with self._lock:
            counts = dict(self.counts)
        params = {} if self.params is None else self.params.counters()
        return {**counts, **self.ros.counters(), **params, **self.node.dropped.snapshot()}

    def _report(self, out: Output, now: float) -> None:
        code = out.hold_reason.split(":", 1)[0]
        changed = code != self._last_reason
        if changed or now - self._t_status >= 1.0 / self.config.status_hz:
            self._t_status = now
            self._send(self.status_port, {"t": now, "safe_hold": out.safe_hold, "hold_reason": out.hold_reason[:256],
                                          "scene": SCENE, "clock": "realtime", "rtf": 1.0,
                                          "counters": self.counters()}, "plant_status")
        if changed:
            name = "safe_hold_entered" if out.safe_hold else "safe_hold_left"
            self._send(self.event_port, {"t": now, "source": "plant", "name": name,
                                         "detail": {"reason": out.hold_reason[:256]}}, "event")
            (log.warning if out.safe_hold else log.info)("%s: %s", name, out.hold_reason or "forwarding commands")
            self._last_reason = code

    # -- running -----------------------------------------------------------------------------
    def run(self, stop: threading.Event, max_ticks: int | None = None) -> None:
        """Tick at ``rate_hz`` until ``stop`` is set (or ``max_ticks`` ticks); overruns are counted."""
        pacer = Pacer(1.0 / self.config.rate_hz)  # a late tick restarts the schedule: no catch-up burst
        for ticks in paced(pacer, stop):
            if max_ticks is not None and ticks >= max_ticks:
                break
            self.tick()
            with self._lock:
                self.counts["overruns"] = pacer.overruns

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
        try:
            self._cmd_sub.undeclare()
        except Exception:  # already gone with a closed session
            pass
        if self.params is not None:
            self.params.close()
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
    return BridgeConfig(profile, limits, args.rate, args.status_rate, args.dry_run, args.hold_only)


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
