"""Malformed payloads on every subscribed key: every service keeps running, counts them, changes nothing.

Real processes on 127.0.0.1: plant (realtime), policy server executing a saved model, logger. The test
publishes random bytes, wrong versions, NaN, wrong shapes and huge arrays on each key a service
subscribes, then checks the counters, the processes and that no command or policy datum changed.
"""

import time

import msgpack
import numpy as np
import zenoh

from services import schemas

from .messages import VALID
from .procs import Inbox, Mesh, wait_alive

SUBSCRIBED = {  # key attribute -> kind; who listens: plant (impedance, hand), policy (state, feedback, buttons)
    "cmd_impedance": "impedance",
    "sim_hand": "hand",
    "state": "state",
    "teleop_feedback": "feedback",
    "teleop_buttons": "buttons",
}


def bad_payloads(kind):
    """Seven bad payloads of ``kind``: random bytes, wrong version, NaN, wrong shape, huge array, oversize."""
    good = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in VALID[kind].items()}
    fields = schemas.SCHEMAS[kind].fields
    vec = next((f for f in fields if f.kind == "vec" and not f.optional), None)
    name, n = (vec.name, vec.length) if vec else (next(f.name for f in fields if f.kind == "int" and f.name != "seq"), 1)
    return [
        np.random.default_rng(0).bytes(64),
        msgpack.packb({**good, "v": 2}),
        msgpack.packb({**good, "v": 1, name: [float("nan")] * n if vec else float("nan")}),
        msgpack.packb({**good, "v": 1, name: [0.0] * (n - 1) if vec else [0, 1]}),
        msgpack.packb({**good, "v": 1, name: [1.0] * 3000}),
        msgpack.packb({**good, "v": 1, name: [1e300] * (n + 2)}),
        b"\x01" * 70000,
    ]


def test_malformed_messages_are_counted_and_dropped(model_file, tmp_path):
    mesh = Mesh(3)
    try:
        plant = mesh.start(0, "services.plant", "--scene", "free", "--clock", "realtime",
                           log=tmp_path / "plant.log")
        policy = mesh.start(1, "services.policy.server", "--clock", "realtime", "--load", str(model_file),
                            "--execute", log=tmp_path / "policy.log")
        logger = mesh.start(2, "services.foxglove.logger", log=tmp_path / "logger.log")
        with mesh.node() as node:
            cmds, pstat, plstat = Inbox(), Inbox(), Inbox()
            node.subscribe(node.keys.cmd_impedance, "impedance", cmds)
            node.subscribe(node.keys.policy_status, "policy_status", pstat)
            node.subscribe(node.keys.plant_status, "plant_status", plstat)
            wait_alive(node, ["plant", "policy", "logger"])
            _, before = pstat.wait_for(lambda k, m: m["mode"] == "executing", timeout=60)
            # the policy resumes the plant out of its start-up hold; the flood begins on a running arm, so a
            # hold afterwards would be the flood's doing (on a busy machine the resume can come seconds later)
            plstat.wait_for(lambda k, m: not m["safe_hold"], timeout=60)
            for attr, kind in SUBSCRIBED.items():
                key = getattr(node.keys, attr)
                for payload in bad_payloads(kind):
                    node.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            time.sleep(1.0)
            n_bad = len(bad_payloads("state"))
            _, after = pstat.wait_for(lambda k, m: m["counters"].get("malformed_buttons", 0) >= n_bad, timeout=60)
            for kind in ("state", "feedback", "buttons"):
                assert after["counters"][f"malformed_{kind}"] == n_bad, after["counters"]
            _, pl = plstat.wait_for(lambda k, m: m["counters"].get("malformed_hand", 0) >= n_bad, timeout=60)
            assert pl["counters"]["malformed_impedance"] == n_bad
            assert pl["counters"]["commands_refused"] == 0 and pl["counters"]["sim_refused"] == 0
            assert not pl["safe_hold"], pl["hold_reason"]
            # nothing the policy learned changed, and every command it sent stayed finite and sane
            assert (after["n_points"], after["n_corrections"]) == (before["n_points"], before["n_corrections"])
            assert after["mode"] == "executing"
            for _, c in cmds.snapshot():
                assert np.all(np.isfinite(c["attractor"])) and np.all(c["stiffness"] >= 0)
            metrics = node.request(node.keys.logger_ctl("metrics"), timeout=10)
            assert sum(metrics["malformed"].values()) >= 5 * n_bad
            for p in (plant, policy, logger):
                assert p.poll() is None, "a service died on malformed input"
    finally:
        mesh.stop()
