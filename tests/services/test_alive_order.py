"""A service's ``alive/<name>`` token comes after its handlers (services.runtime): a request sent the moment
the token is seen is answered. Real processes on loopback; the service builds for 1 s before its handler
exists, so a token declared when the session opens would be seen a second too early."""

from __future__ import annotations

import threading

from .procs import Mesh


def test_a_request_sent_when_the_token_appears_is_answered(tmp_path):
    mesh = Mesh(1)
    seen = threading.Event()
    try:
        with mesh.node() as node:
            node.watch_liveliness(node.keys.alive("logger"), lambda _k, alive: alive and seen.set())
            mesh.start(0, "tests.services.slow_build_service", log=tmp_path / "service.log")
            assert seen.wait(120.0), "the service never declared itself alive"
            reply = node.request(node.keys.logger_ctl("metrics"), timeout=5.0)
            assert reply.get("built") is True, reply
    finally:
        mesh.stop()
