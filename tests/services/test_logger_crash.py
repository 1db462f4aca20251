"""The logger survives hostile schema-valid messages, and its recording survives a SIGKILL.

Real processes on 127.0.0.1: a logger, and this test's own Zenoh peer publishing events. The recording is read
with the standard reader of the ``mcap`` package (``make_reader``), the one the issue names.
"""

from __future__ import annotations

import json
import signal
import time

import msgpack
from mcap.reader import make_reader

from services import schemas
from services.foxglove.mcap_sink import CrashSafeFile

from .procs import Mesh, wait_alive

#: what the logger's commit period (0.25 s) promises, with room for a loaded 2-core machine
LOSS_BOUND_S = 1.0


def _event(seq: int, t: float, n: int) -> bytes:
    return msgpack.packb({"v": schemas.SCHEMAS["event"].version, "seq": seq, "t": t, "source": "test",
                          "name": "tick", "detail": {"n": n}})


def _recorded_ticks(path) -> list[int]:
    with open(path, "rb") as f:
        return [json.loads(m.data)["detail"]["n"] for _s, ch, m in make_reader(f).iter_messages()
                if ch.topic.endswith("/events/test")]


def test_logger_survives_hostile_messages_and_sigkill(tmp_path):
    out = tmp_path / "session.mcap"
    mesh = Mesh(1)
    logger = mesh.start(0, "services.foxglove.logger", "--out", str(out), log=tmp_path / "logger.log")
    try:
        with mesh.node() as node:
            wait_alive(node, ["logger"], timeout=120)
            pub = node.session.declare_publisher(node.keys.events("test"))
            for i in range(200):  # until the logger has a message (subscriptions propagate asynchronously)
                pub.put(_event(0, 0.0, -1))
                try:
                    if node.request(node.keys.logger_ctl("metrics"), timeout=10.0)["messages"] > 0:
                        break
                except ConnectionError:  # its queryable is declared a moment after its liveliness token
                    time.sleep(0.1)
            else:
                raise AssertionError("the logger recorded nothing")
            # the messages that crashed it at main 84fd5f3 (publish_time/sequence overflow), and worse
            for seq, t in ((0, -1.0), (0, 1.9e10), (2**32, 1.0), (2**63 - 1, -1e300), (0, 1e308)):
                pub.put(_event(seq, t, -2))
            sent: list[tuple[int, float]] = []
            for n in range(150):  # 3 s at 50 Hz
                pub.put(_event(n, float(n), n))
                sent.append((n, time.monotonic()))
                time.sleep(0.02)
            assert logger.poll() is None, "the logger died on a hostile message"
            killed_at = time.monotonic()
            logger.send_signal(signal.SIGKILL)
            logger.wait(timeout=10)
    finally:
        mesh.stop()
    ticks = [n for n in _recorded_ticks(out) if n >= 0]  # opens: the standard reader needs no finishing pass
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    must_have = [n for n, at in sent if at <= killed_at - LOSS_BOUND_S]
    assert len(must_have) > 50
    assert set(must_have) <= set(ticks), f"lost {sorted(set(must_have) - set(ticks))[:10]}..."
    log = (tmp_path / "logger.log").read_text()
    assert "Traceback" not in log


def test_crash_safe_file_reads_after_every_commit(tmp_path):
    """Every commit leaves a file the standard reader opens; finishing gives the writer's indexed file."""
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    path = tmp_path / "x.mcap"
    ctx = foxglove.Context()
    sink = CrashSafeFile(path)
    writer = foxglove.open_mcap(sink, context=ctx, writer_options=MCAPWriteOptions(disable_seeking=True))
    ch = foxglove.Channel("a", schema={"type": "object"}, context=ctx)
    for k in range(5):
        for i in range(7):
            ch.log({"k": k, "i": i}, log_time=1000 * (7 * k + i))
        writer.flush()
        sink.commit()
        with open(path, "rb") as f:
            assert sum(1 for _ in make_reader(f).iter_messages()) == 7 * (k + 1)
    writer.close()
    sink.commit(final=True)
    sink.close()
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 35 and len(summary.chunk_indexes) == 5
        assert [json.loads(m.data)["i"] for _s, _c, m in reader.iter_messages()][:8] == [0, 1, 2, 3, 4, 5, 6, 0]


def _record_burst(path: str, n: int = 1500) -> None:
    """Write n states and commands through a McapRecorder, committing after every message, then close it."""
    import numpy as np

    from services.foxglove import logger as logger_mod
    from sim_bridge.kinematics import READY_Q

    logger_mod.COMMIT_PERIOD_S = 0.0
    rec = logger_mod.McapRecorder(path)
    for i in range(n):
        t = 0.01 * i
        state = {"v": 1, "seq": i, "t": t, "tcp_pos": np.array([0.4, 0.0, 0.3]), "tcp_quat": [0, 1, 0, 0],
                 "twist": [0.0] * 6, "q": READY_Q, "dq": [0.0] * 7, "f_ext": [0.0] * 3, "mode": "impedance",
                 "safe_hold": False, "hold_reason": "", "scene": "free", "clock": "lockstep", "task": {}}
        imp = {"v": 1, "seq": i, "t": t, "state_seq": i, "mode": "impedance", "attractor": [0.41, 0.0, 0.3],
               "attractor_quat": None, "stiffness": [500.0, 500.0, 500.0], "nullspace_q": None,
               "nullspace_stiffness": 0.0}
        rec.write("ilosa/panda/state", "state", state, 1_000_000 * i + 1)
        rec.write("ilosa/panda/cmd/impedance", "impedance", imp, 1_000_000 * i + 2)
        rec.maybe_commit()
    rec.close()


def test_recorder_with_its_scene_thread_never_deadlocks(tmp_path):
    """JSON from the logger's thread and the scene from its own, committing after every message: all of it lands.

    Without the writer lock the two threads deadlock (the writer calls back into the file object, needing the
    GIL, while it holds its mutex), which hangs the process: so it runs in a child with a bounded wait."""
    import subprocess
    import sys

    path = tmp_path / "s.mcap"
    n = 1500
    proc = subprocess.run([sys.executable, "-c", "import sys; from tests.services.test_logger_crash import "
                           "_record_burst; _record_burst(sys.argv[1], int(sys.argv[2]))", str(path), str(n)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {c.id: c.topic for c in summary.channels.values()}
    by_topic = {topics[i]: c for i, c in summary.statistics.channel_message_counts.items()}
    assert by_topic["ilosa/panda/state"] == n and by_topic["ilosa/panda/cmd/impedance"] == n
    assert by_topic["/viz/tf"] > 50
