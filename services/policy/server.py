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
``MAX_BUTTONS_PER_TICK`` wait, one more is counted, ``buttons_dropped``, and logged).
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

Persistence: the model is saved (atomically: written beside, then renamed) on ``save``, after
training when ``--model`` is given, and at shutdown. Every correction and goal mark is written to an
append-only journal (``--journal``, default ``<model>.journal``; :mod:`services.journal`) before it
is applied, against the last saved or loaded model file (its *base*); every save, load or training
starts the journal afresh against the new base. Started with ``--load M``, the server replays a
journal whose base is M, so a server killed at any moment comes back with every applied correction.
A journal for another model, or one not replayed because ``--load`` was not given, is never applied
and never overwritten: the server warns and writes no journal in that run.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ilosa import Policy, PolicyConfig
from ilosa.errors import ConfigError, IlosaError, SchemaError
from ilosa.model_file import write_snapshot

from teleop.mapping import FULL_DEFLECTION_M

from .config_files import load_json_config
from .background import Jobs
from .datadir import DEFAULT as DEFAULT_DATA_DIR, DataDir, create_temp, discard
from .feedback_gate import FeedbackGate
from .demos import DemoFileError, demos_path_for, load_demos, save_demos
from .journal import Journal, JournalCorrupt, JournalError, file_digest, quarantine, read_journal, replay
from .teaching import TeachingSession, policy_or_error
from .keys import POLICY_VERBS
from .roster import PARTICIPANT_WAIT_S, Roster
from .runtime import Plan, RateLimit, output_file, service_main
from .session import Node, Reply

log = logging.getLogger("ilosa.policy")

CLOCKS = ("realtime", "lockstep")
LOCKSTEP_ANSWERS = ("parallel", "serial")
#: realtime: feedback increments applied per tick (more are summed into the last one), button events
#: applied per tick (more are counted and dropped), inbox items handled per tick
#: (a tick is one answered state; with no state arriving the loop still wakes once a period)
MAX_FEEDBACK_PER_TICK = 8
MAX_BUTTONS_PER_TICK = 8
#: realtime: longest time between two log lines of a training's progress [s]
TRAINING_LOG_S = 2.0
MAX_INBOX_PER_TICK = 64
#: the largest attractor increment of one message, per axis [m]: the device's full deflection (the schema's bound)
FEEDBACK_MAX_M = FULL_DEFLECTION_M
#: the plant's resume: wait this long for its answer [s]; realtime retries after RESUME_RETRY_S [s] of wall
#: time, lockstep (time frozen while it waits) up to RESUME_TRIES times before sending its command anyway
RESUME_TIMEOUT_S, RESUME_RETRY_S, RESUME_TRIES = 2.0, 1.0, 20


@dataclass(frozen=True)
class ServerConfig:
    """Settings of the policy server process.

    rate_hz: control rate, commands per second (paper: 100 Hz; up to 1 kHz).
    record_hz: demonstration recording rate (authors: 10 Hz).
    clock: ``realtime`` or ``lockstep``.
    model_path: where the model is saved on request without a path, after training and at shutdown.
    journal_path: the append-only journal of corrections (None: no journal).
    journal_fsync: force every journal record to the disk (survives a power loss, not only a crash).
    data_dir: the only directory ``save`` and ``load`` requests may name files in (:mod:`services.datadir`).
    status_hz: status messages per second (by the state clock).
    state_timeout_s: realtime only; no command is sent from a state older than this.
    seed: seed of the training restarts.
    expect_teacher: lockstep only; wait for a teacher's answer to every state from the very first
      one, before its liveliness token has been seen (the plant starts time only when it has
      joined), until that token is seen to go.
    lockstep_answer: lockstep with a teacher: ``parallel`` (a provisional command while the teacher
      answers) or ``serial`` (the command only after the teacher's answer); the same numbers either way.
    job_timeout_s: realtime; a background save or load still running after this is abandoned
      (:mod:`services.background`), and shutdown waits at most this for a save being written [s].
    train_timeout_s: realtime; the same for a training fit [s].
    journal_checkpoint: realtime with ``model_path``; once the journal holds this many records the model
      is saved there (in the background), which starts the journal afresh: a restart replays at most about
      this many records, however long a flood of corrections went on.
    """

    rate_hz: float = 100.0
    record_hz: float = 10.0
    clock: str = "realtime"
    model_path: str | None = None
    status_hz: float = 10.0
    state_timeout_s: float = 0.1
    seed: int = 0
    expect_teacher: bool = False
    journal_path: str | None = None
    journal_fsync: bool = False
    data_dir: str = DEFAULT_DATA_DIR
    lockstep_answer: str = "parallel"
    job_timeout_s: float = 60.0
    train_timeout_s: float = 1800.0
    journal_checkpoint: int = 2000

    def __post_init__(self) -> None:
        if not 1 <= self.journal_checkpoint <= 10**6:
            raise ConfigError(f"journal_checkpoint={self.journal_checkpoint} outside [1, 1000000] records")
        if not (0.0 < self.job_timeout_s <= 3600.0 and 0.0 < self.train_timeout_s <= 86400.0):
            raise ConfigError(f"job_timeout_s={self.job_timeout_s} must be in (0, 3600] and "
                              f"train_timeout_s={self.train_timeout_s} in (0, 86400]")
        if self.lockstep_answer not in LOCKSTEP_ANSWERS:
            raise ConfigError(f"lockstep_answer {self.lockstep_answer!r} unknown; valid: {', '.join(LOCKSTEP_ANSWERS)}")
        if not 1.0 <= self.rate_hz <= 1000.0:
            raise ConfigError(f"rate_hz={self.rate_hz} outside [1, 1000] Hz")
        if not 0.5 <= self.record_hz <= self.rate_hz:
            raise ConfigError(f"record_hz={self.record_hz} must be in [0.5, rate_hz={self.rate_hz}]")
        if self.clock not in CLOCKS:
            raise ConfigError(f"clock {self.clock!r} unknown; valid: {', '.join(CLOCKS)}")
        if not 0.1 <= self.status_hz <= 100.0:
            raise ConfigError(f"status_hz={self.status_hz} outside [0.1, 100]")
        if not self.state_timeout_s > 0:
            raise ConfigError(f"state_timeout_s={self.state_timeout_s} must be > 0")


