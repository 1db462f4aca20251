"""The teaching session's state machine, free of Zenoh: what the policy server does with each state.

:class:`TeachingSession` holds the modes (``idle -> recording -> training -> trained <-> executing``),
the recorded demonstrations and the :class:`ilosa.Policy`. :meth:`TeachingSession.tick` takes one
robot state (a dict shaped like the ``state`` message) with the button events and feedback received
for it, and returns the ``impedance`` command to send (a dict without ``seq``). Events (recording
started, trained, goal marked, ...) are queued on :attr:`TeachingSession.events` for the caller to
publish. The policy server wraps this class; tests and the in-process harness use it directly.

The gripper (:mod:`ilosa.gripper`): a ``gripper`` button event toggles the hand between open and closed; while
executing a policy that learned the gripper it is a gripper correction instead (the policy re-labels the
neighbourhood of the TCP to the other state, :meth:`ilosa.Policy.correct_gripper`). Once the hand has been
commanded (by the button, or by executing a policy with a gripper), every command carries ``gripper_width`` [m]
and ``gripper_grasp`` (closed: a grasp); before that a command carries neither, and the plant's hand stays as it
is. While recording, the state's ``gripper_width`` (the measured width) is recorded with every sample, and a
policy trained on demonstrations that all have it learns the gripper.

With a :class:`services.policy.journal.Journal` attached (:attr:`TeachingSession.journal`), every correction
and goal mark is written to it before it is applied to the policy. Training, loading and resetting
detach the journal (it belongs to the previous base model); the owner attaches a new one against the
saved new base, and may be told when training made one through ``on_trained``.
"""

from __future__ import annotations

import logging
import math
import time
from typing import Any, Callable

import numpy as np

from ilosa import Policy, PolicyConfig
from ilosa.errors import IlosaError
from ilosa.gripper import GripperConfig
from ilosa.query import QueryKernel

from .demos import Demonstration, demonstration_problem
from .journal import Journal, JournalError, Record
from ..schemas import WORKSPACE_HI, WORKSPACE_LO

log = logging.getLogger("ilosa.policy")

TOGGLE = {"idle": "record", "recording": "train", "trained": "execute", "executing": "stop"}
#: the events and control verbs :meth:`TeachingSession.handle` knows
EVENTS = ("toggle", "record", "train", "execute", "stop", "goal", "discard", "gripper")
#: the hand's open and closed widths a gripper button commands without a learned gripper [m]
_HAND = GripperConfig()


class EventRefused(IlosaError):
    """A button event or control verb that does not apply in the current mode (nothing was changed)."""


_LO, _HI = tuple(float(v) for v in WORKSPACE_LO), tuple(float(v) for v in WORKSPACE_HI)


def _finite(values: list[float]) -> bool:
    """Every entry finite (``v - v`` is 0.0 for a finite float and NaN for ±inf and NaN)."""
    return all(v - v == 0.0 for v in values)


