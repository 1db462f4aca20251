"""A plant that does not answer its resume never stops the realtime policy's control thread.

Real processes on 127.0.0.1: a realtime policy server executing a model, fed states by the test at 25 Hz. The
test's own queryable on the plant's ``resume`` ctl takes each request and never answers it (a plant process
stalled, or a link that lost the reply). Before the fix the server asked on its control thread and waited for the
answer: every state went unanswered for the request's whole 2 s timeout, and again on each retry a second later,
so a third to a half of the states were answered. Now the request is polled from later ticks: nearly every state is
answered while the resume hangs, the timeout is logged, and once a plant answers, its resume is taken and not
asked again. Counted, not timed: the states are numbered and each command names the state it answers.
"""

from __future__ import annotations

import threading

from .messages import VALID
from .procs import Inbox, Mesh, wait_alive
from .test_teleop_to_policy import X0

PERIOD_S = 0.04  # between two states [s] (25 Hz: a busy machine keeps up)
N_HANGING = 100  # states sent while the resume hangs: 4 s, past the 2 s timeout, the retry and its timeout


def test_unanswered_resume_does_not_stop_the_control_thread(model_file, tmp_path):
    mesh = Mesh(1)
    log = tmp_path / "policy.log"
    held: list = []  # the resume requests taken and not answered (dropped at the end)
    answered: list = []
    try:
        mesh.start(0, "services.policy.server", "--clock", "realtime", "--load", str(model_file), "--execute",
                   "--no-journal", log=log)
        with mesh.node() as node:
            cmds = Inbox()
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            hanging = node.session.declare_queryable(node.keys.plant_ctl("resume"), held.append)
            wait_alive(node, ["policy"], timeout=120)
            port = node.sender(node.keys.state, "state")
            msg = {k: v for k, v in VALID["state"].items() if k != "seq"}
            msg.update(tcp_pos=X0.tolist(), clock="realtime", mode="impedance")
            pause = threading.Event()
            t = [0.0]

            def send(n: int) -> list[int]:
                seqs = []
                for _ in range(n):
                    seqs.append(port.send({**msg, "t": t[0]}))
                    t[0] += PERIOD_S
                    pause.wait(PERIOD_S)
                return seqs

            first = send(1)[0]
            cmds.wait_for(lambda k, m: m["mode"] == "impedance" and m["state_seq"] == first, timeout=60)
            sent = send(N_HANGING)
            cmds.wait_for(lambda k, m: m["state_seq"] == sent[-1], timeout=30)
            got = {m["state_seq"] for _, m in cmds.snapshot()} & set(sent)
            assert held, "the server never asked the plant to resume"
            assert len(got) >= 0.8 * N_HANGING, f"only {len(got)} of {N_HANGING} states answered while the resume hung"

            hanging.undeclare()  # now a plant that answers
            node.serve(node.keys.plant_ctl("resume"), lambda _req: answered.append(1) or {"hold_reason": ""})
            for _ in range(10):  # the retry comes within RESUME_RETRY_S (1 s) of the last timeout
                send(25)
                if answered:
                    break
            assert answered, "the server did not ask again once the resume had timed out"
            send(50)  # resumed: it is not asked again
            assert len(answered) == 1
        text = log.read_text()
        assert "the plant did not resume" in text and "plant resumed" in text
    finally:
        for q in held:
            try:
                q.drop()
            except Exception:  # its session already closed with it
                pass
        mesh.stop()
