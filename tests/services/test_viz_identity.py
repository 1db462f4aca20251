"""``ilosa viz`` under its own mTLS identity (``ilosa keys init``): what its services need, and no more.

Real processes on 127.0.0.1: a policy server and ``ilosa viz``, each with its certificate, as a peer mesh. The
Foxglove client (``@foxglove/ws-protocol``) drives ``record``/``stop`` through viz; a Zenoh session holding viz's
certificate gets answers to the verbs viz serves and none to ``load``, ``reset`` or ``plant/ctl/resume``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import zenoh

from services import identity
from services.keys import Keys
from services.launcher import free_ports

from .foxglove_client import connect, require_node

K = Keys()


def test_viz_acl_is_its_services_and_its_teleop_only(tmp_path):
    identity.init(tmp_path / "keys")
    cfg = json.loads("\n".join(ln for ln in (tmp_path / "keys" / "viz.mtls.json5").read_text().splitlines()
                               if not ln.startswith("//")))
    acl = cfg["access_control"]
    rules = {r["id"]: r for r in acl["rules"]}
    mine = [rules[rid] for pol in acl["policies"] if pol["subjects"] == ["viz"] for rid in pol["rules"]]
    granted = {(m, k) for r in mine for m in r["messages"] for k in r["key_exprs"]}
    verbs = ("record", "train", "execute", "stop", "goal", "save", "configure", "status")
    assert granted == {("put", "ilosa/*/teleop/feedback"), ("liveliness_token", "ilosa/*/alive/viz"),
                       ("query", "ilosa/*/sim/ctl/reset")} | {("query", f"ilosa/*/policy/ctl/{v}") for v in verbs}
    assert identity.identity_of("viz") == "viz"


def _session(config_file, connect_to: str) -> zenoh.Session:
    c = zenoh.Config.from_file(str(config_file))
    c.insert_json5("mode", '"peer"')
    c.insert_json5("connect/endpoints", json.dumps([connect_to]))
    c.insert_json5("listen/endpoints", "[]")
    c.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(c)


def test_viz_drives_the_policy_under_its_own_certificate(tmp_path):
    require_node()
    keys = tmp_path / "keys"
    identity.init(keys)
    zport, vport, wport = free_ports(3)
    endpoint = f"tls/127.0.0.1:{zport}"
    procs = []
    client = None
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "services.policy.server", "--clock", "realtime", "--model",
             str(tmp_path / "model.npz"), "--listen", endpoint, "--zenoh-config", str(keys / "policy.mtls.json5")],
            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "policy.log", "w")))
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "services.foxglove.live", "--port", str(wport), "--connect", endpoint,
             "--listen", f"tls/127.0.0.1:{vport}",
             "--zenoh-config", str(keys / "viz.mtls.json5")],
            stdout=subprocess.DEVNULL, stderr=open(tmp_path / "viz.log", "w")))
        client = connect(f"ws://127.0.0.1:{wport}")
        client.wait(lambda e: e["ev"] == "services", timeout=60)
        reply = {}
        for _ in range(60):  # until the two peers have found each other
            reply = client.call("record", timeout=30)
            if reply.get("ok"):
                break
        assert reply.get("ok") and reply["mode"] == "recording", reply
        assert client.call("stop")["ok"]
        with _session(keys / "viz.mtls.json5", endpoint) as s:
            answered = {}
            for verb in ("stop", "load", "reset", "discard"):
                answered[verb] = [r for r in s.get(K.policy_ctl(verb), payload=b"", timeout=5.0)]
        assert answered["stop"], "positive control: viz's identity may ask policy/ctl/stop"
        assert answered["load"] == [] and answered["reset"] == [] and answered["discard"] == []
    finally:
        if client is not None:
            client.close()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
