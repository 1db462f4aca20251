"""The keyboard teleop in a real terminal (tmux): a tap is a step of a few mm, a held key moves at scale x rate.

``ilosa teleop --device keyboard`` runs in a tmux pane, as a person starts it; keys are typed with
``tmux send-keys`` and the printed key map is read with ``capture-pane``. The oracle is the feedback on the
wire: each message carries the step (2 mm by default, ``--scale`` otherwise), a tap gives at most
``round(hold * rate) + 1`` such messages (the key map's figure, plus one when the tap straddles a message), and a
held key (keys repeated faster than the hold time, as a terminal's autorepeat does) gives a run of them at the
publishing rate, that is the documented speed. Counts, not wall-clock thresholds.
"""

from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from .procs import Inbox, Mesh, wait_alive

ROOT = Path(__file__).resolve().parents[2]


def _tmux(sock: str, *args: str) -> str:
    return subprocess.run(["tmux", "-L", sock, *args], capture_output=True, text=True, timeout=20).stdout


def _pane_until(sock: str, text: str, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    screen = ""
    while time.monotonic() < deadline:
        screen = _tmux(sock, "capture-pane", "-p", "-t", "kb")
        if text in screen:
            return screen
        time.sleep(0.2)
    raise AssertionError(f"{text!r} not on the terminal within {timeout} s:\n{screen}")


@pytest.mark.parametrize("scale, step_mm", [(None, 2.0), ("0.001", 1.0)])
def test_keyboard_in_a_terminal_taps_and_holds(scale, step_mm, tmp_path):
    if shutil.which("tmux") is None:
        pytest.skip("tmux is not installed")
    mesh = Mesh(1)
    sock = f"ilosa-kb-{os.getpid()}-{step_mm:g}"
    argv = [sys.executable, "-m", "services.cli", "teleop", "--device", "keyboard", "--log-level", "WARNING",
            "--listen", mesh.endpoints[0], "--connect", mesh.endpoints[1]] + (["--scale", scale] if scale else [])
    command = f"cd {shlex.quote(str(ROOT))} && PYTHONPATH={shlex.quote(str(ROOT))} " \
              f"{' '.join(shlex.quote(a) for a in argv)}"
    started = False
    try:
        with mesh.node() as node:
            feedback = Inbox()
            node.subscribe(node.keys.teleop_feedback, "feedback", feedback)
            _tmux(sock, "new-session", "-d", "-s", "kb", "-x", "160", "-y", "40", command)
            started = True
            screen = _pane_until(sock, "--scale M sets the step")
            assert f"{step_mm:g} mm a message at 20 Hz ({step_mm * 2:g} cm/s)" in screen.replace("\n", " ")
            assert f"a tap is 2 message(s), {2 * step_mm:g} mm" in screen.replace("\n", " ")
            wait_alive(node, ["teleop"], timeout=60)
            feedback.wait_for(lambda k, m: True, timeout=30)

            def pushes(since: int) -> list[np.ndarray]:
                return [np.asarray(m["translation"]) for _k, m in feedback.snapshot()[since:]
                        if np.any(np.asarray(m["translation"]) != 0)]

            step = np.array([step_mm / 1000.0, 0.0, 0.0])
            # a tap: one press of Up
            n = len(feedback.snapshot())
            _tmux(sock, "send-keys", "-t", "kb", "Up")
            time.sleep(1.0)  # ten publishing periods: the tap's deflection (0.1 s) is long over
            tap = pushes(n)
            assert 1 <= len(tap) <= 3, tap
            assert all(np.array_equal(p, step) for p in tap)
            # a held key: 40 presses 30 ms apart (faster than the 0.1 s hold, like autorepeat)
            n = len(feedback.snapshot())
            for _ in range(40):
                _tmux(sock, "send-keys", "-t", "kb", "PageUp")
                time.sleep(0.03)
            time.sleep(0.5)
            held = pushes(n)
            assert all(np.array_equal(p, [0.0, 0.0, step_mm / 1000.0]) for p in held), held
            # a run of messages at the publishing rate: the whole hold (>= 1.2 s of presses) is >= 20 messages
            assert len(held) >= 20, len(held)
            # Ctrl-C ends it with a zero feedback, and the terminal is given back
            n = len(feedback.snapshot())
            _tmux(sock, "send-keys", "-t", "kb", "C-c")
            feedback.wait_for(lambda k, m: not np.any(np.asarray(m["translation"])), timeout=30, start=n)
    finally:
        if started:
            _tmux(sock, "kill-server")
