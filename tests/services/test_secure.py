"""The shipped authenticated deployments, attacked on loopback by real processes (plant, policy, router).

For each deployment (mTLS peer mesh; router with user/password and services as its clients) a peer
without credentials, one with a wrong password or a certificate of another CA, and a read-only viewer
try to subscribe, to drag the arm with a forged ``cmd/impedance``, to fake ``alive/policy`` and to
query the plant. The oracle is the arm itself: the same forged command from the policy's own
identity (the positive control) moves it by centimetres; from the attackers it moves it 0 mm.
Every wait is bounded by a count of messages.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from services import identity, schemas
from services.keys import Keys
from services.launcher import Launcher, ServiceSpec, free_ports
from services.session import Node, SessionOptions

from .procs import Inbox, wait_alive

pytestmark = pytest.mark.xdist_group("demo")  # shares the demo_seed0 run with test_demo.py

K = Keys()


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    root = tmp_path_factory.mktemp("keys")
    identity.init(root / "ours")
    identity.init(root / "theirs")  # a CA nobody trusts: its 'policy' certificate is self-made
    return root


def _open(config: zenoh.Config, mode: str, connect: list[str]) -> zenoh.Session:
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("connect/endpoints", json.dumps(connect))
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/timeout_ms", "0")
    config.insert_json5("connect/exit_on_failure", "false")
    return zenoh.open(config)


def _forged(x: np.ndarray, seq: int) -> bytes:
    return schemas.encode("impedance", {"seq": seq, "t": 1.0, "state_seq": -1, "mode": "impedance",
                                        "attractor": x + np.array([0.15, 0.0, 0.0]), "attractor_quat": None,
                                        "stiffness": np.full(3, 800.0), "nullspace_q": None,
                                        "nullspace_stiffness": 0.0})


def attack(session: zenoh.Session, x: np.ndarray, n: int = 120) -> dict[str, int]:
    """Subscribe to everything, fake the policy's token, publish ``n`` forged commands 10 ms apart, query.

    Returns how many messages of others it received (its own commands come back locally) and answers.
    """
    got = []
    sub = session.declare_subscriber(K.all, lambda s: got.append(1) if str(s.key_expr) != K.cmd_impedance else None)
    token = session.liveliness().declare_token(K.alive("policy"))
    for i in range(n):
        session.put(K.cmd_impedance, _forged(x, i))
        time.sleep(0.01)
    replies = [r for r in session.get(K.sim_ctl("info"), timeout=2.0) if r.ok is not None]
    token.undeclare()
    sub.undeclare()
    return {"received": len(got), "replies": len(replies)}


def _position(inbox: Inbox, after: int = 0) -> np.ndarray:
    """The TCP position of a state received after the first ``after`` messages."""
    _, msg = inbox.wait_for(lambda k, m: True, timeout=20, start=after)
    return np.asarray(inbox.snapshot()[-1][1]["tcp_pos"])


def _run_attacks(attackers: dict[str, zenoh.Config], control: zenoh.Config, mode: str, connect: list[str],
                 operator: Node):
    inbox = Inbox()
    operator.subscribe(K.state, "state", inbox)
    # a plant starts in hold until resumed (as the policy server does when it executes): resume it first, as
    # the policy's identity, so that any command that got through would move the arm
    with _open(control, mode, connect) as s:
        replies = [r for r in s.get(K.plant_ctl("resume"), timeout=5.0) if r.ok is not None]
    assert replies, "the policy identity may ask plant/ctl/resume and the plant answers"
    x0 = _position(inbox)
    results = {}
    for name, config in attackers.items():
        before = _position(inbox, len(inbox.snapshot()))
        try:
            s = _open(config, mode, connect)
        except zenoh.ZError:  # a client the router turns away cannot even open its session
            results[name] = {"received": 0, "replies": 0, "opened": False}
        else:
            with s:
                results[name] = {**attack(s, before), "opened": True}
        time.sleep(0.3)
        results[name]["moved_mm"] = 1000 * float(np.linalg.norm(_position(inbox, len(inbox.snapshot())) - before))
    with _open(control, mode, connect) as s:  # the policy's own identity: the forged command is obeyed
        before = _position(inbox, len(inbox.snapshot()))
        attack(s, before)
        time.sleep(0.3)
        control_mm = 1000 * float(np.linalg.norm(_position(inbox, len(inbox.snapshot())) - before))
    return x0, results, control_mm


def _check(results, control_mm, viewer="viewer"):
    assert control_mm > 10.0, f"positive control: the policy identity moved the arm only {control_mm:.2f} mm"
    for name, r in results.items():
        assert r["moved_mm"] < 0.5, (name, r)
        assert r["replies"] == 0, (name, r)
        if name == viewer:
            assert r["opened"] and r["received"] > 0, r  # it may read ...
        else:
            assert r["received"] == 0, (name, r)  # ... the others see nothing


def test_mtls_peer_mesh_refuses_strangers_and_viewers(keys, model_file, tmp_path):
    ours, theirs = keys / "ours", keys / "theirs"
    specs = [ServiceSpec("plant", "services.plant", ["--scene", "free", "--clock", "realtime"]),
             ServiceSpec("policy", "services.policy.server", ["--clock", "realtime", "--load", str(model_file),
                                                             "--no-journal"])]
    no_cert = zenoh.Config()
    no_cert.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ours / "ca.pem")))
    attackers = {"no_credentials": no_cert,
                 "self_signed": zenoh.Config.from_file(str(theirs / "policy.mtls.json5")),
                 "viewer": zenoh.Config.from_file(str(ours / "viewer.mtls.json5"))}
    with Launcher(specs, log_dir=tmp_path / "logs", keys=ours) as launcher:
        launcher.start()
        launcher.wait_alive(["plant", "policy"], timeout=60)
        _, results, control_mm = _run_attacks(attackers, zenoh.Config.from_file(str(ours / "policy.mtls.json5")),
                                              "peer", launcher.endpoints[:2], launcher.node)
        assert not launcher.poll_failures()
    _check(results, control_mm)


def _client_argv(module: str, config: Path, router: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args, "--mode", "client", "--connect", router, "--zenoh-config", str(config)]


def test_router_with_passwords_refuses_strangers_wrong_passwords_and_viewers(keys, model_file, tmp_path):
    ours = keys / "ours"
    router = f"tls/127.0.0.1:{free_ports(1)[0]}"  # TLS with the router's certificate, then user/password
    argvs = [[sys.executable, "-m", "services.router", "--listen", router, "--zenoh-config",
              str(ours / "router.usrpwd.json5")],
             _client_argv("services.plant", ours / "plant.usrpwd.json5", router, "--scene", "free",
                          "--clock", "realtime"),
             _client_argv("services.policy.server", ours / "policy.usrpwd.json5", router, "--clock", "realtime",
                          "--load", str(model_file), "--no-journal")]
    procs = []
    try:
        for i, argv in enumerate(argvs):
            procs.append(subprocess.Popen(argv, stdout=open(tmp_path / f"p{i}.log", "w"), stderr=subprocess.STDOUT))
            if i == 0:
                time.sleep(1.0)  # the router first; clients retry anyway
        wrong, anonymous = zenoh.Config(), zenoh.Config()
        for c in (wrong, anonymous):  # the CA is public: the TLS link comes up, the password is what is missing
            c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ours / "ca.pem")))
        wrong.insert_json5("transport/auth/usrpwd", json.dumps({"user": "policy", "password": "not-it"}))
        attackers = {"no_credentials": anonymous, "wrong_password": wrong,
                     "viewer": zenoh.Config.from_file(str(ours / "viewer.usrpwd.json5"))}
        opts = SessionOptions(mode="client", connect=(router,), config_file=str(ours / "operator.usrpwd.json5"))
        with Node("launcher", opts) as operator:
            wait_alive(operator, ["plant", "policy"], timeout=60)
            _, results, control_mm = _run_attacks(attackers, zenoh.Config.from_file(str(ours / "policy.usrpwd.json5")),
                                                  "client", [router], operator)
        assert all(p.poll() is None for p in procs)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
    _check(results, control_mm)


def test_generated_configs_grant_each_key_to_one_identity(keys):
    """The ACL is the contract: the keys that move the robot or claim liveness have exactly one publisher."""
    cfg = json.loads("\n".join(l for l in (keys / "ours" / "plant.mtls.json5").read_text().splitlines()
                               if not l.startswith("//")))
    acl = cfg["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    by_id = {r["id"]: r for r in acl["rules"]}
    granted: dict[tuple[str, str], set[str]] = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = by_id[rid]
            if "ingress" in r["flows"]:
                for m in r["messages"]:
                    for k in r["key_exprs"]:
                        granted.setdefault((m, k), set()).update(pol["subjects"])
    assert granted[("put", "ilosa/*/cmd/impedance")] == {"policy"}
    assert granted[("liveliness_token", "ilosa/*/alive/policy")] == {"policy"}
    assert granted[("put", "ilosa/*/state")] == {"plant"}
    assert granted[("put", "ilosa/*/teleop/*")] == {"teleop"}
    viewer_writes = {mk for mk, who in granted.items() if "viewer" in who and mk[0] not in
                     ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")}
    assert viewer_writes == set()


@pytest.mark.slow
def test_the_whole_demo_runs_under_mtls_with_the_same_numbers(keys, demo_seed0, tmp_path):
    """Every demo process as its own certified identity under the ACL: the session is the plain one, bit for bit.

    This is also the demo's same-seed, same-metrics test: two independent runs of seed 0 (``demo_seed0`` and this
    one) agree on every deterministic key of metrics.json."""
    from services.experiments.demo import run_demo

    from .test_demo import DETERMINISTIC

    secure = run_demo(tmp_path / "secure", seed=0, keys=keys / "ours")
    plain = demo_seed0[1]  # metrics.json of the plain demo: compare file with file (it keeps six digits)
    secure = {**secure, **json.loads((tmp_path / "secure" / "metrics.json").read_text())}
    assert secure["success"] and secure["plug_out"], secure
    assert all(code == 0 for code in secure["exit_codes"].values()), secure["exit_codes"]
    assert {k: secure[k] for k in DETERMINISTIC if k in plain} == {k: plain[k] for k in DETERMINISTIC if k in plain}
