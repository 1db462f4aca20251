"""``ilosa up`` as a real process: it says which service listens where, on the fixed ports asked for, and the
label is true (a probe connecting to the printed endpoint sees that service's liveliness token)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from services.launcher import free_ports
from services.session import Node, SessionOptions

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


def _port_run(n: int) -> int:
    """A base port with ``n`` free ports in a row (bounded search)."""
    for _ in range(50):
        base = free_ports(1)[0]
        if base + n > 65535:
            continue
        try:
            socks = []
            for p in range(base, base + n):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise AssertionError("no run of free ports")


def test_up_labels_its_endpoints_on_fixed_ports(tmp_path):
    base = _port_run(3)
    err = tmp_path / "up.err"
    with open(err, "w") as stream:
        proc = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--services", "logger,policy",
                                 "--port-base", str(base), "--out", str(tmp_path / "up")], cwd=ROOT, env=ENV,
                                stdout=subprocess.DEVNULL, stderr=stream, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "connect another program" not in err.read_text():
            assert proc.poll() is None, err.read_text()
            time.sleep(0.1)
        text = err.read_text()
        lines = {line.split()[0]: line for line in text.splitlines() if "listens on" in line}
        assert f"tcp/127.0.0.1:{base}" in lines["logger"] and f"tcp/127.0.0.1:{base + 1}" in lines["policy"]
        assert str(tmp_path / "up" / "logs" / "logger.log") in lines["logger"]
        assert f"recording  {tmp_path / 'up' / 'session.mcap'}" in text

        seen: set[str] = set()
        probe_port, = free_ports(1)
        opts = SessionOptions(listen=(f"tcp/127.0.0.1:{probe_port}",), connect=(f"tcp/127.0.0.1:{base}",))
        with Node("probe", opts) as node:  # connected to the logger's endpoint only
            node.watch_liveliness(node.keys.alive_all, lambda k, alive: alive and seen.add(k.rsplit("/", 1)[-1]))
            deadline = time.monotonic() + 20
            while time.monotonic() < deadline and "logger" not in seen:
                time.sleep(0.05)
        assert "logger" in seen
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


def test_up_on_a_port_in_use_is_one_line(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = subprocess.run([sys.executable, "-m", "services.cli", "up", "--services", "logger",
                               "--port-base", str(port), "--out", str(tmp_path)], cwd=ROOT, env=ENV,
                              capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert f"port {port}" in lines[0] and "--port-base" in lines[0]


def test_up_prints_the_foxglove_address_on_the_port_after_the_base(tmp_path):
    """With ``--port-base`` viz's WebSocket is the port after the supervisor's; the official client connects there."""
    from .foxglove_client import connect, require_node

    require_node()
    base = _port_run(4)  # logger, viz (Zenoh), the supervisor, viz's WebSocket
    err = tmp_path / "up.err"
    with open(err, "w") as stream:
        proc = subprocess.Popen([sys.executable, "-m", "services.cli", "up", "--services", "logger,viz",
                                 "--port-base", str(base), "--out", str(tmp_path / "up"),
                                 "--allow-origin", "https://app.foxglove.dev"], cwd=ROOT, env=ENV,
                                stdout=subprocess.DEVNULL, stderr=stream, start_new_session=True)
    client = None
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and "connect another program" not in err.read_text():
            assert proc.poll() is None, err.read_text()
            time.sleep(0.1)
        assert f"foxglove   ws://127.0.0.1:{base + 3} " in err.read_text(), err.read_text()
        client = connect(f"ws://127.0.0.1:{base + 3}")
        assert client.wait(lambda e: e["ev"] == "serverInfo")["name"] == "ilosa panda"
        from .foxglove_client import FoxgloveClient
        for origin, expected in (("https://app.foxglove.dev", "serverInfo"), ("https://evil.example.com", "refused")):
            page = FoxgloveClient(f"ws://127.0.0.1:{base + 3}", "--origin", origin)  # --allow-origin reached viz
            try:
                assert page.wait(lambda e: e["ev"] in ("serverInfo", "refused", "close"), timeout=60)["ev"] == expected
            finally:
                page.close()
        os.killpg(proc.pid, signal.SIGINT)
        assert proc.wait(timeout=30) == 0
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5)


def test_up_with_no_service_is_one_line(tmp_path):
    for services in ("", ","):
        r = subprocess.run([sys.executable, "-m", "services.cli", "up", "--services", services, "--out",
                            str(tmp_path)], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=60)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and "names no service" in lines[0], r.stderr
