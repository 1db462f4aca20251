"""The policy server's mode machine (services/policy/teaching.py), without processes.

Every transition of ``idle -> recording -> training -> trained <-> executing``, every button event
and control verb in every mode (accepted ones change the mode as the README says; refused ones change
nothing), the recording rate by the robot clock, the refusal of a motionless or too short
demonstration, ``discard``, and the commands sent in each mode. The oracle for training is
:meth:`ilosa.Policy.from_demonstrations` called directly on the same positions and joints.
"""

from __future__ import annotations

import numpy as np
import pytest

from ilosa import Policy, PolicyConfig
from services.policy.demos import MIN_PATH_M, MIN_SAMPLES, demonstration_problem
from services.policy.teaching import EVENTS, EventRefused, TeachingSession

CFG = PolicyConfig(n_restarts=1)
Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
QUAT = np.array([0.0, 1.0, 0.0, 0.0])


def state(t: float, x, seq: int = 0) -> dict:
    return {"t": float(t), "seq": seq, "tcp_pos": np.asarray(x, dtype=float), "tcp_quat": QUAT,
            "q": Q0 + 0.01 * t}


def line(n: int = 30, length: float = 0.1) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    return np.array([0.45, 0.0, 0.3]) + s * np.array([length, 0.0, 0.5 * length])


def record(session: TeachingSession, xs: np.ndarray, t0: float = 0.0, dt: float = 0.1) -> float:
    """Tick one state per ``dt`` [s] at the positions ``xs``; returns the next time."""
    for k, x in enumerate(xs):
        session.tick(state(t0 + k * dt, x), [], [])
    return t0 + len(xs) * dt


def trained_session(**kw) -> TeachingSession:
    s = TeachingSession(CFG, **kw)
    s.handle("record")
    record(s, line())
    s.handle("train")
    assert s.mode == "trained"
    s.take_events()
    return s


def snapshot(s: TeachingSession):
    return (s.mode, [list(map(tuple, d)) for d in s.demos], s.policy, s.policy.size if s.policy else 0,
            dict(s.counters, events_refused=0))


# -- transitions ---------------------------------------------------------------------------------------
def test_toggle_walks_record_train_execute_stop():
    s = TeachingSession(CFG)
    assert s.mode == "idle"
    s.handle("toggle")
    assert s.mode == "recording"
    record(s, line())
    s.handle("toggle")
    assert s.mode == "trained" and s.policy is not None
    s.handle("toggle", state(10.0, line()[0]))
    assert s.mode == "executing"
    s.handle("toggle")
    assert s.mode == "trained"
    names = [n for n, _ in s.take_events()]
    assert names == ["recording_started", "recording_stopped", "trained", "executing_started",
                     "executing_stopped"]


def test_training_is_the_policy_of_the_recorded_samples():
    s = TeachingSession(CFG, seed=3)
    s.handle("record")
    xs = line(40)
    record(s, xs, dt=0.05)  # 20 Hz of states, recorded at 10 Hz: every second one
    s.handle("train")
    np.testing.assert_array_equal(np.asarray(s.demos[0]), xs[::2])
    d = s.trained_demos[0]
    times = [k * 0.05 for k in range(40)][::2]
    np.testing.assert_array_equal(d.t, times)
    np.testing.assert_array_equal(d.q, np.array([Q0 + 0.01 * t for t in times]))
    oracle = Policy.from_demonstrations([xs[::2]], joints=[d.q], config=CFG, seed=3)
    X = xs + 0.01
    a, b = s.policy.query_batch(X), oracle.query_batch(X)
    np.testing.assert_array_equal(a.attractor, b.attractor)
    np.testing.assert_array_equal(a.stiffness, b.stiffness)


def test_record_from_trained_adds_a_demonstration_and_training_uses_both():
    s = trained_session()
    s.handle("record")
    assert s.mode == "recording" and len(s.demos) == 2
    record(s, line() + [0.0, 0.05, 0.0], t0=20.0)
    s.handle("stop")
    assert s.mode == "trained"
    n1 = s.policy.size
    s.handle("train")
    assert s.mode == "trained" and s.policy.size > n1 and len(s.trained_demos) == 2


def test_stop_while_recording_without_a_policy_goes_idle_and_train_from_idle_trains():
    s = TeachingSession(CFG)
    s.handle("record")
    record(s, line())
    s.handle("stop")
    assert s.mode == "idle" and s.policy is None
    s.handle("train")
    assert s.mode == "trained" and s.policy is not None


