"""``ilosa ctl`` drives a whole teaching session against ``ilosa up`` on loopback, and ``ilosa train`` reproduces it.

Real processes: ``ilosa up --services plant,policy`` (realtime clock, free scene), the test's own
Zenoh session as the scripted hand (``sim/hand`` messages pull the arm while it records, as the
scripted teacher does), and every ``ilosa ctl`` / ``ilosa train`` as its own process. Oracles: the
robot's own ``state`` messages (the recorded demonstration is the motion the hand made), the model
file the server wrote (``ilosa train`` from its demonstrations file predicts the same to 1e-12),
and the exit status and output line of every error path.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ilosa import Policy
from services.policy.demos import demos_path_for, load_demos
from services.session import Node, SessionOptions

from .procs import Inbox

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


def ilosa(*args: str, timeout: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          env=ENV, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope="module")
def up(tmp_path_factory):
    out = tmp_path_factory.mktemp("up")
    log = open(out / "up.log", "w")
    proc = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--services", "plant,policy",
                             "--scene", "free", "--clock", "realtime", "--out", str(out)],
                            stdout=log, stderr=subprocess.STDOUT, env=ENV, cwd=out, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        endpoints = None
        while time.monotonic() < deadline and proc.poll() is None:
            text = (out / "up.log").read_text()
            if "connect another program" in text:  # up has listed which service listens where
                endpoints = re.findall(r"listens on (\S+)", text)
                break
            time.sleep(0.1)
        assert endpoints, f"ilosa up did not come up: {(out / 'up.log').read_text()[-2000:]}"
        yield out, endpoints
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        log.close()


def ctl(endpoint: str, *args: str, timeout: float = 700.0) -> tuple[int, dict | None, str]:
    r = ilosa("ctl", *args, "--connect", endpoint, timeout=timeout)
    lines = r.stdout.strip().splitlines()
    assert len(lines) <= 1, r.stdout
    return r.returncode, json.loads(lines[0]) if lines else None, r.stderr.strip()


def test_a_whole_session_by_ctl_then_offline_training(up, tmp_path):
    out, endpoints = up
    ep = endpoints[0]
    opts = SessionOptions(connect=tuple(endpoints))
    with Node("hand", opts) as node:
        states = Inbox()
        node.subscribe(node.keys.state, "state", states)
        hand = node.sender(node.keys.sim_hand, "hand", block=True)
        _, first = states.wait_for(lambda k, m: True, timeout=30)
        x0 = np.asarray(first["tcp_pos"])

        assert node.request(node.keys.policy_ctl("status"))["mode"] == "idle"
        code, reply, err = ctl(ep, "execute")  # nothing trained yet: an error reply
        assert code == 1 and reply["ok"] is False and "refused in mode idle" in reply["error"]

        code, reply, _ = ctl(ep, "record")
        assert code == 0 and reply == {"ok": True, "mode": "recording", "demos": 1}
        # the scripted hand pulls the compliant arm 6 cm along +y over 1.5 s of robot time; the test's
        # own session stops the recording at 2 s (a ctl process takes seconds to start on a busy machine)
        start = len(states.snapshot())
        _, s0 = states.wait_for(lambda k, m: m["mode"] == "kinesthetic", start=start)
        t_start = s0["t"]
        while True:
            _, s = states.wait_for(lambda k, m: True, start=len(states.snapshot()) - 1)
            if s["t"] - t_start > 2.0:
                assert node.request(node.keys.policy_ctl("stop"))["mode"] == "idle"
                break
            frac = min(1.0, (s["t"] - t_start) / 1.5)
            hand.send({"t": s["t"], "state_seq": -1, "active": True, "target": x0 + [0.0, 0.06 * frac, 0.0],
                       "stiffness": 400.0, "damping": 40.0, "action": "none"})
            time.sleep(0.01)
        recorded = [m for _k, m in states.snapshot()[start:] if m["mode"] == "kinesthetic"]
        code, reply, _ = ctl(ep, "train")
        assert code == 0 and reply["ok"] and reply["mode"] == "trained", reply
        counters = node.request(node.keys.policy_ctl("status"))["counters"]  # the training's progress
        from ilosa import PolicyConfig
        assert counters["training_runs_done"] == counters["training_runs"] == PolicyConfig().n_restarts + 1
        assert np.isfinite(counters["training_log_likelihood"]) and counters["training_log_likelihood"] != 0.0
        assert "optimiser runs done, best log-likelihood" in (out / "logs" / "policy.log").read_text()
        server_model = Policy.load(out / "model.npz")  # saved by the server after training (--model)
        hand.send({"t": 0.0, "state_seq": -1, "active": False, "target": x0, "stiffness": 0.0,
                   "damping": 0.0, "action": "none"})
        moved = np.linalg.norm(np.asarray(recorded[-1]["tcp_pos"]) - np.asarray(recorded[0]["tcp_pos"]))
        assert moved > 0.04, "the hand moved the arm while it recorded"

        code, reply, _ = ctl(ep, "execute")
        assert code == 0 and reply["mode"] == "executing"
        # corrections from a device, then the goal: edits of the trained policy that the saved files keep
        feedback = node.sender(node.keys.teleop_feedback, "feedback")
        for i in range(6):
            feedback.send({"t": 0.0, "state_seq": -1, "translation": [0.004, -0.002 * (i % 2), 0.001],
                           "rotation": [0.0, 0.0, 0.0], "source": "device", "buttons_seq": -1})
            time.sleep(0.05)
        deadline = time.monotonic() + 60
        while node.request(node.keys.policy_ctl("status"))["n_corrections"] < 6 and time.monotonic() < deadline:
            time.sleep(0.1)
        code, reply, _ = ctl(ep, "goal")
        assert code == 0 and reply["ok"]
        reply = node.request(node.keys.policy_ctl("status"))
        assert reply["mode"] == "executing" and reply["counters"]["goal_marks"] == 1
        assert reply["n_corrections"] == 7  # the goal mark counts as one
        assert node.request(node.keys.policy_ctl("stop"))["mode"] == "trained"

        # save and load name files in the policy server's data directory (its default: out/ where it runs)
        saved = out / "out" / "taught.npz"
        code, reply, _ = ctl(ep, "save", "taught.npz")
        assert code == 0 and reply == {"ok": True, "path": "taught.npz"} and saved.exists()
        # README: `ilosa train out/taught.npz.demos.npz --out again.npz` retrains to the same numbers, the
        # corrections and the goal mark included (they are kept beside the demonstrations)
        again = tmp_path / "again.npz"
        r = ilosa("train", str(demos_path_for(saved)), "--out", str(again), timeout=900.0)
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout.strip())["edits"] == 7
        taught, retrained = Policy.load(saved), Policy.load(again)
        assert retrained.size == taught.size and retrained.n_corrections == taught.n_corrections == 7
        X = np.vstack([x0 + np.array([0.0, 0.06 * s, 0.0]) + np.array([0.003, -0.002, 0.001]) for s in
                       np.linspace(0.0, 1.0, 25)] + [x0 + np.array([0.05, 0.05, 0.02])])
        a, b = retrained.query_batch(X), taught.query_batch(X)
        for name in ("attractor", "stiffness", "variance", "f_stable"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-9, err_msg=name)

        # the error paths: each one line, non-zero, nothing changed
        code, reply, _ = ctl(ep, "load", "missing.npz")
        assert code == 1 and reply["ok"] is False and "missing.npz" in reply["error"]
        code, reply, _ = ctl(ep, "save", str(tmp_path / "outside.npz"))  # outside the data directory
        assert code == 1 and reply["ok"] is False and not (tmp_path / "outside.npz").exists()
        r = ilosa("ctl", "explode", "--connect", ep)
        assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1
        assert "explode" in r.stderr and "record" in r.stderr
        r = ilosa("ctl", "record", "--bogus")
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1

        # configure sets an execution-only setting; what would need retraining is refused by the server
        code, reply, _ = ctl(ep, "configure", "theta=0.5")
        assert code == 0 and reply["ok"] and reply["config"]["theta"] == 0.5, reply
        code, reply, _ = ctl(ep, "configure")
        assert code == 0 and reply["config"]["theta"] == 0.5
        code, reply, _ = ctl(ep, "configure", "k_max=1")
        assert code == 1 and reply["ok"] is False and "k_max" in reply["error"]
        for bad in (["configure", "theta"], ["configure", "theta=fast"], ["configure", "theta=nan"],
                    ["reset", "--scene", "x"], ["goal", "--scene"], ["execute", "--timeout", "0.001"]):
            r = ilosa("ctl", *bad, "--connect", ep)
            assert r.returncode == 2 and r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, (bad, r.stderr)
        assert node.request(node.keys.policy_ctl("status"))["mode"] == "trained"  # --timeout 0.001 sent nothing

        # the scene back to its start: the arm where the first state had it
        code, reply, _ = ctl(ep, "reset", "--scene")
        assert code == 0 and reply == {"ok": True}, reply
        _, back = states.wait_for(lambda k, m: np.linalg.norm(np.asarray(m["tcp_pos"]) - x0) < 0.005,
                                  timeout=30, start=len(states.snapshot()))
        reply = node.request(node.keys.policy_ctl("status"))
        assert reply["mode"] == "trained" and reply["n_points"] > 0
        samples_recorded = reply["counters"]["samples_recorded"]
        all_states = states.snapshot()

    # the demonstrations kept beside the model are the recorded motion, at the recording rate
    kept = load_demos(demos_path_for(saved))
    assert len(kept.demos) == 1
    d = kept.demos[0]
    # 10 Hz by the robot clock: never closer than 0.1 s, mostly 0.1 s (the realtime policy ticks on the
    # newest state, so a late state on a busy machine stretches one step)
    steps = np.diff(d.t)
    assert np.all(steps >= 0.1 - 1e-9) and np.median(steps) <= 0.11
    assert d.q.shape == (len(d.t), 7)
    assert samples_recorded == len(d.t)  # the status counts the samples recorded
    by_t = {round(m["t"], 6): m for _k, m in all_states}
    hits = [i for i, t in enumerate(d.t) if round(float(t), 6) in by_t]
    assert len(hits) >= len(d.t) - 2
    for i in hits:  # each sample is a state the plant published
        np.testing.assert_array_equal(d.x[i], by_t[round(float(d.t[i]), 6)]["tcp_pos"])
    assert d.path_length > 0.04

    # offline training from the file beside the server's own model: its predictions to 1e-12
    np.testing.assert_array_equal(load_demos(demos_path_for(out / "model.npz")).demos[0].x, d.x)
    offline = tmp_path / "offline.npz"
    r = ilosa("train", str(demos_path_for(out / "model.npz")), "--out", str(offline), timeout=900.0)
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout.strip())
    assert summary["demos"] == 1 and summary["n_points"] == len(d.t)
    got = Policy.load(offline)
    X = np.vstack([d.x + np.array([0.004, -0.003, 0.002]), d.x[-1] + np.array([0.05, 0.05, 0.0])])
    a, b = got.query_batch(X), server_model.query_batch(X)
    for name in ("attractor", "stiffness", "variance", "f_stable"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=1e-12, err_msg=name)
    assert got.hyperparameters == server_model.hyperparameters


def test_ctl_without_a_server_exits_non_zero_with_one_line():
    r = ilosa("ctl", "status", "--connect", "tcp/127.0.0.1:9", "--wait", "1")
    assert r.returncode == 1 and r.stdout == ""
    assert len(r.stderr.strip().splitlines()) == 1 and "no policy server" in r.stderr


def test_train_refuses_a_motionless_demonstration(tmp_path):
    from ilosa import PolicyConfig
    from services.policy.demos import Demonstration, save_demos

    still = Demonstration(t=np.arange(30) * 0.1, x=np.full((30, 3), 0.4) + 1e-5 * np.arange(30)[:, None],
                          q=np.zeros((30, 7)))
    path = save_demos(tmp_path / "still.demos.npz", [still], PolicyConfig(), 0)
    r = ilosa("train", str(path), "--out", str(tmp_path / "m.npz"))
    assert r.returncode == 1 and not (tmp_path / "m.npz").exists()
    assert "stood still" in r.stderr and "nothing trained" in r.stderr
    r = ilosa("train", str(tmp_path / "nope.npz"), "--out", str(tmp_path / "m.npz"))
    assert r.returncode == 2 and "nope.npz" in r.stderr  # a bad file is bad input (README: exit 2)
