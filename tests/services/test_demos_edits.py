"""The demonstrations file keeps the edits made after training (corrections, goal marks) and reads them back."""

from __future__ import annotations

import numpy as np
import pytest

from ilosa import Policy, PolicyConfig
from services.policy.demos import DemoFileError, Demonstration, load_demos, save_demos
from services.policy.journal import Record, replay


def _demo() -> Demonstration:
    t = np.arange(30) * 0.1
    x = np.linspace([0.4, 0.0, 0.3], [0.5, 0.1, 0.25], 30)
    return Demonstration(t=t, x=x, q=np.zeros((30, 7)))


def test_edits_round_trip_and_replay_to_the_same_policy(tmp_path):
    edits = [Record(0, "correct", np.array([0.45, 0.05, 0.27]), np.array([0.01, 0.0, -0.002])),
             Record(1, "goal", np.array([0.5, 0.1, 0.25])),
             Record(2, "correct", np.array([0.42, 0.02, 0.29]), np.array([0.0, 0.003, 0.0]))]
    path = save_demos(tmp_path / "m.npz.demos.npz", [_demo()], PolicyConfig(), 3, edits)
    kept = load_demos(path)
    assert [(e.kind, e.x.tolist(), None if e.feedback is None else e.feedback.tolist()) for e in kept.edits] == \
        [(e.kind, e.x.tolist(), None if e.feedback is None else e.feedback.tolist()) for e in edits]
    served = Policy.from_demonstrations([_demo().x], seed=3)
    for e in edits:  # what the server does, edit by edit
        served.correct(e.x, e.feedback) if e.kind == "correct" else served.mark_goal(e.x)
    again = Policy.from_demonstrations([kept.demos[0].x], seed=kept.seed)
    replay(again, kept.edits)
    X = np.random.default_rng(0).uniform([0.38, -0.02, 0.22], [0.52, 0.12, 0.32], (40, 3))
    np.testing.assert_array_equal(again.query_batch(X).attractor, served.query_batch(X).attractor)
    assert load_demos(save_demos(tmp_path / "none.demos.npz", [_demo()], PolicyConfig(), 0)).edits == ()


def test_a_file_that_is_not_an_archive_or_has_bad_edits_is_one_clear_error(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(np.random.default_rng(1).bytes(4096))
    with pytest.raises(DemoFileError, match="not an .npz archive"):
        load_demos(junk)
    path = save_demos(tmp_path / "m.demos.npz", [_demo()], PolicyConfig(), 0)
    with np.load(path) as z:
        arrays = dict(z)
    arrays.update(edit_kind=np.array([0, 7]), edit_x=np.zeros((2, 3)), edit_feedback=np.zeros((2, 3)))
    np.savez(tmp_path / "bad.demos.npz", **arrays)
    with pytest.raises(DemoFileError, match="edits"):
        load_demos(tmp_path / "bad.demos.npz")
