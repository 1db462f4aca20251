"""The user/password deployment runs over TLS: an on-path proxy can neither read nor alter it (issue 32, hole 2).

The findings put a TCP proxy between the policy and the router of the usrpwd deployment, read 3,328 attractors
in clear and moved the arm 1.02 m by rewriting them. Here the same: real router, plant and policy processes on
127.0.0.1 with the configs ``ilosa keys init`` writes, the policy connected through a proxy this test runs. The
oracles: the bytes the proxy carried hold none of the message field names a plain msgpack link carries (the
encoder's own bytes do); and once the proxy alters the policy's bytes, the router drops the link and the
policy's commands stop arriving (an operator session, connected directly, counts them) while states go on.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from services import identity, schemas
from services.launcher import free_ports
from services.session import Node, SessionOptions

from .procs import Inbox, wait_alive


class Proxy:
    """TCP between a listening port and ``target``; keeps what it carried; ``tamper`` flips a byte of each chunk
    sent from the client toward the target."""

    def __init__(self, port: int, target: int) -> None:
        self.target, self.carried, self.tamper, self.stop = target, bytearray(), threading.Event(), threading.Event()
        self.connections = 0
        self.lock = threading.Lock()
        self.server = socket.create_server(("127.0.0.1", port))
        self.server.settimeout(0.2)
        self.threads = [threading.Thread(target=self._accept, daemon=True)]
        self.threads[0].start()

    def _accept(self) -> None:
        while not self.stop.is_set():
            try:
                client, _ = self.server.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            upstream = socket.create_connection(("127.0.0.1", self.target), timeout=5)
            self.connections += 1
            for src, dst, outward in ((client, upstream, True), (upstream, client, False)):
                t = threading.Thread(target=self._pump, args=(src, dst, outward), daemon=True)
                t.start()
                self.threads.append(t)

    def _pump(self, src: socket.socket, dst: socket.socket, outward: bool) -> None:
        src.settimeout(0.2)
        try:
            while not self.stop.is_set():
                try:
                    data = src.recv(65536)
                except socket.timeout:
                    continue
                if not data:
                    break
                with self.lock:
                    self.carried += data
                if outward and self.tamper.is_set():
                    data = bytes([data[0] ^ 0x01]) + data[1:] if len(data) < 40 else \
                        data[:20] + bytes([data[20] ^ 0x01]) + data[21:]
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                try:
                    s.close()
                except OSError:
                    pass

    def close(self) -> None:
        self.stop.set()
        self.server.close()
        for t in self.threads:
            t.join(timeout=5)


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    root = tmp_path_factory.mktemp("keys")
    identity.init(root)
    return root


def _client(module: str, config, endpoint: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args, "--mode", "client", "--connect", endpoint, "--zenoh-config", str(config)]


def test_a_proxy_on_the_policy_link_reads_nothing_and_its_changes_are_refused(keys, model_file, tmp_path):
    r_port, p_port = free_ports(2)
    router = f"tls/127.0.0.1:{r_port}"
    proxy = Proxy(p_port, r_port)
    argvs = [[sys.executable, "-m", "services.router", "--listen", router, "--zenoh-config",
              str(keys / "router.usrpwd.json5")],
             _client("services.plant", keys / "plant.usrpwd.json5", router, "--scene", "free", "--clock",
                     "realtime"),
             _client("services.policy.server", keys / "policy.usrpwd.json5", f"tls/127.0.0.1:{p_port}", "--clock",
                     "realtime", "--load", str(model_file), "--execute", "--no-journal")]
    procs = []
    try:
        for i, argv in enumerate(argvs):
            procs.append(subprocess.Popen(argv, stdout=open(tmp_path / f"p{i}.log", "w"), stderr=subprocess.STDOUT))
            if i == 0:
                time.sleep(1.0)  # the router first; clients retry anyway
        opts = SessionOptions(mode="client", connect=(router,), config_file=str(keys / "operator.usrpwd.json5"))
        with Node("launcher", opts) as operator:
            cmds, states = Inbox(), Inbox()
            operator.subscribe(operator.keys.cmd_impedance, "impedance", cmds)
            operator.subscribe(operator.keys.state, "state", states)
            wait_alive(operator, ["plant", "policy"], timeout=60)
            cmds.wait_for(lambda k, m: m["mode"] == "impedance", timeout=60)  # through the proxy: executing
            cmds.wait_for(lambda k, m: True, timeout=20, start=len(cmds.snapshot()) + 100)
            with proxy.lock:
                carried = bytes(proxy.carried)
            plain = schemas.encode("impedance", {"seq": 0, "t": 0.0, "state_seq": -1, "mode": "impedance",
                                                 "attractor": np.zeros(3), "stiffness": np.zeros(3),
                                                 "nullspace_stiffness": 0.0})
            assert b"attractor" in plain and b"stiffness" in plain  # what a plain link would carry
            assert len(carried) > 20_000, len(carried)
            for name in (b"attractor", b"stiffness", b"tcp_pos", b"policy", b"password"):
                assert name not in carried, name
            # now alter the policy's bytes in flight, as the findings' proxy did
            proxy.tamper.set()
            start = len(states.snapshot())
            states.wait_for(lambda k, m: True, timeout=20, start=start + 100)  # about 1 s of robot states
            c1 = len(cmds.snapshot())
            states.wait_for(lambda k, m: True, timeout=20, start=len(states.snapshot()) + 200)
            c2 = len(cmds.snapshot())
            assert c2 == c1, f"{c2 - c1} commands of the policy arrived through a tampering proxy"
            print(f"proxy carried {len(carried)} bytes, {len(states.snapshot()) - start} states while tampering, "
                  f"{c2 - c1} commands, {proxy.connections} connections")  # the README's figures (pytest -s)
            assert all(p.poll() is None for p in procs)
    finally:
        proxy.close()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
