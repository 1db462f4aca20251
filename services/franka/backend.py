"""The Franka (FCI) plant backend: a real arm behind the same keys as the simulator.

``ilosa plant --backend franka --robot-ip IP`` (or ``python -m services.franka``) runs two threads:

- the **torque loop** (:mod:`.loop`), 1 kHz against libfranka, which runs the simulator's impedance law;
- this **Zenoh side**, as the Node ``plant``, which every ``1/rate_hz`` s takes the loop's newest
  snapshot, publishes ``state``, asks the hold policy what may reach the arm given the newest
  ``impedance`` command, and swaps the resulting :class:`.loop.Target` into the loop.

What every backend shares -- the command ingress (a malformed or non-finite command is counted,
``commands_invalid``, and forces a hold instead of leaving an older command in force), the policy's liveliness,
``plant/ctl/resume`` and its refusals, the fault latch, the hold and envelope rules (``ArmService.rule``), the
shaping state, state, status and events -- is the one command handler, :class:`services.plant.arm.ArmService`;
this module is the loop's side of the tick. A command only ever
reaches the loop as a validated :class:`.law.Setpoint`. Command ages are measured in **robot time** (the
robot time of the newest state when the command arrived), so a simulator running slower than the wall
clock times out exactly as the robot would. When the policy's liveliness token goes, the arm holds at
once (the callback swaps a hold in without waiting for the next tick).

The gate is the project's one hold policy, :class:`services.plant.hold.HoldPolicy`, on robot time: the arm
starts in the latched ``not_resumed`` hold and moves only after ``plant/ctl/resume`` and then a fresh
command; a robot error latches ``plant_fault``. What passes the gate is shaped as the ROS 2 bridge shapes
it (:func:`services.plant.shaping.decide`: stiffness ceiling and rate limit, attractor distance,
null-space clip); an ``attractor_jump`` found there is reported through the gate.

``plant/status`` carries the hold reason, the robot error if any (``plant_fault: robot_error: reflex: ...``
or ``...: network: ...``), and the loop statistics. ``plant/ctl/recover`` runs libfranka's
``automatic_error_recovery`` (never done otherwise), ``plant/ctl/resume`` releases the latched hold,
``sim/ctl/info`` describes the robot.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import sys
import threading
import time
from typing import Any

import numpy as np

from ilosa.errors import ConfigError

from ..plant.arm import SCENE, ArmService
from ..plant.hold import HoldConfig, HoldPolicy, HoldReason, Verdict
from ..plant.shaping import Command, Measured, Stiffness
from ..runtime import Plan, run_service
from ..session import Node, SessionOptions
from .config import FrankaConfig
from .gripper import HandLink
from .law import Setpoint
from .loop import Snapshot, Target, TorqueLoop

log = logging.getLogger("ilosa.franka")
#: the interpreter's thread switch interval while the loop runs [s] (see :mod:`.loop`: pylibfranka keeps
#: the GIL while it waits for a packet, so the Zenoh threads only run between cycles)
SWITCH_INTERVAL_S = 1e-4


class FrankaBackend:
    """The Zenoh side of the backend; owns its Node and the :class:`TorqueLoop`."""

    def __init__(self, opts: SessionOptions, cfg: FrankaConfig, loop: TorqueLoop | None = None,
                 hand: HandLink | None = None) -> None:
        self.cfg = cfg
        # the Franka Hand (--gripper, services/franka/gripper.py): its width in the state, commands' gripper target
        # forwarded when the arm's command is, a fault of it held as plant_fault
        self.hand, self._hand_want, self._hand_sent = hand, None, None
        self.loop = loop or TorqueLoop(cfg)
        self.node = Node("plant", opts, log, alive=False)  # alive at the end, once its handlers exist
        keys = self.node.keys
        # command ages in robot time: a command is stamped with the robot time of the loop's newest state
        self.arm = ArmService(self.node, log=log, clock=self._robot_time,
                              hold=HoldConfig(command_timeout_s=cfg.cmd_timeout_s,
                                              max_state_age_s=cfg.limits.max_state_age, start_latched=True),
                              limits=cfg.limits, envelope=cfg.envelope, rotational=cfg.gains.rotational_stiffness,
                              status_hz=cfg.status_hz, hold_only=cfg.hold_only, fault_hint="'recover' first",
                              on_invalid=self._on_invalid, on_policy_lost=self._on_policy_lost, policy_alive=True)
        self.arm.counts["commands_forwarded"] = 0
        self._t_ramp: float | None = None  # robot time of the previous forwarding tick
        self._last_error = ""
        self._published: Snapshot | None = None
        self._rtf: float | None = None  # robot seconds per wall second (1 on a robot; less for a slow simulator)
        self._rtf_mark: tuple[float, float] | None = None
        self.node.serve(keys.plant_ctl("recover"), self._recover)
        self.node.serve(keys.sim_ctl("info"), self._info)
        self.node.declare_alive()

    @property
    def gate(self) -> HoldPolicy:
        return self.arm.hold

    # -- zenoh threads --------------------------------------------------------------------------------
    def _robot_time(self) -> float:
        snap = self.loop.snapshot
        return -math.inf if snap is None else snap.t

    def _on_invalid(self, cmd: Command) -> None:
        """At once, not at the next tick: a bad command must not leave an old one in force."""
        self.loop.inbox = Target(None, f"{HoldReason.COMMAND_INVALID.value}: {cmd.detail}")

    def _on_policy_lost(self) -> None:
        """At once, not at the next tick."""
        self.loop.inbox = Target(None, f"{HoldReason.POLICY_LOST.value}: policy liveliness token lost")

    def _recover(self, _request: dict[str, Any]) -> dict[str, Any]:
        if not self.loop.request_recovery():
            raise ConfigError("no robot error to recover from (recover runs automatic_error_recovery after a reflex)")
        return {"recovering": True, "note": "the arm holds until 'resume' and a fresh command"}

    def _info(self, _request: dict[str, Any]) -> dict[str, Any]:
        lo, hi = self.cfg.joint_limits
        return {"scene": SCENE, "info": {"robot_ip": self.cfg.robot_ip, "profile": self.cfg.profile,
                                         "q_lower": lo.tolist(), "q_upper": hi.tolist(),
                                         "modes": ["impedance", "kinesthetic", "hold"],
                                         "max_stiffness": self.cfg.limits.max_stiffness,
                                         "rotational_stiffness": self.cfg.gains.rotational_stiffness}}

    # -- one tick -------------------------------------------------------------------------------------
    def tick(self) -> Target | None:
        """Publish the newest state, ask the hold policy, swap the target into the loop; returns it (None: no state)."""
        snap = self.loop.snapshot
        now = time.monotonic()
        if snap is not None and self._rtf_mark is not None and now > self._rtf_mark[1] + 0.5:
            rate = (snap.t - self._rtf_mark[0]) / (now - self._rtf_mark[1])
            self._rtf = rate if self._rtf is None else 0.8 * self._rtf + 0.2 * rate
            self._rtf_mark = (snap.t, now)
        elif snap is not None and self._rtf_mark is None:
            self._rtf_mark = (snap.t, now)
        latest = self.arm.take()
        cmd, t_cmd, index = latest.command, latest.received_at, latest.index
        self._hand_want = latest.gripper or self._hand_want  # the newest command's that names one
        gate = self.gate
        hand_fault = self.hand.fault if self.hand is not None and self.hand.fault else ""
        self.arm.latch_fault(self.loop.error or hand_fault, latest.resume)  # latched while the robot reports it
        # the hold policy on robot time, then the motion envelope on the measured arm: the one rule runner of
        # every backend
        verdict = self.arm.rule(latest, now=snap.t if snap is not None else -math.inf,
                                state_age=None if snap is None else now - snap.wall,
                                pose=None if snap is None else (snap.pos, snap.quat, snap.q, snap.twist, snap.dq))
        if snap is None and self.loop.error:  # no state because the robot is gone: say why, not "no state yet"
            verdict = Verdict(HoldReason.PLANT_FAULT, self.loop.error)
        target: Target | None = None
        if verdict.hold or snap is None:
            self._t_ramp = None if snap is None else snap.t  # the ramp out of the hold starts from this tick
            if snap is not None or self.loop.error:
                target = self._hold(verdict.text, snap)
        else:
            # the real arm's command shaping (services.plant.shaping.decide): stiffness ceiling and rate,
            # attractor distance, workspace clip, equilibrium ramp, null-space clip; its holds are reported
            # through the shared gate
            measured = Measured(snap.pos, snap.quat, snap.q, 0.0)
            if snap.mode == "hold" and snap.equilibrium is not None:  # the loop holds (its own watchdog, say):
                self.arm.eq.adopt(snap.equilibrium)                  # the ramp out starts from its pose
            out = self.arm.decide(measured, dataclasses.replace(cmd, age=0.0), self._robot_dt(snap))
            code = out.hold_reason.split(":", 1)[0]
            if out.mode == "hold" and not out.safe_hold:  # the policy asked for hold: forwarded, not a safe hold
                target = self._hold("", snap, t_cmd)
            elif out.safe_hold:
                verdict = gate.hold(HoldReason.ATTRACTOR_JUMP if code == "attractor_jump" else
                                    HoldReason.COMMAND_INVALID, out.hold_reason.split(":", 1)[-1].strip(), index)
                target = self._hold(verdict.text, snap)
            else:
                lo, hi = self.cfg.joint_limits
                start_q = self.loop.start_q if self.loop.start_q is not None else snap.q
                ns_q = start_q if out.nullspace_q is None else np.clip(out.nullspace_q, lo, hi)
                ns_k = self.cfg.gains.nullspace_stiffness if out.nullspace_q is None else out.nullspace_stiffness
                sp = Setpoint(out.mode, out.pose[0], out.pose[1], out.stiffness, ns_q, ns_k,
                              None if cmd.rotational_stiffness is None else out.rotational_stiffness)
                target = Target(sp, "", t_cmd)
                with self.arm.lock:
                    self.arm.counts["commands_forwarded"] += 1
                want = self._hand_want
                if self.hand is not None and want is not None and want != self._hand_sent:  # the hand with the arm
                    self._hand_sent = want
                    self.hand.command(*want)
        reason = verdict.text
        if snap is not None and snap is not self._published:
            self._published = snap
            self._publish_state(snap)
        if target is not None:
            self.loop.inbox = target
        self._report(reason, snap)
        return target

    def _robot_dt(self, snap: Snapshot) -> float:
        """Robot time [s] since the previous forwarding tick, at most one period: the ramps (equilibrium speed,
        stiffness rates) run on the robot's clock, so a simulator slower than the wall clock is not ramped faster,
        and a late tick never makes a longer step than a punctual one."""
        prev, self._t_ramp = self._t_ramp, snap.t
        period = 1.0 / self.cfg.rate_hz
        return period if prev is None else min(max(snap.t - prev, 0.0), period)

    def _hold(self, reason: str, snap: Snapshot | None, t_cmd: float = -math.inf) -> Target:
        """A hold for the loop, which latches the pose of the cycle the hold begins (the one hold rule,
        :class:`services.plant.equilibrium.HoldLatch`); this side holds that pose too, so that the equilibrium
        ramps out of the hold from it."""
        at = None
        eq = self.arm.eq
        if snap is not None:
            if eq.latched_at_inside:  # an envelope hold: the loop latches this side's pose, the last inside
                at = eq.latch.held
            elif snap.equilibrium is not None and snap.mode == "hold":
                eq.adopt(snap.equilibrium)
            else:  # the loop latches on its next cycle, a millisecond of robot time later
                eq.hold(snap.pos, snap.quat, snap.q)
        g = self.cfg.gains  # what the loop's hold installs: the shaping's rate limits ramp up from it
        self.arm.last = Stiffness(np.full(3, g.hold_stiffness), np.full(3, g.rotational_stiffness),
                               g.nullspace_stiffness)
        return Target(None, reason, t_cmd, at)

    def _publish_state(self, snap: Snapshot) -> None:
        self.arm.publish_state(snap.t, snap.pos, snap.quat, snap.twist, snap.q, snap.dq, snap.f_ext, snap.mode,
                               snap.hold_reason, gripper_width=None if self.hand is None else self.hand.width)

    def counters(self) -> dict[str, Any]:
        counts = self.arm.snapshot_counts()
        snap = self.loop.snapshot
        t_command = self.arm.received_at
        extra = {"last_command_t": t_command if math.isfinite(t_command) else -1.0,
                 "hold_entered_t": snap.hold_t if snap is not None and math.isfinite(snap.hold_t) else -1.0,
                 "connected": bool(self.loop.connected)}
        return {**counts, **dict(self.loop.stats), **extra, **self.node.dropped.snapshot()}

    def _report(self, reason: str, snap: Snapshot | None) -> None:
        t = snap.t if snap is not None else 0.0
        self.arm.report(reason, t, time.monotonic(), self._rtf or 0.0, self.counters)
        if self.loop.error != self._last_error:
            self._last_error = self.loop.error
            if self._last_error:
                self.arm.event(t, "robot_error", reason=self._last_error)

    # -- running --------------------------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Start the loop and tick at ``rate_hz`` until ``stop`` is set or the loop ends."""
        previous = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        self.loop.start()
        period = 1.0 / self.cfg.rate_hz
        deadline = time.monotonic()
        try:
            while not stop.is_set() and self.loop.is_alive():
                self.tick()
                deadline += period
                delay = deadline - time.monotonic()
                if delay < 0:
                    deadline = time.monotonic()
                else:
                    stop.wait(delay)
        finally:
            self.loop.stop()
            self.loop.join(timeout=5.0)
            sys.setswitchinterval(previous)

    def close(self) -> None:
        if self.hand is not None:
            self.hand.close()
        self.arm.close()
        self.node.close()


