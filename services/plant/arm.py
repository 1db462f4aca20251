"""The one command handler of every plant backend, written once: the simulator's plant service
(:mod:`services.plant.service`), the ROS 2 bridge and the Franka backend each own an :class:`ArmService` and keep
only their transport (read the state, apply the output, the robot clock), their profile and their loop.

:class:`ArmService` runs on the backend's Node ``plant`` and holds

- **the command ingress**: ``cmd/impedance`` decoded here by :func:`services.plant.shaping.decode_command`
  (not by ``Node.subscribe``), so that a malformed or non-finite command is counted (``commands_invalid``)
  and forces a hold instead of leaving an older command in force; each command is numbered (the hold
  policy's index) and stamped with **robot time** (the ``clock`` the backend gives: the simulator's time as
  its plant thread last left it, the Franka loop's robot clock, the ROS side's receive clock), so command ages
  are robot time on every backend;
- **the policy's liveliness** (``alive/policy``; ``policy_lost`` counts its losses);
- **``plant/ctl/resume``** and its refusals (:meth:`ArmService.request_resume`): a plant started with
  ``--hold-only`` never resumes, nor does one whose robot reports a fault (:meth:`ArmService.latch_fault`), nor
  one whose backend has a reason of its own (``refusal``: the ROS controller's stiffness not set); an accepted
  resume releases the latched hold on the next fresh command (:class:`services.plant.hold.HoldPolicy`);
- **the fault latch**: while the robot reports a fault, ``plant_fault`` is latched again every tick, and a
  resume meanwhile is void; after it a resume and a fresh command are needed;
- **the rules, from this one place**: :meth:`ArmService.rule` asks the hold policy
  (:meth:`services.plant.hold.HoldPolicy.check`) about the newest command and then the motion envelope
  (:func:`services.plant.envelope.guard`, on the :class:`services.plant.equilibrium.Equilibrium` the shaping
  shares); a real arm's :meth:`ArmService.decide` shapes what passes (:func:`services.plant.shaping.decide`,
  from the stiffness the controller was last let through); the simulator's plant service shapes with
  :class:`services.plant.simulated.SimRules` on the same equilibrium;
- **the wire out**: ``state`` (:meth:`ArmService.publish`; a state that cannot be sent latches ``send_failed``),
  ``plant/status`` (:meth:`ArmService.status`; a real arm's :meth:`ArmService.report` sends it at ``status_hz``
  and at once when the hold reason's code changes, with ``safe_hold_entered`` / ``safe_hold_left``),
  ``events/plant`` (:meth:`ArmService.event`); no send error is ever raised (``send_errors`` counts them).

A backend's tick is then: :meth:`ArmService.take` the latest command, :meth:`latch_fault` with what its robot
reports, :meth:`rule` (its state age, its staleness, its measured pose), :meth:`decide` (or the simulator's
rules), send the output to its controller, :meth:`publish_state` and :meth:`report`.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
from typing import Any, Callable, Mapping, NamedTuple

import zenoh

from ilosa.errors import ConfigError

from .. import schemas
from ..session import Node, undeclare_all
from .envelope import Envelope, guard
from .equilibrium import Equilibrium
from .hold import FORWARD, HoldConfig, HoldPolicy, HoldReason, Verdict
from .shaping import Command, Measured, Output, SafetyLimits, Stiffness, decide, decode_command

#: the ``scene`` of a real arm's state and status
SCENE = "real"


class Latest(NamedTuple):
    """The newest command as one tick sees it. command: None before the first; received_at: robot time [s] it
    arrived (-inf before the first); index: commands received so far, valid or not; policy_alive: the policy's
    liveliness token is present; resume: the index at a resume asked for since the last tick (None: none)."""

    command: Command | None
    received_at: float
    index: int
    policy_alive: bool
    resume: int | None

    @property
    def gripper(self) -> tuple[float, bool] | None:
        """The newest command's gripper target: its width [m] and whether to grasp (None: it names none)."""
        msg = None if self.command is None else self.command.message
        if msg is None or msg.get("gripper_width") is None:
            return None
        return float(msg["gripper_width"]), bool(msg.get("gripper_grasp"))