def test_commands_per_mode():
    s = TeachingSession(CFG)
    x = line()[0]
    assert s.tick(state(0, x), [], [])["mode"] == "hold"
    assert s.tick(state(0.1, x), ["record"], [])["mode"] == "kinesthetic"
    record(s, line(), t0=0.2)
    cmd = s.tick(state(5.0, x), ["train"], [])
    assert cmd["mode"] == "hold" and s.mode == "trained"
    np.testing.assert_array_equal(cmd["stiffness"], np.zeros(3))
    cmd = s.tick(state(5.1, x, seq=7), ["execute"], [])
    assert cmd["mode"] == "impedance" and cmd["state_seq"] == 7
    c = s.policy.query(x)
    np.testing.assert_array_equal(cmd["attractor"], c.attractor)
    np.testing.assert_array_equal(cmd["stiffness"], c.stiffness)
    np.testing.assert_array_equal(cmd["attractor_quat"], QUAT)  # held at the start of execution


def test_goal_while_executing_and_trained_marks_it_and_feedback_only_applies_while_executing():
    s = trained_session()
    x = line()[10]
    s.tick(state(30.0, x), [], [[0.0, 0.0, 0.01]])
    assert s.counters["feedback_applied"] == 0
    s.handle("goal", state(30.0, x))
    assert s.counters["goal_marks"] == 1
    s.handle("execute", state(30.0, x))
    s.tick(state(30.1, x), [], [[0.0, 0.0, 0.01]])
    assert s.counters["feedback_applied"] == 1
    s.tick(state(30.2, x), ["goal"], [])
    assert s.counters["goal_marks"] == 2


def test_reset_forgets_everything():
    s = trained_session()
    s.handle("record")
    s.reset()
    assert (s.mode, s.policy, s.demos, s.trained_demos) == ("idle", None, [], [])


# -- every event in every mode ---------------------------------------------------------------------------
def _in_mode(mode: str) -> TeachingSession:
    if mode == "idle":
        return TeachingSession(CFG)
    if mode == "idle_with_demo":
        s = TeachingSession(CFG)
        s.handle("record")
        record(s, line())
        s.handle("stop")
        return s
    if mode == "recording":
        s = TeachingSession(CFG)
        s.handle("record")
        record(s, line())
        return s
    s = trained_session()
    if mode == "executing":
        s.handle("execute", state(40.0, line()[0]))
    return s


#: (mode, event) -> mode after it, for the accepted ones; every other pair is refused
ACCEPTED = {
    ("idle", "record"): "recording", ("idle", "toggle"): "recording",
    ("idle_with_demo", "record"): "recording", ("idle_with_demo", "toggle"): "recording",
    ("idle_with_demo", "train"): "trained", ("idle_with_demo", "discard"): "idle",
    ("recording", "train"): "trained", ("recording", "toggle"): "trained", ("recording", "stop"): "idle",
    ("recording", "discard"): "idle",
    ("trained", "record"): "recording", ("trained", "train"): "trained", ("trained", "execute"): "executing",
    ("trained", "toggle"): "executing", ("trained", "goal"): "trained", ("trained", "discard"): "trained",
    ("executing", "stop"): "trained", ("executing", "toggle"): "trained", ("executing", "goal"): "executing",
}
MODES = ("idle", "idle_with_demo", "recording", "trained", "executing")
# the gripper button toggles the hand in every mode (a gripper correction while executing a learned gripper),
# the mode unchanged (services.policy.teaching)
ACCEPTED.update({(m, "gripper"): "idle" if m == "idle_with_demo" else m for m in MODES})


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("event", EVENTS + ("explode", "none"))
def test_every_event_in_every_mode(mode, event):
    s = _in_mode(mode)
    s.take_events()
    st = state(50.0, line()[5])
    if (mode, event) in ACCEPTED:
        s.handle(event, st, strict=True)
        assert s.mode == ACCEPTED[(mode, event)]
        assert s.take_events(), "an accepted event is announced"
        assert s.counters["events_refused"] == 0
        return
    before = snapshot(s)
    with pytest.raises(EventRefused) as err:
        s.handle(event, st, strict=True)
    assert s.mode.split("_")[0] in str(err.value) or "unknown" in str(err.value)
    assert snapshot(s) == before and s.take_events() == []
    s.handle(event, st)  # a button press that does not apply: counted, nothing else
    assert snapshot(s) == before and s.counters["events_refused"] == 2


def test_goal_without_a_state_is_refused():
    s = trained_session()
    with pytest.raises(EventRefused, match="no robot state"):
        s.handle("goal", None, strict=True)
    assert s.counters["goal_marks"] == 0


def test_refusal_names_what_is_accepted():
    with pytest.raises(EventRefused, match=r"'execute' refused in mode idle.*accepted now: record"):
        TeachingSession(CFG).handle("execute", strict=True)


