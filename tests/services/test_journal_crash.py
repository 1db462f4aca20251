"""A SIGKILLed policy server loses no correction: restarted with --load, it replays its journal.

Real processes on 127.0.0.1 (multicast off): one policy server executing a saved model with --model
(so the journal is <model>.journal). The test's own session publishes a fixed robot state, sends
corrections and a goal press, reads the commands and status, kills the server with SIGKILL, starts
another with the same arguments and compares. The oracle is the library: the same inputs applied by
hand to a freshly loaded model.
"""

import contextlib
import signal
import threading
import time

import numpy as np

from ilosa import Policy
from services.policy.query_kernel import CompiledQuery

from .messages import VALID
from .procs import Inbox, Mesh, wait_alive

X = np.array([0.46, -0.08, 0.27])  # near the conftest model's demonstration start
INCREMENTS = [np.array(v) for v in ([0.0, 0.0, 0.01], [0.005, -0.004, 0.0], [0.0, 0.008, 0.003],
                                    [-0.006, 0.0, 0.004], [0.002, 0.002, -0.002])]
GOAL_AFTER = 3  # the goal is pressed after this many corrections


def publish_states(node, stop, where=None):
    """The robot state at ``X``, or at ``where["x"]`` (changed by the test), every 10 ms of robot time."""
    port = node.sender(node.keys.state, "state")
    msg = {k: v for k, v in VALID["state"].items() if k != "seq"}
    msg.update(tcp_pos=X.tolist(), clock="realtime", mode="impedance")
    t = 0.0
    while not stop.is_set():  # ends when the test sets stop
        port.send({**msg, "t": t, **({"tcp_pos": list(where["x"])} if where else {})})
        t += 0.01
        stop.wait(0.01)


def command_after(cmds, status, n_corrections):
    """The first command sent after the status reports ``n_corrections``."""
    # a (re)started server imports, loads and replays first: seconds on a loaded machine (a passing wait returns
    # as soon as the status says so)
    status.wait_for(lambda k, m: m["mode"] == "executing" and m["n_corrections"] == n_corrections, timeout=120)
    start = len(cmds.snapshot())
    _, cmd = cmds.wait_for(lambda k, m: m["mode"] == "impedance", timeout=60, start=start)
    _, st = status.snapshot()[-1]
    return cmd, st


def send_corrections(node, status, n0, goal_after=GOAL_AFTER):
    """Send INCREMENTS with a goal press after ``goal_after`` of them, each applied before the next."""
    feedback = node.sender(node.keys.teleop_feedback, "feedback", block=True)
    buttons = node.sender(node.keys.teleop_buttons, "buttons", block=True)
    for i, inc in enumerate(INCREMENTS):
        if i == goal_after:
            buttons.send({"t": 0.0, "state_seq": -1, "buttons": 1, "event": "goal", "source": "scripted"})
            status.wait_for(lambda k, m: m["n_corrections"] == n0 + i + 1, timeout=60)
        feedback.send({"t": 0.0, "state_seq": -1, "translation": inc.tolist(), "rotation": [0.0] * 3,
                       "source": "scripted", "buttons_seq": -1})
        n = n0 + i + 1 + (i >= goal_after)
        status.wait_for(lambda k, m: m["n_corrections"] == n, timeout=60)
    return n0 + len(INCREMENTS) + 1


@contextlib.contextmanager
def policy_session(*args, log, where=None):
    """One policy server started with ``args`` and the test's node, subscribed to its status and commands.

    Yields ``(mesh, server, node, status, cmds)`` while a thread publishes the robot state (see
    :func:`publish_states`); on leaving, the publisher and every process the mesh started are ended.
    """
    mesh = Mesh(1)
    stop = threading.Event()
    try:
        server = mesh.start(0, *args, log=log)
        with mesh.node() as node:
            status, cmds = Inbox(), Inbox()
            node.subscribe(node.keys.policy_status, "policy_status", status)
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            publisher = threading.Thread(target=publish_states, args=(node, stop, where), daemon=True)
            publisher.start()
            wait_alive(node, ["policy"])
            yield mesh, server, node, status, cmds
            stop.set()
            publisher.join(timeout=5)
    finally:
        stop.set()
        mesh.stop()


def clear(*inboxes):
    for inbox in inboxes:
        with inbox.lock:
            inbox.items.clear()


def assert_restart_replayed(log_path, killed, restarted, records=6):
    """The restarted server replayed the journal and answers exactly as the killed one: (status, command) pairs."""
    assert f"replayed {records} record(s)" in log_path.read_text()
    for field in ("n_points", "n_corrections", "n_appended"):
        assert restarted[0][field] == killed[0][field], field
    for field in ("attractor", "stiffness", "nullspace_stiffness"):
        assert np.array_equal(restarted[1][field], killed[1][field]), field


