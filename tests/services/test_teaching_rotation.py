"""``PolicyConfig(orientation="learned")`` in the teaching session: the feedback's rotation moves the commanded
orientation, the command carries the learned rotational stiffness, and the journal and the demonstrations file
give the same policy back (the oracle: :class:`ilosa.rotation.RotationModel` called directly)."""

from __future__ import annotations

import numpy as np

from ilosa import Policy, PolicyConfig
from ilosa.orientation import quat_error, quat_mul, rotvec_to_quat
from services import schemas
from services.policy.demos import load_demos, save_demos
from services.policy.journal import Journal, read_journal, replay
from services.policy.teaching import TeachingSession

from .test_teaching import CFG, line, state

LEARNED = CFG.replace(orientation="learned")
DOWN = np.array([0.0, 1.0, 0.0, 0.0])


def _taught(config: PolicyConfig = LEARNED) -> TeachingSession:
    s = TeachingSession(config)
    s.handle("record")
    xs = line()
    for k, x in enumerate(xs):  # the hand tilts 0.1 rad about x along the demonstration
        s.tick({**state(k * 0.1, x), "tcp_quat": quat_mul(rotvec_to_quat([0.1 * k / (len(xs) - 1), 0, 0]), DOWN)},
               [], [])
    s.handle("train")
    s.handle("execute", {**state(5.0, xs[0]), "tcp_quat": DOWN})
    return s


def test_rotation_feedback_moves_the_commanded_orientation_and_stiffness_is_sent(tmp_path):
    s = _taught()
    x = line()[10]
    q = quat_mul(rotvec_to_quat([0.1 * 10 / 29, 0, 0]), DOWN)
    st = {**state(5.1, x), "tcp_quat": q}
    before = s.tick(st, [], [])
    assert before["rotational_stiffness"] is not None
    schemas.encode("impedance", {**before, "seq": 0})  # a command the wire accepts
    oracle = Policy.from_demonstrations([np.asarray(d.x) for d in s.trained_demos], config=LEARNED,
                                        orientations=[d.quat for d in s.trained_demos], seed=0)
    want = oracle.rotation.query(x, q, DOWN)
    np.testing.assert_allclose(before["attractor_quat"], want.quat, atol=1e-12)
    np.testing.assert_allclose(before["rotational_stiffness"], want.stiffness, atol=1e-9)
    omega = np.array([0.0, 0.04, 0.0])
    after = s.tick({**st, "t": 5.2}, [], [np.zeros(3)], [omega])
    assert s.counters["rotations_applied"] == 1 and s.counters["feedback_applied"] == 0
    np.testing.assert_allclose(quat_error(after["attractor_quat"], q), quat_error(before["attractor_quat"], q) + omega,
                               atol=1e-9)
    # other modes ignore rotations: hold stays hold
    held = TeachingSession(CFG)
    held.handle("record")
    for k, xi in enumerate(line()):
        held.tick(state(k * 0.1, xi), [], [])
    held.handle("train")
    held.handle("execute", state(5.0, line()[0]))
    cmd = held.tick(state(5.1, x), [], [np.zeros(3)], [omega])
    assert "rotational_stiffness" not in cmd and "rotations_applied" not in held.counters


def test_journal_and_demonstrations_file_give_back_the_learned_orientation(tmp_path):
    s = _taught()
    base = tmp_path / "m.npz"
    s.policy.save(base)
    s.attach_journal(Journal.create(tmp_path / "m.journal", base))
    xs = line()
    for k in range(6):
        q = quat_mul(rotvec_to_quat([0.0, 0.01 * k, 0.0]), DOWN)
        s.tick({**state(6.0 + 0.1 * k, xs[4 * k]), "tcp_quat": q}, [], [np.array([0.002, 0.0, 0.0])],
               [np.array([0.03, -0.01 * k, 0.0])])
    s.detach_journal()
    records = read_journal(tmp_path / "m.journal").records
    assert [r.kind for r in records].count("rotate") == 6
    rebuilt = Policy.load(base)
    replay(rebuilt, records)
    np.testing.assert_array_equal(rebuilt.rotation.gp.alpha, s.policy.rotation.gp.alpha)
    np.testing.assert_array_equal(rebuilt.gp.alpha, s.policy.gp.alpha)
    # the demonstrations file keeps the rotations among the edits
    path = save_demos(tmp_path / "m.npz.demos.npz", s.trained_demos, LEARNED, 0, s.edits)
    kept = load_demos(path)
    assert [e.kind for e in kept.edits] == [e.kind for e in s.edits]
    again = Policy.load(base)
    replay(again, kept.edits)
    np.testing.assert_array_equal(again.rotation.gp.alpha, s.policy.rotation.gp.alpha)