class PolicyServer:
    """Wraps a :class:`services.teaching.TeachingSession`; it is touched only from the thread running :meth:`run`."""

    def __init__(self, node: Node, cfg: ServerConfig, policy_config: PolicyConfig,
                 policy: Policy | None = None, journal: Journal | None = None) -> None:
        """``journal``: already started against the model ``policy`` was loaded from (see :func:`open_journal`)."""
        self.node, self.cfg = node, cfg
        self.keys = node.keys
        self.data = DataDir(cfg.data_dir)
        self.session = TeachingSession(policy_config, policy, record_hz=cfg.record_hz, seed=cfg.seed,
                                       journal=journal, on_trained=self._after_training)
        self._inbox: queue.Queue = queue.Queue()
        self._wake = threading.Event()  # realtime: a state or an inbox item is waiting for the control thread
        self._feedback: dict[int, dict] = {}
        self._gate = FeedbackGate()  # a replayed feedback message is dropped (realtime: under self._slot)
        self._buttons: list[dict] = []
        self._last_buttons_seq: dict[str, int] = {}
        self._teacher_source = "scripted"  # lockstep: the source of the teacher's feedback (the last one seen)
        self.provisional_sent = self.provisional_taken = 0  # lockstep parallel: provisional commands, and quiet answers
        self._last_status_t = -math.inf
        self._last_status_wall = self._last_tick_wall = -math.inf  # realtime: monotonic [s] of the last status, tick
        self._tick_times: list[float] = []
        self.overruns = 0
        self._warned_unseen = False
        self._saving: str | None = None  # realtime: the path a background save is writing
        self._save_next: str | None = None  # a save asked for after training while one was running
        self.saves_started = self.saves_failed = 0  # realtime: background saves begun, and failed
        self.states_stale = 0
        self._resume_retry_at = -math.inf
        self.feedback_dropped = 0  # corrections that arrived while the robot state was stale (not applied)
        self.commands_unsendable = 0  # commands the schema refused, replaced by a hold at the measured pose
        self.checkpoints = 0  # realtime: saves made because the journal reached journal_checkpoint records
        realtime = cfg.clock == "realtime"  # the command leaves at once; realtime: in a queue of its own
        self.cmd = node.sender(self.keys.cmd_impedance, "impedance", block=not realtime, express=True,
                               real_time=realtime)
        self.status = node.sender(self.keys.policy_status, "policy_status")
        self.events = node.sender(self.keys.events("policy"), "event", block=True)
        self.feedback_coalesced = 0  # realtime: feedback messages merged into another one of the same tick
        self.buttons_dropped = 0  # realtime: button events beyond MAX_BUTTONS_PER_TICK in one tick
        self._worker: Jobs | None = None
        self._training_replies: list[Reply] = []  # realtime: 'train' requests answered once training is done
        if cfg.clock == "lockstep":  # every message in order through the inbox: a seed fixes every number
            node.subscribe(self.keys.state, "state", lambda _k, m: self._inbox.put(("state", m)))
            node.subscribe(self.keys.teleop_feedback, "feedback", lambda _k, m: self._inbox.put(("feedback", m)))
            node.subscribe(self.keys.teleop_buttons, "buttons", lambda _k, m: self._inbox.put(("buttons", m)))
        else:  # bounded slots: the newest state, the sum of the tick's feedback, a few buttons
            self._slot = threading.Lock()
            self._rt_state: tuple[dict, float] | None = None
            self._rt_arrived = 0  # states arrived so far (the newest is answered once)
            self._rt_feedback: list[np.ndarray] = []
            self._rt_buttons: list[dict] = []
            node.subscribe(self.keys.state, "state", self._on_state_rt)
            node.subscribe(self.keys.teleop_feedback, "feedback", self._on_feedback_rt)
            node.subscribe(self.keys.teleop_buttons, "buttons", self._on_buttons_rt)
            self._worker = Jobs(lambda job: self._post("done", job), name="policy-background")
            self.session.background = lambda fit, done: self._in_background(fit, done, self.session.training_failed,
                                                                            "training", cfg.train_timeout_s)
        self.model_file: str | None = None  # the file the current policy was loaded from or last saved to
        self.training_runs = (0, 0)  # (optimiser runs done, runs in all) of the latest training
        self.training_lml = 0.0  # its best log marginal likelihood so far
        self._progress_logged_at = -math.inf
        self.session.training_progress = self._on_training_progress
        self.roster = Roster(node, lambda _role, _alive: self._post("wake", None))
        for verb in POLICY_VERBS:
            node.serve(self.keys.policy_ctl(verb), self._ctl_handler(verb))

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

    def _on_state_rt(self, _key: str, msg: dict) -> None:
        with self._slot:
            self._gate.clock(msg["t"])
            self._rt_state = (msg, time.monotonic())
            self._rt_arrived += 1
        self._wake.set()

    def _on_feedback_rt(self, _key: str, msg: dict) -> None:
        """Rate limit: a tick applies at most MAX_FEEDBACK_PER_TICK increments; a burst beyond is summed
        into the last one (applied with each axis clipped to the schema's bound, the device's full scale).
        A replayed message (:mod:`services.feedback_gate`) is dropped."""
        with self._slot:
            if not self._gate.fresh(msg):
                return
            if len(self._rt_feedback) < MAX_FEEDBACK_PER_TICK:
                self._rt_feedback.append(np.array(msg["translation"], dtype=float))
            else:
                self._rt_feedback[-1] += msg["translation"]
                self.feedback_coalesced += 1

    def _on_buttons_rt(self, _key: str, msg: dict) -> None:
        with self._slot:
            if msg["event"] == "none":
                return
            if len(self._rt_buttons) < MAX_BUTTONS_PER_TICK:
                self._rt_buttons.append(msg)
                return
            self.buttons_dropped += 1
            n = self.buttons_dropped
        if n <= 10 or n % 100 == 0:  # never silent; a flood does not flood the log
            log.warning("button %r from %s dropped: %d already wait for the next fresh state (buttons_dropped %d)",
                        msg["event"], msg["source"], MAX_BUTTONS_PER_TICK, n)

    def _newest_rt(self) -> tuple[dict | None, float, int]:
        """The newest state, when it came (monotonic [s]) and how many states have arrived so far."""
        with self._slot:
            state, at = self._rt_state if self._rt_state is not None else (None, -math.inf)
            return state, at, self._rt_arrived

    def _take_inputs_rt(self, buttons: bool = True) -> tuple[list[dict], list[dict]]:
        """This tick's feedback and (unless ``buttons`` is False: they wait for a fresh state) buttons,
        bounded in number, taken out of their slots."""
        with self._slot:
            feedback = [{"translation": np.clip(inc, -FEEDBACK_MAX_M, FEEDBACK_MAX_M)} for inc in self._rt_feedback]
            self._rt_feedback = []
            taken: list[dict] = []
            if buttons:
                taken, self._rt_buttons = self._rt_buttons, []
        return feedback, taken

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
            if not self._worker.close(self.cfg.job_timeout_s if self._saving is not None else 0.0):
                log.warning("a background %s is still running at shutdown: left behind", self._worker.running.what)
            if self._saving is not None:
                self._end_recording()

    def _ctl_handler(self, verb: str):
        def handle(request: dict[str, Any]) -> Mapping[str, Any]:
            reply = Reply()
            self._post("ctl", (verb, request, reply))
            # training runs on the server's thread and takes minutes on a busy machine
            return reply.wait(f"policy control {verb!r}", timeout=600.0 if verb == "train" else 30.0)
        return handle

    # -- control verbs (run on the server thread) ------------------------------------------------
    def _do_ctl(self, verb: str, request: dict[str, Any], state: dict | None) -> dict[str, Any]:
        if verb == "save":
            name = request.get("path")
            if name is None:
                return {"path": self.save()}
            self.save(str(self.data.target(name, (".npz",))))
            return {"path": name}
        if verb == "load":
            name, path = self._load_path(request)
            self._install(self._read_model(path, name), path)
            return {"n_points": self.policy.size}
        if verb == "status":  # and the file the policy was loaded from or last saved to ("" none): what a
            return {**self._status_fields(), "model": self.model_file or ""}  # late viewer reads
        if verb == "reset":
            self.model_file = None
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
            self.session.handle(verb, state, strict=True)
        finally:
            self._publish_events()
        return {"mode": self.mode, "demos": len(self.session.demos)}

    def _load_path(self, request: dict[str, Any]) -> tuple[object, str]:
        """(the request's name, the file to read) of a ``load``; DataPathError if it is not in the data dir."""
        name = request.get("path")
        if name is None:
            if not self.cfg.model_path:
                raise ConfigError("load needs a 'path' (no --model given)")
            return None, self.cfg.model_path
        return name, str(self.data.source(name, (".npz",)))

    def _load_in_background(self, request: dict[str, Any], reply: Reply) -> None:
        """Realtime ``load``: the file is read and checked off the control thread, installed on it."""
        try:
            name, path = self._load_path(request)
        except IlosaError as exc:
            reply.fail(exc)
            return

        def done(policy: Policy) -> None:
            self._install(policy, path)
            reply.answer(lambda: {"n_points": policy.size})

        self._in_background(lambda: self._read_model(path, name), done, lambda exc: reply.fail(exc), "load")

    @staticmethod
    def _read_model(path: str, name: object = None) -> Policy:
        """Load the model file ``path``; a request's ``name`` stands in for the path in the error."""
        try:
            return policy_or_error(path)
        except IlosaError as exc:
            if name is None:
                raise
            raise IlosaError(str(exc).replace(path, "<data>/" + str(name))) from None

    def _install(self, policy: Policy, path: str) -> None:
        """Make the policy loaded from ``path`` the current one, journaled against that file."""
        self.session.load(policy, str(path))
        self.model_file = str(path)
        self.load_demonstrations(str(path))
        self._start_journal(str(path))
        self._publish_events()

    def save(self, path: str | None = None) -> str:
        """Save the policy to ``path`` (default ``--model``) on this thread and journal against it; returns the path."""
        path = self._save_path(path)
        tmp, digest = self._write_beside(self.policy.to_snapshot(), list(self.session.trained_demos),
                                         self.policy.config, path, list(self.session.edits))
        self._saved(path, tmp, digest, self.policy, [])
        return path

    def _save_path(self, path: str | None) -> str:
        path = path or self.cfg.model_path
        if not path:
            raise ConfigError("save needs a 'path' (no --model given)")
        if self.policy is None:
            raise IlosaError("nothing to save: no trained policy yet")
        return str(path)

    def _write_beside(self, snapshot, demos: list, config: PolicyConfig, path: str,
                      edits: list = ()) -> tuple[str, str]:
        """Write the model next to ``path`` (``<path>.tmp``) and the demonstrations beside it; any thread.

        Returns the temporary file and its SHA-256. The rename onto ``path`` is :meth:`_saved`'s, on the
        control thread, just before the journal moves to it: a crash in between loses nothing that a
        save on one thread would have kept.
        """
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fh, tmp = create_temp(path)  # a fresh random name: a link or FIFO planted beside is never opened
        try:
            with fh:
                write_snapshot(snapshot, fh)
                fh.flush()
                digest = file_digest(fh)  # of the bytes written, read back through the same descriptor
        except BaseException:
            discard(tmp)
            raise
        if demos:  # the raw data beside the model, for `ilosa train` (services.demos)
            try:
                save_demos(demos_path_for(path), demos, config, self.cfg.seed, edits)
            except DemoFileError as exc:
                log.error("%s", exc)
        return str(tmp), digest

    def _saved(self, path: str, tmp: str, digest: str, policy: Policy, since: list) -> None:
        """Control thread: put the written file in place and journal against it, then the corrections
        ``since`` the snapshot was taken (they are in the old journal, not in the file)."""
        try:
            os.replace(tmp, path)  # a crash mid-save leaves the previous file (and its journal) whole
        except OSError:
            discard(Path(tmp))
            raise
        if policy is not self.policy:  # trained anew meanwhile: that policy is saved on its own
            log.info("model saved to %s (a policy trained since then is not in it)", path)
            return
        # the file reads back bit-identical to this policy (ilosa.model_file), so a replay onto it rebuilds
        # what the corrections journaled from here on make of this one
        self._start_journal(path, digest, since)
        self.model_file = str(path)
        self.session.events.append(("model_saved", {"path": str(path), "n_points": policy.size}))
        self._publish_events()  # after "trained" when training asked for this save

    def _save_in_background(self, path: str | None, reply: Reply | None = None, name: object = None) -> None:
        """Realtime ``save``: the policy is copied here (O(n)) and written on the background thread, while
        this thread goes on commanding; the file is renamed into place here when it is written. One save
        at a time: a request meanwhile is refused, a save after training waits for the running one."""
        try:
            path = self._save_path(path)
            if self._saving is not None:
                if reply is None:
                    self._save_next = path
                    return
                raise IlosaError("a save is running; ask again when it is done")
        except IlosaError as exc:
            if reply is not None:
                reply.fail(exc)
            else:
                log.error("could not save the model: %s", exc)
            return
        policy, since = self.policy, []
        if self.session.journal is not None:  # what is applied while the file is written: in the next journal too
            self.session.journal = _Recording(self.session.journal, since)
        self._saving = path
        self.saves_started += 1
        snapshot, demos, edits = policy.to_snapshot(), list(self.session.trained_demos), list(self.session.edits)

        def done(result: tuple[str, str]) -> None:
            self._end_recording()
            try:
                self._saved(path, *result, policy, since)
            except OSError as exc:
                failed(exc)
                return
            if reply is not None:
                reply.answer(lambda: {"path": name if name is not None else path})
            self._save_queued()

        def failed(exc: BaseException) -> None:
            self._end_recording()
            self.saves_failed += 1
            log.error("could not save the model to %s: %s", path, exc)
            if reply is not None:
                reply.fail(exc if isinstance(exc, IlosaError) else IlosaError(f"save failed: {exc}"))
            self._save_queued()

        self._in_background(lambda: self._write_beside(snapshot, demos, policy.config, path, edits), done, failed,
                            "save", late=lambda result: discard(Path(result[0])))  # an abandoned save's file

    def _end_recording(self) -> None:
        self._saving = None
        if isinstance(self.session.journal, _Recording):
            self.session.journal = self.session.journal.journal

    def _save_queued(self) -> None:
        path, self._save_next = self._save_next, None
        if path is not None:
            self._save_in_background(path)

    def load_demonstrations(self, model_path: str) -> None:
        """Take the demonstrations kept beside a loaded model, so that another recording trains on them too."""
        path = demos_path_for(model_path)
        if not path.exists():
            return
        if not path.is_file():  # a FIFO would block the start-up for ever
            log.warning("demonstrations not loaded: %s is not a regular file", path.name)
            return
        try:
            kept = load_demos(path)
        except DemoFileError as exc:
            log.warning("demonstrations not loaded: %s", exc)
            return
        self.session.set_demonstrations(kept.demos, kept.edits)
        log.info("%d demonstration(s) and %d edit(s) loaded from %s", len(kept.demos), len(kept.edits), path)

    def _start_journal(self, base_path: str, digest: str | None = None, since: list = ()) -> None:
        """A fresh journal against ``base_path``, the file the current policy was just saved to or loaded from
        (``digest``: its SHA-256 when known), holding first the records ``since`` (see :class:`_Recording`)."""
        if not self.cfg.journal_path:
            return
        try:
            journal = Journal.create(self.cfg.journal_path, base_path, fsync=self.cfg.journal_fsync,
                                     base_digest=digest)
            for kind, x, inc in since:
                journal.record_goal(x) if kind == "goal" else journal.record_correction(x, inc)
        except JournalError as exc:
            self.session.attach_journal(None)
            log.error("corrections are not journaled from now on: %s", exc)
            return
        self.session.attach_journal(journal)
        log.info("journal %s started against %s", self.cfg.journal_path, base_path)

    def _after_training(self) -> None:
        """A new policy has no base file yet: save it (with --model), so that the journal has one."""
        if not self.cfg.model_path:
            if self.cfg.journal_path:
                log.warning("corrections to the trained policy are not journaled: no --model to save it to")
            return
        if self._worker is not None:  # realtime: written off the control thread
            self._save_in_background(None)
            return
        try:
            self.save()
        except (IlosaError, OSError) as exc:
            log.error("could not save the trained model (corrections are not journaled): %s", exc)

    def _publish_events(self) -> None:
        for name, detail in self.session.take_events():
            self.events.send({"t": self.session.now, "source": "policy", "name": name, "detail": detail})

    # -- one control tick ----------------------------------------------------------------------------
    def tick(self, state: dict, feedback: list[dict], buttons: list[dict], send: bool = True) -> None:
        """Apply buttons and feedback received for ``state``, then answer with one command (``send`` False:
        the provisional command already sent is this tick's, see :meth:`_send_provisional`)."""
        cmd = self.session.tick(state, [b["event"] for b in buttons if b["event"] != "none"],
                                [f["translation"] for f in feedback])
        self._publish_events()
        if self.session.resume_wanted:
            self._resume_plant()
        if send:
            self._send_command(cmd, state)
        self._checkpoint()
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

    def _checkpoint(self) -> None:
        """Realtime: a journal of ``journal_checkpoint`` records is folded into the model file (a background save)."""
        journal = self.session.journal
        if (self._worker is None or not self.cfg.model_path or self._saving is not None or journal is None
                or getattr(journal, "next_seq", 0) < self.cfg.journal_checkpoint):
            return
        self.checkpoints += 1
        log.info("journal holds %d records: saving the model to %s to start it afresh", journal.next_seq,
                 self.cfg.model_path)
        self._save_in_background(None)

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
        """Ask the plant to leave its start-up hold before the first command of a recording or execution."""
        if time.monotonic() < self._resume_retry_at:
            return
        tries = RESUME_TRIES if self.cfg.clock == "lockstep" else 1
        for attempt in range(tries):
            try:
                reply = self.node.request(self.keys.plant_ctl("resume"), timeout=RESUME_TIMEOUT_S)
                if reply.get("ok"):
                    self.session.resume_wanted = False
                    log.info("plant resumed")
                    return
                why = str(reply.get("error", reply))
            except Exception as exc:  # no plant yet, or a link down: the plant stays in hold, we retry
                why = str(exc)
            if attempt + 1 < tries:
                time.sleep(0.1)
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
                             "feedback_dropped_stale": self.feedback_dropped,
                             **({"provisional_sent": self.provisional_sent, "provisional_taken": self.provisional_taken}
                                if self.cfg.clock == "lockstep" else {}),
                             **({"feedback_coalesced": self.feedback_coalesced, "buttons_dropped": self.buttons_dropped,
                                 "saves_started": self.saves_started, "saves_failed": self.saves_failed,
                                 "training_runs_done": self.training_runs[0], "training_runs": self.training_runs[1],
                                 "training_log_likelihood": self.training_lml, "checkpoints": self.checkpoints}
                                if self._worker is not None else {}),
                             **self.node.dropped.snapshot()}}

    # -- loops -----------------------------------------------------------------------------------------
    def _dispatch(self, kind: str, value: Any, state: dict | None) -> dict | None:
        """Handle one inbox item; returns a new state if the item was one."""
        if kind == "state":
            self._gate.clock(value["t"])
            return value
        if kind == "feedback":
            if not self._gate.fresh(value):
                return None
            if self.cfg.clock == "lockstep" and value["state_seq"] >= 0:
                self._feedback[value["state_seq"]] = value
            else:
                self._feedback.setdefault(-1, []).append(value)
        elif kind == "buttons":
            self._buttons.append(value)
            self._last_buttons_seq[value["source"]] = value["seq"]
        elif kind == "ctl":
            verb, request, reply = value
            if verb == "load" and self._worker is not None:
                self._load_in_background(request, reply)
            elif verb == "save" and self._worker is not None:
                name = request.get("path")
                try:
                    path = None if name is None else str(self.data.target(name, (".npz",)))
                except IlosaError as exc:
                    reply.fail(exc)
                else:
                    self._save_in_background(path, reply, name)
            elif verb == "train" and self._worker is not None:
                try:
                    result = self._do_ctl(verb, request, state)
                except Exception as exc:  # handed to the asker like any other answer
                    reply.fail(exc)
                else:
                    if self.mode == "training":  # answered when the background fit is done (below)
                        self._training_replies.append(reply)
                    else:
                        reply.answer(lambda: result)
            else:
                reply.answer(lambda: self._do_ctl(verb, request, state))
        elif kind == "done":  # a background job finished: apply its result here, on the control thread
            self._worker.finish(value)
            self._after_job()
        return None

    def _after_job(self) -> None:
        """A background job ended (or was abandoned): publish, and answer ``train`` once trained and saved."""
        self._publish_events()
        if self.mode != "training" and self._saving is None:  # trained, and saved (the journal's base)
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
        pending: dict | None = None
        latest: dict | None = None
        seen_by = 0.0
        provisional: tuple[int, int] | None = None  # (state seq, buttons_seq assumed) of the provisional sent
        answered = -1  # the seq of the last state answered
        while not stop.is_set():
            try:
                kind, value = self._inbox.get(timeout=0.05)
            except queue.Empty:
                kind = value = None
            new = self._dispatch(kind, value, latest) if kind is not None else None
            if new is not None and new["seq"] == answered:  # the plant published it again: the same answer
                self.cmd.repeat()  # (the last command sent is that state's, provisional or standing)
                new = None
            elif new is not None and pending is not None and new["seq"] == pending["seq"]:
                new = None  # published again before this server answered it: still answering
            if (new is not None and pending is not None and provisional is not None
                    and provisional[0] == pending["seq"] and new["t"] > pending["t"]):
                # the plant stepped on: it applied the provisional command, so the teacher's answer to the
                # pending state was quiet (and its feedback is still on the way here): make that tick now
                self._quiet_tick(pending)
                answered = pending["seq"]
                provisional = None
            if new is not None:
                pending = latest = new
                seen_by = time.monotonic() + PARTICIPANT_WAIT_S
            if pending is None:
                continue
            k = pending["seq"]
            unseen = self.roster.missing(pending)
            if unseen and time.monotonic() < seen_by:
                continue  # what this tick sends must reach every participant the plant counts (services.roster)
            if unseen and not self._warned_unseen:
                self._warned_unseen = True
                log.warning("lockstep: acting on state %d without having seen %s within %.0f s", k,
                            ", ".join(sorted(unseen)), PARTICIPANT_WAIT_S)
            present = self.roster.present()
            teacher = "teacher" in present or (self.cfg.expect_teacher and not self.roster.has_left("teacher"))
            fb = self._feedback.get(k)
            if teacher:
                if fb is None and (provisional is None or provisional[0] != k):
                    provisional = self._send_provisional(pending)
                if fb is None or self._last_buttons_seq.get(fb["source"], -1) < fb["buttons_seq"]:
                    continue  # wait for the teacher's answer to state k and its button presses
                self._teacher_source = fb["source"]
            self._feedback = {s: f for s, f in self._feedback.items() if s > k or s == -1}
            self._tick_times = (self._tick_times + [time.monotonic()])[-200:]
            if (teacher and provisional is not None and provisional[0] == k and fb["buttons_seq"] == provisional[1]
                    and not any(v != 0.0 for v in fb["translation"])):
                self._quiet_tick(pending)  # the plant applies the provisional command
            else:
                unmatched = self._feedback.pop(-1, [])  # a device answers no state: applied at this tick
                buttons, self._buttons = self._buttons, []
                self.tick(pending, ([fb] if fb else []) + unmatched, buttons)
            answered = k
            pending = provisional = None

    def _quiet_tick(self, state: dict) -> None:
        """The tick the provisional command for ``state`` assumed: no buttons, no feedback (buttons and
        corrections from other sources that came meanwhile wait for the next tick); nothing more is sent."""
        self.provisional_taken += 1
        self.tick(state, [], [], send=False)

    def _send_provisional(self, state: dict) -> tuple[int, int] | None:
        """Lockstep ``parallel``: send the command for ``state`` as if the teacher's answer were quiet (no button
        after the last one applied, zero feedback), unless something else is waiting to be applied; returns
        (state seq, the buttons_seq assumed), or None when none was sent."""
        if (self.cfg.lockstep_answer != "parallel" or self._buttons or self._feedback.get(-1)
                or self.session.resume_wanted):
            return None
        assumed = self._last_buttons_seq.get(self._teacher_source, -1)
        self._send_command({**self.session.preview(state), "if_quiet": assumed}, state)
        self.provisional_sent += 1
        return int(state["seq"]), assumed

    def _run_realtime(self, stop: threading.Event) -> None:
        """Answer each state as it arrives (at most ``rate_hz`` a second); wake at least once a period
        for control requests, finished background jobs and the stale-state bookkeeping."""
        period = 1.0 / self.cfg.rate_hz
        limit = RateLimit(self.cfg.rate_hz, burst=2.0)
        latest: dict | None = None
        answered = 0  # the arrival count of the newest state answered (or found stale)
        timeout = period
        while not stop.is_set():
            woke = self._wake.wait(timeout)
            self._wake.clear()  # before reading the slots: an arrival after this sets it again
            timeout = period
            for _ in range(MAX_INBOX_PER_TICK):  # control requests and finished background jobs
                try:
                    kind, value = self._inbox.get_nowait()
                except queue.Empty:
                    break
                else:
                    self._dispatch(kind, value, latest)
            else:
                self._wake.set()  # more are waiting: handled on the next pass, after this one's state
            self._poll_jobs()
            self._idle_status()
            state, at, arrived = self._newest_rt()
            if state is None:
                continue
            latest = state
            age = time.monotonic() - at
            if age > self.cfg.state_timeout_s:  # nothing fresh to answer: no command, corrections dropped;
                if arrived != answered or not woke:  # buttons wait for the next fresh state (a goal is never lost)
                    answered = arrived
                    self.states_stale += 1
                    feedback, _ = self._take_inputs_rt(buttons=False)
                    self.feedback_dropped += sum(1 for f in feedback if any(v != 0.0 for v in f["translation"]))
                continue
            if arrived == answered:
                continue
            if not limit.take():  # faster than --rate: the newest state is answered when a token is there
                timeout = limit.wait_s()
                continue
            answered = arrived
            feedback, buttons = self._take_inputs_rt()
            self._last_tick_wall = time.monotonic()
            self._tick_times = (self._tick_times + [time.monotonic()])[-200:]
            self.tick(state, feedback, buttons)
            if time.monotonic() - at > period:
                self.overruns += 1