class ArmService:
    """The command handler of one plant backend (see the module docstring), on ``node``.

    clock: robot time now [s] (command arrival stamps); hold: the hold policy's limits; limits, envelope,
    rotational [N m/rad]: the shaping's (envelope None: no envelope rules, the simulator's ``--envelope off``);
    status_hz: ``plant/status`` rate of :meth:`report` [Hz]; hold_only: latch ``hold_only`` and refuse every
    resume; refusal: the backend's own reason to refuse a resume ("" none); fault_hint: what a resume refused for
    a fault says to do; on_invalid(command) / on_policy_lost(): called on the Zenoh thread at once (a backend
    that swaps a hold into its loop without waiting for the next tick); policy_alive: the liveliness assumed
    before any token is seen (False: commands pass only once a ``policy`` token is seen; True, the Franka
    backend's: only a token that goes away holds).

    What the simulator's plant service needs besides: scene and clock_name (the ``scene`` and ``clock`` of its
    state and status), state_options (its state sender's: ``block``, ``express``, ``real_time``),
    status_block, lock (its own, so that its lockstep barrier is fed under the same lock), on_command(command,
    index) and notify() (called under the lock when a command arrives, and notify when the liveliness changes
    too), serve_resume False (it answers ``plant/ctl/resume`` on its own thread, through
    :meth:`request_resume`).
    """

    def __init__(self, node: Node, *, log: logging.Logger, clock: Callable[[], float], hold: HoldConfig,
                 envelope: Envelope | None, status_hz: float = 10.0, limits: SafetyLimits = SafetyLimits(),
                 rotational: float = 0.0, hold_only: bool = False, refusal: Callable[[], str] = lambda: "",
                 fault_hint: str = "resume once it is gone",
                 on_invalid: Callable[[Command], None] | None = None,
                 on_policy_lost: Callable[[], None] | None = None, policy_alive: bool = False,
                 scene: str = SCENE, clock_name: str = "realtime", state_options: Mapping[str, Any] | None = None,
                 status_block: bool = True, lock: Any = None,
                 on_command: Callable[[Command, int], None] | None = None, notify: Callable[[], None] | None = None,
                 serve_resume: bool = True) -> None:
        self.node, self.log, self.clock = node, log, clock
        self.limits, self.envelope, self.rotational, self.status_hz = limits, envelope, rotational, status_hz
        self.hold_only, self._refusal, self._fault_hint = hold_only, refusal, fault_hint
        self._on_invalid, self._on_policy_lost = on_invalid, on_policy_lost
        self._on_command_hook, self._notify = on_command, notify
        self.scene, self.clock_name = scene, clock_name
        keys = node.keys
        self.state_port = node.sender(keys.state, "state", **dict(state_options or {}))
        self.status_port = node.sender(keys.plant_status, "plant_status", block=status_block)
        self.event_port = node.sender(keys.events("plant"), "event", block=True)
        # guards what the Zenoh threads touch, the counts included (re-entrant: the simulator's lockstep loop
        # publishes a state while it holds it)
        self.lock = lock if lock is not None else threading.RLock()
        self.counts: dict[str, int] = {"commands": 0, "commands_invalid": 0, "policy_lost": 0, "states": 0,
                                       "ticks": 0}
        self._command: Command | None = None
        self._received_at = -math.inf
        self._index = 0
        self._policy_alive = policy_alive
        self._resume: int | None = None
        self.hold = HoldPolicy(hold)
        if hold_only:
            self.hold.latch(HoldReason.HOLD_ONLY, "started with --hold-only")
        self.fault = ""  # what the robot reported at the last tick ("" none)
        self.eq: Equilibrium | None = None
        self.restart_rules()
        self._last_code: str | None = None
        self._t_status = -math.inf
        self._sub = node.session.declare_subscriber(keys.cmd_impedance, self._on_command)
        node.watch_liveliness(keys.alive("policy"), self._on_policy_alive)
        if serve_resume:
            node.serve(keys.plant_ctl("resume"), self._on_resume)

    def restart_rules(self) -> None:
        """The shaping state from scratch (at start, and when a simulator's arm is back at its start): what the
        controller was last let through (nothing), and the equilibrium (none sent yet, no hold latched)."""
        self.last = Stiffness.zero()
        env = self.envelope
        self.eq = None if env is None else \
            Equilibrium(env.max_equilibrium_speed, env.max_equilibrium_angular_speed, env.box)

    # -- zenoh threads --------------------------------------------------------------------------------
    def _on_command(self, sample: zenoh.Sample) -> None:
        cmd = decode_command(sample.payload.to_bytes(), self.node.dropped, self.log)
        with self.lock:
            self._command, self._received_at = cmd, self.clock()
            self._index += 1
            self.counts["commands" if cmd.valid else "commands_invalid"] += 1
            if self._on_command_hook is not None:
                self._on_command_hook(cmd, self._index)
            if self._notify is not None:
                self._notify()
        if not cmd.valid and self._on_invalid is not None:
            self._on_invalid(cmd)

    def _on_policy_alive(self, _key: str, alive: bool) -> None:
        with self.lock:
            self._policy_alive = alive
            if not alive:
                self.counts["policy_lost"] += 1
            if self._notify is not None:
                self._notify()
        if not alive:
            self.log.warning("policy liveliness token gone: holding until resume and a fresh command")
            if self._on_policy_lost is not None:
                self._on_policy_lost()

    def _on_resume(self, request: dict[str, Any]) -> dict[str, Any]:
        return self.request_resume(request)

    def request_resume(self, _request: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """``plant/ctl/resume``: refused (ConfigError, one line) under ``--hold-only``, during a fault, or for the
        backend's own reason; else the commands received after this call release the hold at the next tick's
        :meth:`take` (the index is taken now, not at the next tick: a command sent after this reply is fresh)."""
        if self.hold_only:
            raise ConfigError("not resumed: the plant was started with --hold-only and never forwards commands")
        if self.fault:
            raise ConfigError(f"not resumed: the robot reports {self.fault}; {self._fault_hint}")
        why = self._refusal()
        if why:
            raise ConfigError(f"not resumed: {why}")
        with self.lock:  # the index now, not at the next tick: a command sent after this reply is fresh
            self._resume = self._index
        self.log.info("resume requested: commands after #%d may move the arm", self._resume)
        return {"resumed": True, "note": "commands sent from now on move the arm"}

    # -- one tick -------------------------------------------------------------------------------------
    def take(self, tick: bool = True) -> Latest:
        """The newest command, its arrival, its index, the policy's liveliness and a resume asked for since
        the last call (taken: the next call sees None unless another came); ``tick`` counts a tick (``ticks``;
        the simulator counts its physics steps itself)."""
        with self.lock:
            resume, self._resume = self._resume, None
            if tick:
                self.counts["ticks"] += 1
            return Latest(self._command, self._received_at, self._index, self._policy_alive, resume)

    def latch_fault(self, fault: str, resume: int | None) -> None:
        """What the robot reports this tick (``fault``: the hold detail, "" none): ``plant_fault`` latched
        again while it lasts, and the pending ``resume`` is void; otherwise the resume is given to the hold
        policy."""
        if fault:
            self.hold.latch(HoldReason.PLANT_FAULT, fault)
            if fault != self.fault:
                self.log.error("the robot reports %s: holding until it is gone, a resume and a fresh command", fault)
        elif resume is not None:
            self.hold.resume(resume)
        self.fault = fault

    def rule(self, latest: Latest, *, now: float, state_age: float | None = 0.0, stale: str = "",
             pose: tuple[Any, Any, Any, Any, Any] | None = None, policy_alive: bool | None = None) -> Verdict:
        """This tick's verdict on ``latest`` (:meth:`take`), the same call on every backend: the hold policy
        (:meth:`services.plant.hold.HoldPolicy.check` at robot time ``now`` [s], the command's robot-time
        arrival, its validity, the policy's liveliness (``policy_alive`` overrides it: the lockstep clock, whose
        roster says who is present), the state's age [s] (None: no state yet) and ``stale``), then the motion
        envelope on the measured ``pose`` (pos (3,), quat (4,), q (7,), twist (6,), dq (7,); None: no state)."""
        cmd = latest.command
        verdict = self.hold.check(now=now, index=latest.index, received_at=latest.received_at,
                                  valid=cmd is None or cmd.valid, detail="" if cmd is None else cmd.detail,
                                  policy_alive=latest.policy_alive if policy_alive is None else policy_alive,
                                  state_age=state_age, stale=stale)
        if pose is not None:
            verdict = self.guard(verdict, latest.index, *pose)
        return verdict

    def guard(self, verdict: Verdict, index: int, pos: Any, quat: Any, q: Any, twist: Any, dq: Any) -> Verdict:
        """The motion envelope on the measured arm (:func:`services.plant.envelope.guard`; none without an
        envelope); ``envelope_holds`` counts the holds it enters."""
        if self.envelope is None:
            return verdict
        before = self.eq.latched_at_inside
        out = guard(self.envelope, self.eq, self.hold, verdict, index, pos, quat, q, twist, dq)
        if self.eq.latched_at_inside and not before:
            with self.lock:
                self.counts["envelope_holds"] = self.counts.get("envelope_holds", 0) + 1
        return out

    def step(self, *, now: float, fault: str, measured: Measured | None, pose: tuple[Any, Any, Any, Any, Any] | None,
             dt: float, stale: str = "") -> tuple[Output, Latest]:
        """One tick of a real arm whose controller takes the shaped command, in the order every backend follows:
        :meth:`take`, :meth:`latch_fault` with what the robot reports (``fault``, "" none), :meth:`rule` at robot
        time ``now`` [s] (the state's age is ``measured.age``, None without a state; ``stale``; the envelope on
        ``pose``) and :meth:`decide` for ``dt`` [s] with the command aged in robot time. Returns what to send to
        the controller and the command the tick saw (its gripper target, say)."""
        latest = self.take()
        command = latest.command
        if command is not None:
            command = dataclasses.replace(command, age=now - latest.received_at)
        self.latch_fault(fault, latest.resume)
        verdict = self.rule(latest, now=now, state_age=None if measured is None else measured.age, stale=stale,
                            pose=pose)
        return self.decide(measured, command, dt, verdict), latest

    def decide(self, measured: Measured | None, command: Command | None, dt: float,
               verdict: Verdict = FORWARD) -> Output:
        """What may reach the controller this tick of ``dt`` [s] (:func:`services.plant.shaping.decide`); the
        stiffness let through is the next tick's start."""
        out = decide(measured, command, self.limits, self.last, dt, verdict, rotational=self.rotational,
                     eq=self.eq, envelope=self.envelope)
        self.last = out.applied
        return out

    # -- the wire out -----------------------------------------------------------------------------------
    def send(self, port: Any, msg: dict, what: str) -> int | None:
        """Send ``msg``; its ``seq``, or None: a failure (a non-finite sample, a closed link) is counted and
        logged, never raised."""
        try:
            return port.send(msg)
        except Exception as exc:  # the plant must outlive any message it cannot send
            with self.lock:
                self.counts["send_errors"] = n = self.counts.get("send_errors", 0) + 1
            if n == 1 or n % 1000 == 0:
                self.log.error("could not send the plant's %s (#%d): %s", what, n, exc)
            return None

    def event(self, t: float, name: str, **detail: Any) -> None:
        """An ``events/plant`` event at robot time ``t`` [s]."""
        self.send(self.event_port, {"t": t, "source": "plant", "name": name, "detail": detail}, "event")

    def publish_state(self, t: float, pos: Any, quat: Any, twist: Any, q: Any, dq: Any, force: Any, mode: str,
                      hold_reason: str, gripper_width: float | None = None) -> bool:
        """Send the ``state`` measured at robot time ``t`` [s] (with the hand's width [m], if it has one); one that
        cannot be sent latches ``send_failed``."""
        reading = {"t": t, "tcp_pos": pos, "tcp_quat": quat, "twist": twist, "q": q, "dq": dq, "f_ext": force}
        extra: dict[str, Any] = {"task": {}}
        if gripper_width is not None:
            extra["gripper_width"] = min(max(float(gripper_width), 0.0), schemas.W_MAX)
        return self.publish(reading, mode, hold_reason, **extra) is not None

    def publish(self, reading: Mapping[str, Any], mode: str, hold_reason: str, **extra: Any) -> int | None:
        """Send the ``state``: the measured ``reading`` (the state's robot fields), the ``mode`` and hold reason
        in force, this plant's scene and clock, and ``extra`` fields; its ``seq``, or None: it could not be sent,
        and ``send_failed`` is latched."""
        msg = {**reading, "mode": mode, "safe_hold": bool(hold_reason), "hold_reason": hold_reason[:schemas.MAX_STR],
               "scene": self.scene, "clock": self.clock_name, **extra}
        seq = self.send(self.state_port, msg, "state")
        if seq is None:
            self.hold.latch(HoldReason.SEND_FAILED, "the state could not be sent (see the plant log); "
                            "waiting for resume")
            return None
        with self.lock:
            self.counts["states"] += 1
        return seq

    def report(self, reason: str, t: float, now: float, rtf: float, counters: Callable[[], dict[str, Any]]) -> None:
        """``plant/status`` (hold ``reason``, robot time ``t`` [s]) every ``1/status_hz`` of ``now`` [s] and at
        once when the reason's code changes, with ``safe_hold_entered`` / ``safe_hold_left`` then."""
        code = reason.split(":", 1)[0]
        changed = code != self._last_code
        if changed or now - self._t_status >= 1.0 / self.status_hz:
            self._t_status = now
            self.status(t, reason, rtf, counters())
        if changed:
            name = "safe_hold_entered" if reason else "safe_hold_left"
            self.event(t, name, reason=reason[:schemas.MAX_STR])
            (self.log.warning if reason else self.log.info)("%s: %s", name, reason or "forwarding commands")
            self._last_code = code

    def status(self, t: float, reason: str, rtf: float, counters: Mapping[str, Any]) -> None:
        """Send one ``plant/status`` now: robot time ``t`` [s], the hold ``reason`` ("" none), the real-time
        factor ``rtf`` and the ``counters``."""
        self.send(self.status_port, {"t": t, "safe_hold": bool(reason), "hold_reason": reason[:schemas.MAX_STR],
                                     "scene": self.scene, "clock": self.clock_name, "rtf": max(0.0, float(rtf)),
                                     "counters": counters}, "plant_status")

    @property
    def received_at(self) -> float:
        """Robot time [s] the newest command arrived (-inf before the first)."""
        with self.lock:
            return self._received_at

    @property
    def index(self) -> int:
        """Commands received so far, valid or not (the newest one's index)."""
        with self.lock:
            return self._index

    def snapshot_counts(self) -> dict[str, int]:
        with self.lock:
            return dict(self.counts)

    def close(self) -> None:
        undeclare_all([self._sub])