class TeachingSession:
    """Modes, demonstrations and policy of one teaching session.

    record_hz: demonstration recording rate [Hz] (authors: 10 Hz), by the robot clock.
    seed: seed of the training restarts.
    journal: where each correction and goal mark is recorded before it is applied (None: nowhere);
      it must have been started against the model ``policy`` was loaded from.
    on_trained: called with no arguments after training made a new policy (the journal is then
      detached; the policy server saves the model and attaches a journal against it).
    query_kernel: the :class:`ilosa.query.QueryKernel` every policy of this session answers with (given,
      trained or loaded); None: the policy's own (numpy, :data:`ilosa.query.NUMPY_QUERY`).
    """

    def __init__(self, policy_config: PolicyConfig = PolicyConfig(), policy: Policy | None = None,
                 record_hz: float = 10.0, seed: int = 0, journal: Journal | None = None,
                 on_trained: Callable[[], None] | None = None, query_kernel: QueryKernel | None = None) -> None:
        self.query_kernel = query_kernel
        self.policy_config, self.policy, self.record_hz, self.seed = policy_config, policy, record_hz, seed
        self.journal, self.on_trained = journal, on_trained
        #: told ``(runs done, runs, best log-likelihood)`` after each optimiser run of a training (any thread)
        self.training_progress: Callable[[int, int, float], None] | None = None
        #: runs a training fit off the caller's thread (see :meth:`train`); None: fit in place
        self.background: Callable[[Callable[[], Policy], Callable[[Policy], None]], None] | None = None
        self.mode = "trained" if policy is not None else "idle"
        self.demos: list[list[np.ndarray]] = []
        self.demo_joints: list[list[np.ndarray]] = []
        self.demo_times: list[list[float]] = []
        self.demo_quats: list[list[np.ndarray]] = []
        self.demo_widths: list[list[float | None]] = []  # the state's gripper_width per sample (None: no hand)
        #: the hand's state last commanded (True closed, False open); None: never commanded
        self.gripper_closed: bool | None = None
        self._ori_X: np.ndarray | None = None  # trained positions (N, 3) and their orientations (N, 4)
        self._ori_Q: np.ndarray | None = None
        #: the demonstrations the current policy was trained on (what :mod:`services.policy.demos` files keep)
        self.trained_demos: list[Demonstration] = []
        #: the corrections and goal marks applied to the policy since it was trained, in order (kept beside
        #: the demonstrations, so that ``ilosa train`` gives back this policy)
        self.edits: list[Record] = []
        self.events: list[tuple[str, dict[str, Any]]] = []
        self.counters = {"ticks": 0, "feedback_applied": 0, "goal_marks": 0, "commands_refused": 0,
                         "journal_errors": 0, "feedback_refused": 0, "events_refused": 0, "demos_refused": 0}
        self.last_variance = 1.0
        self.now = 0.0
        self._last_record_t = -math.inf
        self._orientation: np.ndarray | None = None
        #: set when a ``record`` or ``execute`` starts moving the arm: the owner must send the plant's
        #: ``resume`` before the next command (a plant starts, and restarts, in hold)
        self.resume_wanted = False

    @property
    def policy(self) -> Policy | None:
        """The current policy (None before the first training or load)."""
        return self._policy

    @policy.setter
    def policy(self, policy: Policy | None) -> None:
        if policy is not None and self.query_kernel is not None:
            policy.use_query_kernel(self.query_kernel)
            warm = getattr(self.query_kernel, "warm_in_background", None)
            if warm is not None:  # a compiled kernel loads its code off this (the control) thread
                warm()
        self._policy = policy

    def _event(self, name: str, **detail: Any) -> None:
        self.events.append((name, detail))

    def take_events(self) -> list[tuple[str, dict[str, Any]]]:
        out, self.events = self.events, []
        return out

    # -- buttons and control verbs ---------------------------------------------------------------------
    def handle(self, name: str, state: dict | None = None, strict: bool = False) -> None:
        """Apply a button event or control verb: toggle, record, train, execute, stop, goal, discard.

        An event that does not apply in the current mode (``execute`` while idle, ``goal`` with no
        policy, ...) changes nothing: it is counted (``events_refused``) and, with ``strict`` (control
        verbs), raised as :class:`EventRefused` naming the mode and what it accepts.
        """
        try:
            self._handle(name, state)
        except EventRefused as exc:
            self.counters["events_refused"] += 1
            if strict:
                raise
            log.info("%s", exc)

    def _refuse(self, name: str, why: str = "") -> None:
        ok = [e for e in EVENTS if e != "toggle" and self._accepts(e)]
        raise EventRefused(f"{name!r} refused in mode {self.mode}{': ' + why if why else ''}; "
                           f"accepted now: {', '.join(ok) or 'nothing'}")

    def _accepts(self, name: str) -> bool:
        m, p = self.mode, self.policy is not None
        return {"record": m in ("idle", "trained"), "train": m in ("recording", "trained", "idle") and
                any(len(d) for d in self.demos), "execute": m == "trained" and p,
                "stop": m in ("recording", "executing"), "goal": m in ("executing", "trained") and p,
                "discard": m in ("recording", "idle", "trained") and bool(self.demos),
                "gripper": m != "training"}.get(name, False)

    def _handle(self, name: str, state: dict | None) -> None:
        if name == "toggle":
            if self.mode not in TOGGLE:  # training: nothing to walk to
                self._refuse(name)
            name = TOGGLE[self.mode]
        if name not in EVENTS:
            raise EventRefused(f"event {name!r} unknown; valid: {', '.join(EVENTS)}")
        if not self._accepts(name):
            self._refuse(name)
        if name == "record":
            self.demos.append([])
            self.demo_joints.append([])
            self.demo_times.append([])
            self.demo_quats.append([])
            self.demo_widths.append([])
            self._last_record_t = -math.inf
            self.mode = "recording"
            self.resume_wanted = True  # the arm is to move: the plant must be resumed first
            self._event("recording_started", demo=len(self.demos))
        elif name == "train":
            if self.mode == "recording":
                self._stop_recording()
            self.train()
        elif name == "execute":
            self._orientation = None if state is None else np.asarray(state["tcp_quat"], dtype=float)
            self.mode = "executing"
            self.resume_wanted = True
            self._event("executing_started", n_points=self.policy.size)
        elif name == "stop":
            if self.mode == "recording":
                self._stop_recording()
            else:
                self._event("executing_stopped", n_points=self.policy.size)
            self.mode = "trained" if self.policy is not None else "idle"
        elif name == "goal":
            if state is None:
                self._refuse(name, "no robot state yet")
            x = np.asarray(state["tcp_pos"], dtype=float)
            if self._journaled("goal", x):
                self.policy.mark_goal(x)
                self.edits.append(Record(len(self.edits), "goal", x.copy()))
                self.counters["goal_marks"] += 1
                self._event("goal_marked", position=[float(v) for v in state["tcp_pos"]],
                            n_points=self.policy.size)
        elif name == "discard":
            samples = len(self.demos[-1])
            if self.mode == "recording":
                self.mode = "trained" if self.policy is not None else "idle"
            for lst in (self.demos, self.demo_joints, self.demo_times, self.demo_quats, self.demo_widths):
                lst.pop()
            self._event("demonstration_discarded", demo=len(self.demos) + 1, samples=samples,
                        remaining=len(self.demos))

        elif name == "gripper":
            self._gripper_button(state)

    def _gripper_button(self, state: dict | None) -> None:
        """A gripper button: a correction of a learned gripper while executing, else a toggle of the hand."""
        closed = not bool(self.gripper_closed)
        p = self.policy
        if self.mode == "executing" and p is not None and p.gripper is not None:
            if state is None:
                self._refuse("gripper", "no robot state yet")
            x = np.asarray(state["tcp_pos"], dtype=float)
            if not self._journaled("gripper", x, closed=closed):
                return
            changed = p.correct_gripper(x, closed)
            self.edits.append(Record(len(self.edits), "gripper", x.copy(), closed=closed))
            self.counters["gripper_corrections"] = self.counters.get("gripper_corrections", 0) + 1
            self._event("gripper_corrected", closed=closed, relabelled=changed,
                        position=[float(v) for v in x])
        else:
            self._event("gripper_toggled", closed=closed)
        self.gripper_closed = closed

    def _stop_recording(self) -> None:
        self._event("recording_stopped", demo=len(self.demos), samples=len(self.demos[-1]))
        self.mode = "trained" if self.policy is not None else "idle"

    def demonstration(self, i: int) -> Demonstration:
        """Recorded demonstration ``i`` as data (positions, joints, robot times)."""
        n = len(self.demos[i])
        quats = self.demo_quats[i]
        widths = self.demo_widths[i] if i < len(self.demo_widths) else []
        has_width = n > 0 and len(widths) == n and all(w is not None for w in widths)
        return Demonstration(t=np.asarray(self.demo_times[i], dtype=float).reshape(n),
                             x=np.asarray(self.demos[i], dtype=float).reshape(n, 3),
                             q=np.asarray(self.demo_joints[i], dtype=float).reshape(n, -1) if n else np.zeros((0, 7)),
                             quat=np.asarray(quats, dtype=float).reshape(n, 4) if n and np.size(quats) == 4 * n else None,
                             width=np.asarray(widths, dtype=float) if has_width else None)

    def train(self) -> None:
        """Train on every recorded demonstration that is long enough; refused ones are dropped with a warning.

        Raises :class:`EventRefused` (nothing trained, the previous policy kept) when none is left.
        With :attr:`background` set the fit is handed to it: ``background(fit, done)`` runs ``fit()``
        (pure: it touches nothing of the session) elsewhere, then calls ``done(policy)`` on the
        session's own thread; the mode stays ``training`` (commands hold) until then. Without it
        (lockstep) the fit happens here, so the state that asked for it is answered after training.
        """
        for i in reversed(range(len(self.demos))):
            why = demonstration_problem(self.demonstration(i).x)
            if why is not None:
                self.counters["demos_refused"] += 1
                log.warning("demonstration %d refused, not trained: %s", i + 1, why)
                self._event("demonstration_refused", demo=i + 1, reason=why)
                for lst in (self.demos, self.demo_joints, self.demo_times, self.demo_quats, self.demo_widths):
                    del lst[i]
        if not self.demos:
            self.mode = "trained" if self.policy is not None else "idle"
            raise EventRefused("nothing trained: no demonstration long enough (see the warning above); "
                               "record another")
        data = [self.demonstration(i) for i in range(len(self.demos))]
        self.mode = "training"
        t0 = time.perf_counter()
        config, seed, progress = self.policy_config, self.seed, self.training_progress

        def fit() -> Policy:
            return train_policy(data, config, seed, progress)

        if self.background is not None:
            self.background(fit, lambda policy: self.finish_training(policy, t0, data))
            return
        self.finish_training(fit(), t0, data)

    def finish_training(self, policy: Policy, t0: float, data: list) -> None:
        """Make the fitted ``policy`` the current one (unless a load or reset came first); see :meth:`train`."""
        if self.mode != "training":
            log.info("a training result was dropped: the session left 'training' meanwhile (now %s)", self.mode)
            return
        self.policy = policy
        self._set_trained(data)
        self.edits = []
        self.detach_journal()
        took = time.perf_counter() - t0
        log.info("trained on %d demonstration(s): %d points in %.2f s", len(data), self.policy.size, took)
        self.mode = "trained"
        self._event("trained", n_points=self.policy.size, demos=len(data), training_s=round(took, 3),
                    hyperparameters={k: float(v) for k, v in self.policy.hyperparameters.items()})
        if self.on_trained is not None:
            self.on_trained()

    def training_failed(self, exc: BaseException) -> None:
        """A background fit raised: leave ``training`` for the previous mode's successor, say why."""
        if self.mode == "training":
            self.mode = "trained" if self.policy is not None else "idle"
            log.error("training failed, now %s: %s", self.mode, exc)
            self._event("training_failed", error=str(exc)[:200])

    def load(self, policy: Policy, source: str) -> None:
        self.detach_journal()
        self.policy, self.edits = policy, []
        self.mode = "trained"
        self._event("model_loaded", path=source, n_points=policy.size)

    def set_demonstrations(self, demos: list[Demonstration], edits=()) -> None:
        """Take ``demos`` (those a loaded policy was trained on) as the recorded ones, and ``edits`` (the
        corrections and goal marks made to it after training) as its edits so far."""
        self.edits = list(edits)
        self.demos = [list(d.x) for d in demos]
        self.demo_joints = [list(d.q) for d in demos]
        self.demo_times = [list(d.t) for d in demos]
        self.demo_quats = [list(d.quat) for d in demos]
        self.demo_widths = [list(d.width) if d.width is not None else [None] * len(d.t) for d in demos]
        self._set_trained(list(demos))

    def _set_trained(self, demos: list[Demonstration]) -> None:
        self.trained_demos = demos
        ok = bool(demos) and all(d.quat.shape[1] == 4 for d in demos)
        self._ori_X = np.vstack([d.x for d in demos]) if ok else None
        self._ori_Q = np.vstack([d.quat for d in demos]) if ok else None

    def reset(self) -> None:
        self.detach_journal()
        self.edits = []
        self.policy, self.demos, self.demo_joints, self.demo_times, self.mode = None, [], [], [], "idle"
        self.demo_quats = []
        self.demo_widths = []
        self.gripper_closed = None
        self._set_trained([])

    def attach_journal(self, journal: Journal | None) -> None:
        """Record from now on in ``journal``, started against the file the policy was just saved to or loaded from."""
        self.detach_journal()
        self.journal = journal

    def _journaled(self, kind: str, x: np.ndarray, inc: np.ndarray | None = None,
                   orientation: tuple | None = None, closed: bool = False) -> bool:
        """Record a feedback input before it is applied; False (and not applied) if the journal failed."""
        if self.journal is None:
            return True
        try:
            if kind == "goal":
                self.journal.record_goal(x)
            elif kind == "rotate":
                self.journal.record_rotation(x, inc, *orientation)
            elif kind == "gripper":
                self.journal.record_gripper(x, closed)
            else:
                self.journal.record_correction(x, inc)
        except JournalError as exc:
            self.counters["journal_errors"] += 1
            log.error("%s input not applied: %s", kind, exc)
            return False
        return True

    def detach_journal(self) -> None:
        """Close and drop the journal (its file stays as it is)."""
        if self.journal is not None:
            self.journal.close()
            self.journal = None

    # -- one tick --------------------------------------------------------------------------------------
    def tick(self, state: dict, buttons: list[str], feedback: list[np.ndarray],
             rotations: list[np.ndarray] = ()) -> dict[str, Any]:
        """Apply the button events and feedback increments [m] received for ``state``; return the command.

        rotations [rad]: the feedback's rotations, applied to a policy that learns its orientation
        (``PolicyConfig(orientation="learned")``, :mod:`ilosa.rotation`) and ignored by any other."""
        self.now = float(state["t"])
        x = np.asarray(state["tcp_pos"], dtype=float)
        for name in buttons:
            self.handle(name, state)
        for inc in feedback:
            inc = np.asarray(inc, dtype=float)
            if self.mode == "executing" and np.any(inc != 0.0):
                if self._journaled("correct", x, inc):
                    try:
                        self.policy.correct(x, inc)
                    except (IlosaError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
                        self.counters["feedback_refused"] += 1  # the policy holds at its next query if hurt
                        log.error("correction at %s not applied: %s", x.tolist(), exc)
                        continue
                    self.edits.append(Record(len(self.edits), "correct", x.copy(), inc.copy()))
                    self.counters["feedback_applied"] += 1
        rot = self.policy.rotation if self.mode == "executing" and self.policy is not None else None
        for omega in rotations if rot is not None else ():
            omega = np.asarray(omega, dtype=float)
            if not np.any(omega != 0.0):
                continue
            quat = np.asarray(state["tcp_quat"], dtype=float)
            held = None if self._orientation is None else self._orientation.copy()
            if self._journaled("rotate", x, omega, (quat, held)):
                try:
                    rot.correct(x, omega, quat, held)
                except (IlosaError, ArithmeticError, ValueError, np.linalg.LinAlgError) as exc:
                    self.counters["feedback_refused"] += 1
                    log.error("rotation at %s not applied: %s", x.tolist(), exc)
                    continue
                self.edits.append(Record(len(self.edits), "rotate", x.copy(), omega.copy(),
                                         orientation=np.r_[quat, np.zeros(4) if held is None else held]))
                self.counters["rotations_applied"] = self.counters.get("rotations_applied", 0) + 1
        if self.mode == "recording" and self.now - self._last_record_t >= 1.0 / self.record_hz - 1e-9:
            self.demos[-1].append(x.copy())
            self.demo_joints[-1].append(np.asarray(state["q"], dtype=float))
            self.demo_times[-1].append(self.now)
            self.demo_quats[-1].append(np.asarray(state["tcp_quat"], dtype=float))
            w = state.get("gripper_width")
            self.demo_widths[-1].append(None if w is None else float(w))
            self._last_record_t = self.now
        self.counters["ticks"] += 1
        return self.command(state, x)

    def preview(self, state: dict) -> dict[str, Any]:
        """The command :meth:`tick` would return for ``state`` with no buttons and no feedback, changing nothing.

        (A tick with no buttons and zero feedback only moves the clock, records and counts before it asks
        :meth:`command`, none of which the command reads but its ``t``.)
        """
        kept = self.last_variance, dict(self.counters), self.gripper_closed
        try:
            msg = self.command(state, np.asarray(state["tcp_pos"], dtype=float))
        finally:
            self.last_variance, self.gripper_closed = kept[0], kept[2]
            self.counters.clear()
            self.counters.update(kept[1])
        msg["t"] = float(state["t"])
        return msg

    def hold(self, state: dict) -> dict[str, Any]:
        """A ``hold`` command at the measured position of ``state`` (a state that passed the schema, so inside it)."""
        return {"t": self.now, "state_seq": int(state.get("seq", -1)), "mode": "hold",
                "attractor": np.asarray(state["tcp_pos"], dtype=float), "attractor_quat": None,
                "stiffness": np.zeros(3), "nullspace_q": None, "nullspace_stiffness": 0.0}

    def command(self, state: dict, x: np.ndarray) -> dict[str, Any]:
        """The impedance command for the current mode at position ``x`` (3,) [m].

        Executing, the attractor is clipped into the contract's workspace box
        (:data:`services.schemas.WORKSPACE_LO` .. ``WORKSPACE_HI``), so that a state at the box's edge plus a
        correction outward still gives a command the wire accepts (counted as ``attractor_clipped``)."""
        msg = {**self.hold(state), "attractor": x}
        if self.mode == "recording":
            msg["mode"] = "kinesthetic"
        elif self.mode == "executing":
            c = self.policy.query(x)
            self.last_variance = float(c.variance)
            # checks on Python floats (the 1 kHz path: numpy's reductions cost ~1 µs each on a 3-vector)
            a = c.attractor.tolist()
            if _finite(a) and _finite(c.stiffness.tolist()) and math.isfinite(float(c.nullspace_stiffness)) \
                    and (c.nullspace_q is None or _finite(c.nullspace_q.tolist())):
                quat = self._orientation
                if self.policy.config.orientation == "nearest_demo":
                    quat = self._nearest_orientation(x, state.get("tcp_quat"))
                clipped = [min(max(v, lo), hi) for v, lo, hi in zip(a, _LO, _HI)]  # np.clip's values
                attractor = c.attractor
                if clipped != a:  # the key appears the first time it happens
                    attractor = np.array(clipped)
                    self.counters["attractor_clipped"] = self.counters.get("attractor_clipped", 0) + 1
                msg.update(mode="impedance", attractor=attractor, stiffness=c.stiffness,
                           attractor_quat=quat, nullspace_stiffness=float(c.nullspace_stiffness),
                           nullspace_q=c.nullspace_q)
                if self.policy.rotation is not None and state.get("tcp_quat") is not None:
                    r = self.policy.rotation.query(x, state["tcp_quat"], self._orientation)
                    if _finite(r.quat.tolist()) and _finite(r.stiffness.tolist()):
                        msg.update(attractor_quat=r.quat, rotational_stiffness=r.stiffness)
            else:  # never reached with a sound policy: a hold is sent instead of a bad number
                self.counters["commands_refused"] += 1
        if self.gripper_closed is not None or (self.mode == "executing" and self.policy.gripper is not None):
            self._gripper_command(msg, x)
        return msg

    def _gripper_command(self, msg: dict[str, Any], x: np.ndarray) -> None:
        """Add the hand's target to ``msg``: the learned gripper's while executing (with its hysteresis on the
        state last commanded), else the state last commanded by the button."""
        p = self.policy
        if self.mode == "executing" and p is not None and p.gripper is not None:
            c = p.gripper_command(x, self.gripper_closed)
            self.gripper_closed, width = c.closed, c.width
        else:
            width = _HAND.closed_width if self.gripper_closed else _HAND.open_width
        msg["gripper_width"] = float(min(max(width, 0.0), _HAND.open_width))
        msg["gripper_grasp"] = bool(self.gripper_closed)

    def _nearest_orientation(self, x: np.ndarray, current) -> np.ndarray | None:
        """The recorded orientation of the trained point with the largest k(x, x_i), at most
        ``orientation_step`` rad from ``current`` (the authors' slerp_sat); the held one without data."""
        if self._ori_X is None or current is None:
            if self._ori_X is None and not self.counters.get("orientation_fallback"):
                log.warning("orientation 'nearest_demo' needs the demonstrations' orientations; holding the start one")
            self.counters["orientation_fallback"] = 1
            return self._orientation
        ls = np.array([self.policy.hyperparameters[f"lengthscale_{a}"] for a in "xyz"])
        goal = self._ori_Q[int(np.argmin(np.sum(((self._ori_X - x) / ls) ** 2, axis=1)))]
        return slerp_limited(np.asarray(current, dtype=float), goal, self.policy.config.orientation_step)

    def status(self) -> dict[str, Any]:
        p = self.policy
        return {
            "mode": self.mode, "n_points": p.size if p else 0,
            "n_corrections": p.n_corrections if p else 0, "n_appended": p.n_appended if p else 0,
            "variance": float(min(max(self.last_variance, 0.0), 1.0)) if math.isfinite(self.last_variance) else 1.0,
            "hyperparameters": {k: float(v) for k, v in p.hyperparameters.items()} if p else {},
        }


def slerp_limited(q0: np.ndarray, q1: np.ndarray, max_angle: float) -> np.ndarray:
    """Unit quaternion (w, x, y, z) from ``q0`` toward ``q1`` along the shorter arc, turned by at most
    ``max_angle`` [rad] (the rotation angle, twice the angle between the quaternions on the sphere)."""
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0.0:
        q1, d = -q1, -d
    half = math.acos(min(1.0, d))  # half the rotation angle between them
    if 2.0 * half <= max_angle or half < 1e-12:
        return q1
    s = (max_angle / 2.0) / half
    out = (math.sin((1 - s) * half) * q0 + math.sin(s * half) * q1) / math.sin(half)
    return out / np.linalg.norm(out)


def train_policy(demos: list[Demonstration], config: PolicyConfig, seed: int, progress=None) -> Policy:
    """The policy the server trains from ``demos`` (``ilosa train`` calls this too: the same numbers).
    ``progress(runs done, runs, best log-likelihood)`` after each optimiser run (see :func:`ilosa.training.train`)."""
    joints = [d.q for d in demos]
    quats = None
    if config.orientation == "learned" and all(d.quat is not None and d.quat.shape[1:] == (4,) for d in demos):
        quats = [d.quat for d in demos]
    widths = [d.width for d in demos] if demos and all(d.width is not None for d in demos) else None
    return Policy.from_demonstrations([d.x for d in demos], joints=joints, config=config, seed=seed,
                                      progress=progress, orientations=quats, gripper=widths)


def policy_or_error(path: str) -> Policy:
    """Load a model file, naming the file in the error."""
    try:
        return Policy.load(path)
    except IlosaError as exc:
        raise IlosaError(str(exc) if str(path) in str(exc) else f"cannot load model {path}: {exc}") from None
