"""The plant service: a robot backend behind the ``state`` / ``cmd/impedance`` keys, the simulator by default.

It publishes the robot ``state`` and applies the newest valid ``impedance`` command (zero-order
hold between commands); in simulation also the teacher's virtual ``hand`` and actions, and the
``sim/ctl/*`` controls (reset, act, disturbance, info, render). The backend is a
:class:`services.plant.protocol.Plant` (here :class:`sim_bridge.SimPlant`); the command line picks
it through :mod:`services.plant.registry`.

Safety: one :class:`services.plant.hold.HoldPolicy` decides when commands pass. The plant starts in
hold (``not_resumed``) and moves only after ``plant/ctl/resume`` (the policy server sends it when it
starts recording or executing) followed by a fresh command, so a restarted plant never resumes
motion by itself. If no valid command arrives within ``--cmd-timeout`` (wall clock; robot time for the
simulator, see Clocks) or the policy's liveliness token disappears, the plant holds compliantly at its current pose, says so in its state
and status, and resumes when commands return. A state it cannot send (for example a non-finite
force) is caught: the plant holds (``send_failed``) and keeps running.

Clocks: ``realtime`` paces physics to the wall clock (``1 / --rate`` per tick, in steps of
``SimConfig.timestep``). A plant that owns its clock (the simulator: ``owns_its_clock``) paces itself to
its policy too: a tick whose step would make the newest command older than ``--cmd-timeout`` of robot time
is not stepped (the same state is published again; ``stalled_ticks``), for at most :data:`STALL_MAX_S` of
wall time, so a late policy slows robot time instead of causing holds. ``lockstep`` makes the plant the clock: it publishes state ``k``, waits for
the command (policy) and hand (teacher) answering ``k`` from every participant holding a
``lockstep/<role>`` token, then steps one policy period. A *provisional* command (``if_quiet`` set: the
policy answered while the teacher was still answering) counts as the policy's answer once the teacher's
``feedback`` to ``k`` is zero with that ``buttons_seq``; otherwise the plant waits for the command that
stands (:mod:`services.lockstep`, :mod:`services.roster`). Before all the expected participants have
joined, simulated time does not move (a ``logger`` participant only joins, so that the recording
holds every message from t = 0).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

from ilosa.errors import ConfigError, IlosaError

from ..datadir import DEFAULT as DEFAULT_DATA_DIR, DataDir, replacing
from ..keys import LOCKSTEP_ROLES
from ..lockstep import Barrier
from ..roster import Roster
from ..runtime import ControlQueue, Pacer, paced
from ..session import Node, Reply
from .arm import ArmService, Latest
from .envelope import ENVELOPES, Envelope
from .hold import HoldConfig, HoldReason, Verdict
from .protocol import Plant, SimExtras
from .shaping import Command
from .simulated import SimRules, scene_envelope

log = logging.getLogger("ilosa.plant")

#: lockstep: a state still unanswered after this much wall time is published again [s], the same message (the
#: same seq): a service that has answered it answers again with the same answer, without acting twice
RESEND_S = 5.0
#: renders waiting for the render thread at most; more are refused
RENDERS_QUEUED = 4
#: realtime simulator: the longest its clock stands still waiting for a late command [s of wall time]; then
#: time goes on and the hold policy holds (``command_timeout``)
STALL_MAX_S = 1.0


@dataclass(frozen=True)
class PlantConfig:
    """Settings of the plant process.

    rate_hz: state messages per second; under lockstep also the policy period. ``1 / rate_hz``
      must be a whole number of physics steps (``SimConfig.timestep``); the plant checks.
    cmd_timeout_s: safe hold after this long without a valid command [s].
    participants: lockstep roles that must join before simulated time starts.
    disturbance_*: the N(mean, std) N per-axis force re-drawn every period [s].
    lockstep_timeout_s: under lockstep, simulated time is frozen while the plant waits, so a late
      answer harms nothing; the plant enters safe hold after this long without one (a hung
      policy), or at once when the policy's token disappears.
    max_time_s: stop after this much robot time (0 = run until stopped).
    data_dir: the only folder ``render`` requests may write pictures in (:mod:`services.datadir`).
    envelope: the real arms' envelope and equilibrium rules on this arm (:mod:`services.plant.simulated`) with this
      envelope (default: the Panda's, :data:`services.plant.envelope.ENVELOPES`); None: the simulator's own
      rules only (``--envelope off``, to compare with the numbers before the rules were on by default).
    hold_only: never forward a command (``hold_only``, latched; every resume is refused), as a real arm's
      ``--hold-only``.
    scene_floor: the envelope's workspace floor is the scene's (``Scene.workspace_floor``: where its tool
      touches its table, less 1 cm) when the scene declares one (:func:`services.plant.simulated.scene_envelope`);
      False: the envelope's own (an ``--envelope`` file that sets ``workspace_lower``).
    """

    scene: str = "unplug"
    clock: str = "realtime"
    rate_hz: float = 100.0
    cmd_timeout_s: float = 0.05
    participants: tuple[str, ...] = ("policy",)
    seed: int = 0
    disturbance_mean: float = 10.0
    disturbance_std: float = 5.0
    disturbance_period_s: float = 0.2
    lockstep_timeout_s: float = 60.0
    max_time_s: float = 0.0
    data_dir: str = DEFAULT_DATA_DIR
    envelope: Envelope | None = ENVELOPES["panda"]
    scene_floor: bool = True
    hold_only: bool = False

    def __post_init__(self) -> None:
        if self.clock not in ("realtime", "lockstep"):
            raise ConfigError(f"clock {self.clock!r} unknown; valid: realtime, lockstep")
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ConfigError(f"rate_hz={self.rate_hz} outside [1, 1000] Hz")
        if not 0.001 <= self.cmd_timeout_s <= 10.0:
            raise ConfigError(f"cmd_timeout_s={self.cmd_timeout_s} outside [0.001, 10] s")
        if not 0.01 <= self.lockstep_timeout_s <= 600.0:
            raise ConfigError(f"lockstep_timeout_s={self.lockstep_timeout_s} outside [0.01, 600] s")
        for role in self.participants:
            if role not in LOCKSTEP_ROLES:
                raise ConfigError(f"participant {role!r} unknown; valid: {', '.join(LOCKSTEP_ROLES)}")
        if self.disturbance_std < 0 or self.disturbance_period_s <= 0:
            raise ConfigError("disturbance_std must be >= 0 and disturbance_period_s > 0")
        if self.max_time_s < 0:
            raise ConfigError(f"max_time_s={self.max_time_s} must be >= 0")

    @property
    def period_s(self) -> float:
        """One tick of the plant [s]."""
        return 1.0 / self.rate_hz


class PlantService:
    """Serves one :class:`~services.plant.protocol.Plant`; all plant calls happen on the thread running :meth:`run`.

    The command ingress, the policy's liveliness, ``plant/ctl/resume`` and its refusals, the fault latch, the hold
    and envelope rules, state, status, events and send errors are the one command handler of every backend,
    :class:`services.plant.arm.ArmService` (:attr:`arm`); this class is the simulator's side: its clocks (the
    lockstep barrier, the stalling realtime clock), the hand, the actions, render and info. The simulator's extras
    (``hand``, ``render``, ``info``, ``substeps``, its own clock) are used when the plant has them:
    :class:`~services.plant.protocol.SimExtras`, asked once here.
    """

    def __init__(self, node: Node, plant: Plant, cfg: PlantConfig) -> None:
        self.node, self.plant, self.cfg = node, plant, cfg
        if cfg.clock not in plant.clocks:
            raise ConfigError(f"clock {cfg.clock!r} not supported by this plant; valid: {', '.join(plant.clocks)}")
        self.period = cfg.period_s
        #: the simulator's extras (hand, render, info, substeps, its own clock), or None for a plant without them
        self.extras: SimExtras | None = plant if isinstance(plant, SimExtras) else None
        extras = self.extras
        self.substeps = extras.substeps(self.period) if extras is not None else 1
        self.keys = node.keys
        self._lock = threading.RLock()  # the command handler's too: the barrier is fed under it
        self._robot_now = -math.inf  # robot time, as the plant thread last left it (commands are stamped with it)
        # a simulator owns its clock: under realtime it stands still for a late command instead of holding
        self.stalls = extras is not None and bool(extras.owns_its_clock) and cfg.clock == "realtime"
        self.barrier = Barrier()  # the answers to each state (lockstep), the hands (both clocks); under the lock
        self.controls = ControlQueue(notify=self._notify, name="plant control")  # answered on the plant thread
        self._wake = threading.Condition(self._lock)
        lockstep = cfg.clock == "lockstep"
        # the real arms' envelope and equilibrium rules, on this arm too (services.plant.simulated)
        self.envelope = cfg.envelope  # with the scene's workspace floor (services.plant.simulated.scene_envelope)
        if self.envelope is not None and cfg.scene_floor:
            self.envelope = scene_envelope(self.envelope, extras.workspace_floor if extras is not None else None)
        # the one command handler (services.plant.arm); the control loop's state is sent at once, under realtime
        # in Zenoh's real-time queue (services.session)
        self.arm = ArmService(node, log=log, clock=lambda: self._robot_now,
                              hold=HoldConfig(command_timeout_s=None if lockstep else cfg.cmd_timeout_s),
                              envelope=self.envelope, hold_only=cfg.hold_only, scene=cfg.scene, clock_name=cfg.clock,
                              state_options={"block": lockstep, "express": True, "real_time": not lockstep},
                              status_block=False, lock=self._lock, on_command=self._on_cmd if lockstep else None,
                              notify=self._wake.notify_all, serve_resume=False)
        self.hold_policy = self.arm.hold
        self.state_port = self.arm.state_port
        self.safe_hold = True
        self.hold_reason = self.hold_policy.current.text
        self.rules = SimRules(self.envelope, eq=self.arm.eq) if self.envelope is not None else None
        self._reading: dict | None = None  # the state published last (the arm as the next command finds it)
        self._held_cmd: dict | None = None  # the command in force (re-shaped each tick while its ramp runs)
        #: the handler's counts (commands received, commands_invalid, policy_lost, states, send_errors, ...) and the
        #: simulator's: commands applied, refused by the simulator, holds entered, physics ticks, ...
        self.counters = self.arm.counts
        self.counters.update({"commands_applied": 0, "commands_refused": 0, "safe_holds": 0, "ticks": 0,
                              "send_errors": 0, "actions_refused": 0,
                              **({"envelope_holds": 0} if self.envelope is not None else {}),
                              **({"stalled_ticks": 0} if self.stalls else {})})
        self._stalled_since: float | None = None  # wall time the clock began to stand still
        self._rtf = 0.0
        self.info = extras.info if extras is not None else {}
        if extras is not None:
            node.subscribe(self.keys.sim_hand, "hand", self._on_hand)
        if lockstep:
            node.subscribe(self.keys.teleop_feedback, "feedback", self._on_feedback)
        self.roster = Roster(node, self._on_participant)
        node.serve(self.keys.plant_ctl("resume"), self.controls.handler("resume"))
        for verb in ("reset", "act", "disturbance", "info", "render"):
            node.serve(self.keys.sim_ctl(verb), self.controls.handler(verb))
        self.viewer = None  # services.plant.viewer.ViewerHook with --viewer
        self._renderer: ThreadPoolExecutor | None = None  # render off the plant thread (_render_later)
        self._renders_queued = 0

    # -- zenoh threads --------------------------------------------------------------------------
    def _on_cmd(self, cmd: Command, index: int) -> None:
        """Lockstep: a command answers the state its ``state_seq`` names (the handler calls this under the lock;
        a malformed one answers none)."""
        if cmd.valid:
            self.barrier.command(cmd.message, index)

    def _on_feedback(self, _key: str, msg: dict) -> None:
        with self._wake:
            self.barrier.feedback(msg)  # a device's (state_seq < 0) answers no state: ignored there
            self._wake.notify_all()

    def _on_hand(self, _key: str, msg: dict) -> None:
        if msg["action"] != "none" and msg["action"] not in self.plant.actions():
            log.error("hand action %r refused: unknown in scene %r; valid: none, %s", msg["action"][:64],
                      self.plant.scene, ", ".join(self.plant.actions()))
            msg = {**msg, "action": "none"}  # the hand itself still answers the state
            with self._wake:
                self.counters["actions_refused"] += 1
        with self._wake:
            self.barrier.hand(msg)
            self._wake.notify_all()

    def _on_participant(self, _role: str, _alive: bool) -> None:
        with self._wake:
            self._wake.notify_all()

    def request_reset(self) -> None:
        """Queue a scene reset (what ``sim/ctl/reset`` does) for the plant thread; nobody waits for its reply."""
        self.controls.put("reset", {})

    def _notify(self) -> None:
        with self._wake:
            self._wake.notify_all()

    # -- plant thread -----------------------------------------------------------------------------
    def _run_ctl(self) -> None:
        self.controls.drain(self._do_ctl, later={"render": self._render_later})

    def _do_ctl(self, verb: str, request: dict[str, Any]) -> dict[str, Any]:
        if verb == "resume":  # the handler's rule, answered here on the plant thread (the index as of now)
            reply = self.arm.request_resume(request)
            self._event("resume_requested")
            return {**reply, "hold_reason": self.hold_reason}
        if verb == "info":
            return {"scene": self.cfg.scene, "info": self.info, "actions": list(self.plant.actions())}
        if verb == "reset":
            self._act("reset")
        elif verb == "act":
            name = request.get("name")
            if not isinstance(name, str):
                raise ConfigError(f"act needs a 'name' string; valid: {', '.join(self.plant.actions())}")
            self._act(self.extras.check_action(name) if self.extras is not None else name)
        elif verb == "disturbance":
            self._act("disturbance_on" if bool(request.get("on", True)) else "disturbance_off")
        return {}
    def _render_target(self, request: dict[str, Any]) -> tuple[Any, Path, list[int]]:
        """The request's name, the file inside the data directory and ``[width, height]`` in [16, 4096] pixels."""
        name = request.get("path")
        size = [request.get("width", 640), request.get("height", 480)]
        if not all(isinstance(v, int) and not isinstance(v, bool) and 16 <= v <= 4096 for v in size):
            raise ConfigError(f"render width and height must be integers in [16, 4096], got {size}")
        return name, DataDir(self.cfg.data_dir).target(name, (".png",)), size

    @staticmethod
    def _write_png(draw: Callable[..., str], path: Path, size: list[int]) -> None:
        with replacing(path) as fh:  # drawn into a fresh random name beside it (services.datadir)
            draw(fh, *size)

    def _render_later(self, request: dict[str, Any], reply: Reply) -> None:
        """``render`` off the plant thread: the scene is copied between two steps, drawn and written on the
        render thread (a large picture takes hundreds of ms), and physics goes on meanwhile. At most
        ``RENDERS_QUEUED`` wait; more are refused; a plant without the simulator's extras cannot render."""
        try:
            if self.extras is None:
                raise ConfigError("this plant cannot render")
            name, path, size = self._render_target(request)
            if self._renders_queued >= RENDERS_QUEUED:
                raise ConfigError(f"render refused: {RENDERS_QUEUED} renders already waiting")
            draw = self.extras.renderer_of_now()
        except IlosaError as exc:
            reply.fail(exc)
            return
        with self._lock:
            self._renders_queued += 1

        def write() -> dict[str, Any]:
            self._write_png(draw, path, size)
            return {"path": name}

        def job() -> None:
            try:
                reply.answer(write)
            finally:
                with self._lock:
                    self._renders_queued -= 1

        if self._renderer is None:
            self._renderer = ThreadPoolExecutor(max_workers=1, thread_name_prefix="plant-render")
        self._renderer.submit(job)

    def close(self) -> None:
        """Finish the renders asked for (the plant thread has stopped); the command handler stops listening."""
        if self._renderer is not None:
            self._renderer.shutdown(wait=True, cancel_futures=False)
        self.arm.close()

    @property
    def robot_time(self) -> float:
        """Robot time [s] (for the simulator: simulated time plus the time before every scene reset)."""
        return float(self.plant.time)

    def _act(self, name: str) -> None:
        event = self.plant.act(name)
        if name == "reset":  # the arm is back at its start: the equilibrium starts from there
            self._restart_rules()
        if event:
            self._event(event)

    def _event(self, name: str, **detail: Any) -> None:
        self.arm.event(self.robot_time, name, **detail)

    def _restart_rules(self) -> None:
        self.arm.restart_rules()
        self.rules = SimRules(self.envelope, eq=self.arm.eq) if self.envelope is not None else None
        self._reading = self._held_cmd = None

    def _enter_hold(self, verdict: Verdict) -> None:
        if not self.safe_hold:
            log.warning("safe hold: %s", verdict.text)
            self.counters["safe_holds"] += 1
            if self.rules is not None and self._reading is not None and self.rules.eq.latched_at_inside:  # an envelope hold: the last pose
                pose = self.rules.hold_pose(self._reading)                      # measured inside the envelope
                self.plant.hold(pose.pos, pose.quat)
            else:
                if self.rules is not None and self._reading is not None:
                    self.rules.hold_pose(self._reading)  # the pose the plant latches now: the ramp out starts there
                self.plant.hold()
            self._event("safe_hold_entered", reason=verdict.text)
        self.safe_hold, self.hold_reason = True, verdict.text

    def _apply_cmd(self, msg: Mapping[str, Any]) -> None:
        self._held_cmd = msg
        shaped = self.rules is not None and self._reading is not None
        ok = self.plant.command(self.rules.shape(msg, self._reading, self.period) if shaped else msg)
        self.counters["commands_applied"] += 1
        if not ok:
            self.counters["commands_refused"] += 1
            return
        if self.safe_hold:
            log.info("commands pass: leaving safe hold (%s)", self.hold_reason)
            self._event("safe_hold_left")
        self.safe_hold, self.hold_reason = False, ""

    def _apply_hand(self, msg: dict) -> None:
        if msg["action"] != "none":
            self._act(msg["action"])
        if msg["active"]:
            self.extras.hand(msg["target"], stiffness=msg["stiffness"], damping=msg["damping"])
        else:
            self.extras.hand(None)

    def publish_state(self) -> int | None:
        """Send the state; None (and a ``send_failed`` hold until resume) when it cannot be sent."""
        reading = self.plant.reading()
        self._reading = reading
        # lockstep: whom time waits for, so that each answering service first sees them all (services.roster)
        # (known roles only: a stray token cannot lengthen the state beyond its schema)
        participants = ",".join(sorted(self.roster.present() & set(LOCKSTEP_ROLES))) \
            if self.cfg.clock == "lockstep" else None
        seq = self.arm.publish(reading, "hold" if self.safe_hold else reading["mode"], self.hold_reason,
                               participants=participants)
        if seq is None:  # the handler latched send_failed: hold now
            self._enter_hold(self.hold_policy.current)
        return seq

    def _status(self) -> None:
        rules = {f"equilibrium_{k}": int(v) for k, v in (self.rules.counts.items() if self.rules is not None else ())
                 if k != "envelope_holds"}  # the handler counts the envelope's holds (ArmService.guard)
        self.arm.status(self.robot_time, self.hold_reason, self._rtf,
                        {**self.counters, **self._sim_counters(), **rules, **self.node.dropped.snapshot()})

    def _sim_counters(self) -> dict[str, int]:
        """The simulator's refusal counters (none for a plant without the simulator's extras)."""
        if self.extras is None:
            return {"sim_refused": 0}
        sim = self.extras.sim
        return {"sim_refused": int(sim.refused_commands), "hands_refused": int(sim.hands_refused),
                "hand_force_capped": int(sim.hand_force_capped)}

    def _step(self) -> None:
        t0 = time.perf_counter()
        try:
            self.plant.advance(self.period)
        except IlosaError as exc:  # the backend recovered (the simulator reset its scene): hold, say why
            self._restart_rules()
            self.arm.latch_fault(f"{exc}; waiting for resume", None)  # over at the next tick (_take)
            self._enter_hold(self.hold_policy.current)
            self._event("plant_fault", reason=str(exc)[:200])
        took = time.perf_counter() - t0
        if took > 0:
            self._rtf = 0.9 * self._rtf + 0.1 * (self.period / took)
        self.counters["ticks"] += 1
        with self._lock:
            self._robot_now = self.robot_time
        if self.viewer is not None:
            self.viewer.after_step(self.robot_time, self.cfg.clock == "realtime")

    def _done(self) -> bool:
        return self.cfg.max_time_s > 0 and self.robot_time >= self.cfg.max_time_s

    def run(self, stop: threading.Event) -> None:
        (self._run_lockstep if self.cfg.clock == "lockstep" else self._run_realtime)(stop)

    def _take(self) -> Latest:
        """The handler's newest command and resume; the simulator reports no fault any more (a fault of a step is
        latched by :meth:`_step`, and its scene was reset there)."""
        latest = self.arm.take(tick=False)  # ticks: the physics steps (_step)
        self.arm.latch_fault("", latest.resume)
        return latest

    def _gate(self, latest: Latest, message: Mapping[str, Any] | None, policy_alive: bool | None = None) -> None:
        """The handler's rules (:meth:`ArmService.rule`, at robot time) on the newest command, and the verdict
        applied: a hold, the new command ``message`` (None: none new this tick), or the ramp of the one in force."""
        reading = self._reading
        pose = None if reading is None else \
            (reading["tcp_pos"], reading["tcp_quat"], reading["q"], reading["twist"], reading["dq"])
        verdict = self.arm.rule(latest, now=self.robot_time, pose=pose, policy_alive=policy_alive)
        if verdict.hold:
            self._enter_hold(verdict)
        elif message is not None:
            self._apply_cmd(message)
        elif not self.safe_hold and self.rules is not None and self.rules.ramping and self._held_cmd is not None and self._reading is not None:
            # no new command this tick: the equilibrium goes on towards the one in force, v_max·dt at a time
            self.plant.command(self.rules.shape(self._held_cmd, self._reading, self.period))

    def _stall(self, robot_at: float, alive: bool) -> bool:
        """Realtime simulator: True if this tick's period must not be stepped because the policy is late.

        The command age is measured in robot time: stepping one more period would make the latest command
        (received at robot time ``robot_at``) older than ``--cmd-timeout``, the policy is alive and commands
        pass (no safe hold). The clock then stands still (the state is published again, with the same ``t``)
        until a command comes, at most :data:`STALL_MAX_S` of wall time; after that time goes on and the
        hold policy holds (``command_timeout``).
        """
        late = self.robot_time + self.period - robot_at > self.cfg.cmd_timeout_s + 1e-9
        if not (late and alive and not self.safe_hold):
            self._stalled_since = None
            return False
        now = time.monotonic()
        if self._stalled_since is None:
            self._stalled_since = now
        if now - self._stalled_since > STALL_MAX_S:
            return False
        self.counters["stalled_ticks"] += 1
        return True

    def _run_realtime(self, stop: threading.Event) -> None:
        seen = 0
        with self._lock:
            self._robot_now = self.robot_time
        status_every = max(1, int(self.cfg.rate_hz / 10))
        for _ in paced(Pacer(self.period, resync_after_s=0.5), stop):
            if self._done():
                break
            self._run_ctl()
            latest = self._take()
            with self._lock:
                hands = self.barrier.take_hands()
            for seq in sorted(hands):
                self._apply_hand(hands[seq])
            if self.stalls and self._stall(latest.received_at, latest.policy_alive):  # the clock waits for the policy
                if self.viewer is not None:
                    self.viewer.after_step(self.robot_time, True, stalled=True)
                self.publish_state()
                continue
            new = latest.index != seen and latest.command is not None and latest.command.valid
            self._gate(latest, latest.command.message if new else None)
            seen = latest.index
            self._step()
            self.publish_state()
            if self.counters["ticks"] % status_every == 0:
                self._status()

    def _run_lockstep(self, stop: threading.Event) -> None:
        expected = set(self.cfg.participants)
        started = False
        status_every = max(1, int(self.cfg.rate_hz / 10))
        while not stop.is_set() and not self._done():
            self._run_ctl()
            with self._lock:
                present = set(self.roster.present())
            if not started:
                if not expected <= present:
                    with self._wake:
                        self._wake.wait(0.05)
                    continue
                started = True
                log.info("lockstep participants joined: %s", ", ".join(sorted(present)))
            k = self.publish_state()
            if self.counters["ticks"] % status_every == 0:
                self._status()
            cmd = hand = None
            newest = self.arm.index
            waited_from = resent_at = time.monotonic()
            while k is not None and not stop.is_set():
                self._run_ctl()
                with self._wake:
                    now_present = set(self.roster.present())
                    answers = self.barrier.answers(k, now_present)  # services.lockstep
                    need_cmd = answers.needs_command
                    if answers.done:
                        cmd, hand = answers.command, answers.hand
                        newest = self.arm.index
                        break
                    if now_present - present:  # somebody (re)joined: give them a state to answer
                        present = now_present
                        k = self.publish_state()
                        if k is None:
                            break
                        continue
                    present = now_present
                    self._wake.wait(0.01)
                if time.monotonic() - resent_at > RESEND_S:  # an answer may have been lost on a dropped link
                    resent_at = time.monotonic()
                    self.counters["states_resent"] = self.counters.get("states_resent", 0) + 1
                    self.state_port.repeat()
                if time.monotonic() - waited_from > self.cfg.lockstep_timeout_s and need_cmd:
                    self._enter_hold(self.hold_policy.hold(
                        HoldReason.COMMAND_TIMEOUT, f"no command for state {k} within "
                        f"{self.cfg.lockstep_timeout_s:.1f} s", latest_index=self.arm.index))
            if stop.is_set():
                break
            latest = self._take()
            if "policy" not in present:
                self._enter_hold(self.hold_policy.hold(HoldReason.POLICY_LOST, "policy liveliness token lost",
                                                       latest_index=newest))
            if hand is not None:
                self._apply_hand(hand)
            if cmd is not None:
                msg, index = cmd
                # the barrier's answer to this state, unless a malformed command came after it: that one holds
                bad = latest.command is not None and not latest.command.valid and latest.index > index
                self._gate(latest if bad else Latest(None, self.robot_time, index, True, None), msg,
                           policy_alive=True)
            self._step()
            if not present:  # nobody to lock to: hold in real time like a real arm
                stop.wait(self.period)
