"""Feedback is applied once, bounded, and a flood cannot make a restart slow (issue 32, item 6 of the holes).

A real policy server on 127.0.0.1 executing a saved model with ``--model`` (so a journal). The findings'
commands: the same feedback bytes (same ``seq``) sent 20 times; one message of more than a SpaceNavigator's full
deflection; a flood of fresh corrections, then SIGKILL and a restart. The oracles: the server's own status
counters, the wire schema, and the restarted server's replay (what it rebuilds equals what the killed one did).
"""

import re
import signal

import msgpack
import numpy as np
import pytest
import zenoh

from ilosa import Policy
from ilosa.errors import SchemaError
from services import schemas
from services.policy.feedback_gate import Drop, FeedbackGate
from teleop.mapping import FULL_DEFLECTION_M, MappingConfig

from .test_journal_crash import X, clear, command_after, policy_session

ZERO = [0.0, 0.0, 0.0]


def feedback(t, translation, source="device", seq=0):
    return {"t": t, "seq": seq, "state_seq": -1, "translation": translation, "rotation": ZERO, "source": source,
            "buttons_seq": -1}


def test_the_gate_drops_the_same_name_and_stale_bytes_and_forgets_on_a_clock_restart():
    gate = FeedbackGate(window=4, max_age_s=1.0)
    gate.clock(5.0)
    assert gate.fresh(feedback(5.0, ZERO, seq=7))
    assert not gate.fresh(feedback(5.0, ZERO, seq=7))  # a replay: the very same name
    assert gate.fresh(feedback(5.0, ZERO, seq=8)) and gate.fresh(feedback(5.0, ZERO, "scripted", seq=7))
    assert gate.fresh(feedback(5.01, ZERO, seq=0))  # a restarted publisher: seq 0 again, at the robot's time
    gate.clock(6.5)
    for s in range(9, 14):
        assert gate.fresh(feedback(6.5, ZERO, seq=s))
    assert not gate.fresh(feedback(5.0, ZERO, seq=7))  # out of the window, and refused by its own time stamp
    gate.clock(0.02)  # the plant restarted: robot time begins again, the memory is forgotten
    assert gate.fresh(feedback(0.02, ZERO, seq=9))
    assert gate.dropped == 2


def test_a_stamp_ahead_of_the_robot_clock_is_dropped_and_never_poisons_its_source():
    """The CI failure of 2026-12-25: a teleop that has not yet seen a state stamps its monotonic clock (here
    58000 s of uptime). Once let through as its source's newest time, every later message stamped with the
    robot's time was "older than the newest" and dropped: a person's corrections were lost for good."""
    gate = FeedbackGate(window=4, max_age_s=1.0)
    assert gate.fresh(feedback(58000.0, ZERO, seq=0))  # before any state: the name is new, let through
    gate.clock(3.0)
    assert gate.fresh(feedback(3.0, ZERO, seq=1))  # its monotonic stamp was not kept as the source's newest
    assert gate.check(feedback(58000.05, ZERO, seq=2)) is Drop.AHEAD
    assert gate.check(feedback(4.01, ZERO, seq=3)) is Drop.AHEAD  # just beyond C + MAX_AGE_S
    assert gate.fresh(feedback(3.99, ZERO, seq=4))  # within it: a state the policy has not seen yet
    for seq, t in enumerate((3.01, 3.02, 3.03), start=5):  # ... and the robot time goes on being fresh
        gate.clock(t)
        assert gate.fresh(feedback(t, ZERO, seq=seq))
    assert gate.check(feedback(3.03, ZERO, seq=7)) is Drop.REPLAYED
    assert gate.check(feedback(1.5, ZERO, seq=50)) is Drop.OLD  # older than the newest, 3.99, by more than 1 s
    assert (gate.ahead, gate.dropped) == (2, 2)


def test_one_message_is_bounded_by_the_device_full_scale():
    """The wire bound is the SpaceNavigator's full deflection, the one constant teleop.mapping defines."""
    assert FULL_DEFLECTION_M == 0.04 == MappingConfig().translation_scale
    schemas.encode("feedback", feedback(0.0, [FULL_DEFLECTION_M, -FULL_DEFLECTION_M, 0.0]))
    with pytest.raises(SchemaError, match="translation"):
        schemas.encode("feedback", feedback(0.0, [1.0, 0.0, 0.0]))
    with pytest.raises(SchemaError, match="translation"):
        schemas.decode("feedback", msgpack.packb({**feedback(0.0, [0.0, 0.0, 0.041]), "v": 1}))
    with pytest.raises(Exception, match="translation_scale"):
        MappingConfig(translation_scale=0.1)


