"""Lockstep: the policy answering in parallel with the teacher gives the numbers of the serial path, bit for bit.

Real plant and policy processes on loopback; the test's own session is the teacher (it holds the
``lockstep/teacher`` token and answers every state with a hand, a feedback and now and then a button, as
``services.experiments.teacher_service`` does). With ``--lockstep-answer parallel`` the policy sends a provisional
command while the teacher answers, which the plant applies only if the answer is quiet (zero feedback, no
button); otherwise the policy's command that stands. The oracle is the serial path (the policy answers after
the teacher) run on the same seeds: every state the plant publishes, every command it applies and the
model the policy saves must be equal, and the parallel run must have taken the quiet path on quiet ticks
only (on all of them unless the teacher's answer reached the policy before the state itself did). One answer comes later than the plant's
RESEND_S: the plant publishes that state again as the same message (the same seq), which changes nothing.
"""

from __future__ import annotations

import signal
import threading

import numpy as np

from ilosa import Policy

from services.plant.service import RESEND_S

from .procs import Inbox, Mesh, wait_alive

TICKS = 60  # 0.6 s of robot time at 100 Hz
LATE = 30  # the teacher answers this state after the plant's RESEND_S: the plant publishes it again, the same seq


def corrected(k: int) -> bool:
    return k % 9 == 4


def run(mode: str, model_file, tmp_path) -> tuple[list[dict], list[dict], dict, Policy]:
    out = tmp_path / f"{mode}.npz"
    mesh = Mesh(2)
    try:
        mesh.start(0, "services.plant", "--scene", "free", "--clock", "lockstep", "--rate", "100",
                   "--participants", "policy,teacher", "--max-time", str(TICKS / 100), "--seed", "0",
                   log=tmp_path / f"plant_{mode}.log")
        policy = mesh.start(1, "services.policy.server", "--clock", "lockstep", "--rate", "100",
                            "--load", str(model_file), "--execute", "--model", str(out), "--no-journal",
                            "--expect-teacher", "--lockstep-answer", mode, log=tmp_path / f"policy_{mode}.log")
        with mesh.node() as node:
            states, cmds, status = Inbox(), Inbox(), Inbox()
            hand = node.sender(node.keys.sim_hand, "hand", block=True)
            feedback = node.sender(node.keys.teleop_feedback, "feedback", block=True)
            buttons = node.sender(node.keys.teleop_buttons, "buttons", block=True)
            last_buttons = [-1]
            lock = threading.Lock()

            answered: set[int] = set()

            def teach(key, m):  # the teacher: buttons, then hand, then feedback, as services.experiments.teacher_service
                states(key, m)
                if m["seq"] == LATE and LATE not in answered:
                    answered.add(LATE)
                    threading.Timer(RESEND_S + 1.0, answer, (m,)).start()
                elif m["seq"] not in answered:
                    answered.add(m["seq"])
                    answer(m)

            def answer(m):
                k, t = m["seq"], m["t"]
                with lock:
                    if k == 25:  # a goal mark: a button, and no feedback
                        last_buttons[0] = buttons.send({"t": t, "state_seq": k, "buttons": 0, "event": "goal",
                                                        "source": "scripted"})
                    hand.send({"t": t, "state_seq": k, "active": False, "target": [0.45, 0.0, 0.3],
                               "stiffness": 0.0, "damping": 0.0, "action": "none"})
                    dx = [0.004, -0.003, 0.002] if corrected(k) else [0.0, 0.0, 0.0]
                    feedback.send({"t": t, "state_seq": k, "translation": dx, "rotation": [0.0] * 3,
                                   "source": "scripted", "buttons_seq": last_buttons[0]})

            node.subscribe(node.keys.state, "state", teach)
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            node.subscribe(node.keys.policy_status, "policy_status", status)
            node.declare_token(node.keys.lockstep("teacher"))
            wait_alive(node, ["plant", "policy"], timeout=120)
            states.wait_for(lambda k, m: m["t"] >= (TICKS - 1) / 100 - 1e-9, timeout=300)
            _, last = status.wait_for(lambda k, m: m["t"] >= 0.5 - 1e-9, timeout=60)  # (status at 10 Hz)
            policy.send_signal(signal.SIGINT)
            policy.wait(timeout=60)
        return [m for _, m in states.snapshot()], [m for _, m in cmds.snapshot()], last, Policy.load(out)
    finally:
        mesh.stop()


def test_parallel_answers_equal_the_serial_path(model_file, tmp_path):
    s_states, s_cmds, s_status, s_policy = run("serial", model_file, tmp_path)
    p_states, p_cmds, p_status, p_policy = run("parallel", model_file, tmp_path)
    for states in (s_states, p_states):  # the late state was published again, the same message
        again = [m for m in states if m["seq"] == LATE]
        assert len(again) >= 2 and all(m["t"] == again[0]["t"] for m in again), [m["t"] for m in again]
        seqs = [m["seq"] for m in states if m["seq"] != LATE]
        assert seqs == sorted(set(seqs))
    s_states = [m for i, m in enumerate(s_states) if m["seq"] != LATE or i == 0 or s_states[i - 1]["seq"] != LATE]
    p_states = [m for i, m in enumerate(p_states) if m["seq"] != LATE or i == 0 or p_states[i - 1]["seq"] != LATE]
    n = min(len(s_states), len(p_states))
    assert n >= TICKS - 1
    for a, b in zip(s_states[:n], p_states[:n]):
        assert a["t"] == b["t"] and a["mode"] == b["mode"] and a["safe_hold"] == b["safe_hold"]
        assert np.array_equal(a["tcp_pos"], b["tcp_pos"]) and np.array_equal(a["q"], b["q"]), (a["t"], a["tcp_pos"], b["tcp_pos"])
    assert s_states[n - 1]["mode"] == "impedance", "the plant never left its hold: nothing was compared"
    # the command the plant applied to each state: the one that stands, else the provisional one
    def applied(cmds):
        by = {}
        for m in cmds:
            if m["if_quiet"] is None or m["state_seq"] not in by:
                by[m["state_seq"]] = m
        return by
    s_by, p_by = applied(s_cmds), applied(p_cmds)
    for k in sorted(set(s_by) & set(p_by))[: TICKS - 2]:
        assert np.array_equal(s_by[k]["attractor"], p_by[k]["attractor"]), k
        assert np.array_equal(s_by[k]["stiffness"], p_by[k]["stiffness"]), k
    assert p_policy.n_corrections == s_policy.n_corrections > 0 and p_policy.size == s_policy.size
    assert np.array_equal(p_policy.gp.X, s_policy.gp.X) and np.array_equal(p_policy.gp.Y, s_policy.gp.Y)
    c, cs = p_status["counters"], s_status["counters"]
    assert cs["provisional_sent"] == 0
    assert c["ticks"] == cs["ticks"], (c, cs)  # one tick per state, none skipped (a recording keeps every one)
    # quiet ticks took the provisional command (all of them unless the teacher's answer reached the policy
    # before the state did, which a loaded machine allows); a correction or a button never did
    assert 0 < c["provisional_taken"] <= c["ticks"] - c["feedback_applied"] - c["goal_marks"], c
    assert c["feedback_applied"] == cs["feedback_applied"] > 0 and c["goal_marks"] == cs["goal_marks"] == 1
