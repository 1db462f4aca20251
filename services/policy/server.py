"""The policy server: records demonstrations, trains the ILoSA policy, executes it with corrections.

Modes: ``idle -> recording -> training -> trained <-> executing``. It subscribes
the robot ``state``, teleop ``feedback`` and ``buttons``, and answers every tick
with an ``impedance`` command:

==========  =========================================================================
mode        command sent to the plant
==========  =========================================================================
idle        ``hold`` (the plant keeps its pose, compliant)
recording   ``kinesthetic`` (zero Cartesian stiffness, gravity compensation)
training    ``hold``
trained     ``hold``
executing   ``impedance`` from :meth:`ilosa.Policy.query` at the measured TCP position
==========  =========================================================================

Clocks (``--clock``): under ``realtime`` the server answers each state when it
arrives (the control thread wakes on it; the command is published at once, express
and at Zenoh's real-time priority), at most ``--rate`` states a second in the long
run (:class:`services.runtime.RateLimit`: a faster stream is thinned, the newest
state answered); a state older than ``state_timeout_s`` when the thread gets to it
is not answered: its feedback is dropped (counted, ``feedback_dropped_stale``), its
buttons wait for the next fresh state and are applied then (when more than
``MAX_BUTTONS_PER_TICK`` wait, one more is counted, ``buttons_dropped``, and logged; :mod:`.ingress`).
A tick whose command leaves more than one period after its state arrived is an overrun. Under ``lockstep`` every state ``k`` is answered by
exactly one command with ``state_seq = k``, after the teacher's feedback for
``k`` (when a teacher takes part) has been applied, so that a seed fixes every
number. With a teacher, ``--lockstep-answer parallel`` (the default) answers state
``k`` at once with a *provisional* command (``if_quiet``: what the command is if the
teacher's answer to ``k`` is zero feedback and no button), computed while the teacher
thinks; the plant applies it if that answer is quiet, so the teacher and the policy
answer in parallel, and the policy sends a command that stands only when the teacher
did something (see :mod:`services.roster`). ``serial`` waits for the teacher first.
All learning happens in :class:`ilosa.Policy`; this module only decodes, calls it,
encodes and publishes.

Persistence is the server's :class:`~.store.ModelStore`: the model file (saved on ``save``, after training
with ``--model`` and at shutdown), the journal of corrections against it, replayed at start with ``--load``,
and the demonstrations beside it. Settings and options: :mod:`.config`.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import queue
import threading
import time
from typing import Any, Callable

from ilosa import Policy, PolicyConfig
from ilosa.errors import IlosaError, SchemaError

from ..config_files import load_json_config
from ..keys import POLICY_VERBS
from ..lockstep import Decision, Scheduler, Step
from ..roster import PARTICIPANT_WAIT_S, Roster
from ..runtime import ControlQueue, Plan, RateLimit, output_file, service_main
from ..session import Node, PendingRequest, Reply
from .background import Jobs
from .config import ServerConfig, add_arguments
from .feedback_gate import FeedbackGate
from .ingress import RealtimeIngress
from .wake import Wake
from .journal import Journal
from .store import ModelStore, open_journal, replayed_records
from .query_kernel import COMPILED_QUERY
from .teaching import TeachingSession, policy_or_error

log = logging.getLogger("ilosa.policy")

#: realtime: feedback increments applied per tick (more are summed into the last one), button events
#: applied per tick (more are counted and dropped), inbox items handled per tick
#: (a tick is one answered state; with no state arriving the loop still wakes once a period)
#: realtime: longest time between two log lines of a training's progress [s]
TRAINING_LOG_S = 2.0
MAX_INBOX_PER_TICK = 64
#: the plant's resume: wait this long for its answer [s]; realtime retries after RESUME_RETRY_S [s] of wall
#: time, lockstep (time frozen while it waits) up to RESUME_TRIES times before sending its command anyway
RESUME_TIMEOUT_S, RESUME_RETRY_S, RESUME_TRIES = 2.0, 1.0, 20


class PolicyServer:
    """Wraps a :class:`services.policy.teaching.TeachingSession`; it is touched only from the thread running :meth:`run`."""

    def __init__(self, node: Node, cfg: ServerConfig, policy_config: PolicyConfig,
                 policy: Policy | None = None, journal: Journal | None = None) -> None:
        """``journal``: already started against the model ``policy`` was loaded from (see :func:`open_journal`)."""
        self.node, self.cfg = node, cfg
        self.keys = node.keys
        self.session = TeachingSession(policy_config, policy, record_hz=cfg.record_hz, seed=cfg.seed,
                                       journal=journal, on_trained=lambda: self.store.after_training(),
                                       query_kernel=COMPILED_QUERY)
        if cfg.clock == "realtime" and policy is not None:  # the compiled query loaded before the first state
            COMPILED_QUERY.wait_warm()
        self.store = ModelStore(cfg, self.session, self._publish_events)
        self._inbox: queue.Queue = queue.Queue()
        self._wake = Wake()  # realtime: a state or an inbox item is waiting for the control thread
        self._gate = FeedbackGate()  # a replayed feedback message is dropped (realtime: in the ingress)
        # lockstep: which state to answer when, provisional or standing (services.lockstep, the policy's side)
        self.scheduler = Scheduler(parallel=cfg.lockstep_answer == "parallel", wait_s=PARTICIPANT_WAIT_S)
        self._latest: dict | None = None  # the newest state taken in (what a control verb acts on)
        self.provisional_sent = self.provisional_taken = 0  # lockstep parallel: provisional commands, and quiet answers
        self._last_status_t = -math.inf
        self._last_status_wall = self._last_tick_wall = -math.inf  # realtime: monotonic [s] of the last status, tick
        self._tick_times: list[float] = []
        self.overruns = 0
        self.states_stale = 0
        self._resume_retry_at = -math.inf
        self._resume_pending: PendingRequest | None = None  # realtime: the resume asked, its answer not yet in
        self.feedback_dropped = 0  # corrections that arrived while the robot state was stale (not applied)
        self.commands_unsendable = 0  # commands the schema refused, replaced by a hold at the measured pose
        realtime = cfg.clock == "realtime"  # the command leaves at once; realtime: in a queue of its own
        self.cmd = node.sender(self.keys.cmd_impedance, "impedance", block=not realtime, express=True,
                               real_time=realtime)
        self.status = node.sender(self.keys.policy_status, "policy_status")
        self.events = node.sender(self.keys.events("policy"), "event", block=True)
        self._worker: Jobs | None = None
        self._training_replies: list[Reply] = []  # realtime: 'train' requests answered once training is done
        if cfg.clock == "lockstep":  # every message in order through the inbox: a seed fixes every number
            node.subscribe(self.keys.state, "state", lambda _k, m: self._inbox.put(("state", m)))
            node.subscribe(self.keys.teleop_feedback, "feedback", lambda _k, m: self._inbox.put(("feedback", m)))
            node.subscribe(self.keys.teleop_buttons, "buttons", lambda _k, m: self._inbox.put(("buttons", m)))
        else:  # bounded slots: the newest state, the sum of the tick's feedback, a few buttons
            self.ingress = RealtimeIngress(self._gate, self._wake)
            node.subscribe(self.keys.state, "state", self.ingress.on_state)
            node.subscribe(self.keys.teleop_feedback, "feedback", self.ingress.on_feedback)
            node.subscribe(self.keys.teleop_buttons, "buttons", self.ingress.on_buttons)
            self._worker = Jobs(lambda job: self._post("done", job), name="policy-background")
            self.store.background = self._in_background
            self.session.background = lambda fit, done: self._in_background(fit, done, self.session.training_failed,
                                                                            "training", cfg.train_timeout_s)
        self.training_runs = (0, 0)  # (optimiser runs done, runs in all) of the latest training
        self.training_lml = 0.0  # its best log marginal likelihood so far
        self._progress_logged_at = -math.inf
        self.session.training_progress = self._on_training_progress
        self._warned_unseen = False
        self.roster = Roster(node, lambda _role, _alive: self._post("wake", None))
        # control verbs, answered on the control thread: each request is taken in its place among the inbox's
        # messages (a marker per request), so that under lockstep a seed fixes every number; training runs
        # on the server's thread under lockstep and takes minutes on a busy machine
        self.controls = ControlQueue(lambda: self._post("ctl", None), name="policy control",
                                     timeouts={"train": 600.0})
        self._later = None if self._worker is None else {  # realtime: answered when their background job ends
            "load": self.store.load_in_background, "save": self._save_later, "train": self._train_later}
        for verb in POLICY_VERBS:
            node.serve(self.keys.policy_ctl(verb), self.controls.handler(verb))

    def _on_training_progress(self, done: int, runs: int, best_lml: float) -> None:
        """After each optimiser run of a training (the training thread): kept for the status, logged at most
        every TRAINING_LOG_S s (and the last run)."""
        self.training_runs, self.training_lml = (done, runs), float(best_lml) if math.isfinite(best_lml) else 0.0
        now = time.monotonic()
        if done == runs or done == 1 or now - self._progress_logged_at >= TRAINING_LOG_S:
            self._progress_logged_at = now
            log.info("training: %d of %d optimiser runs done, best log-likelihood %.6g", done, runs, best_lml)

    @property
    def policy(self) -> Policy | None:
        return self.session.policy

    @property
    def mode(self) -> str:
        return self.session.mode

    # -- zenoh-thread entry points (they only enqueue or fill a slot) --------------------------
    def _post(self, kind: str, value: Any) -> None:
        """Hand an item to the control thread (any thread) and wake it."""
        self._inbox.put((kind, value))
        self._wake.set()

    def _in_background(self, job: Callable[[], Any], done: Callable[[Any], None],
                       failed: Callable[[BaseException], None], what: str, timeout_s: float | None = None,
                       late: Callable[[Any], None] | None = None) -> None:
        """Run ``job()`` on a background thread; then ``done(result)`` or ``failed(error)`` on this one; a job
        still running after ``timeout_s`` (default ``job_timeout_s``) is abandoned and fails (``late``: see Jobs)."""
        self._worker.submit(job, done, failed, self.cfg.job_timeout_s if timeout_s is None else timeout_s, what, late)

    def close(self) -> None:
        """Stop the background jobs: a file being written is waited for (at most ``job_timeout_s``), a fit is
        left behind; never blocks for longer, so that a stuck job cannot stop the shutdown and its save."""
        if self._worker is not None:
            if not self._worker.close(self.cfg.job_timeout_s if self.store.saving is not None else 0.0):
                log.warning("a background %s is still running at shutdown: left behind", self._worker.running.what)
            if self.store.saving is not None:
                self.store.end_recording()

    # -- control verbs (run on the server thread) ------------------------------------------------
    def _do_ctl(self, verb: str, request: dict[str, Any]) -> dict[str, Any]:
        if verb == "save":
            name = request.get("path")
            if name is None:
                return {"path": self.store.save()}
            self.store.save(self.store.target(name))
            return {"path": name}
        if verb == "load":
            return {"n_points": self.store.load(request).size}
        if verb == "status":  # and the file the policy was loaded from or last saved to ("" none): what a
            return {**self._status_fields(), "model": self.store.model_file or ""}  # late viewer reads
        if verb == "reset":
            self.store.model_file = None
            self.session.reset()
            return {}
        if verb == "configure":  # execution-only settings (Policy.EXECUTION_FIELDS); saved with the next save
            if self.policy is None:
                raise IlosaError("nothing to configure: no trained policy yet")
            self.policy.configure_execution_inplace(**request)
            config = {k: getattr(self.policy.config, k) for k in Policy.EXECUTION_FIELDS}
            self.session.events.append(("policy_configured", config))
            self._publish_events()
            return {"config": config}
        try:
            self.session.handle(verb, self._latest, strict=True)
        finally:
            self._publish_events()
        return {"mode": self.mode, "demos": len(self.session.demos)}

    def _save_later(self, request: dict[str, Any], reply: Reply) -> None:
        """Realtime ``save``: written on the background thread, answered when it is in place."""
        name = request.get("path")
        try:
            path = None if name is None else self.store.target(name)
        except IlosaError as exc:
            reply.fail(exc)
        else:
            self.store.save_in_background(path, reply, name)

    def _train_later(self, request: dict[str, Any], reply: Reply) -> None:
        """Realtime ``train``: the fit runs on the background thread; answered once trained and saved."""
        try:
            result = self._do_ctl("train", request)
        except Exception as exc:  # handed to the asker like any other answer
            reply.fail(exc)
        else:
            if self.mode == "training":  # answered when the background fit is done (_after_job)
                self._training_replies.append(reply)
            else:
                reply.answer(lambda: result)

    def _publish_events(self) -> None:
        for name, detail in self.session.take_events():
            self.events.send({"t": self.session.now, "source": "policy", "name": name, "detail": detail})

    # -- one control tick ----------------------------------------------------------------------------
    def tick(self, state: dict, feedback: list[dict], buttons: list[dict], send: bool = True) -> None:
        """Apply buttons and feedback received for ``state``, then answer with one command (``send`` False:
        the provisional command already sent is this tick's: lockstep's quiet tick)."""
        cmd = self.session.tick(state, [b["event"] for b in buttons if b["event"] != "none"],
                                [f["translation"] for f in feedback],
                                [f["rotation"] for f in feedback if f.get("rotation") is not None])
        self._publish_events()
        if self.session.resume_wanted:
            self._resume_plant()
        if send:
            self._send_command(cmd, state)
        self.store.checkpoint()
        if state["t"] - self._last_status_t >= 1.0 / self.cfg.status_hz - 1e-9:
            self._last_status_t = state["t"]
            self._last_status_wall = time.monotonic()
            self.status.send(self._status_fields())

    def _idle_status(self) -> None:
        """Realtime: with no state to answer (no plant, or a stale one) the status still goes out, ``status_hz``
        a second by the wall clock, so that a watcher sees the server and its mode."""
        now = time.monotonic()
        period = 1.0 / self.cfg.status_hz
        if now - self._last_tick_wall >= period and now - self._last_status_wall >= period:
            self._last_status_wall = now
            self.status.send(self._status_fields())

    def _send_command(self, cmd: dict, state: dict) -> None:
        """Publish ``cmd``; one the schema refuses (a stiffness beyond the contract's, say) becomes a hold at the
        measured pose of ``state``, counted as ``commands_unsendable``: the server never ends on its own message."""
        try:
            self.cmd.send(cmd)
            return
        except SchemaError as exc:
            self.commands_unsendable += 1
            if self.commands_unsendable == 1 or self.commands_unsendable % 1000 == 0:
                log.error("command not sendable (%s): holding at the measured pose (%d so far)", exc,
                          self.commands_unsendable)
        try:
            self.cmd.send({**self.session.hold(state), **({"if_quiet": cmd["if_quiet"]} if "if_quiet" in cmd else {})})
        except SchemaError as exc:  # not reached: the state passed the same schema
            log.error("hold not sendable either (%s)", exc)

    def _resume_plant(self) -> None:
        """Ask the plant to leave its start-up hold before the first command of a recording or execution.

        Realtime, the request does not wait: it is sent on one tick and its answer taken on a later one
        (:class:`services.session.PendingRequest`), so that a plant whose ctl exists but does not answer never
        stops the control thread (a blocking request held it for RESUME_TIMEOUT_S, every state unanswered).
        Lockstep (time frozen while it waits) asks up to RESUME_TRIES times before the command goes out."""
        if self.cfg.clock == "lockstep":
            self._resume_waiting()
            return
        if self._resume_pending is None:
            if time.monotonic() < self._resume_retry_at:
                return
            try:
                self._resume_pending = self.node.request_later(self.keys.plant_ctl("resume"),
                                                               timeout=RESUME_TIMEOUT_S)
            except Exception as exc:  # a session closing under us: retried like a refusal
                self._resume_failed(str(exc))
                return
        try:
            reply = self._resume_pending.poll()
        except Exception as exc:  # no plant yet, none answering, or a link down: the plant holds, we retry
            self._resume_pending = None
            self._resume_failed(str(exc))
            return
        if reply is not None:
            self._resume_pending = None
            why = self._refusal(reply)
            if why is not None:  # retried after RESUME_RETRY_S
                self._resume_failed(why)

    def _resume_waiting(self) -> None:
        """Lockstep: the resume asked and waited for, up to RESUME_TRIES times."""
        if time.monotonic() < self._resume_retry_at:
            return
        for attempt in range(RESUME_TRIES):
            try:
                why = self._refusal(self.node.request(self.keys.plant_ctl("resume"), timeout=RESUME_TIMEOUT_S))
                if why is None:
                    return
            except Exception as exc:  # no plant yet, or a link down: the plant stays in hold, we retry
                why = str(exc)
            if attempt + 1 < RESUME_TRIES:
                time.sleep(0.1)
        self._resume_failed(why)

    def _refusal(self, reply: dict[str, Any]) -> str | None:
        """The plant's answer to a resume: None once it has resumed (taken and logged), else why it refused."""
        if reply.get("ok"):
            self.session.resume_wanted = False
            log.info("plant resumed")
            return None
        return str(reply.get("error", reply))

    def _resume_failed(self, why: str) -> None:
        self._resume_retry_at = time.monotonic() + RESUME_RETRY_S
        log.warning("the plant did not resume (%s); it holds until it does, retrying", why[:200])

    def _status_fields(self) -> dict[str, Any]:
        rate = 0.0
        if len(self._tick_times) >= 2:
            span = self._tick_times[-1] - self._tick_times[0]
            rate = (len(self._tick_times) - 1) / span if span > 0 else 0.0
        return {"t": self.session.now, **self.session.status(), "rate_hz": float(rate), "overruns": self.overruns,
                "counters": {**self.session.counters, "states_stale": self.states_stale,
                             # samples of the demonstrations recorded (growing while recording; what a viewer
                             # shows then: n_points is the trained policy's)
                             "samples_recorded": sum(len(d) for d in self.session.demos),
                             **({"commands_unsendable": self.commands_unsendable} if self.commands_unsendable else {}),
                             **({"feedback_replayed": self._gate.dropped} if self._gate.dropped else {}),
                             **({"feedback_ahead": self._gate.ahead} if self._gate.ahead else {}),
                             "feedback_dropped_stale": self.feedback_dropped,
                             **({"provisional_sent": self.provisional_sent, "provisional_taken": self.provisional_taken}
                                if self.cfg.clock == "lockstep" else {}),
                             **({"feedback_coalesced": self.ingress.feedback_coalesced,
                                 "buttons_dropped": self.ingress.buttons_dropped,
                                 "saves_started": self.store.saves_started, "saves_failed": self.store.saves_failed,
                                 "training_runs_done": self.training_runs[0], "training_runs": self.training_runs[1],
                                 "training_log_likelihood": self.training_lml, "checkpoints": self.store.checkpoints}
                                if self._worker is not None else {}),
                             **self.node.dropped.snapshot()}}

    # -- loops -----------------------------------------------------------------------------------------
    def _dispatch(self, kind: str, value: Any) -> dict | None:
        """Handle one inbox item; returns a new state if the item was one."""
        if kind == "state":
            self._gate.clock(value["t"])
            return value
        if kind == "feedback":  # lockstep only (realtime feedback and buttons go to the ingress)
            if self._gate.fresh(value):
                self.scheduler.feedback(value)
        elif kind == "buttons":
            self.scheduler.buttons(value)
        elif kind == "ctl":  # one request per marker: the one queued with it
            self.controls.drain(self._do_ctl, self._later, limit=1)
        elif kind == "done":  # a background job finished: apply its result here, on the control thread
            self._worker.finish(value)
            self._after_job()
        return None

    def _after_job(self) -> None:
        """A background job ended (or was abandoned): publish, and answer ``train`` once trained and saved."""
        self._publish_events()
        if self.mode != "training" and self.store.saving is None:  # trained, and saved (the journal's base)
            for waiting in self._training_replies:
                waiting.answer(lambda: {"mode": self.mode})
            self._training_replies = []

    def _poll_jobs(self) -> None:
        """Abandon a background job past its deadline (realtime, once a pass)."""
        before = self._worker.abandoned
        self._worker.poll()
        if self._worker.abandoned != before:
            log.error("background job abandoned at its deadline; training, saving and loading go on")
            self._after_job()

    def run(self, stop: threading.Event) -> None:
        (self._run_lockstep if self.cfg.clock == "lockstep" else self._run_realtime)(stop)

    def _run_lockstep(self, stop: threading.Event) -> None:
        """Take the inbox's messages in order and do what the scheduler decides (services.lockstep)."""
        while not stop.is_set():
            try:
                kind, value = self._inbox.get(timeout=0.05)
            except queue.Empty:
                kind = value = None
            new = self._dispatch(kind, value) if kind is not None else None
            if new is not None:
                for decision in self.scheduler.state(new, time.monotonic()):
                    self._act(decision, tick=False)
                if self.scheduler.pending is new:
                    self._latest = new
            pending = self.scheduler.pending
            if pending is None:
                continue
            # what this tick sends must reach every participant the plant counts (services.roster)
            unseen = self.roster.missing(pending)
            teacher = "teacher" in self.roster.present() or (self.cfg.expect_teacher
                                                             and not self.roster.has_left("teacher"))
            while (decision := self.scheduler.next(time.monotonic(), unseen, teacher,
                                                   busy=self.session.resume_wanted)).step is not Step.WAIT:
                self._act(decision)

    def _act(self, decision: Decision, tick: bool = True) -> None:
        """Do one lockstep step (``tick``: one answered at its turn, counted in the status's rate)."""
        state = decision.state
        if decision.unseen and not self._warned_unseen:
            self._warned_unseen = True
            log.warning("lockstep: acting on state %d without having seen %s within %.0f s", state["seq"],
                        ", ".join(sorted(decision.unseen)), PARTICIPANT_WAIT_S)
        if decision.step is Step.REPEAT:  # the last command sent is that state's, provisional or standing
            self.cmd.repeat()
            return
        if decision.step is Step.PROVISIONAL:  # as if the teacher's answer were quiet
            self._send_command({**self.session.preview(state), "if_quiet": decision.assumed}, state)
            self.provisional_sent += 1
            return
        if tick:
            self._tick_times = (self._tick_times + [time.monotonic()])[-200:]
        if decision.step is Step.QUIET:  # the tick the provisional command assumed; nothing more is sent
            self.provisional_taken += 1
            self.tick(state, [], [], send=False)
        else:
            self.tick(state, list(decision.feedback), list(decision.buttons))

    def _run_realtime(self, stop: threading.Event) -> None:
        """Answer each state as it arrives (at most ``rate_hz`` a second); wake at least once a period
        for control requests, finished background jobs and the stale-state bookkeeping."""
        period = 1.0 / self.cfg.rate_hz
        limit = RateLimit(self.cfg.rate_hz, burst=2.0)
        answered = 0  # the arrival count of the newest state answered (or found stale)
        timeout = period
        while not stop.is_set():
            woke = self._wake.wait(timeout)  # consumed before the slots are read: an arrival after it signals again
            timeout = period
            for _ in range(MAX_INBOX_PER_TICK):  # control requests and finished background jobs
                try:
                    kind, value = self._inbox.get_nowait()
                except queue.Empty:
                    break
                else:
                    self._dispatch(kind, value)
            else:
                self._wake.set()  # more are waiting: handled on the next pass, after this one's state
            self._poll_jobs()
            self._idle_status()
            state, at, arrived = self.ingress.newest()
            if state is None:
                continue
            self._latest = state
            age = time.monotonic() - at
            if age > self.cfg.state_timeout_s:  # nothing fresh to answer: no command, corrections dropped;
                if arrived != answered or not woke:  # buttons wait for the next fresh state (a goal is never lost)
                    answered = arrived
                    self.states_stale += 1
                    feedback, _ = self.ingress.take_inputs(buttons=False)
                    self.feedback_dropped += sum(1 for f in feedback if any(v != 0.0 for v in f["translation"]))
                continue
            if arrived == answered:
                continue
            if not limit.take():  # faster than --rate: the newest state is answered when a token is there
                timeout = limit.wait_s()
                continue
            answered = arrived
            feedback, buttons = self.ingress.take_inputs()
            self._last_tick_wall = time.monotonic()
            self._tick_times = (self._tick_times + [time.monotonic()])[-200:]
            self.tick(state, feedback, buttons)
            if time.monotonic() - at > period:
                self.overruns += 1


def prepare(args: argparse.Namespace, _stop: threading.Event) -> Plan:
    if args.model:  # a folder (or a place that cannot be written) is bad input now, not a failed save at the end
        output_file(args.model, "--model file")
    journal_path = None if args.no_journal else args.journal or (f"{args.model}.journal" if args.model else None)
    cfg = ServerConfig(rate_hz=args.rate, record_hz=args.record_rate, clock=args.clock,
                       model_path=args.model, seed=args.seed,
                       expect_teacher=args.expect_teacher, journal_path=journal_path,
                       journal_fsync=args.journal_fsync, data_dir=args.data_dir,
                       lockstep_answer=args.lockstep_answer, job_timeout_s=args.job_timeout,
                       journal_checkpoint=args.journal_checkpoint)
    overrides = load_json_config(args.policy_config) if args.policy_config else {}
    policy = policy_or_error(args.load) if args.load else None
    if policy is not None:  # a learned policy keeps its data; only execution settings may change
        policy.configure_execution_inplace(**overrides)
        pcfg = policy.config
    else:
        pcfg = PolicyConfig.from_dict(overrides)
    journal, usable = open_journal(journal_path, args.load, policy, cfg.journal_fsync, args.journal_recover)
    replayed = replayed_records(journal_path, args.load) if journal is not None else []
    if not usable:
        cfg = dataclasses.replace(cfg, journal_path=None)

    def build(node: Node) -> PolicyServer:
        server = PolicyServer(node, cfg, pcfg, policy, journal)
        server.store.model_file = args.load
        if args.load:
            server.store.load_demonstrations(args.load)
            server.session.edits += replayed  # the journal's corrections, replayed onto the loaded file
        if policy is not None and args.execute:
            server.session.handle("execute", None)
        log.info("policy server up (%s clock, %.0f Hz, mode %s)", cfg.clock, cfg.rate_hz, server.mode)
        return server

    def finish(server: PolicyServer) -> None:
        server.close()
        if cfg.model_path and server.policy is not None:
            try:
                server.store.save()
                log.info("model saved to %s", cfg.model_path)
            except IlosaError as exc:
                log.error("could not save the model at shutdown: %s", exc)

    return Plan(build, lockstep_role="policy" if cfg.clock == "lockstep" else None, finish=finish)


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name="policy", prog="ilosa policy", doc=__doc__, add_arguments=add_arguments,
                        prepare=prepare)


if __name__ == "__main__":
    raise SystemExit(main())