def test_sigkilled_policy_restarts_with_every_correction(model_file, tmp_path):
    model = tmp_path / "model.npz"
    model.write_bytes(model_file.read_bytes())
    args = ("services.policy.server", "--clock", "realtime", "--load", str(model), "--execute",
            "--model", str(model))
    base = Policy.load(model)
    with policy_session(*args, log=tmp_path / "policy1.log") as (mesh, server, node, status, cmds):
        command_after(cmds, status, base.n_corrections)
        n_total = send_corrections(node, status, base.n_corrections)
        killed_cmd, killed_status = command_after(cmds, status, n_total)
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=10)
        assert Policy.load(model).n_corrections == base.n_corrections  # nothing was saved

        clear(status, cmds)
        server = mesh.start(0, *args, log=tmp_path / "policy2.log")
        restarted_cmd, restarted_status = command_after(cmds, status, n_total)
    assert_restart_replayed(tmp_path / "policy2.log", (killed_status, killed_cmd), (restarted_status, restarted_cmd))
    oracle = Policy.load(model_file)
    oracle.use_query_kernel(CompiledQuery())  # the server's query kernel: bit for bit needs the same calls
    for i, inc in enumerate(INCREMENTS):
        if i == GOAL_AFTER:
            oracle.mark_goal(X)
        oracle.correct(X, inc)
    expected = oracle.query(X)
    assert oracle.size == killed_status["n_points"]
    assert np.array_equal(killed_cmd["attractor"], expected.attractor)
    assert np.array_equal(killed_cmd["stiffness"], expected.stiffness)
    # the second server saved at shutdown: the model holds every correction and the journal starts afresh
    assert Policy.load(model).n_corrections == n_total
    assert "no journal" not in (tmp_path / "policy2.log").read_text()


def test_taught_from_scratch_then_sigkilled_restarts_from_the_saved_training(tmp_path):
    """No model at start: training saves one (the journal's base), and the corrections after it survive."""
    model = tmp_path / "taught.npz"
    start, goal = np.array([0.45, -0.1, 0.25]), np.array([0.5, 0.1, 0.35])
    where = {"x": start}
    with policy_session("services.policy.server", "--clock", "realtime", "--model", str(model),
                        log=tmp_path / "teach1.log", where=where) as (mesh, server, node, status, cmds):
        status.wait_for(lambda k, m: m["mode"] == "idle", timeout=60)
        assert node.request(node.keys.policy_ctl("record"))["ok"]
        for s in np.linspace(0.0, 1.0, 25):  # a 2.5 s demonstration, recorded at 10 Hz
            where["x"] = start + (goal - start) * (3 * s**2 - 2 * s**3)
            time.sleep(0.1)
        time.sleep(0.3)
        reply = node.request(node.keys.policy_ctl("train"), timeout=60)
        assert reply["ok"] and reply["mode"] == "trained", reply
        assert model.exists()  # saved after training, as the journal's base
        trained = Policy.load(model)
        where["x"] = X  # hold there before executing, so that every input is applied at X
        cmds.wait_for(lambda k, m: np.array_equal(m["attractor"], X), timeout=60, start=len(cmds.snapshot()))
        assert node.request(node.keys.policy_ctl("execute"))["ok"]
        n_total = send_corrections(node, status, trained.n_corrections, goal_after=1)
        killed_cmd, killed_status = command_after(cmds, status, n_total)
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=10)
        clear(status, cmds)
        mesh.start(0, "services.policy.server", "--clock", "realtime", "--load", str(model), "--execute",
                   "--model", str(model), log=tmp_path / "teach2.log")
        restarted_cmd, restarted_status = command_after(cmds, status, n_total)
    assert_restart_replayed(tmp_path / "teach2.log", (killed_status, killed_cmd), (restarted_status, restarted_cmd))
    oracle = trained
    oracle.use_query_kernel(CompiledQuery())  # the server's query kernel: bit for bit needs the same calls
    for i, inc in enumerate(INCREMENTS):
        if i == 1:
            oracle.mark_goal(X)
        oracle.correct(X, inc)
    assert np.array_equal(killed_cmd["attractor"], oracle.query(X).attractor)


def test_corrections_made_while_a_save_is_written_survive_a_sigkill(model_file, tmp_path):
    """Realtime saves write off the control thread: what is applied meanwhile goes into the next journal too.

    The save is held in its write (``held_save_policy``: a gate before it writes the model file) while the
    corrections arrive; then it completes, the server is SIGKILLed and restarted: the file has none of them,
    its journal all of them.
    """
    import os

    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, demos_path_for, save_demos

    model = tmp_path / "model.npz"
    model.write_bytes(model_file.read_bytes())
    n = 10
    save_demos(demos_path_for(model), [Demonstration(np.linspace(0, 1, n), np.tile(X, (n, 1)), np.zeros((n, 0)))],
               PolicyConfig(), 0)  # loaded with the model: a save writes them again
    gate = tmp_path / "model.npz.gate"
    os.mkfifo(gate)
    args = ("--clock", "realtime", "--load", str(model), "--execute", "--model", str(model))
    base = Policy.load(model)
    with policy_session("tests.services.held_save_policy", *args, log=tmp_path / "policy1.log") as (
            mesh, server, node, status, cmds):
        command_after(cmds, status, base.n_corrections)
        replies = []
        asker = threading.Thread(target=lambda: replies.append(
            node.request(node.keys.policy_ctl("save"), timeout=60)), daemon=True)
        asker.start()
        status.wait_for(lambda k, m: m["counters"].get("saves_started", 0) >= 1, timeout=60)
        n_total = send_corrections(node, status, base.n_corrections)  # applied while the save waits
        assert not replies, "the save ended before its write could"
        with open(gate, "wb"):  # the save goes on
            pass
        asker.join(timeout=60)
        assert replies and replies[0]["ok"], replies
        killed_cmd, killed_status = command_after(cmds, status, n_total)
        server.send_signal(signal.SIGKILL)
        server.wait(timeout=10)
        assert Policy.load(model).n_corrections == base.n_corrections  # the file was copied before them
        clear(status, cmds)
        mesh.start(0, "services.policy.server", *args, log=tmp_path / "policy2.log")
        restarted_cmd, restarted_status = command_after(cmds, status, n_total)
    assert_restart_replayed(tmp_path / "policy2.log", (killed_status, killed_cmd), (restarted_status, restarted_cmd))
