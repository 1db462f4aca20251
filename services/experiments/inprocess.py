"""One teaching session in one process: plant, policy and teacher stepped in lockstep order, no Zenoh.

The same semantics as the lockstep services (``plant_service``, ``policy_server`` through
:class:`services.teaching.TeachingSession`, ``teacher_service``) in the same order each tick:
the plant's state k, the teacher's answer (buttons, feedback, hand), the policy's command, then one
policy period of physics. For developing teachers and for fast tests; ``ilosa experiment`` runs the
real processes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ilosa import PolicyConfig

from ..disturbance import RandomForce
from .unplug.session_metrics import SessionMetrics
from ..teaching import TeachingSession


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
                disturbance: tuple[float, float, float] = (10.0, 5.0, 0.2), policy=None) -> SessionResult:
    """Run ``teacher_factory(scene_info)`` teaching in ``scene`` until it finishes or ``max_time_s``.

    policy: an already learned :class:`ilosa.Policy` to start from (mode ``trained``), e.g. a loaded model.
    """
    from sim_bridge import PandaSim, SimConfig

    sim = PandaSim(scene=scene, config=sim_config or SimConfig(), seed=seed)
    info = sim.scene_info()
    teacher = teacher_factory(info)
    session = TeachingSession(policy_config, policy=policy, seed=seed)
    metrics = SessionMetrics()
    force = RandomForce(*disturbance, seed=seed)
    trace = Trace()
    substeps = int(round(1000.0 / rate_hz))
    offset, k = 0.0, 0
    sim.command(sim.state().tcp_pos, np.zeros(3), mode="hold")
    while not getattr(teacher, "finished", False):
        st = sim.state()
        t = float(st.t) + offset
        if t > max_time_s:
            break
        task = dict(st.task)
        if info.get("goal") is not None:
            task["goal"] = list(info["goal"])
        state = {"seq": k, "t": t, "tcp_pos": st.tcp_pos, "tcp_quat": st.tcp_quat, "twist": st.twist, "q": st.q,
                 "dq": st.dq, "f_ext": st.f_ext, "mode": st.mode, "task": task}
        metrics.feed("state", {"t": t, "tcp_pos": st.tcp_pos, "task": task})
        action = teacher.step(state)
        if action.note:
            metrics.feed("event", {"t": t, "name": action.note, "detail": action.note_detail})
            trace.events.append((t, "teacher", action.note, action.note_detail))
        fb = np.asarray(action.feedback, dtype=float)
        metrics.feed("feedback", {"t": t, "translation": fb})
        cmd = session.tick(state, [action.event] if action.event != "none" else [], [fb])
        for name, detail in session.take_events():
            metrics.feed("event", {"t": t, "name": name, "detail": detail})
            trace.events.append((t, "policy", name, detail))
        h = action.hand
        if h.action == "reset":
            offset = t
            sim.reset()
            sim.apply_force(np.zeros(3))
            force.stop()
            sim.command(sim.state().tcp_pos, np.zeros(3), mode="hold")
        elif h.action == "remove_box":
            sim.remove_box()
        elif h.action == "disturbance_on":
            force.start(t)
        elif h.action == "disturbance_off":
            force.stop()
            sim.apply_force(np.zeros(3))
        if h.action != "none":
            trace.events.append((t, "plant", h.action, {}))
        sim.set_hand(np.asarray(h.target) if h.active else None, **({"stiffness": h.stiffness, "damping": h.damping}
                                                                      if h.active else {}))
        if h.action != "reset":
            sim.command(cmd["attractor"], cmd["stiffness"], attractor_quat=cmd["attractor_quat"],
                        nullspace_q=cmd["nullspace_q"], nullspace_stiffness=cmd["nullspace_stiffness"],
                        mode=cmd["mode"])
        if record_trace:
            trace.t.append(t)
            trace.tcp_pos.append(np.array(st.tcp_pos))
            trace.twist.append(np.array(st.twist))
            trace.q.append(np.array(st.q))
            trace.task.append(task)
            trace.mode.append(session.mode)
            trace.stiffness.append(np.array(cmd["stiffness"]))
            trace.attractor.append(np.array(cmd["attractor"]))
            trace.feedback.append(fb)
        for _ in range(substeps):
            f = force.update(float(sim.state().t) + offset)
            if f is not None:
                sim.apply_force(f)
            sim.step(1)
        k += 1
    metrics.feed("policy_status", session.status())
    return SessionResult(teacher, session, trace, metrics.result())
