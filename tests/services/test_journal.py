"""The correction journal: file format, torn tails, refusals, and a teaching session rebuilt from it.

No processes: the journal (services/policy/journal.py), TeachingSession with a journal, and the policy server's
start-up decision (services.policy.store.open_journal). Oracles: SHA-256 of the model file computed
here, records written here, and corrections applied to a freshly loaded policy by hand.
"""

import hashlib
import logging
import struct
import zlib

import msgpack
import numpy as np
import pytest

from ilosa import Policy
from ilosa.errors import IlosaError
from services.policy.journal import MAGIC, Journal, JournalError, file_digest, read_journal, replay
from services.policy.store import open_journal
from services.policy.teaching import TeachingSession

X0 = np.array([0.45, -0.1, 0.25])  # first point of the conftest model's demonstration


def inputs(n, seed=0):
    """n feedback inputs: (kind, x (3,) m, increment (3,) m or None), a goal mark every 5th."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        x = X0 + rng.uniform(-0.08, 0.08, 3)
        out.append(("goal", x, None) if i % 5 == 4 else ("correct", x, rng.uniform(-0.02, 0.02, 3)))
    return out


def write(journal, items):
    for kind, x, inc in items:
        journal.record_goal(x) if kind == "goal" else journal.record_correction(x, inc)


def test_round_trip_is_exact_and_names_the_base_by_its_bytes(model_file, tmp_path):
    path = tmp_path / "j"
    items = inputs(12)
    j = Journal.create(path, model_file)
    write(j, items)
    j.close()
    c = read_journal(path)
    assert c.base_sha256 == hashlib.sha256(model_file.read_bytes()).hexdigest() == file_digest(model_file)
    assert c.base_path == str(model_file) and c.torn_bytes == 0 and c.valid_bytes == path.stat().st_size
    assert [r.seq for r in c.records] == list(range(12))
    for r, (kind, x, inc) in zip(c.records, items):
        assert r.kind == kind and np.array_equal(r.x, x)
        assert (r.feedback is None) if inc is None else np.array_equal(r.feedback, inc)


@pytest.mark.parametrize("fsync", [False, True])
def test_torn_last_record_is_ignored_and_cut_off_on_resume(model_file, tmp_path, fsync):
    path = tmp_path / "j"
    j = Journal.create(path, model_file, fsync=fsync)
    write(j, inputs(4))
    before_last = path.stat().st_size
    j.record_correction(X0, [0.01, 0.0, 0.0])
    j.close()
    full = path.read_bytes()
    for cut in range(before_last + 1, len(full)):  # every torn length of the last frame
        path.write_bytes(full[:cut])
        c = read_journal(path)
        assert len(c.records) == 4 and c.valid_bytes == before_last and c.torn_bytes == cut - before_last
    path.write_bytes(full[:-1] + bytes([full[-1] ^ 0xFF]))  # complete length, wrong CRC
    assert len(read_journal(path).records) == 4
    path.write_bytes(full[:before_last] + bytes(40))  # the zero-filled tail a power loss can leave
    assert len(read_journal(path).records) == 4
    j = Journal.resume(path, read_journal(path), fsync=fsync)
    j.record_goal(X0)
    j.close()
    c = read_journal(path)
    assert [r.kind for r in c.records][-1] == "goal" and [r.seq for r in c.records] == list(range(5))
    assert c.torn_bytes == 0


def test_damage_before_the_end_is_an_error_not_a_torn_tail(model_file, tmp_path):
    path = tmp_path / "j"
    j = Journal.create(path, model_file)
    write(j, inputs(6))
    j.close()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x01
    path.write_bytes(bytes(data))
    with pytest.raises(JournalError, match="corrupt"):
        read_journal(path)


def frame(payload):
    body = msgpack.packb(payload)
    return struct.pack(">II", len(body), zlib.crc32(body)) + body


@pytest.mark.parametrize("content, match", [
    (b"", "not an ilosa journal"),
    (b"PK\x03\x04 a zip file, not a journal", "not an ilosa journal"),
    (MAGIC, "header frame is missing"),
    (MAGIC + b"\x00\x00\x00\x05", "header frame is missing"),
    (MAGIC + frame({"format": "other", "version": 1}), "format"),
    (MAGIC + frame({"format": "ilosa-journal", "version": 2, "base_sha256": "0" * 64}), "version 2"),
    (MAGIC + frame({"format": "ilosa-journal", "version": 1, "base_sha256": "abc"}), "base_sha256"),
    (MAGIC + frame({"format": "ilosa-journal", "version": 1, "base_sha256": "0" * 64})
     + frame({"seq": 1, "kind": "goal", "x": [0.0, 0.0, 0.0]}), "expected 0"),
    (MAGIC + frame({"format": "ilosa-journal", "version": 1, "base_sha256": "0" * 64})
     + frame({"seq": 0, "kind": "push", "x": [0.0, 0.0, 0.0]}), "kind"),
    (MAGIC + frame({"format": "ilosa-journal", "version": 1, "base_sha256": "0" * 64})
     + frame({"seq": 0, "kind": "correct", "x": [0.0, 0.0]}), "fields"),
])
def test_a_bad_file_gives_a_clear_project_error(tmp_path, content, match):
    path = tmp_path / "j"
    path.write_bytes(content)
    with pytest.raises(IlosaError, match=match) as info:
        read_journal(path)
    assert isinstance(info.value, JournalError) and str(path) in str(info.value)


def test_bad_inputs_are_refused_before_anything_is_written(model_file, tmp_path):
    j = Journal.create(tmp_path / "j", model_file)
    size = (tmp_path / "j").stat().st_size
    with pytest.raises(JournalError, match="finite"):
        j.record_correction(X0, [np.nan, 0.0, 0.0])
    with pytest.raises(JournalError, match="3 finite"):
        j.record_goal([0.1, 0.2])
    assert (tmp_path / "j").stat().st_size == size and j.next_seq == 0


def test_start_up_replays_its_own_base_and_leaves_another_alone(model_file, tmp_path, caplog):
    items = inputs(7)
    path = tmp_path / "j"
    j = Journal.create(path, model_file)
    write(j, items)
    j.close()
    policy = Policy.load(model_file)
    journal, usable = open_journal(str(path), str(model_file), policy, fsync=False)
    assert usable and journal.next_seq == 7 and policy.n_corrections == Policy.load(model_file).n_corrections + 7
    journal.close()
    # another model: not applied, not touched, and this run keeps no journal
    other = tmp_path / "other.npz"
    p2 = Policy.load(model_file)
    p2.correct(X0, [0.0, 0.0, 0.01])
    p2.save(other)
    before = path.read_bytes()
    fresh = Policy.load(other)
    with caplog.at_level(logging.WARNING, logger="ilosa.policy"):
        journal, usable = open_journal(str(path), str(other), fresh, fsync=False)
    assert journal is None and not usable and "not replayed" in caplog.text
    assert path.read_bytes() == before
    assert fresh.n_corrections == Policy.load(other).n_corrections
    # no --load at all: left alone too
    assert open_journal(str(path), None, None, fsync=False) == (None, False)
    assert path.read_bytes() == before


def state_at(x, seq, t=None):
    return {"seq": seq, "t": 0.01 * seq if t is None else t, "tcp_pos": list(x), "tcp_quat": [0.0, 1.0, 0.0, 0.0], "q": [0.0] * 7}


def test_session_policy_equals_loaded_model_plus_replayed_journal(model_file, tmp_path):
    path = tmp_path / "session.journal"
    session = TeachingSession(policy=Policy.load(model_file), journal=Journal.create(path, model_file))
    session.handle("execute", state_at(X0, 0))
    items = inputs(25, seed=3)
    for seq, (kind, x, inc) in enumerate(items, start=1):
        if kind == "goal":
            session.tick(state_at(x, seq), ["goal"], [])
        else:
            session.tick(state_at(x, seq), [], [inc, np.zeros(3)])  # a zero increment is not a correction
    session.detach_journal()
    contents = read_journal(path)
    assert len(contents.records) == 25
    rebuilt = Policy.load(model_file)
    assert replay(rebuilt, contents.records) == 25
    by_hand = Policy.load(model_file)  # the same inputs applied without the journal
    for kind, x, inc in items:
        by_hand.mark_goal(x) if kind == "goal" else by_hand.correct(x, inc)
    grid = X0 + np.random.default_rng(9).uniform(-0.15, 0.15, size=(300, 3))
    live = session.policy.query_batch(grid)
    assert session.policy.size > Policy.load(model_file).size
    for other in (rebuilt, by_hand):
        assert other.size == session.policy.size and other.n_corrections == session.policy.n_corrections
        b = other.query_batch(grid)
        for field in ("attractor", "stiffness", "variance", "f_stable"):
            assert np.array_equal(getattr(live, field), getattr(b, field)), field


def test_training_detaches_the_journal_and_tells_the_owner(model_file, tmp_path):
    told = []
    path = tmp_path / "j"
    session = TeachingSession(policy=Policy.load(model_file), journal=Journal.create(path, model_file),
                              on_trained=lambda: told.append(session.journal))
    session.handle("record", state_at(X0, 0))
    for k in range(12):
        session.tick(state_at(X0 + [0.01 * k, 0.0, 0.005 * k], k + 1, t=0.2 * k), [], [])
    session.handle("train")
    assert told == [None] and session.mode == "trained"
    assert read_journal(path).records == ()
