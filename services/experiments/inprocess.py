"""One teaching session in one process: plant, policy and teacher stepped in lockstep order, no Zenoh.

The same semantics as the lockstep services (``plant.service``, ``policy.server`` through
:class:`services.policy.teaching.TeachingSession`, ``teacher_service``) in the same order each tick:
the plant's state k, the teacher's answer (buttons, feedback, hand), the policy's command, then one
policy period of physics. For developing teachers and for fast tests; ``ilosa experiment`` runs the
real processes.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ilosa import PolicyConfig

from ..plant.envelope import ENVELOPES
from ..plant.simulated import SimRules, scene_envelope
from ..session_metrics import SessionMetrics
from ..policy.query_kernel import COMPILED_QUERY
from ..policy.teaching import TeachingSession
from .contract import Note
from .unplug.outcome import judge_rounds


@dataclass
class Trace:
    """What happened, tick by tick (robot time t [s])."""

    t: list[float] = field(default_factory=list)
    tcp_pos: list[np.ndarray] = field(default_factory=list)
    twist: list[np.ndarray] = field(default_factory=list)
    q: list[np.ndarray] = field(default_factory=list)
    task: list[dict] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)
    stiffness: list[np.ndarray] = field(default_factory=list)
    attractor: list[np.ndarray] = field(default_factory=list)
    feedback: list[np.ndarray] = field(default_factory=list)
    events: list[tuple[float, str, str, dict]] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in ("t", "tcp_pos", "twist", "q", "stiffness", "attractor",
                                                            "feedback")}


@dataclass
class SessionResult:
    teacher: Any
    session: TeachingSession
    trace: Trace
    metrics: dict[str, Any]


def run_session(scene: str, teacher_factory, policy_config: PolicyConfig = PolicyConfig(), sim_config=None,
                seed: int = 0, rate_hz: float = 100.0, max_time_s: float = 300.0, record_trace: bool = True,
                disturbance: tuple[float, float, float] = (10.0, 5.0, 0.2), policy=None,
                envelope=ENVELOPES["panda"], scene_floor: bool = True) -> SessionResult:
    """Run ``teacher_factory(scene_info)`` teaching in ``scene`` until it finishes or ``max_time_s``.

    policy: an already learned :class:`ilosa.Policy` to start from (mode ``trained``), e.g. a loaded model.
    envelope: the :class:`services.plant.envelope.Envelope` to run the real arms' rules with, as the plant
    service's ``--envelope`` does (:class:`services.plant.simulated.SimRules`; default the Panda's, its floor the
    scene's unless ``scene_floor`` is False), or a mapping of overrides of the Panda's (an experiment's
    ``ExperimentSpec.envelope``, as the runner's ``--envelope`` file); None: none (``--envelope off``).
    The plant is the plant service's own :class:`sim_bridge.SimPlant`: hand actions, the hand, then
    the policy's command, then one period ``1 / rate_hz`` of physics, as in the lockstep plant.
    """
    from sim_bridge import SimConfig, SimPlant

    plant = SimPlant(scene, config=sim_config or SimConfig(), seed=seed, disturbance=disturbance)
    if isinstance(envelope, Mapping):  # overrides, as the plant service's --envelope FILE
        scene_floor = scene_floor and "workspace_lower" not in envelope
        envelope = ENVELOPES["panda"].replace(envelope)
    if envelope is not None and scene_floor:  # as the plant service: the scene's workspace floor
        envelope = scene_envelope(envelope, plant.workspace_floor)
    # the plant service's --envelope: the real arms' rules on this arm (services.plant.simulated); None: off
    rules = SimRules(envelope) if envelope is not None else None
    period = 1.0 / rate_hz
    plant.substeps(period)  # a rate that is not a whole number of physics steps is refused here
    info = plant.info
    teacher = teacher_factory(info)
    session = TeachingSession(policy_config, policy=policy, seed=seed, query_kernel=COMPILED_QUERY)  # as the server
    metrics = SessionMetrics()
    at_rounds: dict[float, tuple[np.ndarray, dict]] = {}  # the state of each round's end, for the success test
    trace = Trace()
    k = 0
    while not getattr(teacher, "finished", False):
        reading = plant.reading()
        t, task = reading["t"], reading["task"]
        if t > max_time_s:
            break
        state = {"seq": k, **reading}
        metrics.feed("state", {"t": t, "tcp_pos": reading["tcp_pos"], "task": task})
        action = teacher.step(state)
        if action.note:
            if action.note == Note.ROUND_FINISHED:
                at_rounds[t] = (np.array(reading["tcp_pos"]), copy.deepcopy(task))  # as it is now
            metrics.feed("event", {"t": t, "name": action.note, "detail": action.note_detail})
            trace.events.append((t, "teacher", action.note, action.note_detail))
        fb = np.asarray(action.feedback, dtype=float)
        metrics.feed("feedback", {"t": t, "translation": fb})
        rot = np.asarray(getattr(action, "rotation", (0.0, 0.0, 0.0)), dtype=float)
        metrics.feed("feedback", {"t": t, "translation": np.zeros(3), "rotation": rot}) if np.any(rot) else None
        cmd = session.tick(state, [action.event] if action.event != "none" else [], [fb], [rot])
        for name, detail in session.take_events():
            metrics.feed("event", {"t": t, "name": name, "detail": detail})
            trace.events.append((t, "policy", name, detail))
        h = action.hand
        if h.action != "none":
            plant.act(h.action)
            trace.events.append((t, "plant", h.action, {}))
            if h.action == "reset" and envelope is not None:  # back at the start: the rules start afresh
                rules = None
        if h.active:
            plant.hand(np.asarray(h.target), stiffness=h.stiffness, damping=h.damping)
        else:
            plant.hand(None)
        if rules is None:
            plant.command(cmd)
            rules = SimRules(envelope) if envelope is not None else None
        elif rules.check(reading).hold:  # as the plant service does: the envelope's hold, at its latched pose
            pose = rules.hold_pose(reading)
            plant.hold(pose.pos, pose.quat)
        else:
            plant.command(rules.shape(cmd, reading, period))
        if record_trace:
            trace.t.append(t)
            trace.tcp_pos.append(np.array(reading["tcp_pos"]))
            trace.twist.append(np.array(reading["twist"]))
            trace.q.append(np.array(reading["q"]))
            trace.task.append(task)
            trace.mode.append(session.mode)
            trace.stiffness.append(np.array(cmd["stiffness"]))
            trace.attractor.append(np.array(cmd["attractor"]))
            trace.feedback.append(fb)
        plant.advance(period)
        k += 1
    metrics.feed("policy_status", session.status())
    # the unplug task's success test on the states at the rounds' ends, as the experiments' runner applies it
    return SessionResult(teacher, session, trace, {**metrics.result(), **judge_rounds(metrics.rounds, at_rounds.get)})
