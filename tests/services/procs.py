"""Helpers for tests that run services as real processes on 127.0.0.1 (multicast off, bounded waits)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from services.launcher import free_ports
from services.session import Node, SessionOptions, session_argv


class Mesh:
    """Endpoints for ``n`` processes plus the test's own session, every one connected to every other."""

    def __init__(self, n: int) -> None:
        self.endpoints = [f"tcp/127.0.0.1:{p}" for p in free_ports(n + 1)]
        self.procs: list[subprocess.Popen] = []

    def options(self, i: int) -> SessionOptions:
        me = self.endpoints[i]
        return SessionOptions(listen=(me,), connect=tuple(e for e in self.endpoints if e != me))

    def start(self, i: int, module: str, *args: str, log: Path | None = None) -> subprocess.Popen:
        argv = [sys.executable, "-m", module, *args, *session_argv(self.options(i))]
        out = open(log, "w") if log else subprocess.DEVNULL
        proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
        self.procs.append(proc)
        return proc

    def node(self) -> Node:
        return Node("tester", self.options(len(self.endpoints) - 1))

    def stop(self) -> None:
        stop_all(self.procs)


def stop_all(procs: list[subprocess.Popen], timeout: float = 10.0) -> None:
    """SIGINT every process still running, in the order given, then wait ``timeout`` [s] for each; kill the rest."""
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for p in procs:
        try:
            p.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)


class Inbox:
    """Collects messages from a subscription; :meth:`wait_for` polls with a deadline."""

    def __init__(self) -> None:
        self.items: list = []
        self.lock = threading.Lock()

    def __call__(self, key, msg) -> None:
        with self.lock:
            self.items.append((key, msg))

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)

    def wait_for(self, predicate, timeout: float = 60.0, start: int = 0):
        """The first (key, message) from index ``start`` on that satisfies ``predicate``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for key, msg in self.snapshot()[start:]:
                if predicate(key, msg):
                    return key, msg
            time.sleep(0.02)
        raise AssertionError(f"condition not met within {timeout} s")


def wait_alive(node: Node, names: list[str], timeout: float = 120.0) -> None:
    alive: set[str] = set()
    lock = threading.Lock()

    def on(key, up):
        with lock:
            (alive.add if up else alive.discard)(key.rsplit("/", 1)[-1])

    node.watch_liveliness(node.keys.alive_all, on)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with lock:
            if set(names) <= alive:
                return
        time.sleep(0.05)
    raise AssertionError(f"services not alive within {timeout} s: {set(names) - alive}")


def run_demo(out: Path, seed: int = 0, env: dict | None = None) -> tuple[subprocess.CompletedProcess, dict, Path]:
    """``ilosa demo --out OUT --seed SEED`` as a user runs it: ``(completed process, metrics.json, OUT)``."""
    proc = subprocess.run([sys.executable, "-m", "services.cli", "demo", "--out", str(out), "--seed", str(seed)],
                          capture_output=True, text=True, timeout=900, env=env)
    assert (out / "metrics.json").exists(), proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc, json.loads((out / "metrics.json").read_text()), out
