"""franky-sim's FR3 and the franka backend as real processes on loopback, and a policy to drive them.

:class:`Fr3Sim` runs ``services.franka.simulator`` (franky-sim, libfranka's protocol on a free 127.x.y.z
address); :class:`Backend` runs ``python -m services.franka --no-realtime`` against it with explicit Zenoh
endpoints, multicast off. Every wait is bounded; every process is ended through its own handle.
Timings that the tests assert are robot time (the ``t`` of the backend's messages, one libfranka state
packet per millisecond of simulated time), never the wall clock.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from services.launcher import free_ports
from services.session import Node, SessionOptions, session_argv
from tests.polling import wait_for  # noqa: F401  (the tests of this folder import it from here)

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}




class Fr3Sim:
    """The simulator process; :attr:`host` is the loopback address it bound."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "services.franka.simulator", *args], cwd=ROOT, env=ENV,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        line = self._line(300.0)  # imports and the model build took over 60 s on a loaded 2-core machine
        assert line.startswith("ready "), f"simulator did not start: {line!r} {self._stderr()}"
        self.host = line.split()[1]

    def _line(self, timeout: float) -> str:
        box: list[str] = []
        t = threading.Thread(target=lambda: box.append(self.proc.stdout.readline()), daemon=True)
        t.start()
        t.join(timeout)
        if not box:
            raise AssertionError(f"simulator said nothing within {timeout} s")
        return box[0].strip()

    def _stderr(self) -> str:
        if self.proc.poll() is None:
            return ""
        return self.proc.stderr.read()[-2000:]

    def ask(self, line: str) -> str:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self._line(10.0)

    def force(self, f) -> None:
        assert self.ask("force " + " ".join(repr(float(v)) for v in f)) == "ok"

    def tcp(self) -> tuple[np.ndarray, float]:
        words = self.ask("tcp").split()
        assert words[0] == "tcp", words
        return np.array([float(w) for w in words[1:4]]), float(words[4])

    def alive(self) -> bool:
        return self.proc.poll() is None

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write("quit\n")
                self.proc.stdin.flush()
                self.proc.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=10)


class Mesh:
    """Zenoh endpoints for ``n`` peers on 127.0.0.1, each connected to every other."""

    def __init__(self, n: int) -> None:
        self.endpoints = [f"tcp/127.0.0.1:{p}" for p in free_ports(n)]

    def options(self, i: int) -> SessionOptions:
        me = self.endpoints[i]
        return SessionOptions(listen=(me,), connect=tuple(e for e in self.endpoints if e != me))


class Proc:
    """A service process with its log in a file; :meth:`stop` ends it (SIGINT, then SIGKILL)."""

    def __init__(self, argv: list[str], log: Path) -> None:
        self.log = log
        self._out = open(log, "w")
        self.proc = subprocess.Popen([sys.executable, *argv], cwd=ROOT, env=ENV, stdout=self._out,
                                     stderr=subprocess.STDOUT)

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._out.close()
        return self.proc.returncode

    def text(self) -> str:
        if not self._out.closed:
            self._out.flush()
        return f"exit code {self.proc.returncode}\n" + self.log.read_text()


def backend_proc(mesh: Mesh, i: int, host: str, log: Path, *extra: str) -> Proc:
    # a loaded 2-core CI machine stalls the simulator for hundreds of ms: the Zenoh side's stale-state rule
    # (a dead loop) gets 2 s of wall time; the loop's own command timeout runs in robot time regardless
    return Proc(["-m", "services.franka", "--insecure-loopback", "--robot-ip", host, "--no-realtime", "--max-state-age", "2.0", *extra,
                 *session_argv(mesh.options(i))], log)


class Watcher:
    """A Zenoh node (named ``name``) that records ``state`` and ``plant_status`` and can send commands."""

    def __init__(self, opts: SessionOptions, name: str = "tester") -> None:
        self.node = Node(name, opts)
        keys = self.node.keys
        self.keys = keys
        self.lock = threading.Lock()
        self.states: list[dict] = []
        self.status: list[dict] = []
        self.events: list[dict] = []
        self.make: Callable[[dict], dict | None] | None = None
        self.cmd = self.node.sender(keys.cmd_impedance, "impedance")
        self.node.subscribe(keys.state, "state", self._on_state)
        self.node.subscribe(keys.plant_status, "plant_status", self._on_status)
        self.node.subscribe(keys.events("plant"), "event", self._on_event)

    def _on_state(self, _key, msg) -> None:
        with self.lock:
            self.states.append(msg)
            make = self.make
        if make is not None:
            cmd = make(msg)
            if cmd is not None:
                self.cmd.send(cmd)

    def _on_status(self, _key, msg) -> None:
        with self.lock:
            self.status.append(msg)

    def _on_event(self, _key, msg) -> None:
        with self.lock:
            self.events.append(msg)

    def latest(self, what: str = "states"):
        with self.lock:
            items = getattr(self, what)
            return items[-1] if items else None

    def since(self, t: float, what: str = "states") -> list[dict]:
        with self.lock:
            return [m for m in getattr(self, what) if m["t"] >= t]

    def wait_robot_time(self, t: float, timeout: float) -> dict:
        return wait_for(lambda: (lambda s: s if s is not None and s["t"] >= t else None)(self.latest()),
                        timeout, f"robot time {t:.3f} s")

    def resume(self) -> dict:
        """Release the backend's latched start hold (``plant/ctl/resume``); the reply."""
        reply = self.node.request(f"{self.keys.base}/plant/ctl/resume", timeout=30.0)
        assert reply.get("ok"), reply
        return reply

    def close(self) -> None:
        self.node.close()


def impedance(state: dict, attractor, stiffness, mode: str = "impedance") -> dict:
    return {"t": state["t"], "state_seq": state["seq"], "mode": mode, "attractor": np.asarray(attractor, float),
            "attractor_quat": None, "stiffness": np.asarray(stiffness, float), "nullspace_q": None,
            "nullspace_stiffness": 0.0}


@pytest.fixture
def fr3():
    sim = Fr3Sim()
    try:
        yield sim
    finally:
        sim.close()