# -- short demonstrations and discard ----------------------------------------------------------------------
def test_a_motionless_demonstration_is_refused_not_trained():
    s = TeachingSession(CFG)
    s.handle("record")
    record(s, np.repeat(line()[:1], 40, axis=0) + 1e-5 * np.arange(40)[:, None])  # 0.7 mm in 4 s
    with pytest.raises(EventRefused, match="nothing trained"):
        s.handle("train", strict=True)
    assert s.mode == "idle" and s.policy is None and s.demos == []
    events = dict(s.take_events())
    assert "stood still" in events["demonstration_refused"]["reason"]
    assert s.counters["demos_refused"] == 1


def test_a_refused_demonstration_keeps_the_previous_policy():
    s = trained_session()
    X = line() + 0.003
    before = s.policy.query_batch(X).attractor
    s.handle("record")
    record(s, line(3), t0=60.0)  # 3 samples
    s.handle("toggle")  # the button path: nothing raised; trained again on the first one alone
    assert s.mode == "trained"
    np.testing.assert_array_equal(s.policy.query_batch(X).attractor, before)
    assert s.counters["demos_refused"] == 1 and len(s.demos) == 1


def test_only_the_good_demonstrations_are_trained():
    s = TeachingSession(CFG)
    for xs in (line(), np.repeat(line()[:1], 20, axis=0)):
        s.handle("record")
        record(s, xs)
        s.handle("stop")
    s.handle("train")
    assert s.mode == "trained" and len(s.trained_demos) == 1 and s.policy.size == 30


def test_demonstration_problem_thresholds():
    assert demonstration_problem(line(MIN_SAMPLES)) is None
    assert "fewer than" in demonstration_problem(line(MIN_SAMPLES - 1))
    length = MIN_PATH_M / np.linalg.norm([1.0, 0.0, 0.5])
    assert demonstration_problem(line(10, 1.01 * length)) is None
    assert "stood still" in demonstration_problem(line(10, 0.99 * length))


def test_discard_drops_the_last_demonstration():
    s = TeachingSession(CFG)
    for shift in (0.0, 0.05):
        s.handle("record")
        record(s, line() + [0.0, shift, 0.0])
        s.handle("stop")
    s.handle("discard", strict=True)
    assert len(s.demos) == 1 and s.demos[0][0][1] == pytest.approx(0.0)
    s.handle("record")
    record(s, line(5))
    s.handle("discard", strict=True)  # while recording: stop and drop it
    assert s.mode == "idle" and len(s.demos) == 1
    s.handle("train")
    assert s.policy.size == 30
    assert dict(s.take_events())["demonstration_discarded"]["remaining"] == 1


# -- orientation of the attractor -------------------------------------------------------------------------
def _quat_z(angle: float) -> np.ndarray:
    return np.array([np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def test_orientation_hold_is_the_default_and_nearest_demo_follows_the_recording():
    from services.policy.teaching import slerp_limited

    xs = line()
    for orientation in ("hold", "nearest_demo"):
        s = TeachingSession(CFG.replace(orientation=orientation))
        s.handle("record")
        for k, x in enumerate(xs):  # the hand turns 0.6 rad about z along the demonstration
            s.tick({**state(k * 0.1, x), "tcp_quat": _quat_z(0.6 * k / (len(xs) - 1))}, [], [])
        s.handle("train")
        np.testing.assert_allclose(s.trained_demos[0].quat[-1], _quat_z(0.6))
        start = {**state(10.0, xs[0]), "tcp_quat": _quat_z(0.0)}
        s.handle("execute", start)
        near_end = {**state(10.1, xs[-1]), "tcp_quat": _quat_z(0.55)}
        q = s.tick(near_end, [], [])["attractor_quat"]
        if orientation == "hold":
            np.testing.assert_array_equal(q, _quat_z(0.0))
        else:  # the last point's orientation, 0.05 rad away: reached in one step
            np.testing.assert_allclose(q, _quat_z(0.6), atol=1e-12)
            far = s.tick({**state(10.2, xs[-1]), "tcp_quat": _quat_z(0.0)}, [], [])["attractor_quat"]
            np.testing.assert_allclose(far, _quat_z(0.1), atol=1e-12)  # at most orientation_step = 0.1 rad
    np.testing.assert_allclose(slerp_limited(_quat_z(0.0), -_quat_z(0.3), 1.0), _quat_z(0.3), atol=1e-12)


def test_nearest_demo_without_recorded_orientations_holds_the_start_one():
    from services.policy.demos import Demonstration

    s = TeachingSession(CFG.replace(orientation="nearest_demo"))
    s.set_demonstrations([Demonstration(t=np.arange(30) * 0.1, x=line(), q=np.zeros((30, 7)))])
    s.train()
    s.handle("execute", state(0.0, line()[0]))
    np.testing.assert_array_equal(s.tick(state(0.1, line()[3]), [], [])["attractor_quat"], QUAT)