# -- command line -------------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The backend's own options (the session options, ``--backend`` and ``--log-level`` come from
    :mod:`services.plant.registry`)."""
    g = parser.add_argument_group("franka (FCI) backend")
    g.add_argument("--robot-ip", required=False, default=None, help="the robot's FCI address (required)")
    g.add_argument("--no-realtime", action="store_true",
                   help="do not require a real-time kernel (a simulator only; the loop stays SCHED_OTHER)")
    g.add_argument("--profile", default="fr3", choices=["fr3", "panda"], help="joint limits (default %(default)s)")
    g.add_argument("--rate", type=float, default=100.0, help="state / hold-policy rate [Hz] (default %(default)s)")
    g.add_argument("--status-rate", type=float, default=10.0, help="plant_status rate [Hz] (default %(default)s)")
    g.add_argument("--cmd-timeout", type=float, default=0.05,
                   help="hold when no valid command for this long, robot time [s] (default %(default)s)")
    g.add_argument("--hold-only", action="store_true", help="never forward policy commands; hold at the measured pose")
    g.add_argument("--gripper", action="store_true",
                   help="drive the Franka Hand (homed at start): the state carries its width, commands its target")
    g.add_argument("--dry-run", action="store_true",
                   help="connect, read state, compute torques, send zero torques for --dry-run-cycles cycles, "
                        "print one JSON line and exit")
    g.add_argument("--dry-run-cycles", type=int, default=1000, help="cycles of --dry-run (default %(default)s)")
    g.add_argument("--print-config", action="store_true", help="print the configuration as JSON and exit")
    g.add_argument("--max-state-age", type=float, default=0.25,
                   help="hold when the loop's newest state is older than this, wall time [s]; the loop's own "
                        "command timeout runs in robot time (default %(default)s)")
    g.add_argument("--max-stiffness", type=float, default=None, help="translational stiffness ceiling [N/m]")
    g.add_argument("--max-attractor-offset", type=float, default=None,
                   help="hold when the attractor is farther than this from the measured pose [m]")
    g.add_argument("--friction", type=float, nargs="+", default=None, metavar="NM",
                   help="joint Coulomb friction the law compensates [N m]: 7 values, or one for every joint "
                        "(default: franky-sim's FR3, 1.137 1.137 1.137 1.137 0.763 0.44 0.248; 0: none; see README "
                        "'Safety')")
    g.add_argument("--friction-band", type=float, default=None, metavar="W",
                   help="the friction compensation's width w, a fraction of each joint's friction (default: 0.5)")
    g.add_argument("--envelope", default=None, metavar="FILE",
                   help="JSON file of motion envelope overrides (services/plant/envelope.py fields; default: the "
                        "profile's robot's envelope, see --print-config)")


def config_from_args(args: argparse.Namespace) -> FrankaConfig:
    if not args.robot_ip:
        raise ConfigError("--robot-ip is required (the robot's FCI address, e.g. 172.16.0.2)")
    base = FrankaConfig(robot_ip=args.robot_ip)
    limits = base.limits.replace(command_timeout=args.cmd_timeout, max_state_age=args.max_state_age,
                                 max_stiffness=args.max_stiffness,
                                 max_attractor_offset=args.max_attractor_offset)
    envelope = None
    if args.envelope:
        from ..config_files import load_json_config
        from ..plant.envelope import envelope_for

        envelope = envelope_for(args.profile).replace(load_json_config(args.envelope))
    gains = base.gains
    if args.friction is not None:
        if len(args.friction) not in (1, 7):
            raise ConfigError(f"--friction takes 7 values or one, got {len(args.friction)}")
        gains = dataclasses.replace(gains, friction=tuple(args.friction) * (7 if len(args.friction) == 1 else 1))
    if args.friction_band is not None:
        gains = dataclasses.replace(gains, friction_band=args.friction_band)
    return FrankaConfig(robot_ip=args.robot_ip, realtime=not args.no_realtime, rate_hz=args.rate,
                        status_hz=args.status_rate, cmd_timeout_s=args.cmd_timeout, hold_only=args.hold_only,
                        dry_run=args.dry_run, profile=args.profile, limits=limits, envelope=envelope, gains=gains)


def dry_run(cfg: FrankaConfig, cycles: int) -> dict[str, Any]:
    """Connect, run ``cycles`` cycles of the law in hold while sending zero torques; a summary map."""
    loop = TorqueLoop(cfg, max_cycles=cycles)
    loop.run()  # in this thread: nothing else runs
    snap = loop.snapshot
    return {"ok": not loop.error and loop.stats["cycles"] >= cycles, "error": loop.error, **loop.stats,
            "computed_torque_max": loop.computed_max.tolist(),
            "tcp_pos": None if snap is None else snap.pos.tolist(), "q": None if snap is None else snap.q.tolist()}


def prepare(args: argparse.Namespace, _stop: threading.Event) -> Plan | int:
    """The service template's ``prepare``: ``--print-config`` and ``--dry-run`` end here with their exit code;
    otherwise the plan of the backend (its own Node, closed in ``finish``)."""
    if args.print_config and not args.robot_ip:
        args.robot_ip = FrankaConfig().robot_ip
    cfg = config_from_args(args)
    if args.print_config:
        print(json.dumps(cfg.as_dict(), indent=1))  # the command's product
        return 0
    if args.dry_run:
        if args.dry_run_cycles < 1:
            raise ConfigError(f"--dry-run-cycles={args.dry_run_cycles} must be >= 1")
        summary = dry_run(cfg, args.dry_run_cycles)
        print(json.dumps(summary))  # the command's product
        return 0 if summary["ok"] else 1
    return Plan(lambda opts: FrankaBackend(opts, cfg, hand=HandLink(cfg.robot_ip).start() if args.gripper else None),
                own_node=True, finish=lambda backend: backend.close(),
                banner=f"franka backend up: robot {cfg.robot_ip} ({cfg.profile}), "
                       f"{'real-time enforced' if cfg.realtime else 'no real-time (simulator)'}"
                       f"{', HOLD ONLY' if cfg.hold_only else ''}")


def run(args: argparse.Namespace) -> int:
    """Run the backend from parsed options (``ilosa plant --backend franka``, the service template); the exit code."""
    return run_service(args, name="plant", prog="ilosa plant --backend franka", prepare=prepare)


def main(argv: list[str] | None = None) -> int:
    """``python -m services.franka``: the same as ``ilosa plant --backend franka``."""
    from ..plant import registry

    argv = list(sys.argv[1:] if argv is None else argv)
    backend, args = registry.parse_args(["--backend", "franka", *argv], description=__doc__.split("\n")[0])
    return backend.load().run(args)
