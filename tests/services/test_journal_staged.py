"""A background save (realtime: a checkpoint, a save after training, a ``save`` request) that is killed, or that runs
while every kind of feedback goes on, loses nothing that was applied.

No processes: the server's :class:`services.policy.store.ModelStore` with its background runner replaced by one
that runs the job when the test says, so the feedback can land while the file is written and the "kill" can land
between the two renames of the save (``os.replace`` raising, as a SIGKILL there would leave the files). Then a
fresh start-up (:func:`services.policy.store.open_journal` onto the file on disk) must rebuild the policy the live
session had: the oracle is that live policy, compared field by field on a grid of queries, and the records
applied to a freshly loaded file by hand.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from ilosa import Policy, PolicyConfig
from ilosa.orientation import quat_mul, rotvec_to_quat
from services.policy.config import ServerConfig
from services.policy.journal import Journal, read_journal
from services.policy.store import ModelStore, open_journal, staged_path
from services.policy.teaching import TeachingSession

DOWN = np.array([0.0, 1.0, 0.0, 0.0])
OPEN, HELD = 0.08, 0.05


class Killed(BaseException):
    """What a SIGKILL at that instant would leave: nothing after it runs."""


def _demo(T=40):
    t = np.linspace(0.0, 1.0, T)
    X = np.c_[0.4 + 0.2 * t, 0.1 * np.sin(3 * t), 0.3 - 0.1 * np.sin(np.pi * t)]
    quats = np.array([quat_mul(rotvec_to_quat([0.1 * s, 0.0, 0.0]), DOWN) for s in t])
    return X, quats, np.where((t > 0.3) & (t < 0.7), HELD, OPEN)


@pytest.fixture(scope="module")
def base_policy():
    """A policy that learns orientation and the gripper: every kind of journal record applies to it."""
    X, quats, widths = _demo()
    return Policy.from_demonstrations([X], config=PolicyConfig(n_restarts=0, orientation="learned"), train=False,
                                      gripper=[widths], orientations=[quats])


def _feedback(n, seed):
    """n inputs of every kind: (journal method, arguments, how the policy applies them)."""
    rng = np.random.default_rng(seed)
    X, _, _ = _demo()
    out = []
    for i in range(n):
        x = X[rng.integers(len(X))] + rng.uniform(-0.01, 0.01, 3)
        kind = ("correct", "rotate", "gripper", "goal")[i % 4]
        if kind == "correct":
            out.append(("record_correction", (x, rng.uniform(-0.01, 0.01, 3))))
        elif kind == "rotate":
            out.append(("record_rotation", (x, rng.uniform(-0.05, 0.05, 3), DOWN, None)))
        elif kind == "gripper":
            out.append(("record_gripper", (x, bool(i % 8 == 2))))
        else:
            out.append(("record_goal", (x,)))
    return out


def _apply(policy, name, args):
    if name == "record_correction":
        policy.correct(*args)
    elif name == "record_rotation":
        x, rot, quat, held = args
        policy.rotation.correct(x, rot, quat, held)
    elif name == "record_gripper":
        policy.correct_gripper(*args)
    else:
        policy.mark_goal(*args)


def _session_input(session, policy, name, args):
    """What the teaching session does with one input: journal it, then apply it."""
    getattr(session.journal, name)(*args)
    _apply(policy, name, args)


class Later:
    """The server's background runner, run when the test says (:meth:`run`)."""

    def __init__(self):
        self.jobs = []

    def __call__(self, job, done, failed, what, timeout_s=None, late=None):
        self.jobs.append((job, done, failed))

    def run(self):
        job, done, _ = self.jobs.pop(0)
        done(job())


def _same(a: Policy, b: Policy):
    grid = np.random.default_rng(4).uniform([0.35, -0.1, 0.15], [0.65, 0.2, 0.35], size=(200, 3))
    qa, qb = a.query_batch(grid), b.query_batch(grid)
    for field in ("attractor", "stiffness", "variance", "f_stable"):
        assert np.array_equal(getattr(qa, field), getattr(qb, field)), field
    assert a.size == b.size and a.n_corrections == b.n_corrections
    np.testing.assert_array_equal(a.gripper.widths, b.gripper.widths)
    np.testing.assert_array_equal(a.rotation.gp.alpha, b.rotation.gp.alpha)
    assert a.rotation.n_corrections == b.rotation.n_corrections


def _rig(base_policy, tmp_path):
    model, journal = tmp_path / "m.npz", tmp_path / "m.npz.journal"
    base_policy.save(model)
    live = Policy.load(model)
    session = TeachingSession(policy=live, journal=Journal.create(journal, model))
    runner = Later()
    store = ModelStore(ServerConfig(model_path=str(model), journal_path=str(journal), data_dir=str(tmp_path)),
                       session, publish=lambda: None, background=runner)
    store.model_file = str(model)
    for name, args in _feedback(6, seed=1):  # journaled against the first file
        _session_input(session, live, name, args)
    return model, journal, session, store, runner, live


