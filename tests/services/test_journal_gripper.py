"""Gripper corrections (ilosa.Policy.correct_gripper) in the journal: recorded, read back, replayed bit for bit
among attractor corrections and goal marks."""

import numpy as np

from ilosa import Policy, PolicyConfig
from services.policy.journal import Journal, JournalError, read_journal, replay

import pytest

OPEN, HELD = 0.08, 0.05


def _pick_demo(T=60):
    t = np.linspace(0.0, 1.0, T)
    X = np.c_[0.4 + 0.2 * t, 0.1 * np.sin(3 * t), 0.3 - 0.1 * np.sin(np.pi * t)]
    return X, np.where((t > 0.3) & (t < 0.7), HELD, OPEN)


@pytest.fixture(scope="module")
def gripper_policy():
    X, W = _pick_demo()
    return Policy.from_demonstrations([X], config=PolicyConfig(n_restarts=0), train=False, gripper=[W])


def test_gripper_corrections_are_journaled_and_replay_bit_for_bit(gripper_policy, tmp_path):
    base = tmp_path / "base.npz"
    gripper_policy.save(base)
    live = Policy.load(base)
    j = Journal.create(tmp_path / "j.bin", base)
    X, _ = _pick_demo()
    steps = [("gripper", X[5], True), ("correct", X[20], np.array([0.0, 0.01, 0.0])), ("gripper", X[30], False),
             ("goal", X[59], None)]
    for kind, x, arg in steps:
        if kind == "gripper":
            j.record_gripper(x, arg)
            live.correct_gripper(x, arg)
        elif kind == "correct":
            j.record_correction(x, arg)
            live.correct(x, arg)
        else:
            j.record_goal(x)
            live.mark_goal(x)
    j.close()
    contents = read_journal(tmp_path / "j.bin")
    assert [r.kind for r in contents.records] == ["gripper", "correct", "gripper", "goal"]
    assert [r.closed for r in contents.records] == [True, None, False, None]
    again = Policy.load(base)
    replay(again, contents.records)
    np.testing.assert_array_equal(again.gripper.widths, live.gripper.widths)
    np.testing.assert_array_equal(again.gripper.X, live.gripper.X)
    np.testing.assert_array_equal(again.gp.alpha, live.gp.alpha)


def test_a_gripper_record_needs_a_boolean_state(gripper_policy, tmp_path):
    base = tmp_path / "base.npz"
    gripper_policy.save(base)
    j = Journal.create(tmp_path / "j.bin", base)
    with pytest.raises(JournalError, match="closed"):
        j.record_gripper([0.4, 0.0, 0.3], 1)
    j.close()
    assert read_journal(tmp_path / "j.bin").records == ()