def test_replayed_feedback_corrects_once_and_oversized_is_dropped(model_file, tmp_path):
    model = tmp_path / "model.npz"
    model.write_bytes(model_file.read_bytes())
    args = ("services.policy.server", "--clock", "realtime", "--load", str(model), "--execute", "--model",
            str(model))
    base = Policy.load(model)
    with policy_session(*args, log=tmp_path / "policy.log") as (mesh, server, node, status, cmds):
        command_after(cmds, status, base.n_corrections)
        port = node.sender(node.keys.teleop_feedback, "feedback", block=True)
        port.send({k: v for k, v in feedback(0.0, [0.0, 0.0, 0.01]).items() if k != "seq"})
        for _ in range(19):
            port.repeat()  # the same bytes, the same seq: the findings' 20 corrections
        oversized = msgpack.packb({**feedback(0.0, [1.0, 1.0, 1.0], seq=999), "v": 1})
        node.session.put(node.keys.teleop_feedback, oversized, congestion_control=zenoh.CongestionControl.BLOCK)
        port.send({k: v for k, v in feedback(0.0, [0.0, 0.01, 0.0]).items() if k != "seq"})  # fresh: applied
        _, st = status.wait_for(lambda k, m: m["n_corrections"] >= base.n_corrections + 2
                                and m["counters"].get("malformed_feedback", 0) >= 1, timeout=60)
        _, st = status.wait_for(lambda k, m: m["counters"].get("feedback_replayed", 0) >= 19, timeout=60)
        assert st["n_corrections"] == base.n_corrections + 2, st
        assert st["counters"]["feedback_replayed"] == 19 and st["counters"]["malformed_feedback"] == 1


def test_a_flood_is_folded_into_the_model_so_a_restart_replays_a_bounded_journal(model_file, tmp_path):
    """240 fresh corrections as fast as the server takes them (8 at a time), a checkpoint every 40 records: the SIGKILLed server's journal holds far fewer than were applied, and the restarted server rebuilds exactly the policy the killed one had."""
    model = tmp_path / "model.npz"
    model.write_bytes(model_file.read_bytes())
    n_flood, every, chunk = 240, 40, 8
    args = ("services.policy.server", "--clock", "realtime", "--load", str(model), "--execute", "--model",
            str(model), "--journal-checkpoint", str(every))
    base = Policy.load(model)
    with policy_session(*args, log=tmp_path / "policy1.log") as (mesh, server, node, status, cmds):
        command_after(cmds, status, base.n_corrections)
        port = node.sender(node.keys.teleop_feedback, "feedback", block=True)
        rng = np.random.default_rng(0)
        for sent in range(chunk, n_flood + 1, chunk):  # as fast as the server takes them
            for _ in range(chunk):
                port.send({k: v for k, v in feedback(0.0, rng.uniform(-1e-3, 1e-3, 3).tolist()).items() if k != "seq"})
            # a tick applies at most 8 increments, a burst beyond is summed into the eighth (feedback_coalesced)
            _, st = status.wait_for(lambda k, m: m["n_corrections"] - base.n_corrections
                                    + m["counters"]["feedback_coalesced"] == sent, timeout=60)
        n_total = st["n_corrections"]
        assert n_total - base.n_corrections > 3 * every and st["counters"]["saves_failed"] == 0, st
        killed_cmd, killed_status = command_after(cmds, status, n_total)
        checkpoints = killed_status["counters"]["checkpoints"]
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=10)
        clear(status, cmds)
        mesh.start(0, *args, log=tmp_path / "policy2.log")
        restarted_cmd, _ = command_after(cmds, status, n_total)
    text = (tmp_path / "policy2.log").read_text()
    found = re.search(r"replayed (\d+) record", text)
    if found is None:  # the SIGKILL fell between a checkpoint's model file and its fresh journal: nothing to replay
        assert "started against" in text, text[-2000:]
    replayed = int(found.group(1)) if found else 0
    assert checkpoints >= 2 and replayed < n_total - base.n_corrections - every, (checkpoints, replayed, n_total)
    assert np.array_equal(killed_cmd["attractor"], restarted_cmd["attractor"])


def test_a_sender_stamping_its_own_clock_is_refused_and_the_next_robot_stamped_corrections_apply(model_file,
                                                                                                 tmp_path):
    """A real policy server: one correction stamped an hour ahead of the robot's clock (a teleop started before
    it saw a state), then two stamped with the robot's time. The first is dropped and counted
    (``feedback_ahead``), and both others correct the policy."""
    model = tmp_path / "model.npz"
    model.write_bytes(model_file.read_bytes())
    args = ("services.policy.server", "--clock", "realtime", "--load", str(model), "--execute")
    base = Policy.load(model)
    with policy_session(*args, log=tmp_path / "policy.log") as (mesh, server, node, status, cmds):
        command_after(cmds, status, base.n_corrections)
        _, st = status.snapshot()[-1]
        port = node.sender(node.keys.teleop_feedback, "feedback", block=True)
        port.send({k: v for k, v in feedback(st["t"] + 3600.0, [0.0, 0.0, 0.01]).items() if k != "seq"})
        _, st = status.wait_for(lambda k, m: m["counters"].get("feedback_ahead", 0) >= 1, timeout=60)
        for inc in ([0.0, 0.01, 0.0], [0.01, 0.0, 0.0]):
            port.send({k: v for k, v in feedback(st["t"], inc).items() if k != "seq"})
        _, st = status.wait_for(lambda k, m: m["n_corrections"] >= base.n_corrections + 2, timeout=60)
        assert st["n_corrections"] == base.n_corrections + 2, st
        assert st["counters"]["feedback_ahead"] == 1 and "feedback_replayed" not in st["counters"], st
    assert "ahead of the robot clock" in (tmp_path / "policy.log").read_text()