def _restart(model, journal) -> Policy:
    again = Policy.load(model)
    j, usable = open_journal(str(journal), str(model), again, fsync=False)
    assert usable and j is not None
    j.close()
    return again


def test_every_kind_of_feedback_during_a_background_save_is_in_the_next_journal(base_policy, tmp_path):
    """Rotations and gripper states given while a save is written were not kept for the next journal (only
    corrections and goals were): the first one raised in the control thread."""
    model, journal, session, store, runner, live = _rig(base_policy, tmp_path)
    store.save_in_background(None)
    during = _feedback(8, seed=2)
    for name, args in during:
        _session_input(session, live, name, args)
    runner.run()
    records = read_journal(journal).records
    assert [r.kind for r in records] == ["correct", "rotate", "gripper", "goal"] * 2
    assert not staged_path(journal).exists()
    for name, args in _feedback(4, seed=3):  # and after it, against the new file
        _session_input(session, live, name, args)
    session.detach_journal()
    _same(_restart(model, journal), live)


@pytest.mark.parametrize("killed_at", ["model", "journal"])
def test_a_save_killed_between_its_renames_loses_nothing(base_policy, tmp_path, monkeypatch, killed_at):
    """Killed at the model's rename (the old file and journal stand) or at the journal's, after the model's (the new
    file stands, with the staged journal against it), a restart rebuilds the live policy. Before, the second left
    the new file with the old journal, which the restart refused as another model's: every input given while the
    save was written was lost."""
    model, journal, session, store, runner, live = _rig(base_policy, tmp_path)
    store.save_in_background(None)
    for name, args in _feedback(8, seed=2):
        _session_input(session, live, name, args)
    real, target = os.replace, model if killed_at == "model" else journal

    def replace(src, dst):
        if Path(dst) == target:
            raise Killed()
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(Killed):
        runner.run()
    monkeypatch.undo()
    session.detach_journal()
    assert staged_path(journal).exists()
    _same(_restart(model, journal), live)
    assert not staged_path(journal).exists()  # taken (2) or removed as stale (1)


def test_a_recovered_journal_keeps_every_kind_of_record(base_policy, tmp_path):
    """``--journal-recover`` writes the intact records of a corrupt journal to a fresh one: a rotation was written
    there as a goal mark. Now the fresh journal holds the same records, and replays to the same policy."""
    model, path = tmp_path / "m.npz", tmp_path / "j"
    base_policy.save(model)
    live, j, offsets = Policy.load(model), Journal.create(path, model), []
    items = _feedback(12, seed=5)
    for name, args in items:
        offsets.append(path.stat().st_size)
        getattr(j, name)(*args)
    j.close()
    intact = read_journal(path).records[:9]
    for name, args in items[:9]:
        _apply(live, name, args)
    data = bytearray(path.read_bytes())
    data[offsets[9] + 3] ^= 0x01  # record 9's length: corruption, not a torn tail
    path.write_bytes(bytes(data))
    again = Policy.load(model)
    fresh, usable = open_journal(str(path), str(model), again, fsync=False, recover=True)
    fresh.close()
    kept = read_journal(path).records
    assert usable and [r.kind for r in kept] == [r.kind for r in intact]
    for a, b in zip(kept, intact):
        for field in ("x", "feedback", "orientation"):
            assert (getattr(a, field) is None) == (getattr(b, field) is None)
            if getattr(a, field) is not None:
                np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
        assert a.closed == b.closed
    _same(again, live)
    _same(_restart(model, path), live)


def test_a_link_or_fifo_planted_as_the_staged_journal_is_never_opened_nor_moved(base_policy, tmp_path):
    model, journal = tmp_path / "m.npz", tmp_path / "m.npz.journal"
    base_policy.save(model)
    j = Journal.create(journal, model)
    j.record_goal([0.5, 0.0, 0.3])
    j.close()
    victim = tmp_path / "victim"
    victim.write_bytes(b"victim")
    for plant in ("link", "fifo"):
        staged = staged_path(journal)
        os.symlink(victim, staged) if plant == "link" else os.mkfifo(staged)
        again = Policy.load(model)
        opened, usable = open_journal(str(journal), str(model), again, fsync=False)
        opened.close()
        assert usable
        assert len(read_journal(journal).records) == 1 and victim.read_bytes() == b"victim"
        assert os.path.lexists(staged) and not os.path.islink(journal)
        os.unlink(staged)
