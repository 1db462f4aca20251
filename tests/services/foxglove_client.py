"""Drives ``tests/viz/node/client.js``, a Foxglove WebSocket client built on ``@foxglove/ws-protocol``.

The Node packages are installed by ``npm ci`` in ``tests/viz/node`` (``.ci/run`` does it); tests that need
the client skip only when ``node`` is absent.
"""

from __future__ import annotations

import json
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

NODE_DIR = Path(__file__).resolve().parents[1] / "viz" / "node"


def require_node() -> str:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed")
    if not (NODE_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir():
        raise AssertionError(f"run 'npm ci' in {NODE_DIR} first (.ci/run does)")
    return node


class FoxgloveClient:
    """One ``node client.js URL`` process: :meth:`send` a command, :meth:`wait` for an event (bounded)."""

    def __init__(self, url: str, *options: str) -> None:
        self.proc = subprocess.Popen([require_node(), str(NODE_DIR / "client.js"), url, *options],
                                     stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1)
        self.events: queue.Queue = queue.Queue()
        self.seen: list[dict] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                self.events.put(json.loads(line))
            except ValueError:
                self.events.put({"ev": "junk", "line": line})

    def send(self, **cmd) -> None:
        self.proc.stdin.write(json.dumps(cmd) + "\n")
        self.proc.stdin.flush()

    def wait(self, predicate, timeout: float = 30.0) -> dict:
        """The first event (seen before or arriving now) for which ``predicate(event)`` holds."""
        for ev in self.seen:
            if predicate(ev):
                self.seen.remove(ev)
                return ev
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                ev = self.events.get(timeout=max(0.0, min(0.2, deadline - time.monotonic())))
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if predicate(ev):
                return ev
            self.seen.append(ev)
        raise AssertionError(f"no such event within {timeout} s; stderr: {self._stderr()}; "
                             f"last events: {self.seen[-5:]}")

    def collect(self, topic: str, n: int, timeout: float = 60.0) -> list[dict]:
        return [self.wait(lambda e: e.get("ev") == "message" and e["topic"] == topic, timeout)["msg"]
                for _ in range(n)]

    def call(self, service: str, timeout: float = 60.0, **request) -> dict:
        self.send(op="call", service=service, request=request)
        ev = self.wait(lambda e: e.get("ev") in ("response", "failure") and e.get("service") == service, timeout)
        assert ev["ev"] == "response", ev
        return ev["data"]

    def parameters(self, names: list[str] | None = None) -> dict:
        """The server's answer to a get of ``names`` (all when None), matched by request id."""
        self._gets = getattr(self, "_gets", 0) + 1
        rid = f"get{self._gets}"
        self.send(op="getParameters", names=names or [], id=rid)
        ev = self.wait(lambda e: e.get("ev") == "parameters" and e.get("id") == rid)
        return {p["name"]: p.get("value") for p in ev["parameters"]}

    def _stderr(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        return self.proc.stderr.read()[-2000:]

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send(op="quit")
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=5)
        for s in (self.proc.stdin, self.proc.stdout, self.proc.stderr):
            try:
                s.close()
            except OSError:
                pass


def connect(url: str, attempts: int = 120, pause_s: float = 0.5) -> FoxgloveClient:
    """A client that has the server's ``serverInfo``, retrying while the server is not listening yet."""
    for _ in range(attempts):
        client = FoxgloveClient(url)
        ev = client.wait(lambda e: e["ev"] in ("serverInfo", "close"), timeout=30)
        if ev["ev"] == "serverInfo":
            client.seen.append(ev)
            return client
        client.close()
        time.sleep(pause_s)
    raise AssertionError(f"no Foxglove server at {url} after {attempts} attempts")