class _Recording:
    """A journal that also keeps what it records in ``since``: (kind, x, feedback) tuples.

    While a save writes the file off the control thread, corrections go on; they are journaled
    against the old file as usual, and copied into the journal against the new file once it is in place.
    """

    def __init__(self, journal: Journal, since: list) -> None:
        self.journal, self.since = journal, since

    def record_correction(self, x, feedback) -> None:
        self.journal.record_correction(x, feedback)
        self.since.append(("correct", np.array(x, dtype=float), np.array(feedback, dtype=float)))

    def record_goal(self, x) -> None:
        self.journal.record_goal(x)
        self.since.append(("goal", np.array(x, dtype=float), None))

    def close(self) -> None:
        self.journal.close()


def replayed_records(path: str | None, load: str | None) -> list:
    """The records :func:`open_journal` replayed onto the model ``load`` (read again; [] when none or unreadable)."""
    if not path or not load or not Path(path).is_file():
        return []
    try:
        contents = read_journal(path)
    except JournalError as exc:  # recovered from a corrupt one: its intact records
        contents = getattr(exc, "contents", None)
        if contents is None:
            return []
    return list(contents.records) if contents.base_sha256 == file_digest(load) else []


def open_journal(path: str | None, load: str | None, policy: Policy | None,
                 fsync: bool, recover: bool = False) -> tuple[Journal | None, bool]:
    """The journal at start-up: replay it onto ``policy`` if its base is the file ``load``.

    Returns (the open journal or None, whether ``path`` may be written in this run). A journal of
    another base, or found without ``--load``, is left as it is (and not written) if it holds
    records; an empty one may be replaced. A corrupt journal (anything but a torn last record) is
    copied aside and left as it is; without ``recover`` that raises JournalError. With ``recover`` its
    intact records before the damage are replayed and written to a fresh journal at ``path`` (the
    copy keeps every byte of the old one).
    """
    if not path:
        return None, False
    recovered = False
    try:
        contents = read_journal(path) if Path(path).exists() else None
    except JournalCorrupt as exc:
        copy = quarantine(path)
        if not recover or exc.contents is None:
            raise JournalError(f"{exc}; copied to {copy} and left as it is. Start with --journal-recover to "
                               f"apply its intact records, or move it away, or use --no-journal") from None
        contents, recovered = exc.contents, True
        log.warning("journal %s is corrupt (copied to %s): recovering its %d intact record(s); %s",
                    path, copy, len(contents.records), exc)
    except JournalError as exc:
        raise JournalError(f"{exc}; move it away, or start with --no-journal or another --journal") from None
    if contents is not None and load is not None and contents.base_sha256 == file_digest(load):
        n = replay(policy, contents.records)
        log.info("journal %s: replayed %d record(s) onto %s (%d points, %d corrections)",
                 path, n, load, policy.size, policy.n_corrections)
        if recovered:  # a fresh file with the intact records; the damaged one survives as the copy
            journal = Journal.create(path, load, fsync=fsync)
            for rec in contents.records:
                if rec.kind == "correct":
                    journal.record_correction(rec.x, rec.feedback)
                else:
                    journal.record_goal(rec.x)
            return journal, True
        return Journal.resume(path, contents, fsync=fsync), True
    if recovered:
        raise JournalError(f"journal {path} is corrupt and not for the model given; its copy is kept, "
                           f"nothing was replayed. Move it away or start with --load of its base model")
    if contents is not None and contents.records:
        log.warning("journal %s holds %d record(s) for model %s (sha256 %s), not %s: not replayed, left "
                    "as it is, and no journal is kept in this run (start with --load %s to replay it, "
                    "or move it away)", path, len(contents.records), contents.base_path or "?",
                    contents.base_sha256[:12], load or "the model given", contents.base_path or "its model")
        return None, False
    if load is None:
        return None, True
    log.info("journal %s started against %s", path, load)
    return Journal.create(path, load, fsync=fsync), True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The policy server's own options (the session options are the template's)."""
    g = parser.add_argument_group("policy server")
    g.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                   help="control rate [Hz], at most 1000 (default: %(default)s)")
    g.add_argument("--record-rate", type=float, default=10.0, metavar="HZ",
                   help="rate of recorded demonstration points [Hz] (default: %(default)s)")
    g.add_argument("--clock", choices=CLOCKS, default="realtime",
                   help="realtime: tick on the wall clock; lockstep: answer every plant state (default: %(default)s)")
    g.add_argument("--model", default=None, metavar="FILE",
                   help="model file: saved on request and at shutdown (default: none)")
    g.add_argument("--load", default=None, metavar="FILE", help="load a saved model at start (default: none)")
    g.add_argument("--journal", default=None, metavar="FILE",
                   help="append-only journal of corrections, replayed at start with --load "
                        "(default: <model>.journal with --model)")
    g.add_argument("--no-journal", action="store_true", help="keep no journal")
    g.add_argument("--journal-recover", action="store_true",
                   help="start even if the journal is corrupt: apply its intact records (it is copied aside first)")
    g.add_argument("--journal-fsync", action="store_true",
                   help="force every journal record to the disk (survives a power loss, slower)")
    g.add_argument("--execute", action="store_true", help="start executing right away (with --load)")
    g.add_argument("--policy-config", default=None, metavar="FILE",
                   help="JSON file of PolicyConfig fields; with --load only the execution fields "
                        "(use_stabilisation, max_stabilising_force, stabilising_gain, theta, nullspace_stiffness) "
                        "(default: none)")
    g.add_argument("--seed", type=int, default=0, help="seed of the training restarts (default: %(default)s)")
    g.add_argument("--data-dir", default=DEFAULT_DATA_DIR, metavar="DIR",
                   help="the only folder remote save/load requests may name files in (default: %(default)s)")
    g.add_argument("--journal-checkpoint", type=int, default=2000, metavar="N",
                   help="realtime with --model: save the model once the journal holds N records, which starts it "
                        "afresh, so a restart replays at most about N (default: %(default)s)")
    g.add_argument("--job-timeout", type=float, default=60.0, metavar="S",
                   help="realtime: a background save or load still running after S seconds is abandoned, and "
                        "shutdown waits at most S for a save (default: %(default)s)")
    g.add_argument("--expect-teacher", action="store_true",
                   help="lockstep: wait for the teacher's answer to every state from the first one")
    g.add_argument("--lockstep-answer", choices=LOCKSTEP_ANSWERS, default="parallel",
                   help="lockstep with a teacher: parallel sends a provisional command while the teacher answers "
                        "(the plant applies it if the answer is quiet); serial waits for the teacher first; the "
                        "numbers are the same (default: %(default)s)")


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
        server.model_file = args.load
        if args.load:
            server.load_demonstrations(args.load)
            server.session.edits += replayed  # the journal's corrections, replayed onto the loaded file
        if policy is not None and args.execute:
            server.session.handle("execute", None)
        log.info("policy server up (%s clock, %.0f Hz, mode %s)", cfg.clock, cfg.rate_hz, server.mode)
        return server

    def finish(server: PolicyServer) -> None:
        server.close()
        if cfg.model_path and server.policy is not None:
            try:
                server.save()
                log.info("model saved to %s", cfg.model_path)
            except IlosaError as exc:
                log.error("could not save the model at shutdown: %s", exc)

    return Plan(build, lockstep_role="policy" if cfg.clock == "lockstep" else None, finish=finish)


def main(argv: list[str] | None = None) -> int:
    return service_main(argv, name="policy", prog="ilosa policy", doc=__doc__, add_arguments=add_arguments,
                        prepare=prepare)


if __name__ == "__main__":
    raise SystemExit(main())
