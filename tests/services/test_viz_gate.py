"""``ilosa viz`` refuses other sites' pages (``services/foxglove/gate.py``): raw handshakes and the official client.

The attack (issue 32, H1): a page in the operator's browser opens the live view, cross-site (its own ``Origin``)
or by DNS rebinding (its own name in ``Host``). The rules are checked on the pure function first, then on a real
``ilosa viz`` over 127.0.0.1 with raw HTTP upgrade requests (what a browser sends) and with
``@foxglove/ws-protocol`` as its documentation uses it (``FoxgloveClient.SUPPORTED_SUBPROTOCOL``).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time

import pytest

from ilosa.errors import ConfigError
from services.launcher import free_ports
from services.foxglove.gate import GateConfig, Refusal, check_handshake

from .foxglove_client import FoxgloveClient, require_node
from .websocket import raw_handshake


def _h(**extra):
    return {"upgrade": "websocket", "host": "127.0.0.1:8765", "sec-websocket-protocol": "foxglove.websocket.v1",
            **{k.replace("_", "-"): v for k, v in extra.items()}}


@pytest.mark.parametrize("headers, refusal", [
    (_h(), None),
    (_h(origin="http://localhost:3000"), None),
    (_h(origin="http://127.0.0.1:8080"), None),
    (_h(origin="file://"), None),
    (_h(host="localhost:8765"), None),
    (_h(host="[::1]:8765"), None),
    (_h(origin="http://evil.example.com"), Refusal.ORIGIN),
    (_h(origin="https://localhost.evil.example.com"), Refusal.ORIGIN),
    (_h(origin="http://127.0.0.1.evil.example.com"), Refusal.ORIGIN),
    (_h(origin="null"), Refusal.ORIGIN),
    (_h(host="evil.example.com:8765"), Refusal.HOST),
    (_h(host="evil.example.com:8765", origin="http://evil.example.com:8765"), Refusal.HOST),
    (_h(host="127.0.0.1:8765@evil"), Refusal.HOST),
    (_h(host=""), Refusal.HOST),
    (_h(sec_websocket_protocol="chat"), Refusal.SUBPROTOCOL),
    ({"host": "127.0.0.1"}, Refusal.NOT_UPGRADE),
])
def test_handshake_rules(headers, refusal):
    verdict = check_handshake("GET", headers, GateConfig())
    assert verdict.refusal is refusal, verdict


def test_allow_lists_are_exact_and_validated():
    cfg = GateConfig(allow_origins=("https://app.foxglove.dev",), allow_hosts=("rig.local",))
    assert check_handshake("GET", _h(origin="https://app.foxglove.dev"), cfg).refusal is None
    assert check_handshake("GET", _h(origin="https://app.foxglove.dev.evil.com"), cfg).refusal is Refusal.ORIGIN
    assert check_handshake("GET", _h(host="rig.local:8765"), cfg).refusal is None
    assert check_handshake("GET", _h(host="rig.local.evil.com:8765"), cfg).refusal is Refusal.HOST
    for bad in ("app.foxglove.dev", "https://x/path", "ftp://x"):
        with pytest.raises(ConfigError, match="allow-origin"):
            GateConfig(allow_origins=(bad,))
    with pytest.raises(ConfigError, match="allow-host"):
        GateConfig(allow_hosts=("a:1",))


@pytest.fixture
def viz(tmp_path):
    port, zport = free_ports(2)
    log = tmp_path / "viz.log"
    proc = subprocess.Popen([sys.executable, "-m", "services.foxglove.live", "--port", str(port),
                             "--listen", f"tcp/127.0.0.1:{zport}"], stdout=subprocess.PIPE,
                            stderr=open(log, "w"), text=True)
    try:
        line = proc.stdout.readline()  # "viz: ws://127.0.0.1:PORT" once it listens
        assert line.strip() == f"viz: ws://127.0.0.1:{port}", (line, log.read_text())
        yield port, log
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        proc.stdout.close()


def test_raw_handshakes_from_other_sites_are_refused(viz):
    port, log = viz
    status, headers, _ = raw_handshake(port)
    assert status == 101 and headers["sec-websocket-protocol"] == "foxglove.websocket.v1"
    status, headers, _ = raw_handshake(port, protocol="foxglove.sdk.v1")
    assert status == 101 and headers["sec-websocket-protocol"] == "foxglove.sdk.v1"
    assert raw_handshake(port, origin="http://localhost:5173")[0] == 101
    assert raw_handshake(port, origin="http://evil.example.com")[0] == 403
    assert raw_handshake(port, host="evil.example.com:8765", origin="http://evil.example.com:8765")[0] == 403
    assert raw_handshake(port, host="evil.example.com")[0] == 403
    assert raw_handshake(port, origin="null")[0] == 403
    assert raw_handshake(port, protocol="chat")[0] == 400
    # the SDK's own port is behind TLS: a page that finds it cannot even get an HTTP answer there
    inner = int(re.search(r"SDK's server listens on 127\.0\.0\.1:(\d+)", log.read_text()).group(1))
    status_or_none = None
    try:
        status_or_none = raw_handshake(inner)[0]
    except (ValueError, IndexError, ConnectionError, OSError):
        pass
    assert status_or_none != 101
    text = log.read_text()
    assert "refused a WebSocket handshake" in text and "evil.example.com" in text


def test_official_client_with_its_default_subprotocol(viz):
    """``new WebSocket(url, [FoxgloveClient.SUPPORTED_SUBPROTOCOL])`` connects; the same from another site does not."""
    require_node()
    port, _log = viz
    url = f"ws://127.0.0.1:{port}"
    clients = []
    try:
        ok = FoxgloveClient(url)
        clients.append(ok)
        info = ok.wait(lambda e: e["ev"] in ("serverInfo", "refused", "close"), timeout=60)
        assert info["ev"] == "serverInfo" and "services" in info["capabilities"], info
        for options in (("--origin", "http://evil.example.com"), ("--host", f"evil.example.com:{port}"),
                        ("--origin", "null")):
            bad = FoxgloveClient(url, *options)
            clients.append(bad)
            ev = bad.wait(lambda e: e["ev"] in ("serverInfo", "refused", "close"), timeout=60)
            assert ev == {"ev": "refused", "status": 403}, (options, ev)
        params = {}
        for _ in range(50):
            params = ok.parameters()
            if params.get("viz.handshakes_origin", 0) >= 2:
                break
            time.sleep(0.1)
        assert params["viz.handshakes_origin"] == 2 and params["viz.handshakes_host"] == 1
        assert params["viz.handshakes_accepted"] == 1
    finally:
        for c in clients:
            c.close()
